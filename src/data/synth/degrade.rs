//! The low-quality mesh from the high-quality one, the way stereo reconstructions fail
//! (the module docs of [`super`]).

use super::street::Builder;
use super::{value_noise, Degradation};
use crate::error::{Error, Result};
use crate::render::mesh::Mesh;
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, UnitSphere};
use std::collections::{HashMap, HashSet};

/// Nearest-point queries within a radius on a set of points, bucketed in a uniform
/// grid, with a coarse occupancy grid (cells of the radius) that answers "nothing in
/// range" in 27 lookups.
struct PointGrid {
    cell: f64,
    radius: f64,
    buckets: HashMap<[i64; 3], Vec<u32>>,
    coarse: HashSet<[i64; 3]>,
    points: Vec<DVec3>,
}

impl PointGrid {
    fn new(points: &[DVec3], cell: f64, radius: f64) -> PointGrid {
        let mut buckets: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        let mut coarse = HashSet::new();
        for (i, p) in points.iter().enumerate() {
            buckets.entry(Self::key(*p, cell)).or_default().push(i as u32);
            coarse.insert(Self::key(*p, radius));
        }
        PointGrid { cell, radius, buckets, coarse, points: points.to_vec() }
    }

    fn key(p: DVec3, cell: f64) -> [i64; 3] {
        (p / cell).floor().as_i64vec3().to_array()
    }

    fn neighbours(k: [i64; 3], ring: i64) -> impl Iterator<Item = [i64; 3]> {
        (-ring..=ring).flat_map(move |dx| {
            (-ring..=ring).flat_map(move |dy| {
                (-ring..=ring).filter(move |dz| dx.abs().max(dy.abs()).max(dz.abs()) == ring).map(move |dz| [k[0] + dx, k[1] + dy, k[2] + dz])
            })
        })
    }

    /// The nearest point to `p` if one lies within the radius.
    fn nearest(&self, p: DVec3) -> Option<DVec3> {
        let c = Self::key(p, self.radius);
        if !(0..=1).flat_map(|r| Self::neighbours(c, r)).any(|k| self.coarse.contains(&k)) {
            return None;
        }
        let k = Self::key(p, self.cell);
        let mut best = (f64::INFINITY, p);
        let rings = (self.radius / self.cell).ceil() as i64 + 1;
        for ring in 0..=rings {
            for key in Self::neighbours(k, ring) {
                for &i in self.buckets.get(&key).map_or(&[][..], Vec::as_slice) {
                    let q = self.points[i as usize];
                    let d = q.distance_squared(p);
                    if d < best.0 {
                        best = (d, q);
                    }
                }
            }
            // Every point not yet seen is more than `ring` cells away.
            if best.0.sqrt() <= ring as f64 * self.cell {
                break;
            }
        }
        (best.0.sqrt() <= self.radius).then_some(best.1)
    }
}

