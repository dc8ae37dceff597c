//! Mesh against reference mesh, as the Tanks-and-Temples and DTU evaluations measure it:
//! both surfaces sampled with points, each point's distance to the other surface.
//!
//! Every surface is sampled with the same number of points N and the same seed:
//! triangles drawn with probability proportional to their area, each point uniform in
//! its triangle (barycentric (1 − √r₁, √r₁(1 − r₂), √r₁·r₂)), from a ChaCha8 generator.
//! A mesh compared with itself therefore gets the very same points, and distances of
//! exactly 0. With A's samples a, the reference's samples r, and d(x, S) the distance
//! from x to surface S (below):
//!
//! * accuracy = mean over a of d(a, reference) (how far A lies from the reference);
//! * completeness = mean over r of d(r, A) (how far the reference lies from A);
//! * chamfer = (accuracy + completeness) / 2 (the mean of the two one-sided means, in
//!   metres, not squared);
//! * precision P = fraction of a with d(a, reference) < τ; recall R = fraction of r with
//!   d(r, A) < τ; F-score = 2PR / (P + R), 0 when both are 0;
//! * the medians of the two one-sided distances.
//!
//! Distances are to the other *surface*, not to its samples. The other surface's k-d
//! tree holds its samples and its triangles' centroids, each remembering its triangle;
//! the distance from a point p is the least exact point-to-triangle distance
//! ([`closest_point_on_triangle`]) over the triangles of p's [`NEIGHBOURS`] nearest
//! tree points and every triangle sharing a vertex with one of those (their one-rings).
//! That is an upper bound of the true distance to the surface, exact whenever the
//! nearest triangle is among those candidates, and never larger than the distance to
//! the nearest sample (every tree point lies on its triangle; the distance is also
//! capped by it). Where p is a sample of the other surface (a mesh against itself) it
//! is exactly 0. On the synthetic 1400 m² street (docs/refine.md) it matched a
//! brute-force search over every triangle on all, or all but one, of 2000 points in
//! each direction, at 20 000 to 200 000 samples. Nearest-*sample* distances, which the benchmarks use, read
//! √(h² + s²) for a point h from the surface, s the in-plane distance to the nearest
//! sample, E[s²] = 1/(πρ) at ρ samples per m²: a bias of about 1/(2√ρ) for points on the
//! surface, 42 mm on that street at 200 000 samples.
//!
//! What the sampling still leaves is Monte-Carlo noise: every mean and fraction is an
//! average over the N samples of one surface, unbiased, with a standard error of order
//! σ/√N (σ the spread of the distances; for a fraction P, √(P(1 − P)/N)). N no longer
//! needs to grow with the area.

use crate::data::preview::turbo;
use crate::error::{bad_argument, Error, Result};
use crate::eval::observed::ObservedRegion;
use crate::eval::report::{csv_field, md_cell};
use crate::render::Mesh;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::borrow::Cow;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::num::NonZero;

/// The most samples a surface may get: 10 million points (24 bytes each and about as
/// much again in the k-d tree, so a few hundred MB for two surfaces).
pub const MAX_SAMPLES: usize = 10_000_000;

/// How surfaces are sampled and what counts as close.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompareOptions {
    /// The distance threshold of precision and recall, metres (> 0).
    pub tau: f64,
    /// Points sampled on each surface (1 ..= [`MAX_SAMPLES`]).
    pub samples: usize,
    /// Seed of the sampler, the same for every surface.
    pub seed: u64,
}

impl Default for CompareOptions {
    fn default() -> Self {
        CompareOptions { tau: 0.05, samples: 200_000, seed: 0 }
    }
}

