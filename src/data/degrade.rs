//! A degradation recipe for any mesh, independent of `synth`'s ([`super::synth::degrade`]):
//! the unseen test of a network trained on synth's low-quality meshes (docs/degrade.md).
//!
//! Where synth clusters vertices, smooths, adds noise growing with d² (stereo), drops
//! far and textureless blobs and adds floating blobs, this recipe decimates by edge
//! collapse (meshoptimizer: sharp edges kept, large flat triangles), adds noise whose σ
//! grows linearly with range (a time-of-flight or LiDAR-like sensor), Gaussian bulges of
//! a fixed amplitude along the surface normal (drift, warping), spherical holes anywhere
//! in range, and a range limit on the triangles' centroids. The steps, in this order:
//!
//! 1. weld vertices at the same position, then decimate to `keep_fraction` of the
//!    triangles within `decimation_error` metres;
//! 2. drop triangles whose centroid is farther than `max_range` from every camera;
//! 3. bulges: `bulges` Gaussian bumps of width `bulge_radius` centred on random surface
//!    points, displacing vertices along their normal by up to ±`bulge_amplitude`;
//! 4. range noise: each vertex moves along the ray from its nearest camera by
//!    N(0, σ²), σ = `noise_base + noise_per_metre · d`;
//! 5. holes: `holes` spheres (radii in [`hole_radius_min`, `hole_radius_max`]) centred on
//!    random surface points; triangles whose centroid lies inside one are dropped.
//!
//! Each random step draws from its own stream of the seed, so changing one step's
//! parameters leaves the others' draws as they were.

use crate::error::{shorten, Error, Result};
use crate::render::mesh::{spans_area, Mesh};
use glam::DVec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The parameters of [`degrade`]; a TOML file may give any subset (docs/degrade.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Recipe {
    /// Fraction of the (welded) triangles the simplifier aims to keep, (0, 1]; 1: no decimation.
    pub keep_fraction: f64,
    /// Largest geometric error the simplifier may introduce, metres.
    pub decimation_error: f64,
    /// Triangles whose centroid is farther than this from every camera are dropped, metres.
    pub max_range: f64,
    /// Number of Gaussian bulges.
    pub bulges: usize,
    /// Standard deviation of a bulge's Gaussian profile, metres.
    pub bulge_radius: f64,
    /// Largest displacement of a bulge along the normal, metres (each bulge's is uniform
    /// in [½, 1] of it, outwards or inwards at random).
    pub bulge_amplitude: f64,
    /// Range noise σ at range 0, metres.
    pub noise_base: f64,
    /// Growth of the range noise σ per metre of range.
    pub noise_per_metre: f64,
    /// Number of spherical holes.
    pub holes: usize,
    /// Smallest and largest hole radius, metres (uniform between them).
    pub hole_radius_min: f64,
    pub hole_radius_max: f64,
}

impl Default for Recipe {
    fn default() -> Self {
        Recipe {
            keep_fraction: 0.3,
            decimation_error: 0.05,
            max_range: 30.0,
            bulges: 20,
            bulge_radius: 1.5,
            bulge_amplitude: 0.08,
            noise_base: 0.005,
            noise_per_metre: 0.004,
            holes: 15,
            hole_radius_min: 0.3,
            hole_radius_max: 1.2,
        }
    }
}

/// The most bulges or holes a recipe may ask for: a bound on the work, checked first.
pub const MAX_FEATURES: usize = 100_000;

impl Recipe {
    /// Reads a TOML recipe (any subset of the fields) and checks it.
    pub fn load(path: &Path) -> Result<Recipe> {
        let text = crate::files::read_text(path, "degradation recipe")?;
        let recipe: Recipe = toml::from_str(&text).map_err(|e| Error::file(path, format!("not a valid degradation recipe: {}", shorten(e))))?;
        recipe.validate().map_err(|m| Error::file(path, m))?;
        Ok(recipe)
    }

    /// Checks every field; the message names it and the range expected.
    pub fn validate(&self) -> std::result::Result<(), String> {
        // (field, value, lowest, lowest allowed?, highest)
        let ranges = [
            ("keep_fraction", self.keep_fraction, 0.0, false, 1.0),
            ("decimation_error", self.decimation_error, 0.0, true, 1e3),
            ("max_range", self.max_range, 0.0, false, 1e6),
            ("bulge_radius", self.bulge_radius, 0.0, false, 1e3),
            ("bulge_amplitude", self.bulge_amplitude, 0.0, true, 1e3),
            ("noise_base", self.noise_base, 0.0, true, 1e3),
            ("noise_per_metre", self.noise_per_metre, 0.0, true, 1.0),
            ("hole_radius_min", self.hole_radius_min, 0.0, false, 1e3),
            ("hole_radius_max", self.hole_radius_max, 0.0, false, 1e3),
        ];
        super::check_ranges("degradation recipe field", &ranges)?;
        if self.hole_radius_min > self.hole_radius_max {
            return Err(format!("degradation recipe field `hole_radius_min` ({}) must not exceed `hole_radius_max` ({})", self.hole_radius_min, self.hole_radius_max));
        }
        for (name, n) in [("bulges", self.bulges), ("holes", self.holes)] {
            if n > MAX_FEATURES {
                return Err(format!("degradation recipe field `{name}`: expected at most {MAX_FEATURES}, got {n}"));
            }
        }
        Ok(())
    }
}

/// What [`degrade`] did, for the command's summary.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    pub input_triangles: usize,
    pub decimated_triangles: usize,
    pub in_range_triangles: usize,
    pub output_triangles: usize,
}

