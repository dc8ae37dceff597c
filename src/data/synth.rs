//! A synthetic street: a high-quality mesh (the "LiDAR" reconstruction), a low-quality
//! mesh derived from it the way stereo reconstructions fail, and the vehicle's
//! trajectory along it. Deterministic for a given seed. See docs/synth.md.
//!
//! World frame: x along the start of the road, y to its left, z up, metres; road
//! surface at z = 0. The road runs straight for `straight_fraction` of its length, then
//! turns left on an arc of `curve_radius` by at most `max_turn_degrees`, then runs
//! straight again.
//!
//! High-quality mesh: road (asphalt, white lane markings), kerbs, pavements, building
//! façades on both sides (varied colours and heights, recessed windows and doors),
//! parked cars (rounded bodies, dark cabins, wheels), trees (trunk and crown) and street
//! lamps; every edge at most `max_edge` long; per-vertex colours with a fine texture.
//!
//! Low-quality mesh ([`degrade`]): vertex clustering on a grid (coarser tessellation),
//! Laplacian smoothing (rounded edges), displacement along the viewing ray with white
//! noise and smooth bulges whose size grows with the square of the distance to the
//! trajectory, holes in far and textureless areas, and floating blobs.

use crate::error::{shorten, Error, Result};
use crate::geometry::camera::rigid_inverse;
use crate::geometry::rig::PoseFrame;
use crate::geometry::trajectory::Trajectory;
use crate::render::mesh::Mesh;
use glam::{DMat3, DMat4, DVec2, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, UnitSphere};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// How the low-quality mesh departs from the high-quality one. Distances `d` are from a
/// vertex to the nearest trajectory position, in metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Degradation {
    /// Edge of the vertex-clustering grid, metres: all vertices in a cell merge into one
    /// (their mean), so the mesh is coarser than the high-quality one.
    pub cluster_size: f64,
    /// Iterations of uniform Laplacian smoothing (rounds corners and kerbs).
    pub smoothing_iterations: usize,
    /// Step of each smoothing iteration, in (0, 1].
    pub smoothing_lambda: f64,
    /// White depth noise: per-vertex displacement along the viewing ray with standard
    /// deviation `depth_noise · d²` metres (stereo depth error grows with d²).
    pub depth_noise: f64,
    /// Smooth bulges: displacement along the viewing ray of `bulge_amplitude · d² · n(x)`
    /// metres, n a smooth noise field in [−1, 1].
    pub bulge_amplitude: f64,
    /// Spatial wavelength of the bulge field, metres.
    pub bulge_wavelength: f64,
    /// Stereo range: triangles with a vertex farther than this from every trajectory
    /// position are dropped, metres.
    pub max_distance: f64,
    /// Distance beyond which far holes start, metres.
    pub hole_start_distance: f64,
    /// Distance at which the far-hole fraction reaches `hole_far_fraction`, metres.
    pub hole_full_distance: f64,
    /// Fraction of the surface dropped (as holes) at and beyond `hole_full_distance`.
    pub hole_far_fraction: f64,
    /// Fraction of textureless surface dropped, at any distance.
    pub hole_textureless_fraction: f64,
    /// A cluster is textureless when the standard deviation of the luminance of the
    /// vertices merged into it is below this.
    pub textureless_std: f64,
    /// Wavelength of the smooth field that shapes holes, metres (holes are blobs of
    /// about this size, not single triangles).
    pub hole_wavelength: f64,
    /// Number of floating blobs (stereo mismatches) added near the trajectory.
    pub floating_blobs: usize,
    /// Largest blob radius, metres (radii uniform in [radius/3, radius]).
    pub blob_radius: f64,
    /// Blobs are placed between these distances from a random trajectory position, metres.
    pub blob_min_distance: f64,
    pub blob_max_distance: f64,
}

impl Default for Degradation {
    fn default() -> Self {
        Degradation {
            cluster_size: 0.35,
            smoothing_iterations: 2,
            smoothing_lambda: 0.5,
            depth_noise: 0.0008,
            bulge_amplitude: 0.002,
            bulge_wavelength: 2.5,
            max_distance: 40.0,
            hole_start_distance: 10.0,
            hole_full_distance: 25.0,
            hole_far_fraction: 0.7,
            hole_textureless_fraction: 0.5,
            textureless_std: 0.01,
            hole_wavelength: 1.5,
            floating_blobs: 6,
            blob_radius: 0.4,
            blob_min_distance: 2.5,
            blob_max_distance: 6.0,
        }
    }
}

impl Degradation {
    /// Checks every field; the message names it and the range expected.
    pub fn validate(&self) -> std::result::Result<(), String> {
        // (field, value, lowest, lowest allowed?, highest)
        let ranges = [
            ("cluster_size", self.cluster_size, 0.0, false, f64::INFINITY),
            ("max_distance", self.max_distance, 0.0, false, 10_000.0),
            ("bulge_wavelength", self.bulge_wavelength, 0.0, false, f64::INFINITY),
            ("hole_wavelength", self.hole_wavelength, 0.0, false, f64::INFINITY),
            ("blob_radius", self.blob_radius, 0.0, false, f64::INFINITY),
            ("depth_noise", self.depth_noise, 0.0, true, f64::INFINITY),
            ("bulge_amplitude", self.bulge_amplitude, 0.0, true, f64::INFINITY),
            ("hole_start_distance", self.hole_start_distance, 0.0, true, f64::INFINITY),
            ("blob_min_distance", self.blob_min_distance, 0.0, true, f64::INFINITY),
            ("smoothing_lambda", self.smoothing_lambda, 0.0, true, 1.0),
            ("hole_far_fraction", self.hole_far_fraction, 0.0, true, 1.0),
            ("hole_textureless_fraction", self.hole_textureless_fraction, 0.0, true, 1.0),
            ("textureless_std", self.textureless_std, 0.0, true, 1.0),
        ];
        for (name, v, lo, closed, hi) in ranges {
            let above = if closed { v >= lo } else { v > lo };
            if !(v.is_finite() && above && v <= hi) {
                let range = match (closed, hi.is_finite()) {
                    (false, false) => "a positive number".to_string(),
                    (false, true) => format!("a number in (0, {hi}]"),
                    (true, false) => "a number ≥ 0".to_string(),
                    (true, true) => format!("a number in [{lo}, {hi}]"),
                };
                return Err(format!("degradation field `{name}`: expected {range}, got {v}"));
            }
        }
        // Counts bound the work and memory before any is spent.
        for (name, v, max) in [("floating_blobs", self.floating_blobs, 10_000), ("smoothing_iterations", self.smoothing_iterations, 1000)] {
            if v > max {
                return Err(format!("degradation field `{name}`: expected at most {max}, got {v}"));
            }
        }
        if !(self.hole_full_distance.is_finite() && self.hole_full_distance > self.hole_start_distance) {
            return Err(format!(
                "degradation field `hole_full_distance`: expected more than hole_start_distance ({}), got {}",
                self.hole_start_distance, self.hole_full_distance
            ));
        }
        if !(self.blob_max_distance.is_finite() && self.blob_max_distance >= self.blob_min_distance) {
            return Err(format!(
                "degradation field `blob_max_distance`: expected at least blob_min_distance ({}), got {}",
                self.blob_min_distance, self.blob_max_distance
            ));
        }
        Ok(())
    }
}