impl CompareOptions {
    /// Checks τ is positive and finite and the sample count within 1 ..= [`MAX_SAMPLES`];
    /// the message names the command-line option.
    pub fn validate(&self) -> Result<()> {
        if !(self.tau.is_finite() && self.tau > 0.0) {
            return Err(bad_argument("--tau", "a distance in metres greater than 0", self.tau.to_string()));
        }
        if self.samples == 0 || self.samples > MAX_SAMPLES {
            return Err(bad_argument("--samples", format!("1 to {MAX_SAMPLES} points per surface"), self.samples));
        }
        Ok(())
    }
}

/// `n` points on the surface of `mesh`, area-weighted and uniform in each triangle,
/// from a ChaCha8 generator seeded with `seed`: the same mesh, `n` and `seed` give the
/// same points. An error when the mesh has no area.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> Result<Vec<[f64; 3]>> {
    Ok(sample_with_triangles(mesh, n, seed)?.0)
}

/// [`sample_surface`]'s points and, for each, the index of the triangle it lies on.
fn sample_with_triangles(mesh: &Mesh, n: usize, seed: u64) -> Result<(Vec<[f64; 3]>, Vec<u32>)> {
    let corners = |t: &[u32; 3]| t.map(|i| mesh.positions[i as usize].map(f64::from));
    let cumulative = cumulative_areas(mesh);
    let total = cumulative.last().copied().unwrap_or(0.0);
    if !(total > 0.0 && total.is_finite()) {
        return Err(Error::InvalidArgument(format!("the mesh's surface area is {total} m²: every one of its {} triangles is degenerate, there is nothing to sample", mesh.triangles.len())));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut points, mut owners) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let u = rng.random::<f64>() * total;
        let k = cumulative.partition_point(|&c| c <= u).min(cumulative.len() - 1);
        let [a, b, c] = corners(&mesh.triangles[k]);
        let (r1, r2) = (rng.random::<f64>().sqrt(), rng.random::<f64>());
        let (wa, wb, wc) = (1.0 - r1, r1 * (1.0 - r2), r1 * r2);
        points.push([0, 1, 2].map(|i| wa * a[i] + wb * b[i] + wc * c[i]));
        owners.push(k as u32);
    }
    Ok((points, owners))
}

/// The mesh's surface area, m².
pub fn surface_area(mesh: &Mesh) -> f64 {
    cumulative_areas(mesh).last().copied().unwrap_or(0.0)
}

/// The area of triangles 0..=k, for each k.
fn cumulative_areas(mesh: &Mesh) -> Vec<f64> {
    let mut total = 0.0f64;
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize].map(f64::from));
            total += 0.5 * norm(cross(sub(b, a), sub(c, a)));
            total
        })
        .collect()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// `a + t·d`.
fn along(a: [f64; 3], t: f64, d: [f64; 3]) -> [f64; 3] {
    [a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2]]
}

/// The point of triangle abc closest to `p`: Ericson's region method (Real-Time
/// Collision Detection, §5.1.5), which finds the Voronoi region of p — a corner, an
/// edge or the face — from the dot products with the edges and projects onto it. The
/// triangle must have area (for a degenerate one the face case divides by 0).
pub fn closest_point_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return along(a, d1 / (d1 - d3), ab);
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return along(a, d2 / (d2 - d6), ac);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return along(b, (d4 - d3) / ((d4 - d3) + (d5 - d6)), sub(c, b));
    }
    let denom = 1.0 / (va + vb + vc);
    along(along(a, vb * denom, ab), vc * denom, ac)
}

/// The distance from `p` to triangle abc ([`closest_point_on_triangle`]).
pub fn distance_to_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    norm(sub(p, closest_point_on_triangle(p, a, b, c)))
}

/// How many nearest points of the other surface's tree (samples and triangle centroids)
/// a distance looks at. Their triangles and those triangles' one-rings are the
/// candidates for the nearest triangle: 8 keeps a query to a few dozen triangle tests,
/// and more found no more on the street of the module docs.
pub const NEIGHBOURS: usize = 8;

