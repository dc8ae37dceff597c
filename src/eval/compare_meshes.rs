//! Mesh against reference mesh, as the Tanks-and-Temples and DTU evaluations measure it:
//! both surfaces sampled with points, nearest-neighbour distances between the two sets.
//!
//! Every surface is sampled with the same number of points N and the same seed:
//! triangles drawn with probability proportional to their area, each point uniform in
//! its triangle (barycentric (1 − √r₁, √r₁(1 − r₂), √r₁·r₂)), from a ChaCha8 generator.
//! A mesh compared with itself therefore gets the very same points, and distances of
//! exactly 0. With A's samples a and the reference's samples r:
//!
//! * accuracy = mean over a of min_r |a − r| (how far A lies from the reference);
//! * completeness = mean over r of min_a |r − a| (how far the reference lies from A);
//! * chamfer = (accuracy + completeness) / 2 (the mean of the two one-sided means, in
//!   metres, not squared);
//! * precision P = fraction of a with min_r |a − r| < τ; recall R = fraction of r with
//!   min_a |r − a| < τ; F-score = 2PR / (P + R), 0 when both are 0;
//! * the medians of the two one-sided distances.
//!
//! Distances are to the nearest *sample*, not to the surface: on a surface sampled
//! with density ρ points per m², a point at distance h from the surface gets
//! √(h² + s²), s its in-plane distance to the nearest sample (E[s²] = 1/(πρ)), so
//! about h + 1/(2πρh) for h ≫ 1/√ρ, and a bias of E[s] = 1/(2√ρ) for points on the
//! surface. Denser sampling (more N) lowers it.

use crate::data::preview::turbo;
use crate::error::{Error, Result};
use crate::eval::report::{csv_field, md_cell};
use crate::render::Mesh;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
            return Err(Error::Invalid(format!("--tau {}: expected a distance in metres greater than 0", self.tau)));
        }
        if self.samples == 0 || self.samples > MAX_SAMPLES {
            return Err(Error::Invalid(format!("--samples {}: expected 1 to {MAX_SAMPLES} points per surface", self.samples)));
        }
        Ok(())
    }
}