/// The bound on length / max_edge² (m⁻¹) that keeps a street's mesh near 27 M
/// triangles at most.
pub const MAX_LENGTH_OVER_EDGE_SQUARED: f64 = 2e5;

/// Everything that shapes a synthetic scene. All fields have defaults; a TOML or JSON
/// config overrides any of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    /// Seed of the layout (buildings, cars, trees) and of the degradation.
    pub seed: u64,
    /// Road length along its centre line, metres.
    pub length: f64,
    /// Fraction of the length that is straight before the left curve.
    pub straight_fraction: f64,
    /// Radius of the curve, metres.
    pub curve_radius: f64,
    /// Largest turn of the curve, degrees; beyond it the road runs straight again.
    pub max_turn_degrees: f64,
    /// Longest edge of the high-quality mesh, metres.
    pub max_edge: f64,
    /// Height of the trajectory (the vehicle origin) above the road, metres.
    pub camera_height: f64,
    /// Distance between trajectory poses, metres.
    pub pose_spacing: f64,
    pub degradation: Degradation,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 0,
            length: 60.0,
            straight_fraction: 0.4,
            curve_radius: 35.0,
            max_turn_degrees: 90.0,
            max_edge: 0.25,
            camera_height: 1.7,
            pose_spacing: 0.1,
            degradation: Degradation::default(),
        }
    }
}

impl SynthConfig {
    /// Reads a TOML config (any subset of the fields).
    pub fn load(path: &Path) -> Result<SynthConfig> {
        let text = crate::files::read_text(path, "synth config")?;
        let config: SynthConfig = toml::from_str(&text).map_err(|e| Error::file(path, format!("not a valid synth config: {}", shorten(e))))?;
        config.validate().map_err(|m| Error::file(path, m))?;
        Ok(config)
    }

    pub fn validate(&self) -> std::result::Result<(), String> {
        if !(self.length.is_finite() && (5.0..=5000.0).contains(&self.length)) {
            return Err(format!("field `length`: expected metres in [5, 5000], got {}", self.length));
        }
        if !(self.straight_fraction.is_finite() && (0.0..=1.0).contains(&self.straight_fraction)) {
            return Err(format!("field `straight_fraction`: expected a number in [0, 1], got {}", self.straight_fraction));
        }
        if !(self.curve_radius.is_finite() && self.curve_radius >= 2.0 * FACADE_OFFSET) {
            return Err(format!("field `curve_radius`: expected at least {} m (twice the façade offset), got {}", 2.0 * FACADE_OFFSET, self.curve_radius));
        }
        if !(self.max_turn_degrees.is_finite() && (0.0..=180.0).contains(&self.max_turn_degrees)) {
            return Err(format!("field `max_turn_degrees`: expected degrees in [0, 180], got {}", self.max_turn_degrees));
        }
        if !(self.max_edge.is_finite() && (0.02..=2.0).contains(&self.max_edge)) {
            return Err(format!("field `max_edge`: expected metres in [0.02, 2], got {}", self.max_edge));
        }
        // The high-quality mesh has about 140 triangles per metre of road for each
        // m⁻² of 1/max_edge² (1.1 M for 500 m at 0.25 m); 2e5 bounds it near 27 M.
        let density = self.length / (self.max_edge * self.max_edge);
        if density > MAX_LENGTH_OVER_EDGE_SQUARED {
            return Err(format!(
                "fields `length` and `max_edge`: {} m at {} m edges would make about {:.0} million triangles; expected length / max_edge² ≤ {MAX_LENGTH_OVER_EDGE_SQUARED:e} (a shorter street or longer edges)",
                self.length,
                self.max_edge,
                density * 140.0 / 1e6
            ));
        }
        if !(self.camera_height.is_finite() && self.camera_height > 0.0) {
            return Err(format!("field `camera_height`: expected a positive height in metres, got {}", self.camera_height));
        }
        if !(self.pose_spacing.is_finite() && self.pose_spacing >= 0.01) {
            return Err(format!("field `pose_spacing`: expected at least 0.01 m, got {}", self.pose_spacing));
        }
        self.degradation.validate()
    }
}

/// A generated scene.
#[derive(Clone, Debug)]
pub struct Scene {
    pub hq: Mesh,
    pub lq: Mesh,
    /// Poses every `pose_spacing` metres along the road centre at `camera_height`, in the
    /// [`PoseFrame::Camera`] convention of KITTI (OpenCV axes, z along the road), as
    /// [`crate::geometry::Rig::default`] expects.
    pub trajectory: Trajectory,
}

/// Where [`write`] put the scene.
#[derive(Clone, Debug, Serialize)]
pub struct Written {
    pub hq: PathBuf,
    pub lq: PathBuf,
    pub trajectory: PathBuf,
    pub parameters: PathBuf,
    pub hq_triangles: usize,
    pub lq_triangles: usize,
    pub poses: usize,
}

// Cross-section of the street, metres from the road centre.
const ROAD_HALF: f64 = 5.0;
const KERB: f64 = 0.2;
const KERB_HEIGHT: f64 = 0.15;
const PAVEMENT: f64 = 2.5;
const FACADE_OFFSET: f64 = ROAD_HALF + KERB + PAVEMENT;
const CENTRE_LINE_HALF: f64 = 0.06;
const EDGE_LINE: (f64, f64) = (3.0, 3.12);
const DASH: f64 = 3.0;