/// A sampled surface, its k-d tree (kiddo's immutable tree, over the samples and the
/// triangles' centroids) and its triangles, for point-to-surface distances (module docs).
pub struct SampledSurface {
    pub samples: Vec<[f64; 3]>,
    /// The surface's area, m².
    pub area: f64,
    tree: ImmutableKdTree<f64, 3>,
    /// The triangle each tree point lies on: the samples', then the centroids'.
    owners: Vec<u32>,
    positions: Vec<[f64; 3]>,
    triangles: Vec<[u32; 3]>,
    /// The triangles with area around each vertex: those of vertex v are
    /// `ring[ring_start[v]..ring_start[v + 1]]`.
    ring_start: Vec<u32>,
    ring: Vec<u32>,
}

impl SampledSurface {
    /// Samples `mesh` as [`sample_surface`] does and builds the tree and the vertices'
    /// triangle lists (triangles without area are left out: they own no surface).
    pub fn new(mesh: &Mesh, opts: &CompareOptions) -> Result<SampledSurface> {
        opts.validate()?;
        let (samples, mut owners) = sample_with_triangles(mesh, opts.samples, opts.seed)?;
        let positions: Vec<[f64; 3]> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
        let has_area = |t: &[u32; 3]| {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            norm(cross(sub(b, a), sub(c, a))) > 0.0
        };
        // The tree holds the samples and every triangle's centroid, so that a triangle too
        // small to have drawn a sample is still found near it.
        let mut points = samples.clone();
        for (k, t) in mesh.triangles.iter().enumerate().filter(|(_, t)| has_area(t)) {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            points.push([0, 1, 2].map(|i| (a[i] + b[i] + c[i]) / 3.0));
            owners.push(k as u32);
        }
        let tree = ImmutableKdTree::new_from_slice(&points);
        let mut ring_start = vec![0u32; positions.len() + 1];
        for t in mesh.triangles.iter().filter(|t| has_area(t)) {
            for &v in t {
                ring_start[v as usize + 1] += 1;
            }
        }
        for v in 0..positions.len() {
            ring_start[v + 1] += ring_start[v];
        }
        let mut fill = ring_start.clone();
        let mut ring = vec![0u32; ring_start[positions.len()] as usize];
        for (k, t) in mesh.triangles.iter().enumerate().filter(|(_, t)| has_area(t)) {
            for &v in t {
                ring[fill[v as usize] as usize] = k as u32;
                fill[v as usize] += 1;
            }
        }
        Ok(SampledSurface { samples, area: surface_area(mesh), tree, owners, positions, triangles: mesh.triangles.clone(), ring_start, ring })
    }

    /// The distance from `p` to the surface: the least over the triangles of the
    /// [`NEIGHBOURS`] nearest tree points (samples and centroids) and their one-rings,
    /// capped by the distance to the nearest of those points; exactly 0 where `p` is one.
    pub fn distance(&self, p: &[f64; 3]) -> f64 {
        let nearest = self.tree.nearest_n::<SquaredEuclidean>(p, NonZero::new(NEIGHBOURS).unwrap());
        let mut best = nearest.iter().map(|n| n.distance).fold(f64::INFINITY, f64::min).sqrt();
        if best == 0.0 {
            return 0.0;
        }
        let mut owners: Vec<u32> = nearest.iter().map(|n| self.owners[n.item as usize]).collect();
        owners.sort_unstable();
        owners.dedup();
        let mut candidates: Vec<u32> = Vec::with_capacity(owners.len() * 24);
        for &t in &owners {
            for v in self.triangles[t as usize] {
                candidates.extend_from_slice(&self.ring[self.ring_start[v as usize] as usize..self.ring_start[v as usize + 1] as usize]);
            }
        }
        candidates.sort_unstable();
        candidates.dedup();
        for t in candidates {
            let [a, b, c] = self.triangles[t as usize].map(|i| self.positions[i as usize]);
            best = best.min(distance_to_triangle(*p, a, b, c));
        }
        best
    }