/// Derives a low-quality mesh from `hq` the way stereo reconstructions fail, seen from
/// `viewpoints` (the trajectory's positions); see [`Degradation`] for each step.
pub fn degrade(hq: &Mesh, viewpoints: &[DVec3], params: &Degradation, seed: u64) -> Result<Mesh> {
    params.validate().map_err(Error::InvalidArgument)?;
    hq.validate().map_err(|m| Error::InvalidArgument(format!("mesh to degrade: {m}")))?;
    if viewpoints.is_empty() {
        return Err(Error::InvalidArgument("degrade: expected at least one viewpoint".into()));
    }
    if let Some(i) = viewpoints.iter().position(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument(format!("degrade: viewpoint {i} is not finite: {}", viewpoints[i])));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_10e5);

    // 1. Vertex clustering: coarser tessellation, cluster colour and luminance spread.
    let mut cluster_of: HashMap<[i64; 3], u32> = HashMap::new();
    let mut remap = Vec::with_capacity(hq.positions.len());
    let mut sums: Vec<(DVec3, DVec3, f64, f64, f64)> = Vec::new(); // position, colour, lum, lum², count
    for (p, c) in hq.positions.iter().zip(&hq.colors) {
        let p = DVec3::from_array(p.map(f64::from));
        let c = DVec3::from_array(c.map(f64::from));
        let key = (p / params.cluster_size).floor().as_i64vec3().to_array();
        let id = *cluster_of.entry(key).or_insert_with(|| {
            sums.push((DVec3::ZERO, DVec3::ZERO, 0.0, 0.0, 0.0));
            (sums.len() - 1) as u32
        });
        let lum = c.dot(DVec3::new(0.299, 0.587, 0.114));
        let s = &mut sums[id as usize];
        *s = (s.0 + p, s.1 + c, s.2 + lum, s.3 + lum * lum, s.4 + 1.0);
        remap.push(id);
    }
    let mut positions: Vec<DVec3> = sums.iter().map(|s| s.0 / s.4).collect();
    let colors: Vec<DVec3> = sums.iter().map(|s| s.1 / s.4).collect();
    let textureless: Vec<bool> = sums.iter().map(|s| ((s.3 / s.4) - (s.2 / s.4).powi(2)).max(0.0).sqrt() < params.textureless_std).collect();
    let mut seen = HashSet::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    for t in &hq.triangles {
        let t = t.map(|i| remap[i as usize]);
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            continue;
        }
        let mut key = t;
        key.sort_unstable();
        if seen.insert(key) {
            triangles.push(t);
        }
    }

    // 2. Laplacian smoothing over the clustered mesh's edges.
    let n = positions.len();
    let mut offsets = vec![0usize; n + 1];
    for t in &triangles {
        for &v in t {
            offsets[v as usize + 1] += 2;
        }
    }
    for i in 0..n {
        offsets[i + 1] += offsets[i];
    }
    let mut fill = offsets.clone();
    let mut neighbours = vec![0u32; offsets[n]];
    for t in &triangles {
        for k in 0..3 {
            let (v, a, b) = (t[k] as usize, t[(k + 1) % 3], t[(k + 2) % 3]);
            neighbours[fill[v]] = a;
            neighbours[fill[v] + 1] = b;
            fill[v] += 2;
        }
    }
    for _ in 0..params.smoothing_iterations {
        let prev = positions.clone();
        for (i, p) in positions.iter_mut().enumerate() {
            let nb = &neighbours[offsets[i]..offsets[i + 1]];
            if nb.is_empty() {
                continue;
            }
            let mean = nb.iter().fold(DVec3::ZERO, |acc, &j| acc + prev[j as usize]) / nb.len() as f64;
            *p += (mean - *p) * params.smoothing_lambda;
        }
    }

    // 3. Depth noise and bulges along the viewing ray, growing with d².
    // Vertices beyond `max_distance` are out of stereo range: their triangles go (step 4).
    let grid = PointGrid::new(viewpoints, (params.max_distance / 6.0).max(8.0), params.max_distance);
    let bulge_seed = seed ^ 0xb01d;
    let distance: Vec<f64> = positions
        .iter_mut()
        .map(|p| {
            let Some(eye) = grid.nearest(*p) else { return f64::INFINITY };
            let ray = *p - eye;
            let d = ray.length();
            let dir = ray.normalize_or_zero();
            let white: f64 = StandardNormal.sample(&mut rng);
            let bulge = 2.0 * value_noise(bulge_seed, *p / params.bulge_wavelength) - 1.0;
            *p += dir * d * d * (params.depth_noise * white + params.bulge_amplitude * bulge);
            d
        })
        .collect();

    // 4. Holes: blobs of a smooth field, more of them far away and on textureless surfaces.
    let hole_seed = seed ^ 0x401e;
    let span = params.hole_full_distance - params.hole_start_distance;
    triangles.retain(|t| {
        let d = t.iter().map(|&i| distance[i as usize]).sum::<f64>() / 3.0;
        if !d.is_finite() {
            return false;
        }
        let far = ((d - params.hole_start_distance) / span).clamp(0.0, 1.0) * params.hole_far_fraction;
        let flat = if t.iter().all(|&i| textureless[i as usize]) { params.hole_textureless_fraction } else { 0.0 };
        let centroid = t.iter().fold(DVec3::ZERO, |acc, &i| acc + positions[i as usize]) / 3.0;
        value_noise(hole_seed, centroid / params.hole_wavelength) >= (far + flat).min(1.0)
    });

    let mut lq = Mesh {
        positions: positions.iter().map(|p| p.as_vec3().to_array()).collect(),
        colors: colors.iter().map(|c| c.as_vec3().to_array().map(|v| v.clamp(0.0, 1.0))).collect(),
        triangles,
    };

    // 5. Floating blobs near random viewpoints.
    let mut blobs = Builder { mesh: Mesh::default(), materials: Vec::new(), max_edge: params.cluster_size, seed };
    for _ in 0..params.floating_blobs {
        let eye = viewpoints[rng.random_range(0..viewpoints.len())];
        let dir = DVec3::from_array(UnitSphere.sample(&mut rng));
        let centre = eye + dir * rng.random_range(params.blob_min_distance..=params.blob_max_distance);
        let radius = rng.random_range(params.blob_radius / 3.0..=params.blob_radius);
        let grey = rng.random_range(0.3..0.6f32);
        let m = blobs.material([grey, grey * 0.95, grey * 0.85], 0.1);
        let blob_seed = rng.random::<u64>();
        blobs.blobby_sphere(centre, radius, 0.3, m, (radius / 2.0).max(0.05), blob_seed);
    }
    lq.append(&blobs.mesh)?;
    lq.drop_unused_vertices();
    lq.validate().map_err(|m| Error::InvalidArgument(format!("degraded mesh: {m}")))?;
    Ok(lq)
}