/// Seeds of the random steps' streams (distinct, so that one step's draws do not shift another's).
const BULGE_STREAM: u64 = 0xb0_1635;
const NOISE_STREAM: u64 = 0x4015e;
const HOLE_STREAM: u64 = 0x401e5;

/// Degrades `hq` as seen from `cameras` (the trajectory's camera positions) by `recipe`
/// (module docs), deterministically for `seed`.
pub fn degrade(hq: &Mesh, cameras: &[DVec3], recipe: &Recipe, seed: u64) -> Result<(Mesh, Summary)> {
    recipe.validate().map_err(Error::InvalidArgument)?;
    hq.validate().map_err(|m| Error::InvalidArgument(format!("mesh to degrade: {m}")))?;
    if cameras.is_empty() {
        return Err(Error::InvalidArgument("degrade: expected at least one camera position (the trajectory has no poses)".into()));
    }
    if let Some(i) = cameras.iter().position(|c| !c.is_finite()) {
        return Err(Error::InvalidArgument(format!("degrade: camera position {i} is not finite: {}", cameras[i])));
    }
    let mut summary = Summary { input_triangles: hq.triangles.len(), ..Summary::default() };
    let mut mesh = hq.simplified(recipe.keep_fraction, recipe.decimation_error);
    summary.decimated_triangles = mesh.triangles.len();

    let points: Vec<[f64; 3]> = cameras.iter().map(|c| c.to_array()).collect();
    let tree = ImmutableKdTree::<f64, 3>::new_from_slice(&points);
    let nearest = |p: DVec3| -> DVec3 { cameras[tree.nearest_one::<SquaredEuclidean>(&p.to_array()).item as usize] };
    let position = |m: &Mesh, i: u32| DVec3::from_array(m.positions[i as usize].map(f64::from));
    let centroid = |m: &Mesh, t: &[u32; 3]| t.iter().fold(DVec3::ZERO, |acc, &i| acc + position(m, i)) / 3.0;

    let snapshot = mesh.clone();
    mesh.triangles.retain(|t| {
        let c = centroid(&snapshot, t);
        c.distance(nearest(c)) <= recipe.max_range
    });
    summary.in_range_triangles = mesh.triangles.len();
    if mesh.triangles.is_empty() {
        return Err(Error::InvalidArgument(format!("degrade: no triangle lies within max_range = {} m of a camera: the trajectory does not see the mesh", recipe.max_range)));
    }

    // Bulge and hole centres on the surface in range, before it moves.
    let sampler = SurfaceSampler::new(&mesh);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ BULGE_STREAM);
    let bulges: Vec<(DVec3, f64)> = (0..recipe.bulges)
        .map(|_| {
            let centre = sampler.sample(&mesh, &mut rng);
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            (centre, sign * recipe.bulge_amplitude * rng.random_range(0.5..=1.0))
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ HOLE_STREAM);
    let holes: Vec<(DVec3, f64)> = (0..recipe.holes).map(|_| (sampler.sample(&mesh, &mut rng), rng.random_range(recipe.hole_radius_min..=recipe.hole_radius_max))).collect();

    let normals = vertex_normals(&mesh);
    let bulge_tree = (!bulges.is_empty()).then(|| ImmutableKdTree::<f64, 3>::new_from_slice(&bulges.iter().map(|b| b.0.to_array()).collect::<Vec<_>>()));
    // A bulge's profile is below 1e-4 of its amplitude beyond 4.3 σ.
    let reach = (4.3 * recipe.bulge_radius).powi(2);
    let two_var = 2.0 * recipe.bulge_radius * recipe.bulge_radius;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ NOISE_STREAM);
    for (i, p) in mesh.positions.iter_mut().enumerate() {
        let mut q = DVec3::from_array(p.map(f64::from));
        let near = bulge_tree.as_ref().map(|t| t.within_unsorted::<SquaredEuclidean>(&q.to_array(), reach)).unwrap_or_default();
        let bulge: f64 = near.iter().map(|n| bulges[n.item as usize].1 * (-n.distance / two_var).exp()).sum();
        // Every vertex draws, used or not, so the noise of one does not depend on the others' use.
        let white: f64 = StandardNormal.sample(&mut rng);
        let eye = nearest(q);
        let ray = (q - eye).normalize_or_zero();
        let sigma = recipe.noise_base + recipe.noise_per_metre * q.distance(eye);
        q += normals[i] * bulge + ray * sigma * white;
        *p = q.as_vec3().to_array();
    }

    // Collinear corners (a collapse can leave them) would be skipped with a warning by
    // every reader of the file: they go here.
    let positions = &mesh.positions;
    mesh.triangles.retain(|t| {
        let c = centroid(&snapshot, t);
        !holes.iter().any(|&(centre, r)| c.distance_squared(centre) < r * r) && spans_area(t.map(|i| positions[i as usize]))
    });
    summary.output_triangles = mesh.triangles.len();
    if mesh.triangles.is_empty() {
        return Err(Error::InvalidArgument("degrade: the holes removed every triangle: use fewer or smaller holes".into()));
    }
    mesh.drop_unused_vertices();
    mesh.validate().map_err(|m| Error::InvalidArgument(format!("degraded mesh: {m}")))?;
    Ok((mesh, summary))
}