    /// The distance from each of `points` to the surface ([`SampledSurface::distance`]),
    /// on every core (threads over contiguous chunks: the result does not depend on
    /// their number).
    pub fn distances(&self, points: &[[f64; 3]]) -> Vec<f64> {
        let mut out = vec![0.0; points.len()];
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, points.len().div_ceil(4096).max(1));
        let chunk = points.len().div_ceil(threads).max(1);
        std::thread::scope(|s| {
            for (o, q) in out.chunks_mut(chunk).zip(points.chunks(chunk)) {
                s.spawn(move || o.iter_mut().zip(q).for_each(|(d, p)| *d = self.distance(p)));
            }
        });
        out
    }
}

/// One mesh against the reference: the definitions are the module's.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// What the mesh is called in the tables (its path, as given).
    pub name: String,
    /// Mean distance of the mesh's samples to the reference surface, metres.
    pub accuracy: f64,
    /// Mean distance of the reference's samples to the mesh's surface, metres.
    pub completeness: f64,
    /// (accuracy + completeness) / 2, metres.
    pub chamfer: f64,
    pub accuracy_median: f64,
    pub completeness_median: f64,
    /// Fraction of the mesh's samples closer than τ to the reference surface.
    pub precision: f64,
    /// Fraction of the reference's samples closer than τ to the mesh's surface.
    pub recall: f64,
    /// 2PR / (P + R), 0 when both are 0.
    pub fscore: f64,
    /// Each vertex of the mesh: its distance to the reference surface, metres.
    pub vertex_distances: Vec<f64>,
    /// The mesh's samples and the reference's that the averages are over: all of them,
    /// or those of the observed region.
    pub counted: usize,
    pub reference_counted: usize,
}

/// 2PR / (P + R), 0 when P + R is 0.
pub fn fscore(precision: f64, recall: f64) -> f64 {
    if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    }
}

/// The mean, median and fraction below `tau` of `d` (not empty).
fn summary(d: &mut [f64], tau: f64) -> (f64, f64, f64) {
    let n = d.len();
    let mean = d.iter().sum::<f64>() / n as f64;
    let within = d.iter().filter(|&&x| x < tau).count() as f64 / n as f64;
    d.sort_unstable_by(f64::total_cmp);
    let median = if n % 2 == 1 { d[n / 2] } else { 0.5 * (d[n / 2 - 1] + d[n / 2]) };
    (mean, median, within)
}

/// An observed region and the reference's samples it sees, found once for every mesh
/// compared on it.
pub struct Scope<'a> {
    pub region: &'a ObservedRegion,
    pub reference_samples: Vec<[f64; 3]>,
}