/// The road's centre line: straight, a left arc of at most `max_turn` radians, straight again.
struct Road {
    straight: f64,
    radius: f64,
    max_turn: f64,
}

impl Road {
    /// Centre point and unit tangent at arc length `s`.
    fn centre(&self, s: f64) -> (DVec2, DVec2) {
        if s <= self.straight {
            return (DVec2::new(s, 0.0), DVec2::X);
        }
        let a = ((s - self.straight) / self.radius).min(self.max_turn);
        let beyond = s - self.straight - a * self.radius;
        let t = DVec2::new(a.cos(), a.sin());
        (DVec2::new(self.straight + self.radius * a.sin(), self.radius * (1.0 - a.cos())) + t * beyond, t)
    }

    /// The world point `w` metres to the left of the centre at `s`, `z` above the road.
    fn point(&self, s: f64, w: f64, z: f64) -> DVec3 {
        let (c, t) = self.centre(s);
        let n = t.perp();
        (c + n * w).extend(z)
    }

    /// A local frame at (s, w) on the road: x along the road, y left, z up.
    fn frame(&self, s: f64, w: f64, z: f64) -> DMat4 {
        let (_, t) = self.centre(s);
        let x = t.extend(0.0);
        let y = t.perp().extend(0.0);
        DMat4::from_mat3_translation(DMat3::from_cols(x, y, DVec3::Z), self.point(s, w, z))
    }
}

struct Material {
    color: [f32; 3],
    jitter: f32,
}

/// Accumulates the high-quality mesh.
struct Builder {
    mesh: Mesh,
    materials: Vec<Material>,
    max_edge: f64,
    seed: u64,
}

impl Builder {
    fn material(&mut self, color: [f32; 3], jitter: f32) -> u16 {
        self.materials.push(Material { color, jitter });
        (self.materials.len() - 1) as u16
    }

    fn vertex(&mut self, p: DVec3, material: u16) -> u32 {
        let m = &self.materials[material as usize];
        let q = (p * 1000.0).round();
        let h = hash_unit(self.seed ^ 0x7e57, q.x as i64, q.y as i64, q.z as i64) * 2.0 - 1.0;
        let c = m.color.map(|v| (v * (1.0 + m.jitter * h as f32)).clamp(0.0, 1.0));
        self.mesh.positions.push(p.as_vec3().to_array());
        self.mesh.colors.push(c);
        (self.mesh.positions.len() - 1) as u32
    }

    fn position(&self, i: u32) -> DVec3 {
        DVec3::from_array(self.mesh.positions[i as usize].map(f64::from))
    }

    /// A triangle wound so that its normal points along `outward`; degenerate ones are dropped.
    fn tri(&mut self, a: u32, b: u32, c: u32, outward: DVec3) {
        let (pa, pb, pc) = (self.position(a), self.position(b), self.position(c));
        let n = (pb - pa).cross(pc - pa);
        if n.length_squared() < 1e-14 {
            return;
        }
        self.mesh.triangles.push(if n.dot(outward) >= 0.0 { [a, b, c] } else { [a, c, b] });
    }

    fn quad(&mut self, a: u32, b: u32, c: u32, d: u32, outward: DVec3) {
        self.tri(a, b, c, outward);
        self.tri(a, c, d, outward);
    }

    /// A surface over the grid `us` × `vs`: each cell flat at its own height (along the
    /// surface normal), vertical walls where neighbouring heights differ. `cell` gives a
    /// cell's height and material from its centre (None: no surface), `map` takes
    /// (u, v, height) to the world.
    fn grid_surface(&mut self, us: &[f64], vs: &[f64], cell: impl Fn(f64, f64) -> Option<(f64, u16)>, map: impl Fn(f64, f64, f64) -> DVec3) {
        let (nu, nv) = (us.len().saturating_sub(1), vs.len().saturating_sub(1));
        let um: Vec<f64> = us.windows(2).map(|w| (w[0] + w[1]) / 2.0).collect();
        let vm: Vec<f64> = vs.windows(2).map(|w| (w[0] + w[1]) / 2.0).collect();
        let cells: Vec<Option<(f64, u16)>> = (0..nv).flat_map(|j| (0..nu).map(move |i| (i, j))).map(|(i, j)| cell(um[i], vm[j])).collect();
        let mut keys: HashMap<(usize, usize, u64, u16), u32> = HashMap::new();
        let mut vertex = |b: &mut Builder, i: usize, j: usize, h: f64, m: u16| -> u32 {
            *keys.entry((i, j, h.to_bits(), m)).or_insert_with(|| b.vertex(map(us[i], vs[j], h), m))
        };
        for j in 0..nv {
            for i in 0..nu {
                let Some((h, m)) = cells[j * nu + i] else { continue };
                let up = map(um[i], vm[j], h + 1.0) - map(um[i], vm[j], h);
                let q = [vertex(self, i, j, h, m), vertex(self, i + 1, j, h, m), vertex(self, i + 1, j + 1, h, m), vertex(self, i, j + 1, h, m)];
                self.quad(q[0], q[1], q[2], q[3], up);
                // Walls towards the next cell in u and in v, facing the lower cell.
                if let Some(Some((h2, m2))) = (i + 1 < nu).then(|| cells[j * nu + i + 1]) {
                    if h2 != h {
                        let toward_low = (map(um[i + 1], vm[j], h) - map(um[i], vm[j], h)) * if h > h2 { 1.0 } else { -1.0 };
                        let w = [vertex(self, i + 1, j, h, m), vertex(self, i + 1, j + 1, h, m), vertex(self, i + 1, j + 1, h2, m2), vertex(self, i + 1, j, h2, m2)];
                        self.quad(w[0], w[1], w[2], w[3], toward_low);
                    }
                }
                if let Some(Some((h2, m2))) = (j + 1 < nv).then(|| cells[(j + 1) * nu + i]) {
                    if h2 != h {
                        let toward_low = (map(um[i], vm[j + 1], h) - map(um[i], vm[j], h)) * if h > h2 { 1.0 } else { -1.0 };
                        let w = [vertex(self, i, j + 1, h, m), vertex(self, i + 1, j + 1, h, m), vertex(self, i + 1, j + 1, h2, m2), vertex(self, i, j + 1, h2, m2)];
                        self.quad(w[0], w[1], w[2], w[3], toward_low);
                    }
                }
            }
        }
    }