/// `n` points on the surface of `mesh`, area-weighted and uniform in each triangle,
/// from a ChaCha8 generator seeded with `seed`: the same mesh, `n` and `seed` give the
/// same points. An error when the mesh has no area.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> Result<Vec<[f64; 3]>> {
    let corners = |t: &[u32; 3]| t.map(|i| mesh.positions[i as usize].map(f64::from));
    let cumulative = cumulative_areas(mesh);
    let total = cumulative.last().copied().unwrap_or(0.0);
    if !(total > 0.0 && total.is_finite()) {
        return Err(Error::Invalid(format!("the mesh's surface area is {total} m²: every one of its {} triangles is degenerate, there is nothing to sample", mesh.triangles.len())));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Ok((0..n)
        .map(|_| {
            let u = rng.random::<f64>() * total;
            let k = cumulative.partition_point(|&c| c <= u).min(cumulative.len() - 1);
            let [a, b, c] = corners(&mesh.triangles[k]);
            let (r1, r2) = (rng.random::<f64>().sqrt(), rng.random::<f64>());
            let (wa, wb, wc) = (1.0 - r1, r1 * (1.0 - r2), r1 * r2);
            [0, 1, 2].map(|i| wa * a[i] + wb * b[i] + wc * c[i])
        })
        .collect())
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

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// A sampled surface and its k-d tree (kiddo's immutable tree), for nearest-sample
/// distances.
pub struct SampledSurface {
    pub samples: Vec<[f64; 3]>,
    /// The surface's area, m².
    pub area: f64,
    tree: ImmutableKdTree<f64, 3>,
}

impl SampledSurface {
    /// Samples `mesh` as [`sample_surface`] does and builds the tree.
    pub fn new(mesh: &Mesh, opts: &CompareOptions) -> Result<SampledSurface> {
        opts.validate()?;
        let samples = sample_surface(mesh, opts.samples, opts.seed)?;
        let tree = ImmutableKdTree::new_from_slice(&samples);
        Ok(SampledSurface { samples, area: surface_area(mesh), tree })
    }

    /// The mean distance from a point of the surface to its nearest sample, 1/(2√ρ) for
    /// ρ samples per m²: the bias of the distances measured on it.
    pub fn spacing(&self) -> f64 {
        0.5 * (self.area / self.samples.len() as f64).sqrt()
    }

    /// The distance from `p` to the nearest sample.
    pub fn distance(&self, p: &[f64; 3]) -> f64 {
        self.tree.nearest_one::<SquaredEuclidean>(p).distance.sqrt()
    }

    /// The distance from each of `points` to the nearest sample.
    pub fn distances(&self, points: &[[f64; 3]]) -> Vec<f64> {
        points.iter().map(|p| self.distance(p)).collect()
    }
}

/// One mesh against the reference: the definitions are the module's.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// What the mesh is called in the tables (its path, as given).
    pub name: String,
    /// Mean distance of the mesh's samples to the reference's, metres.
    pub accuracy: f64,
    /// Mean distance of the reference's samples to the mesh's, metres.
    pub completeness: f64,
    /// (accuracy + completeness) / 2, metres.
    pub chamfer: f64,
    pub accuracy_median: f64,
    pub completeness_median: f64,
    /// Fraction of the mesh's samples closer than τ to the reference's.
    pub precision: f64,
    /// Fraction of the reference's samples closer than τ to the mesh's.
    pub recall: f64,
    /// 2PR / (P + R), 0 when both are 0.
    pub fscore: f64,
    /// Each vertex of the mesh: its distance to the nearest reference sample, metres.
    pub vertex_distances: Vec<f64>,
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

/// Compares `mesh` (called `name`) with the sampled `reference`, sampling `mesh` with
/// the same options (N and seed) the reference was sampled with.
pub fn compare(reference: &SampledSurface, name: &str, mesh: &Mesh, opts: &CompareOptions) -> Result<Comparison> {
    let surface = SampledSurface::new(mesh, opts)?;
    let (accuracy, accuracy_median, precision) = summary(&mut reference.distances(&surface.samples), opts.tau);
    let (completeness, completeness_median, recall) = summary(&mut surface.distances(&reference.samples), opts.tau);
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
pub const COLUMNS: [&str; 9] = ["mesh", "accuracy", "completeness", "chamfer", "accuracy_median", "completeness_median", "precision", "recall", "fscore"];

fn values(c: &Comparison) -> [f64; 8] {
    [c.accuracy, c.completeness, c.chamfer, c.accuracy_median, c.completeness_median, c.precision, c.recall, c.fscore]
}

/// The rows as a markdown table: distances in metres to 6 decimals, fractions to 4, and
/// a line saying which reference (`name`, sampled as `reference`), τ and sampling.
pub fn markdown(name: &str, reference: &SampledSurface, rows: &[Comparison], opts: &CompareOptions) -> String {
    let mut out = format!(
        "Against `{}` ({:.2} m²): {} samples per surface (seed {}; on the reference a point is {:.2} mm from its nearest sample on average), τ = {} m; distances in metres.\n\n| {} |\n|{}\n",
        md_cell(name),
        reference.area,
        opts.samples,
        opts.seed,
        reference.spacing() * 1000.0,
        opts.tau,
        COLUMNS.join(" | "),
        "---|".repeat(COLUMNS.len())
    );
    for c in rows {
        let v = values(c);
        let cells: Vec<String> = v.iter().enumerate().map(|(k, x)| if k < 5 { format!("{x:.6}") } else { format!("{x:.4}") }).collect();
        out += &format!("| {} | {} |\n", md_cell(&c.name), cells.join(" | "));
    }
    out
}

/// The rows as CSV: [`COLUMNS`] then `reference` (`name`), `reference_area_m2`, `tau`,
/// `samples`, `seed`, numbers in full precision.
pub fn csv(name: &str, reference: &SampledSurface, rows: &[Comparison], opts: &CompareOptions) -> String {
    let mut out = format!("{},reference,reference_area_m2,tau,samples,seed\n", COLUMNS.join(","));
    for c in rows {
        let v: Vec<String> = values(c).iter().map(|x| x.to_string()).collect();
        out += &format!("{},{},{},{},{},{},{}\n", csv_field(&c.name), v.join(","), csv_field(name), reference.area, opts.tau, opts.samples, opts.seed);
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
        let same = compare(&surface, "same", &reference, &opts).unwrap();
        assert_eq!((same.accuracy, same.completeness, same.chamfer), (0.0, 0.0, 0.0));
        assert_eq!((same.precision, same.recall, same.fscore), (1.0, 1.0, 1.0));
        assert!(same.vertex_distances.iter().all(|&d| d < 0.02), "vertices lie on the surface, within sample spacing");

        let h = f64::from(0.01f32);
        let shifted = compare(&surface, "shifted", &square(0.01), &opts).unwrap();
        // ρ = 50 000 / m²: the excess over h is about 1/(2πρh) = 3.2e-5 m.
        let bound = 3.0 / (2.0 * std::f64::consts::PI * opts.samples as f64 * h);
        for d in [shifted.accuracy, shifted.completeness, shifted.chamfer, shifted.accuracy_median, shifted.completeness_median] {
            assert!(d >= h - 1e-12 && d - h < bound, "{d} vs {h} (bound {bound})");
        }
        assert_eq!(shifted.fscore, 1.0);
        let tight = compare(&surface, "shifted", &square(0.01), &CompareOptions { tau: 0.005, ..opts }).unwrap();
        assert_eq!((tight.precision, tight.recall, tight.fscore), (0.0, 0.0, 0.0));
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
        assert_eq!(reference.spacing(), 0.05);
        let row = Comparison { name: "a|b,c".into(), accuracy: 0.01, completeness: 0.02, chamfer: 0.015, accuracy_median: 0.01, completeness_median: 0.02, precision: 0.5, recall: 0.25, fscore: fscore(0.5, 0.25), vertex_distances: vec![] };
        let md = markdown("hq.ply", &reference, &[row.clone()], &opts);
        assert!(md.contains("(1.00 m²)") && md.contains("50.00 mm"), "{md}");
        assert!(md.contains("| a\\|b,c | 0.010000 | 0.020000 | 0.015000 | 0.010000 | 0.020000 | 0.5000 | 0.2500 | 0.3333 |"), "{md}");
        let csv = csv("hq.ply", &reference, &[row], &opts);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "mesh,accuracy,completeness,chamfer,accuracy_median,completeness_median,precision,recall,fscore,reference,reference_area_m2,tau,samples,seed");
        assert!(lines[1].starts_with("\"a|b,c\",0.01,0.02,0.015,"), "{csv}");
        assert_eq!(fscore(0.0, 0.0), 0.0);
    }
}
