//! Trajectories: KITTI odometry and TUM pose files, resampling by travelled distance,
//! and the views rendered at every sample.
//!
//! * KITTI: one pose a line, 12 numbers, the row-major 3×4 `world_from_camera` [R | t].
//! * TUM: `timestamp tx ty tz qx qy qz qw` a line (Hamilton quaternion, scalar last),
//!   lines starting with `#` are comments.
//!
//! A trajectory's poses are of the frame the rig's `pose_frame` names (see
//! [`super::rig`]); [`sample_views`] turns each sample into world_from_vehicle, then each
//! view's world_from_camera = world_from_vehicle · vehicle_from_camera, and adds the
//! perturbed copies.

use super::camera::{check_rigid, mat4_from_rows, mat4_to_rows, too_far_message, MAX_COORDINATE, ORTHONORMAL_TOLERANCE};
use super::rig::Rig;
use crate::error::{bad_argument, Error, Result};
use crate::files::excerpt;
use glam::{DMat3, DMat4, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, UnitBall, UnitSphere};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// The pose file formats read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseFormat {
    Kitti,
    Tum,
}

impl std::str::FromStr for PoseFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<PoseFormat> {
        match s.to_ascii_lowercase().as_str() {
            "kitti" => Ok(PoseFormat::Kitti),
            "tum" => Ok(PoseFormat::Tum),
            _ => Err(bad_argument("pose format", "`kitti` or `tum`", excerpt(s))),
        }
    }
}

/// A sequence of poses (world_from_pose, metres), with TUM timestamps where the file had them.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    pub poses: Vec<DMat4>,
    /// Seconds, one per pose, for TUM files; empty for KITTI.
    pub timestamps: Vec<f64>,
}

/// The most locations one sampling of a trajectory may give (650 km of path at the
/// paper's 0.65 m spacing): a bound checked before anything is allocated.
pub const MAX_LOCATIONS: usize = 1_000_000;
/// The most perturbed copies of a view.
pub const MAX_PERTURBATIONS: usize = 1000;
/// The most views one sampling may give.
pub const MAX_VIEWS: usize = 10_000_000;

/// How a trajectory is sampled into views.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sampling {
    /// Travelled distance between samples, metres (the paper: 0.65).
    pub spacing: f64,
    /// Perturbed copies of each view besides the unperturbed one (the paper: 3).
    pub perturbations: usize,
    /// Largest perturbation translation, metres (uniform in a ball).
    pub max_translation: f64,
    /// Largest perturbation rotation, degrees (uniform axis, uniform angle).
    pub max_rotation_degrees: f64,
    /// Seed of the perturbations (ChaCha8, one stream per location and view).
    pub seed: u64,
}

impl Default for Sampling {
    fn default() -> Self {
        Sampling { spacing: 0.65, perturbations: 3, max_translation: 0.1, max_rotation_degrees: 2.0, seed: 0 }
    }
}

impl Sampling {
    pub fn validate(&self) -> std::result::Result<(), String> {
        if !(self.spacing.is_finite() && self.spacing > 0.0) {
            return Err(format!("sampling field `spacing`: expected a positive distance in metres, got {}", self.spacing));
        }
        if !(self.max_translation.is_finite() && self.max_translation >= 0.0) {
            return Err(format!("sampling field `max_translation`: expected metres ≥ 0, got {}", self.max_translation));
        }
        if self.perturbations > MAX_PERTURBATIONS {
            return Err(format!("sampling field `perturbations`: expected at most {MAX_PERTURBATIONS} perturbed copies of each view, got {}", self.perturbations));
        }
        if !(self.max_rotation_degrees.is_finite() && (0.0..=180.0).contains(&self.max_rotation_degrees)) {
            return Err(format!("sampling field `max_rotation_degrees`: expected degrees in [0, 180], got {}", self.max_rotation_degrees));
        }
        Ok(())
    }
}

/// One view to render: at sample `location`, rig view `view`, perturbation
/// `perturbation` (0 = unperturbed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewSample {
    pub location: usize,
    pub view: usize,
    pub perturbation: usize,
    pub world_from_camera: DMat4,
}

fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.trim();
        (!line.is_empty() && !line.starts_with('#')).then(|| (i + 1, line.split_whitespace().collect()))
    })
}