    /// A box with rounded edges (radius `r`) centred at `centre` in `frame`, half sizes `half`.
    fn rounded_box(&mut self, frame: &DMat4, centre: DVec3, half: DVec3, r: f64, material: u16) {
        let n = (half * 2.0 / self.max_edge).ceil().max(DVec3::ONE).as_uvec3();
        let inner = (half - DVec3::splat(r)).max(DVec3::ZERO);
        let mut keys: HashMap<[u32; 3], u32> = HashMap::new();
        let world_centre = frame.transform_point3(centre);
        for axis in 0..3 {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            for side in [0, n[axis]] {
                let mut outward = DVec3::ZERO;
                outward[axis] = if side == 0 { -1.0 } else { 1.0 };
                let outward = frame.transform_vector3(outward);
                let mut vertex = |bld: &mut Builder, ia: u32, ib: u32| -> u32 {
                    let mut key = [0u32; 3];
                    key[axis] = side;
                    key[a] = ia;
                    key[b] = ib;
                    *keys.entry(key).or_insert_with(|| {
                        let p = DVec3::from_array([0, 1, 2].map(|k| -half[k] + 2.0 * half[k] * key[k] as f64 / n[k] as f64));
                        let q = p.clamp(-inner, inner);
                        let p = q + (p - q).normalize_or_zero() * r.min(half.min_element());
                        bld.vertex(frame.transform_point3(centre + p), material)
                    })
                };
                for ia in 0..n[a] {
                    for ib in 0..n[b] {
                        let q = [vertex(self, ia, ib), vertex(self, ia + 1, ib), vertex(self, ia + 1, ib + 1), vertex(self, ia, ib + 1)];
                        let mid = (self.position(q[0]) + self.position(q[2])) / 2.0;
                        let out = if (mid - world_centre).dot(outward) > 0.0 { mid - world_centre } else { outward };
                        self.quad(q[0], q[1], q[2], q[3], out);
                    }
                }
            }
        }
    }

    /// A capped cylinder from `base` along unit `axis` (in `frame`).
    fn cylinder(&mut self, frame: &DMat4, base: DVec3, axis: DVec3, radius: f64, length: f64, material: u16) {
        let axis = frame.transform_vector3(axis).normalize();
        let base = frame.transform_point3(base);
        let (e1, e2) = axis.any_orthonormal_pair();
        let segments = ((std::f64::consts::TAU * radius / self.max_edge).ceil() as usize).max(8);
        let rings = ((length / self.max_edge).ceil() as usize).max(1);
        let caps = ((radius / self.max_edge).ceil() as usize).max(1);
        let dir = |k: usize| {
            let a = std::f64::consts::TAU * k as f64 / segments as f64;
            e1 * a.cos() + e2 * a.sin()
        };
        // Rows of vertices: the bottom cap's rings inside-out, the side, the top cap's
        // rings outside-in; fans close both caps at their centres.
        let mut rows: Vec<(f64, f64)> = (1..=caps).map(|c| (0.0, radius * c as f64 / caps as f64)).collect();
        rows.extend((1..=rings).map(|r| (length * r as f64 / rings as f64, radius)));
        rows.extend((1..caps).rev().map(|c| (length, radius * c as f64 / caps as f64)));
        let bottom = self.vertex(base, material);
        let top = self.vertex(base + axis * length, material);
        let row_vertices: Vec<Vec<u32>> = rows
            .iter()
            .map(|&(h, r)| (0..segments).map(|k| self.vertex(base + axis * h + dir(k) * r, material)).collect())
            .collect();
        let centre = base + axis * (length / 2.0);
        for k in 0..segments {
            let k1 = (k + 1) % segments;
            self.tri(bottom, row_vertices[0][k], row_vertices[0][k1], -axis);
            let last = row_vertices.len() - 1;
            self.tri(top, row_vertices[last][k], row_vertices[last][k1], axis);
            for r in 0..last {
                let (lo, hi) = (&row_vertices[r], &row_vertices[r + 1]);
                let mid = (self.position(lo[k]) + self.position(hi[k1])) / 2.0;
                let (h, rad) = (rows[r].0 + rows[r + 1].0, rows[r].1 + rows[r + 1].1);
                // Side quads face outwards; cap rings face along the axis.
                let out = if rows[r].0 == rows[r + 1].0 { axis * if h > length { 1.0 } else { -1.0 } } else if rad > 0.0 { mid - (base + axis * (h / 2.0)) } else { mid - centre };
                self.quad(lo[k], lo[k1], hi[k1], hi[k], out);
            }
        }
    }

    /// A sphere of `radius` at `centre` (world), its radius modulated by `bumps` (a
    /// fraction) of smooth noise.
    fn blobby_sphere(&mut self, centre: DVec3, radius: f64, bumps: f64, material: u16, max_edge: f64, seed: u64) {
        let rings = ((std::f64::consts::PI * radius / max_edge).ceil() as usize).max(4);
        let segments = ((std::f64::consts::TAU * radius / max_edge).ceil() as usize).max(6);
        let at = |theta: f64, phi: f64| {
            let d = DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            centre + d * radius * (1.0 + bumps * (2.0 * value_noise(seed, d * 1.5) - 1.0))
        };
        let north = self.vertex(at(0.0, 0.0), material);
        let south = self.vertex(at(std::f64::consts::PI, 0.0), material);
        let grid: Vec<Vec<u32>> = (1..rings)
            .map(|r| {
                let theta = std::f64::consts::PI * r as f64 / rings as f64;
                (0..segments).map(|k| self.vertex(at(theta, std::f64::consts::TAU * k as f64 / segments as f64), material)).collect()
            })
            .collect();
        for k in 0..segments {
            let k1 = (k + 1) % segments;
            let first = &grid[0];
            let out = self.position(first[k]) - centre;
            self.tri(north, first[k], first[k1], out);
            let last = &grid[grid.len() - 1];
            let out = self.position(last[k]) - centre;
            self.tri(south, last[k], last[k1], out);
            for r in 0..grid.len() - 1 {
                let (a, b) = (&grid[r], &grid[r + 1]);
                let out = self.position(a[k]) - centre;
                self.quad(a[k], a[k1], b[k1], b[k], out);
            }
        }
    }
}