/// Area-weighted vertex normals (zero for a vertex of no triangle or of zero area).
fn vertex_normals(mesh: &Mesh) -> Vec<DVec3> {
    let p = |i: u32| DVec3::from_array(mesh.positions[i as usize].map(f64::from));
    let mut normals = vec![DVec3::ZERO; mesh.positions.len()];
    for t in &mesh.triangles {
        let n = (p(t[1]) - p(t[0])).cross(p(t[2]) - p(t[0]));
        for &i in t {
            normals[i as usize] += n;
        }
    }
    normals.iter().map(|n| n.normalize_or_zero()).collect()
}

/// Uniform random points on a mesh's surface: a triangle by area, then a point in it.
struct SurfaceSampler {
    cumulative: Vec<f64>,
}

impl SurfaceSampler {
    fn new(mesh: &Mesh) -> SurfaceSampler {
        let p = |i: u32| DVec3::from_array(mesh.positions[i as usize].map(f64::from));
        let mut total = 0.0;
        let cumulative = mesh
            .triangles
            .iter()
            .map(|t| {
                total += 0.5 * (p(t[1]) - p(t[0])).cross(p(t[2]) - p(t[0])).length();
                total
            })
            .collect();
        SurfaceSampler { cumulative }
    }

    fn sample(&self, mesh: &Mesh, rng: &mut ChaCha8Rng) -> DVec3 {
        let total = *self.cumulative.last().expect("a mesh with triangles");
        let k = self.cumulative.partition_point(|&c| c < rng.random::<f64>() * total).min(self.cumulative.len() - 1);
        let t = mesh.triangles[k].map(|i| DVec3::from_array(mesh.positions[i as usize].map(f64::from)));
        let (mut a, mut b): (f64, f64) = (rng.random(), rng.random());
        if a + b > 1.0 {
            (a, b) = (1.0 - a, 1.0 - b);
        }
        t[0] + (t[1] - t[0]) * a + (t[2] - t[0]) * b
    }
}

#[cfg(test)]
mod tests;