fn parse_numbers(words: &[&str], line: usize, what: &[&str]) -> std::result::Result<Vec<f64>, String> {
    if words.len() != what.len() {
        return Err(format!("line {line}: expected {} numbers ({}), got {}", what.len(), what.join(" "), words.len()));
    }
    words
        .iter()
        .zip(what)
        .map(|(w, name)| match w.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(format!("line {line}: field `{name}`: expected a finite number, got {}", crate::files::excerpt(w))),
        })
        .collect()
}

const KITTI_FIELDS: [&str; 12] = ["r00", "r01", "r02", "tx", "r10", "r11", "r12", "ty", "r20", "r21", "r22", "tz"];
const TUM_FIELDS: [&str; 8] = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

impl Trajectory {
    /// Reads a KITTI or TUM file. With `format` `None` the format is taken from the file
    /// name (a `.kitti` or `.tum` component, e.g. `run.tum.txt`) or else from the number
    /// of numbers on the first pose line (12: KITTI, 8: TUM).
    pub fn load(path: &Path, format: Option<PoseFormat>) -> Result<Trajectory> {
        let text = crate::files::read_text(path, "trajectory")?;
        let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        let parts: Vec<&str> = name.split('.').skip(1).collect();
        let format = format.or_else(|| {
            if parts.contains(&"kitti") {
                Some(PoseFormat::Kitti)
            } else if parts.contains(&"tum") {
                Some(PoseFormat::Tum)
            } else {
                None
            }
        });
        Trajectory::parse(&text, format).map_err(|m| Error::file(path, m))
    }

    /// Parses trajectory text (format detected as in [`Trajectory::load`] when `None`).
    pub fn parse(text: &str, format: Option<PoseFormat>) -> std::result::Result<Trajectory, String> {
        let format = match format {
            Some(f) => f,
            None => match data_lines(text).next() {
                Some((_, w)) if w.len() == 12 => PoseFormat::Kitti,
                Some((_, w)) if w.len() == 8 => PoseFormat::Tum,
                Some((line, w)) => {
                    return Err(format!(
                        "line {line}: cannot tell the format: expected 12 numbers (KITTI) or 8 (TUM: t tx ty tz qx qy qz qw), got {}",
                        w.len()
                    ))
                }
                None => return Err("no poses: the file is empty or only comments".into()),
            },
        };
        let mut poses = Vec::new();
        let mut timestamps = Vec::new();
        for (line, words) in data_lines(text) {
            match format {
                PoseFormat::Kitti => {
                    let v = parse_numbers(&words, line, &KITTI_FIELDS)?;
                    let mut rows = [0.0; 16];
                    rows[..12].copy_from_slice(&v);
                    rows[15] = 1.0;
                    let m = mat4_from_rows(&rows);
                    check_rigid(&m, ORTHONORMAL_TOLERANCE).map_err(|e| format!("line {line} (KITTI 3×4 pose): {e}"))?;
                    poses.push(orthonormalised(&m));
                }
                PoseFormat::Tum => {
                    let v = parse_numbers(&words, line, &TUM_FIELDS)?;
                    let q = DQuat::from_xyzw(v[4], v[5], v[6], v[7]);
                    let n = q.length();
                    if (n - 1.0).abs() > 1e-2 {
                        return Err(format!("line {line}: quaternion qx qy qz qw has norm {n}; expected a unit quaternion (within 1e-2)"));
                    }
                    if let Some(&last) = timestamps.last() {
                        if v[0] <= last {
                            let how = if v[0] == last { "repeats" } else { "is before" };
                            return Err(format!("line {line}: field `timestamp`: {} {how} the previous pose's {last}; expected increasing times", v[0]));
                        }
                    }
                    // The bound check_rigid puts on a KITTI pose's translation.
                    if let Some(&t) = v[1..4].iter().find(|t| t.abs() > MAX_COORDINATE) {
                        return Err(format!("line {line} (TUM pose): {}", too_far_message("the translation", t)));
                    }
                    timestamps.push(v[0]);
                    poses.push(DMat4::from_rotation_translation(q / n, DVec3::new(v[1], v[2], v[3])));
                }
            }
        }
        match poses.len() {
            0 => return Err("no poses: the file is empty or only comments".into()),
            1 => return Err("one pose: expected a trajectory of at least two poses to sample views along".into()),
            _ => {}
        }
        Ok(Trajectory { poses, timestamps })
    }

