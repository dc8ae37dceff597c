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
//!
//! The parts: [`street`] builds the high-quality mesh, [`degrade`] the low-quality one;
//! this module holds their configuration, the noise both use, and the scene's files.

mod degrade;
mod street;

pub use degrade::degrade;
use street::{street, Road, FACADE_OFFSET};

use crate::error::{shorten, Error, Result};
use crate::geometry::camera::rigid_inverse;
use crate::geometry::rig::PoseFrame;
use crate::geometry::trajectory::Trajectory;
use crate::render::mesh::Mesh;
use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};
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
        super::check_ranges("degradation field", &ranges)?;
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
    config.validate().map_err(Error::InvalidArgument)?;
    let road = Road { straight: config.length * config.straight_fraction, radius: config.curve_radius, max_turn: config.max_turn_degrees.to_radians() };
    let hq = street(config, &road);
    hq.validate().map_err(|m| Error::InvalidArgument(format!("synthetic high-quality mesh: {m}")))?;

    let vehicle_from_pose = rigid_inverse(&PoseFrame::Camera.pose_from_vehicle());
    let count = (config.length / config.pose_spacing).floor() as usize + 1;
    let poses: Vec<DMat4> = (0..count)
        .map(|i| road.frame((i as f64 * config.pose_spacing).min(config.length), 0.0, config.camera_height) * vehicle_from_pose)
        .collect();
    let viewpoints: Vec<DVec3> = poses.iter().map(|p| p.w_axis.truncate()).collect();
    let lq = degrade(&hq, &viewpoints, &config.degradation, config.seed)?;
    Ok(Scene { hq, lq, trajectory: Trajectory { poses, timestamps: Vec::new() } })
}

/// Generates the scene and writes `dir`/hq.obj, lq.obj, trajectory.kitti.txt and
/// synth.json (the configuration and what was written), creating `dir` if needed.
pub fn write(config: &SynthConfig, dir: &Path) -> Result<Written> {
    let scene = generate(config)?;
    crate::files::create_dir_all(dir)?;
    // synth.json names the files by their names in `dir` (no machine's path); the
    // caller gets them in `dir`.
    let names = Written {
        hq: "hq.obj".into(),
        lq: "lq.obj".into(),
        trajectory: "trajectory.kitti.txt".into(),
        parameters: "synth.json".into(),
        hq_triangles: scene.hq.triangles.len(),
        lq_triangles: scene.lq.triangles.len(),
        poses: scene.trajectory.poses.len(),
    };
    let written = Written { hq: dir.join(&names.hq), lq: dir.join(&names.lq), trajectory: dir.join(&names.trajectory), parameters: dir.join(&names.parameters), ..names.clone() };
    scene.hq.write_obj(&written.hq)?;
    scene.lq.write_obj(&written.lq)?;
    scene.trajectory.write_kitti(&written.trajectory)?;
    let json = serde_json::json!({
        "format": "mvrefine-synth-1",
        "config": config,
        "pose_frame": PoseFrame::Camera,
        "world_frame": "x along the start of the road, y left, z up; road surface at z = 0",
        "written": names,
    });
    let text = serde_json::to_string_pretty(&json).map_err(|e| Error::Internal(format!("cannot write synth.json: {e}")))?;
    crate::files::write_atomically(&written.parameters, text.as_bytes())?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::street::{breakpoints, Builder};
    use super::*;
    use glam::DVec2;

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