/// Sorted positions from `lo` to `hi` that include every `required` value inside the
/// range, with no gap longer than `max_step`.
fn breakpoints(lo: f64, hi: f64, required: impl IntoIterator<Item = f64>, max_step: f64) -> Vec<f64> {
    let mut fixed: Vec<f64> = std::iter::once(lo).chain(required.into_iter().filter(|&x| x > lo && x < hi)).chain(std::iter::once(hi)).collect();
    fixed.sort_by(f64::total_cmp);
    fixed.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    let mut out = vec![lo];
    for w in fixed.windows(2) {
        let n = ((w[1] - w[0]) / max_step).ceil().max(1.0) as usize;
        out.extend((1..=n).map(|k| if k == n { w[1] } else { w[0] + (w[1] - w[0]) * k as f64 / n as f64 }));
    }
    out
}

/// A deterministic hash of a lattice point to [0, 1).
fn hash_unit(seed: u64, x: i64, y: i64, z: i64) -> f64 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for v in [x, y, z] {
        h = (h ^ v as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 31;
        h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
        h ^= h >> 29;
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1) with unit lattice spacing (smoothstep-trilinear
/// interpolation of hashed lattice values).
fn value_noise(seed: u64, p: DVec3) -> f64 {
    let f = p.floor();
    let t = p - f;
    let s = t * t * (DVec3::splat(3.0) - 2.0 * t);
    let (x, y, z) = (f.x as i64, f.y as i64, f.z as i64);
    let mut acc = 0.0;
    for corner in 0..8 {
        let (dx, dy, dz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
        let w = (if dx == 1 { s.x } else { 1.0 - s.x }) * (if dy == 1 { s.y } else { 1.0 - s.y }) * (if dz == 1 { s.z } else { 1.0 - s.z });
        acc += w * hash_unit(seed, x + dx, y + dy, z + dz);
    }
    acc
}

/// Generates the scene for `config`.
pub fn generate(config: &SynthConfig) -> Result<Scene> {
    config.validate().map_err(Error::Invalid)?;
    let road = Road { straight: config.length * config.straight_fraction, radius: config.curve_radius, max_turn: config.max_turn_degrees.to_radians() };
    let hq = street(config, &road);
    hq.validate().map_err(|m| Error::Invalid(format!("synthetic high-quality mesh: {m}")))?;

    let vehicle_from_pose = rigid_inverse(&PoseFrame::Camera.pose_from_vehicle());
    let count = (config.length / config.pose_spacing).floor() as usize + 1;
    let poses: Vec<DMat4> = (0..count)
        .map(|i| road.frame((i as f64 * config.pose_spacing).min(config.length), 0.0, config.camera_height) * vehicle_from_pose)
        .collect();
    let viewpoints: Vec<DVec3> = poses.iter().map(|p| p.w_axis.truncate()).collect();
    let lq = degrade(&hq, &viewpoints, &config.degradation, config.seed)?;
    Ok(Scene { hq, lq, trajectory: Trajectory { poses, timestamps: Vec::new() } })
}

/// The high-quality street mesh.
fn street(config: &SynthConfig, road: &Road) -> Mesh {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut b = Builder { mesh: Mesh::default(), materials: Vec::new(), max_edge: config.max_edge, seed: config.seed };
    let length = config.length;
    // Along-road steps shrink so that the outer side of the curve keeps edges ≤ max_edge.
    let along = config.max_edge / (1.0 + FACADE_OFFSET / config.curve_radius);

    let asphalt = b.material([0.28, 0.28, 0.3], 0.15);
    let marking = b.material([0.92, 0.92, 0.9], 0.03);
    let kerb = b.material([0.62, 0.62, 0.6], 0.08);
    let pavement = b.material([0.56, 0.52, 0.47], 0.12);
    let window = b.material([0.12, 0.15, 0.2], 0.0);
    let door = b.material([0.36, 0.22, 0.12], 0.05);
    let glass = b.material([0.1, 0.12, 0.15], 0.0);
    let tyre = b.material([0.07, 0.07, 0.07], 0.02);
    let bark = b.material([0.35, 0.25, 0.15], 0.12);
    let leaves = b.material([0.2, 0.42, 0.15], 0.3);
    let metal = b.material([0.42, 0.42, 0.44], 0.04);
    let facades: Vec<u16> = [[0.85, 0.78, 0.62], [0.62, 0.32, 0.24], [0.66, 0.66, 0.67], [0.8, 0.6, 0.32], [0.55, 0.62, 0.7], [0.9, 0.89, 0.86]]
        .into_iter()
        .map(|c| b.material(c, 0.1))
        .collect();
    let paints: Vec<u16> = [[0.7, 0.08, 0.08], [0.1, 0.2, 0.55], [0.85, 0.85, 0.85], [0.15, 0.15, 0.15], [0.5, 0.5, 0.52], [0.2, 0.45, 0.25]]
        .into_iter()
        .map(|c| b.material(c, 0.02))
        .collect();

    // Ground: road, markings, kerbs, pavements.
    let dashes = (0..=(length / DASH) as usize).map(|k| k as f64 * DASH);
    let us = breakpoints(0.0, length, dashes, along);
    let edges = [ROAD_HALF, ROAD_HALF + KERB, CENTRE_LINE_HALF, EDGE_LINE.0, EDGE_LINE.1];
    let vs = breakpoints(-FACADE_OFFSET, FACADE_OFFSET, edges.iter().flat_map(|&e| [e, -e]), config.max_edge);
    b.grid_surface(
        &us,
        &vs,
        |s, w| {
            let a = w.abs();
            Some(if a > ROAD_HALF + KERB {
                (KERB_HEIGHT, pavement)
            } else if a > ROAD_HALF {
                (KERB_HEIGHT, kerb)
            } else if (a < CENTRE_LINE_HALF && (s / DASH).floor() as i64 % 2 == 0) || (a > EDGE_LINE.0 && a < EDGE_LINE.1) {
                (0.0, marking)
            } else {
                (0.0, asphalt)
            })
        },
        |s, w, h| road.point(s, w, h),
    );

    // Façades: buildings of varied width, height and colour on both sides.
    for side in [1.0f64, -1.0] {
        let mut start = 0.0;
        while start < length - 1e-6 {
            let width = rng.random_range(7.0..14.0f64).min(length - start);
            let width = if length - start - width < 3.0 { length - start } else { width };
            let height = rng.random_range(7.0..13.0f64);
            let colour = facades[rng.random_range(0..facades.len())];
            building(&mut b, &mut rng, road, side, start, start + width, height, colour, window, door, along, config.max_edge);
            start += width;
        }
    }

    // Street lamps, then trees between them, on both pavements.
    for side in [1.0f64, -1.0] {
        let mut lamps = Vec::new();
        let mut s = rng.random_range(3.0..8.0);
        while s < length - 1.0 {
            let w = side * (ROAD_HALF + KERB + 0.4);
            let f = road.frame(s, w, KERB_HEIGHT);
            b.cylinder(&f, DVec3::ZERO, DVec3::Z, 0.07, 5.0, metal);
            b.cylinder(&f, DVec3::new(0.0, 0.0, 4.9), DVec3::new(0.0, -side, 0.0), 0.05, 1.2, metal);
            b.rounded_box(&f, DVec3::new(0.0, -side * 1.25, 4.85), DVec3::new(0.25, 0.15, 0.08), 0.04, metal);
            lamps.push(s);
            s += rng.random_range(15.0..20.0);
        }
        let mut s = rng.random_range(2.0..6.0);
        while s < length - 1.0 {
            if lamps.iter().all(|&l: &f64| (l - s).abs() > 2.0) {
                let w = side * (ROAD_HALF + KERB + 1.1);
                let f = road.frame(s, w, KERB_HEIGHT);
                let trunk = rng.random_range(2.2..3.0);
                b.cylinder(&f, DVec3::ZERO, DVec3::Z, 0.15, trunk + 0.5, bark);
                let crown = rng.random_range(1.1..1.4);
                let centre = f.transform_point3(DVec3::new(0.0, 0.0, trunk + crown * 0.8));
                let seed = rng.random::<u64>();
                b.blobby_sphere(centre, crown, 0.15, leaves, config.max_edge, seed);
            }
            s += rng.random_range(8.0..12.0);
        }
    }

    // Parked cars along both kerbs, with gaps.
    for side in [1.0f64, -1.0] {
        let mut s = rng.random_range(3.0..7.0);
        while s < length - 3.0 {
            if rng.random::<f64>() > 0.3 {
                let f = road.frame(s, side * (ROAD_HALF - 1.1), 0.0);
                let paint = paints[rng.random_range(0..paints.len())];
                car(&mut b, &f, paint, glass, tyre);
            }
            s += rng.random_range(5.5..8.5);
        }
    }
    b.mesh
}

#[allow(clippy::too_many_arguments)]
fn building(b: &mut Builder, rng: &mut ChaCha8Rng, road: &Road, side: f64, s0: f64, s1: f64, height: f64, colour: u16, window: u16, door: u16, along: f64, max_edge: f64) {
    const FLOOR: f64 = 3.0;
    const PITCH: f64 = 2.6;
    let base = KERB_HEIGHT;
    let mut rects: Vec<(f64, f64, f64, f64, f64, u16)> = Vec::new(); // s0, s1, z0, z1, depth, material
    let columns = ((s1 - s0) / PITCH).floor() as usize;
    let margin = (s1 - s0 - columns as f64 * PITCH) / 2.0;
    let floors = ((height - base) / FLOOR).floor() as usize;
    let door_column = if columns > 0 { rng.random_range(0..columns) } else { 0 };
    for c in 0..columns {
        let mid = s0 + margin + (c as f64 + 0.5) * PITCH;
        for f in 0..floors {
            let z = base + f as f64 * FLOOR;
            if f == 0 && c == door_column {
                rects.push((mid - 0.55, mid + 0.55, z, z + 2.2, 0.12, door));
            } else {
                rects.push((mid - 0.6, mid + 0.6, z + 0.9, z + 2.4, 0.15, window));
            }
        }
    }
    let us = breakpoints(s0, s1, rects.iter().flat_map(|r| [r.0, r.1]), along);
    let vs = breakpoints(base, height, rects.iter().flat_map(|r| [r.2, r.3]), max_edge);
    b.grid_surface(
        &us,
        &vs,
        |s, z| {
            let hit = rects.iter().find(|r| s > r.0 && s < r.1 && z > r.2 && z < r.3);
            Some(hit.map_or((0.0, colour), |r| (-r.4, r.5)))
        },
        |s, z, h| road.point(s, side * (FACADE_OFFSET - h), z),
    );
}

fn car(b: &mut Builder, frame: &DMat4, paint: u16, glass: u16, tyre: u16) {
    b.rounded_box(frame, DVec3::new(0.0, 0.0, 0.68), DVec3::new(2.1, 0.88, 0.36), 0.14, paint);
    b.rounded_box(frame, DVec3::new(-0.25, 0.0, 1.3), DVec3::new(1.1, 0.78, 0.28), 0.16, glass);
    for (x, y) in [(1.35, 1.0), (1.35, -1.0), (-1.35, 1.0), (-1.35, -1.0)] {
        let base = DVec3::new(x, y * 0.78, 0.33);
        b.cylinder(frame, base, DVec3::new(0.0, y, 0.0), 0.33, 0.2, tyre);
    }
}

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
    params.validate().map_err(Error::Invalid)?;
    hq.validate().map_err(|m| Error::Invalid(format!("mesh to degrade: {m}")))?;
    if viewpoints.is_empty() {
        return Err(Error::Invalid("degrade: expected at least one viewpoint".into()));
    }
    if let Some(i) = viewpoints.iter().position(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!("degrade: viewpoint {i} is not finite: {}", viewpoints[i])));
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
    drop_unused_vertices(&mut lq);
    lq.validate().map_err(|m| Error::Invalid(format!("degraded mesh: {m}")))?;
    Ok(lq)
}

/// Removes vertices no triangle uses (left behind by holes), keeping the order of the rest.
fn drop_unused_vertices(mesh: &mut Mesh) {
    let mut new_index = vec![u32::MAX; mesh.positions.len()];
    for t in &mesh.triangles {
        for &v in t {
            new_index[v as usize] = 0;
        }
    }
    let mut next = 0u32;
    let (mut positions, mut colors) = (Vec::new(), Vec::new());
    for (i, slot) in new_index.iter_mut().enumerate() {
        if *slot == 0 {
            *slot = next;
            next += 1;
            positions.push(mesh.positions[i]);
            colors.push(mesh.colors[i]);
        }
    }
    for t in &mut mesh.triangles {
        *t = t.map(|v| new_index[v as usize]);
    }
    mesh.positions = positions;
    mesh.colors = colors;
}

/// Generates the scene and writes `dir`/hq.obj, lq.obj, trajectory.kitti.txt and
/// synth.json (the configuration and what was written), creating `dir` if needed.
pub fn write(config: &SynthConfig, dir: &Path) -> Result<Written> {
    let scene = generate(config)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::file(dir, format!("cannot create the output folder: {e}")))?;
    let written = Written {
        hq: dir.join("hq.obj"),
        lq: dir.join("lq.obj"),
        trajectory: dir.join("trajectory.kitti.txt"),
        parameters: dir.join("synth.json"),
        hq_triangles: scene.hq.triangles.len(),
        lq_triangles: scene.lq.triangles.len(),
        poses: scene.trajectory.poses.len(),
    };
    scene.hq.write_obj(&written.hq)?;
    scene.lq.write_obj(&written.lq)?;
    scene.trajectory.write_kitti(&written.trajectory)?;
    let json = serde_json::json!({
        "format": "mvrefine-synth-1",
        "config": config,
        "pose_frame": PoseFrame::Camera,
        "world_frame": "x along the start of the road, y left, z up; road surface at z = 0",
        "written": written,
    });
    let text = serde_json::to_string_pretty(&json).map_err(|e| Error::Invalid(format!("cannot write synth.json: {e}")))?;
    crate::files::write_atomically(&written.parameters, text.as_bytes())?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SynthConfig {
        SynthConfig { length: 12.0, ..SynthConfig::default() }
    }

    #[test]
    fn breakpoints_include_required_and_bound_steps() {
        let b = breakpoints(0.0, 1.0, [0.3, 0.3, 2.0, 0.0], 0.25);
        assert_eq!(b.first(), Some(&0.0));
        assert_eq!(b.last(), Some(&1.0));
        assert!(b.iter().any(|&x| (x - 0.3).abs() < 1e-12));
        assert!(b.windows(2).all(|w| w[1] > w[0] && w[1] - w[0] <= 0.25 + 1e-12));
    }

    /// Signed volume of a closed mesh: positive when every triangle faces outwards.
    fn signed_volume(m: &Mesh) -> f64 {
        let p = |i: u32| DVec3::from_array(m.positions[i as usize].map(f64::from));
        m.triangles.iter().map(|t| p(t[0]).dot(p(t[1]).cross(p(t[2]))) / 6.0).sum()
    }

    #[test]
    fn primitives_are_closed_and_face_outwards() {
        let builder = || {
            let mut b = Builder { mesh: Mesh::default(), materials: Vec::new(), max_edge: 0.1, seed: 0 };
            let m = b.material([0.5; 3], 0.0);
            (b, m)
        };
        let frame = DMat4::from_rotation_translation(glam::DQuat::from_rotation_z(0.7), DVec3::new(3.0, -2.0, 1.0));
        let (mut b, m) = builder();
        b.rounded_box(&frame, DVec3::new(0.2, 0.0, 0.5), DVec3::new(1.0, 0.5, 0.3), 0.1, m);
        // A 2 × 1 × 0.6 box with edges rounded by r = 0.1: the inner box grown by a ball of r
        // (faceted, so a little smaller).
        let (a, bb, c, r) = (1.8, 0.8, 0.4, 0.1f64);
        let pi = std::f64::consts::PI;
        let exact = a * bb * c + 2.0 * r * (a * bb + bb * c + c * a) + pi * r * r * (a + bb + c) + 4.0 / 3.0 * pi * r.powi(3);
        let v = signed_volume(&b.mesh);
        assert!(v > 0.0 && (v - exact).abs() < 0.02 * exact, "box volume {v} vs {exact}");
        let (mut b, m) = builder();
        b.cylinder(&frame, DVec3::ZERO, DVec3::new(0.0, 1.0, 1.0).normalize(), 0.3, 1.5, m);
        let v = signed_volume(&b.mesh);
        let exact = std::f64::consts::PI * 0.09 * 1.5;
        assert!(v > 0.0 && (v - exact).abs() < 0.02 * exact, "cylinder volume {v} vs {exact}");
        let (mut b, m) = builder();
        b.blobby_sphere(DVec3::new(1.0, 2.0, 3.0), 0.8, 0.0, m, 0.1, 0);
        let v = signed_volume(&b.mesh);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.512;
        assert!(v > 0.0 && (v - exact).abs() < 0.02 * exact, "sphere volume {v} vs {exact}");
    }

    #[test]
    fn value_noise_is_smooth_and_bounded() {
        let mut prev = value_noise(3, DVec3::new(0.0, 0.3, 0.7));
        for i in 1..1000 {
            let v = value_noise(3, DVec3::new(i as f64 * 0.01, 0.3, 0.7));
            assert!((0.0..1.0).contains(&v));
            assert!((v - prev).abs() < 0.05, "{i}: {prev} -> {v}");
            prev = v;
        }
    }

    #[test]
    fn scene_is_deterministic_fine_and_coloured() {
        let a = generate(&small()).unwrap();
        let b = generate(&small()).unwrap();
        assert_eq!(a.hq, b.hq);
        assert_eq!(a.lq, b.lq);
        assert_eq!(a.trajectory, b.trajectory);
        let c = generate(&SynthConfig { seed: 7, ..small() }).unwrap();
        assert_ne!(a.lq, c.lq);
        // Every high-quality edge is at most ~max_edge (rounded corners stretch a little).
        let p = |i: u32| DVec3::from_array(a.hq.positions[i as usize].map(f64::from));
        let longest = a.hq.triangles.iter().flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]).map(|(x, y)| p(x).distance(p(y))).fold(0.0, f64::max);
        assert!(longest <= 0.36, "longest edge {longest}");
        assert!(a.lq.triangles.len() < a.hq.triangles.len());
        // The road faces up and the façades (on the straight part) face the road.
        let normal = |t: &[u32; 3]| (p(t[1]) - p(t[0])).cross(p(t[2]) - p(t[0])).normalize();
        let (mut road, mut facade) = (0, 0);
        for t in &a.hq.triangles {
            let v = t.map(p);
            if v.iter().all(|q| q.z.abs() < 1e-6) {
                assert!(normal(t).z > 0.999);
                road += 1;
            }
            if v.iter().all(|q| (q.y.abs() - FACADE_OFFSET).abs() < 1e-5 && q.x < 4.0) {
                assert!(normal(t).y * -v[0].y.signum() > 0.999);
                facade += 1;
            }
        }
        assert!(road > 1000 && facade > 100, "{road} {facade}");
        // Colours: asphalt, white markings and dark windows are all there.
        assert!(a.hq.colors.iter().any(|c| c[0] > 0.85 && c[1] > 0.85));
        assert!(a.hq.colors.iter().any(|c| c[0] < 0.2 && c[2] < 0.25));
        // The trajectory is at camera height, 0.1 m apart, with the camera z along the road.
        let t = &a.trajectory.poses;
        assert_eq!(t.len(), 121);
        assert!((t[0].w_axis.z - 1.7).abs() < 1e-12);
        assert!(t[0].transform_vector3(DVec3::Z).abs_diff_eq(DVec3::X, 1e-12));
        assert!(t[0].transform_vector3(DVec3::Y).abs_diff_eq(DVec3::NEG_Z, 1e-12));
    }

    #[test]
    fn curve_turns_left() {
        let s = generate(&SynthConfig { length: 30.0, straight_fraction: 0.0, ..SynthConfig::default() }).unwrap();
        let last = s.trajectory.poses.last().unwrap();
        let heading = last.transform_vector3(DVec3::Z);
        let a: f64 = 30.0 / 35.0;
        assert!(heading.abs_diff_eq(DVec3::new(a.cos(), a.sin(), 0.0), 1e-9), "{heading}");
    }

    #[test]
    fn curve_stops_turning_at_the_limit() {
        let c = SynthConfig { length: 120.0, straight_fraction: 0.0, curve_radius: 20.0, max_turn_degrees: 90.0, ..SynthConfig::default() };
        let road = Road { straight: 0.0, radius: c.curve_radius, max_turn: c.max_turn_degrees.to_radians() };
        let arc = 20.0 * std::f64::consts::FRAC_PI_2;
        let (p, t) = road.centre(arc + 10.0);
        assert!(t.abs_diff_eq(DVec2::Y, 1e-12) && p.abs_diff_eq(DVec2::new(20.0, 30.0), 1e-9), "{p} {t}");
    }

    #[test]
    fn degradation_grows_with_distance() {
        // A flat wall 3 m and 15 m from one viewpoint: the far one ends up noisier.
        let wall = |x: f32| {
            let mut m = Mesh::default();
            for j in 0..=40u32 {
                for i in 0..=40u32 {
                    m.positions.push([x, i as f32 * 0.1 - 2.0, j as f32 * 0.1]);
                    let h = hash_unit(1, i as i64, j as i64, 0) as f32;
                    m.colors.push([0.3 + 0.4 * h; 3]);
                }
            }
            for j in 0..40 {
                for i in 0..40 {
                    let v = j * 41 + i;
                    m.triangles.push([v, v + 1, v + 42]);
                    m.triangles.push([v, v + 42, v + 41]);
                }
            }
            m
        };
        let params = Degradation { floating_blobs: 0, hole_far_fraction: 0.0, hole_textureless_fraction: 0.0, smoothing_iterations: 0, ..Degradation::default() };
        let spread = |x: f32| {
            let lq = degrade(&wall(x), &[DVec3::new(0.0, 0.0, 2.0)], &params, 1).unwrap();
            let xs: Vec<f64> = lq.positions.iter().map(|p| p[0] as f64 - x as f64).collect();
            (xs.iter().map(|v| v * v).sum::<f64>() / xs.len() as f64).sqrt()
        };
        let (near, far) = (spread(3.0), spread(15.0));
        assert!(far > 5.0 * near, "near {near}, far {far}");
        let lq = degrade(&wall(3.0), &[DVec3::ZERO], &params, 1).unwrap();
        assert!(lq.positions.len() < 41 * 41);
        // Beyond the stereo range nothing is left.
        let short = Degradation { max_distance: 10.0, ..params.clone() };
        let e = degrade(&wall(15.0), &[DVec3::ZERO], &short, 1).unwrap_err().to_string();
        assert!(e.contains("no triangles"), "{e}");
        // Far holes remove surface.
        let holes = Degradation { hole_start_distance: 0.0, hole_full_distance: 1.0, hole_far_fraction: 1.0, floating_blobs: 0, ..Degradation::default() };
        let holed = degrade(&wall(15.0), &[DVec3::ZERO], &holes, 1);
        assert!(holed.is_err() || holed.unwrap().triangles.len() < lq.triangles.len() / 10);
    }

    #[test]
    fn bad_configs_name_the_field() {
        assert!(SynthConfig { length: 1.0, ..small() }.validate().unwrap_err().contains("length"));
        let d = Degradation { cluster_size: 0.0, ..Degradation::default() };
        assert!(SynthConfig { degradation: d, ..small() }.validate().unwrap_err().contains("cluster_size"));
        let d = Degradation { hole_full_distance: 5.0, ..Degradation::default() };
        assert!(d.validate().unwrap_err().contains("hole_full_distance"));
        let t: std::result::Result<SynthConfig, _> = toml::from_str("length = 20\n[degradation]\ndepth_noise = 0.01\n");
        let t = t.unwrap();
        assert_eq!((t.length, t.degradation.depth_noise, t.degradation.cluster_size), (20.0, 0.01, 0.35));
        assert!(toml::from_str::<SynthConfig>("lenght = 20\n").is_err());
        assert!(degrade(&generate(&small()).unwrap().hq, &[], &Degradation::default(), 0).is_err());
    }
}