    /// Writes the poses as a KITTI file (12 numbers a line), atomically.
    pub fn write_kitti(&self, path: &Path) -> Result<()> {
        let mut text = String::with_capacity(self.poses.len() * 200);
        for p in &self.poses {
            let rows = mat4_to_rows(p);
            let line: Vec<String> = rows[..12].iter().map(|x| format!("{x:e}")).collect();
            let _ = writeln!(text, "{}", line.join(" "));
        }
        crate::files::write_atomically(path, text.as_bytes())
    }

    /// Travelled distance along the positions, metres.
    pub fn path_length(&self) -> f64 {
        self.poses.windows(2).map(|w| (w[1].w_axis - w[0].w_axis).truncate().length()).sum()
    }

    /// Poses every `spacing` metres of travelled distance from the first pose
    /// (position interpolated linearly, rotation by slerp); the first sample is the
    /// first pose, and samples stop at the end of the path.
    pub fn resample(&self, spacing: f64) -> Result<Vec<DMat4>> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(bad_argument("sampling spacing", "a positive distance in metres", spacing.to_string()));
        }
        let Some(first) = self.poses.first() else {
            return Err(Error::InvalidArgument("cannot sample an empty trajectory".into()));
        };
        let length = self.path_length();
        if length / spacing >= MAX_LOCATIONS as f64 {
            return Err(Error::InvalidArgument(format!(
                "sampling spacing: the trajectory's {length:.1} m at {spacing} m a sample would give more than {MAX_LOCATIONS} locations; raise the spacing or cut the trajectory"
            )));
        }
        let mut out = vec![*first];
        let mut next = spacing; // distance of the next sample
        let mut travelled = 0.0; // distance at the start of the current segment
        for w in self.poses.windows(2) {
            let (a, b) = (w[0], w[1]);
            let (pa, pb) = (a.w_axis.truncate(), b.w_axis.truncate());
            let len = (pb - pa).length();
            if len <= 0.0 {
                continue;
            }
            while next <= travelled + len {
                out.push(interpolate(&a, &b, (next - travelled) / len));
                next = spacing * (out.len() as f64);
            }
            travelled += len;
        }
        Ok(out)
    }

    /// The pose `distance` metres along the path from the first pose (clamped to the
    /// path), interpolated as [`resample`](Self::resample) does.
    pub fn pose_at(&self, distance: f64) -> Result<DMat4> {
        let Some(first) = self.poses.first() else {
            return Err(Error::InvalidArgument("cannot take a pose of an empty trajectory".into()));
        };
        let mut travelled = 0.0;
        for w in self.poses.windows(2) {
            let len = (w[1].w_axis - w[0].w_axis).truncate().length();
            if len > 0.0 && distance <= travelled + len {
                return Ok(interpolate(&w[0], &w[1], ((distance - travelled) / len).max(0.0)));
            }
            travelled += len;
        }
        Ok(*self.poses.last().unwrap_or(first))
    }
}

/// The pose a fraction `f` of the way from `a` to `b`: position linear, rotation by slerp.
fn interpolate(a: &DMat4, b: &DMat4, f: f64) -> DMat4 {
    let (pa, pb) = (a.w_axis.truncate(), b.w_axis.truncate());
    DMat4::from_rotation_translation(rotation_of(a).slerp(rotation_of(b), f), pa.lerp(pb, f))
}

/// A random pose perturbation of `sampling`'s magnitudes: [δR | δt] with δt uniform in a
/// ball of radius `max_translation` and δR a rotation about a uniform axis by an angle
/// uniform in [0, `max_rotation_degrees`]; applied on the right of world_from_camera.
pub fn perturbation(rng: &mut impl Rng, sampling: &Sampling) -> DMat4 {
    let t = DVec3::from_array(UnitBall.sample(rng)) * sampling.max_translation;
    let axis = DVec3::from_array(UnitSphere.sample(rng));
    let angle = sampling.max_rotation_degrees.to_radians() * rng.random::<f64>();
    DMat4::from_rotation_translation(DQuat::from_axis_angle(axis, angle), t)
}

fn rotation_of(m: &DMat4) -> DQuat {
    DQuat::from_mat3(&DMat3::from_mat4(*m)).normalize()
}

fn orthonormalised(m: &DMat4) -> DMat4 {
    DMat4::from_rotation_translation(rotation_of(m), m.w_axis.truncate())
}