impl<'a> Scope<'a> {
    pub fn new(region: &'a ObservedRegion, reference: &SampledSurface) -> Scope<'a> {
        Scope { region, reference_samples: reference.samples.iter().copied().filter(|p| region.sees(p)).collect() }
    }
}

/// Compares `mesh` (called `name`) with the sampled `reference`, sampling `mesh` with
/// the same options (N and seed) the reference was sampled with.
///
/// With a `scope`, only what its region observes counts ([`super::observed`]): the
/// reference's samples that its views see, and the mesh's samples inside their frustums.
pub fn compare(reference: &SampledSurface, name: &str, mesh: &Mesh, opts: &CompareOptions, scope: Option<&Scope>) -> Result<Comparison> {
    let surface = SampledSurface::new(mesh, opts)?;
    let (samples, reference_samples): (Cow<[[f64; 3]]>, &[[f64; 3]]) = match scope {
        None => (Cow::Borrowed(&surface.samples), &reference.samples),
        Some(s) => (Cow::Owned(surface.samples.iter().copied().filter(|p| s.region.in_frustum(p)).collect()), &s.reference_samples),
    };
    if reference_samples.is_empty() {
        return Err(Error::InvalidArgument("no sample of the reference is seen from the trajectory (within --max-depth)".into()));
    }
    if samples.is_empty() {
        return Err(Error::InvalidArgument("no sample of the mesh lies where the trajectory looks (within --max-depth)".into()));
    }
    let (accuracy, accuracy_median, precision) = summary(&mut reference.distances(&samples), opts.tau);
    let (completeness, completeness_median, recall) = summary(&mut surface.distances(reference_samples), opts.tau);
    let vertices: Vec<[f64; 3]> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
    Ok(Comparison {
        name: name.to_string(),
        accuracy,
        completeness,
        chamfer: 0.5 * (accuracy + completeness),
        accuracy_median,
        completeness_median,
        precision,
        recall,
        fscore: fscore(precision, recall),
        vertex_distances: reference.distances(&vertices),
        counted: samples.len(),
        reference_counted: reference_samples.len(),
    })
}

/// Colours for distances: Turbo from 0 (near black) through blue, green and yellow to
/// `tau` (dark red), clamped above.
pub fn distance_colors(distances: &[f64], tau: f64) -> Vec<[f32; 3]> {
    distances.iter().map(|&d| turbo(d / tau).map(|c| f32::from(c) / 255.0)).collect()
}

/// `mesh` with its vertices coloured by `c.vertex_distances` ([`distance_colors`]).
pub fn distance_mesh(mesh: &Mesh, c: &Comparison, tau: f64) -> Mesh {
    Mesh { positions: mesh.positions.clone(), colors: distance_colors(&c.vertex_distances, tau), triangles: mesh.triangles.clone() }
}

/// The table's columns, in the order of [`markdown`] and [`csv`].
pub const COLUMNS: [&str; 11] = ["mesh", "accuracy", "completeness", "chamfer", "accuracy_median", "completeness_median", "precision", "recall", "fscore", "samples_counted", "reference_samples_counted"];

fn values(c: &Comparison) -> [f64; 8] {
    [c.accuracy, c.completeness, c.chamfer, c.accuracy_median, c.completeness_median, c.precision, c.recall, c.fscore]
}

/// The rows as a markdown table: distances in metres to 6 decimals, fractions to 4, and
/// a line saying which reference (`name`, its area from `reference`), τ and sampling.
pub fn markdown(name: &str, reference: &SampledSurface, rows: &[Comparison], opts: &CompareOptions) -> String {
    let mut out = format!(
        "Against `{}` ({:.2} m²): {} samples per surface (seed {}), τ = {} m; distances from each sample to the other surface, in metres.\n\n| {} |\n|{}\n",
        md_cell(name),
        reference.area,
        opts.samples,
        opts.seed,
        opts.tau,
        COLUMNS.join(" | "),
        "---|".repeat(COLUMNS.len())
    );
    for c in rows {
        let v = values(c);
        let cells: Vec<String> = v.iter().enumerate().map(|(k, x)| if k < 5 { format!("{x:.6}") } else { format!("{x:.4}") }).collect();
        out += &format!("| {} | {} | {} | {} |\n", md_cell(&c.name), cells.join(" | "), c.counted, c.reference_counted);
    }
    out
}

/// The rows as CSV: [`COLUMNS`] then `reference` (`name`), `reference_area_m2`, `tau`,
/// `samples`, `seed`, numbers in full precision.
pub fn csv(name: &str, reference: &SampledSurface, rows: &[Comparison], opts: &CompareOptions) -> String {
    let mut out = format!("{},reference,reference_area_m2,tau,samples,seed\n", COLUMNS.join(","));
    for c in rows {
        let v: Vec<String> = values(c).iter().map(|x| x.to_string()).collect();
        out += &format!("{},{},{},{},{},{},{},{},{}\n", csv_field(&c.name), v.join(","), c.counted, c.reference_counted, csv_field(name), reference.area, opts.tau, opts.samples, opts.seed);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The unit square in z = `z`, two triangles (tests/compare_meshes.rs has finer ones).
    fn square(z: f32) -> Mesh {
        Mesh { positions: vec![[0.0, 0.0, z], [1.0, 0.0, z], [1.0, 1.0, z], [0.0, 1.0, z]], colors: vec![[0.5; 3]; 4], triangles: vec![[0, 1, 2], [0, 2, 3]] }
    }

    #[test]
    fn samples_are_on_the_surface_area_weighted_and_seeded() {
        // Two triangles, the second 3× the area of the first.
        let m = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.0, 1.0], [5.0, 0.0, 1.0], [2.0, 1.0, 1.0]],
            colors: vec![[0.5; 3]; 6],
            triangles: vec![[0, 1, 2], [3, 4, 5]],
        };
        let s = sample_surface(&m, 20_000, 7).unwrap();
        assert_eq!(s, sample_surface(&m, 20_000, 7).unwrap());
        assert_ne!(s, sample_surface(&m, 20_000, 8).unwrap());
        let first = s.iter().filter(|p| p[2] < 0.5).count();
        let eps = 1e-12; // the barycentric combination rounds
        for p in &s {
            if p[2] < 0.5 {
                assert!(p[2] == 0.0 && p[0] >= 0.0 && p[1] >= 0.0 && p[0] + p[1] <= 1.0 + eps, "{p:?}");
            } else {
                assert!((p[2] - 1.0).abs() < eps && p[0] >= 2.0 - eps && p[1] >= -eps && (p[0] - 2.0) / 3.0 + p[1] <= 1.0 + eps, "{p:?}");
            }
        }
        // Binomial(20000, 1/4): standard deviation 61; 5σ.
        assert!((first as f64 - 5000.0).abs() < 310.0, "{first}");
        // Uniform within a triangle: the mean of the first triangle's points is its centroid.
        let mean_x = s.iter().filter(|p| p[2] < 0.5).map(|p| p[0]).sum::<f64>() / first as f64;
        assert!((mean_x - 1.0 / 3.0).abs() < 0.01, "{mean_x}");
    }

    #[test]
    fn degenerate_mesh_and_bad_options_are_errors() {
        let flat = Mesh { positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], colors: vec![[0.5; 3]; 3], triangles: vec![[0, 1, 2]] };
        let e = sample_surface(&flat, 10, 0).unwrap_err().to_string();
        assert!(e.contains("degenerate"), "{e}");
        for (tau, samples) in [(0.0, 10), (-1.0, 10), (f64::NAN, 10), (f64::INFINITY, 10), (0.1, 0), (0.1, MAX_SAMPLES + 1)] {
            let opts = CompareOptions { tau, samples, seed: 0 };
            assert!(opts.validate().is_err(), "{opts:?}");
        }
        assert!(CompareOptions::default().validate().is_ok());
    }

    #[test]
    fn itself_is_zero_and_a_shift_is_the_shift() {
        let opts = CompareOptions { tau: 0.02, samples: 50_000, seed: 3 };
        let reference = square(0.0);
        let surface = SampledSurface::new(&reference, &opts).unwrap();
        let same = compare(&surface, "same", &reference, &opts, None).unwrap();
        assert_eq!((same.accuracy, same.completeness, same.chamfer), (0.0, 0.0, 0.0));
        assert_eq!((same.precision, same.recall, same.fscore), (1.0, 1.0, 1.0));
        assert!(same.vertex_distances.iter().all(|&d| d == 0.0), "the corners are on the surface: {:?}", same.vertex_distances);

        // Exact up to rounding: the foot of every point is inside the square, on its plane.
        let h = f64::from(0.01f32);
        let shifted = compare(&surface, "shifted", &square(0.01), &opts, None).unwrap();
        for d in [shifted.accuracy, shifted.completeness, shifted.chamfer, shifted.accuracy_median, shifted.completeness_median] {
            assert!((d - h).abs() < 1e-12, "{d} vs {h}");
        }
        assert!(shifted.vertex_distances.iter().all(|&d| (d - h).abs() < 1e-12), "{:?}", shifted.vertex_distances);
        assert_eq!(shifted.fscore, 1.0);
        let tight = compare(&surface, "shifted", &square(0.01), &CompareOptions { tau: 0.005, ..opts }, None).unwrap();
        assert_eq!((tight.precision, tight.recall, tight.fscore), (0.0, 0.0, 0.0));
    }

    fn close(p: [f64; 3], q: [f64; 3]) -> bool {
        norm(sub(p, q)) < 1e-12
    }

    #[test]
    fn closest_point_in_each_region() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        for (p, want) in [
            ([-1.0, -1.0, 0.5], a),
            ([2.0, -0.5, 1.0], b),
            ([-0.5, 2.0, -1.0], c),
            ([0.5, -1.0, 0.3], [0.5, 0.0, 0.0]),
            ([-1.0, 0.5, 0.2], [0.0, 0.5, 0.0]),
            ([1.0, 1.0, 0.7], [0.5, 0.5, 0.0]),
            ([0.2, 0.3, 0.4], [0.2, 0.3, 0.0]),
            ([0.2, 0.3, 0.0], [0.2, 0.3, 0.0]),
        ] {
            let q = closest_point_on_triangle(p, a, b, c);
            assert!(close(q, want), "{p:?}: {q:?}, expected {want:?}");
        }
        // The corners themselves: exactly 0.
        for p in [a, b, c] {
            assert_eq!(distance_to_triangle(p, a, b, c), 0.0);
        }
        // Random triangles and points: the answer lies on the triangle and no point of a
        // fine barycentric grid on it is closer.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut point = || [0, 1, 2].map(|_| rng.random::<f64>() * 2.0 - 1.0);
        for _ in 0..200 {
            let (a, b, c, p) = (point(), point(), point(), point());
            let q = closest_point_on_triangle(p, a, b, c);
            // q = a + v·ab + w·ac with v, w ≥ 0, v + w ≤ 1 (least squares in the plane).
            let (ab, ac, aq) = (sub(b, a), sub(c, a), sub(q, a));
            let (g11, g12, g22, r1, r2) = (dot(ab, ab), dot(ab, ac), dot(ac, ac), dot(ab, aq), dot(ac, aq));
            let det = g11 * g22 - g12 * g12;
            let (v, w) = ((g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det);
            assert!(v >= -1e-9 && w >= -1e-9 && v + w <= 1.0 + 1e-9 && close(q, along(along(a, v, ab), w, ac)), "{v} {w}");
            let d = norm(sub(p, q));
            let steps = 60;
            for i in 0..=steps {
                for j in 0..=steps - i {
                    let x = along(along(a, i as f64 / steps as f64, ab), j as f64 / steps as f64, ac);
                    assert!(d <= norm(sub(p, x)) + 1e-12, "{p:?} to {a:?} {b:?} {c:?}: {d} > {}", norm(sub(p, x)));
                }
            }
        }
    }

    #[test]
    fn a_coarse_cube_is_exact_at_a_few_samples() {
        // The unit cube, 12 triangles, 50 samples: a sample is about 12 cm from the next.
        let positions: Vec<[f32; 3]> = (0..8).map(|k| [k & 1, (k >> 1) & 1, (k >> 2) & 1].map(|b| b as f32)).collect();
        let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let triangles = quads.iter().flat_map(|q: &[u32; 4]| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        let cube = Mesh { colors: vec![[0.5; 3]; 8], positions, triangles };
        let opts = CompareOptions { samples: 50, ..CompareOptions::default() };
        let surface = SampledSurface::new(&cube, &opts).unwrap();
        let corners: Vec<[[f64; 3]; 3]> = cube.triangles.iter().map(|t| t.map(|i| cube.positions[i as usize].map(f64::from))).collect();
        // Points within 0.3 of the surface, inside and out.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let points: Vec<[f64; 3]> = (0..3000).map(|_| [0, 1, 2].map(|_| rng.random::<f64>() * 1.6 - 0.3)).collect();
        let (mut ours, mut by_sample) = (0.0, 0.0);
        for (p, d) in points.iter().zip(surface.distances(&points)) {
            let exact = corners.iter().map(|&[a, b, c]| distance_to_triangle(*p, a, b, c)).fold(f64::INFINITY, f64::min);
            let nearest_sample = surface.samples.iter().map(|s| norm(sub(*p, *s))).fold(f64::INFINITY, f64::min);
            assert!((d - exact).abs() < 1e-12 && d <= nearest_sample, "{p:?}: {d}, exact {exact}, to the nearest sample {nearest_sample}");
            (ours, by_sample) = (ours + (d - exact), by_sample + (nearest_sample - exact));
        }
        // Nearest-sample distances would read high by centimetres.
        assert!(ours.abs() < 1e-9 && by_sample / points.len() as f64 > 0.02, "{ours} {by_sample}");
    }

    #[test]
    fn distances_are_the_same_on_one_thread_and_many() {
        let opts = CompareOptions { samples: 2000, ..CompareOptions::default() };
        let surface = SampledSurface::new(&square(0.0), &opts).unwrap();
        let points = sample_surface(&square(0.3), 20_000, 1).unwrap();
        let one: Vec<f64> = points.iter().map(|p| surface.distance(p)).collect();
        assert_eq!(surface.distances(&points), one);
        assert!(surface.distances(&[]).is_empty());
    }

    #[test]
    fn colours_run_from_blue_to_red_and_clamp() {
        let c = distance_colors(&[0.0, 0.015, 0.1, 1.0], 0.1);
        let sum = |c: [f32; 3]| c.iter().sum::<f32>();
        assert!(sum(c[0]) < 0.5, "0 is dark: {:?}", c[0]);
        assert!(c[1][2] > c[1][0].max(c[1][1]), "0.15 τ is blue: {:?}", c[1]);
        assert!(c[2][0] > 2.0 * c[2][2].max(c[2][1]), "τ is red: {:?}", c[2]);
        assert_eq!(c[2], c[3], "clamped above τ");
    }

    #[test]
    fn tables_name_every_row() {
        let opts = CompareOptions { samples: 100, ..CompareOptions::default() };
        let reference = SampledSurface::new(&square(0.0), &opts).unwrap();
        assert_eq!(reference.area, 1.0);
        let row = Comparison { name: "a|b,c".into(), accuracy: 0.01, completeness: 0.02, chamfer: 0.015, accuracy_median: 0.01, completeness_median: 0.02, precision: 0.5, recall: 0.25, fscore: fscore(0.5, 0.25), vertex_distances: vec![], counted: 100, reference_counted: 90 };
        let md = markdown("hq.ply", &reference, &[row.clone()], &opts);
        assert!(md.contains("(1.00 m²): 100 samples per surface (seed 0), τ = 0.05 m"), "{md}");
        assert!(md.contains("| a\\|b,c | 0.010000 | 0.020000 | 0.015000 | 0.010000 | 0.020000 | 0.5000 | 0.2500 | 0.3333 | 100 | 90 |"), "{md}");
        let csv = csv("hq.ply", &reference, &[row], &opts);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "mesh,accuracy,completeness,chamfer,accuracy_median,completeness_median,precision,recall,fscore,samples_counted,reference_samples_counted,reference,reference_area_m2,tau,samples,seed");
        assert!(lines[1].starts_with("\"a|b,c\",0.01,0.02,0.015,") && lines[1].contains(",100,90,"), "{csv}");
        assert_eq!(fscore(0.0, 0.0), 0.0);
    }
}