/// Every view to render along `trajectory`: samples every `sampling.spacing` metres,
/// at each the rig's views, each unperturbed (perturbation 0) then `sampling.perturbations`
/// perturbed copies: world_from_camera · [δR | δt] with δt uniform in a ball of radius
/// `max_translation` and δR a rotation about a uniform axis by an angle uniform in
/// [0, `max_rotation_degrees`]. Ordered location-major, then view, then perturbation;
/// deterministic for a seed.
pub fn sample_views(trajectory: &Trajectory, rig: &Rig, sampling: &Sampling) -> Result<Vec<ViewSample>> {
    sample_views_of_first(trajectory, rig, sampling, None)
}

/// [`sample_views`] of the first `max_locations` locations only (all with `None`); the
/// count of views is checked against [`MAX_VIEWS`] before any is made.
pub fn sample_views_of_first(trajectory: &Trajectory, rig: &Rig, sampling: &Sampling, max_locations: Option<usize>) -> Result<Vec<ViewSample>> {
    sampling.validate().map_err(Error::InvalidArgument)?;
    rig.validate().map_err(Error::InvalidArgument)?;
    let pose_from_vehicle = rig.pose_frame.pose_from_vehicle();
    let mut locations = trajectory.resample(sampling.spacing)?;
    locations.truncate(max_locations.unwrap_or(usize::MAX));
    let views = locations.len().checked_mul(rig.views.len()).and_then(|n| n.checked_mul(1 + sampling.perturbations)).filter(|&n| n <= MAX_VIEWS);
    let Some(views) = views else {
        return Err(Error::InvalidArgument(format!(
            "{} locations × {} rig views × {} copies are more than the {MAX_VIEWS} views one dataset may hold; use fewer locations, views or perturbations",
            locations.len(),
            rig.views.len(),
            1 + sampling.perturbations
        )));
    };
    let mut out = Vec::with_capacity(views);
    for (location, world_from_pose) in locations.iter().enumerate() {
        let world_from_vehicle = *world_from_pose * pose_from_vehicle;
        for (view, rig_view) in rig.views.iter().enumerate() {
            let world_from_camera = world_from_vehicle * rig_view.vehicle_from_camera();
            out.push(ViewSample { location, view, perturbation: 0, world_from_camera });
            let mut rng = ChaCha8Rng::seed_from_u64(sampling.seed);
            rng.set_stream(((location as u64) << 16) | view as u64);
            for perturbation in 1..=sampling.perturbations {
                let delta = self::perturbation(&mut rng, sampling);
                out.push(ViewSample { location, view, perturbation, world_from_camera: world_from_camera * delta });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rig::PoseFrame;

    fn arc(n: usize, step: f64) -> Trajectory {
        // A vehicle-frame path: 10 m straight along x, then a left arc of radius 20 m.
        let mut poses = Vec::new();
        for i in 0..n {
            let s = i as f64 * step;
            let (p, yaw) = if s <= 10.0 {
                (DVec3::new(s, 0.0, 1.7), 0.0)
            } else {
                let a = (s - 10.0) / 20.0;
                (DVec3::new(10.0 + 20.0 * a.sin(), 20.0 * (1.0 - a.cos()), 1.7), a)
            };
            poses.push(DMat4::from_rotation_translation(DQuat::from_rotation_z(yaw), p));
        }
        Trajectory { poses, timestamps: vec![] }
    }

    #[test]
    fn kitti_and_tum_parse_and_detect() {
        let kitti = "1 0 0 1.5 0 1 0 2 0 0 1 3\n\n1 0 0 2.5 0 1 0 2 0 0 1 3\n";
        let t = Trajectory::parse(kitti, None).unwrap();
        assert_eq!(t.poses.len(), 2);
        assert_eq!(t.poses[1].w_axis.truncate(), DVec3::new(2.5, 2.0, 3.0));
        assert!(t.timestamps.is_empty());
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let tum = format!("# timestamp tx ty tz qx qy qz qw\n0.0 1 2 3 0 0 0 1\n0.1 1 2 4 0 0 {h} {h}\n");
        let t = Trajectory::parse(&tum, None).unwrap();
        assert_eq!(t.timestamps, vec![0.0, 0.1]);
        assert!(t.poses[1].transform_vector3(DVec3::X).abs_diff_eq(DVec3::Y, 1e-12));
        assert_eq!("TUM".parse::<PoseFormat>().unwrap(), PoseFormat::Tum);
        assert!("ply".parse::<PoseFormat>().is_err());
    }

    #[test]
    fn bad_lines_are_named() {
        let cases = [
            ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", None, "line 2: expected 12 numbers"),
            ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 nan\n", None, "line 2: field `tz`"),
            ("1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n", None, "line 2 (KITTI 3×4 pose): rotation block is not orthonormal"),
            ("0 1 2 3 0 0 0 2\n", None, "line 1: quaternion"),
            ("1 1 2 3 0 0 0 1\n0.5 1 2 3 0 0 0 1\n", None, "line 2: field `timestamp`"),
            ("1 2 3\n", None, "line 1: cannot tell the format"),
            ("# nothing\n", None, "no poses"),
            ("0 1 2 3 0 0 0 1\n", Some(PoseFormat::Kitti), "line 1: expected 12 numbers"),
        ];
        for (text, format, want) in cases {
            let e = Trajectory::parse(text, format).unwrap_err();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn kitti_file_round_trips_and_name_picks_format() {
        let scratch = crate::files::ScratchDir::new("traj").unwrap();
        let t = arc(50, 0.5);
        let path = scratch.path().join("run.kitti.txt");
        t.write_kitti(&path).unwrap();
        let back = Trajectory::load(&path, None).unwrap();
        for (a, b) in t.poses.iter().zip(&back.poses) {
            assert!(a.abs_diff_eq(*b, 1e-12));
        }
        std::fs::write(&path, "1 0 0 0 0 1 0 0\n").unwrap();
        let e = Trajectory::load(&path, None).unwrap_err().to_string();
        assert!(e.contains("run.kitti.txt") && e.contains("line 1: expected 12 numbers"), "{e}");
    }

    #[test]
    fn resampling_follows_travelled_distance() {
        let t = arc(300, 0.1); // 29.9 m
        let samples = t.resample(0.65).unwrap();
        assert_eq!(samples.len(), (t.path_length() / 0.65).floor() as usize + 1);
        for w in samples.windows(2) {
            let d = (w[1].w_axis - w[0].w_axis).truncate().length();
            assert!((d - 0.65).abs() < 0.01, "{d}");
        }
        // The heading is interpolated: samples on the arc face along the arc.
        let last = samples.last().unwrap();
        let heading = last.transform_vector3(DVec3::X);
        let a = (0.65 * (samples.len() - 1) as f64 - 10.0) / 20.0;
        assert!(heading.abs_diff_eq(DVec3::new(a.cos(), a.sin(), 0.0), 0.02), "{heading}");
        assert!(t.resample(0.0).is_err() && t.resample(f64::NAN).is_err());
        // Stationary stretches add no samples.
        let still = Trajectory { poses: vec![DMat4::IDENTITY; 5], timestamps: vec![] };
        assert_eq!(still.resample(0.65).unwrap().len(), 1);
    }

    #[test]
    fn views_compose_rig_and_perturb_deterministically() {
        let rig = Rig { pose_frame: PoseFrame::Vehicle, ..Rig::default() };
        let t = arc(30, 0.1);
        let s = Sampling::default();
        let views = sample_views(&t, &rig, &s).unwrap();
        let locations = t.resample(0.65).unwrap().len();
        assert_eq!(views.len(), locations * 4 * 4);
        assert_eq!(views, sample_views(&t, &rig, &s).unwrap());
        let first = views[0];
        assert_eq!((first.location, first.view, first.perturbation), (0, 0, 0));
        // The left camera of the first sample sits 0.8 m left of the vehicle and looks left.
        let c = first.world_from_camera;
        assert!(c.w_axis.truncate().abs_diff_eq(DVec3::new(0.0, 0.8, 1.7), 1e-12));
        assert!(c.transform_vector3(DVec3::Z).y > 0.9);
        for v in &views[1..4] {
            let d = crate::geometry::relative_pose(&c, &v.world_from_camera);
            let (_, r, t) = d.to_scale_rotation_translation();
            assert!(t.length() <= 0.1 + 1e-12 && r.to_axis_angle().1.to_degrees() <= 2.0 + 1e-9);
            assert!(t.length() > 0.0);
        }
        let other = sample_views(&t, &rig, &Sampling { seed: 1, ..s.clone() }).unwrap();
        assert_ne!(other[1], views[1]);
        assert!(sample_views(&t, &rig, &Sampling { spacing: -1.0, ..s }).unwrap_err().to_string().contains("spacing"));
    }
}
