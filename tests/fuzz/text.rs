//! Text formats: KITTI and TUM trajectories, the 4×4 pose of render-view, rig TOML,
//! training, experiment and synth configs, a dataset's index.json and a golden case's
//! case.json.

use super::mutate::number_text;
use super::{fuzz, outcome, put, Invariants, Outcome};
use glam::{DMat4, DQuat, DVec3};
use mvrefine::data::dataset::{Dataset, Index, Split, ViewEntry};
use mvrefine::data::synth::SynthConfig;
use mvrefine::eval::experiment::ExperimentConfig;
use mvrefine::geometry::camera::{check_rigid, mat4_to_rows, ORTHONORMAL_TOLERANCE};
use mvrefine::geometry::{PoseFormat, Rig, Sampling, Trajectory};
use mvrefine::train::config::TrainConfig;
use proptest::prelude::*;
use std::path::Path;

fn rigid(m: &DMat4, what: &str) -> Result<(), String> {
    check_rigid(m, ORTHONORMAL_TOLERANCE).map_err(|e| format!("{what} is not rigid: {e}"))
}

impl Invariants for Trajectory {
    /// Poses rigid (finite, orthonormal rotation, last row 0 0 0 1); TUM timestamps
    /// finite, non-decreasing, one a pose.
    fn check(&self) -> Result<(), String> {
        if self.poses.is_empty() {
            return Err("no poses".into());
        }
        for (i, p) in self.poses.iter().enumerate() {
            rigid(p, &format!("pose {i}"))?;
        }
        if !self.timestamps.is_empty() {
            if self.timestamps.len() != self.poses.len() {
                return Err(format!("{} timestamps for {} poses", self.timestamps.len(), self.poses.len()));
            }
            if self.timestamps.iter().any(|t| !t.is_finite()) || self.timestamps.windows(2).any(|w| w[1] < w[0]) {
                return Err("timestamps not finite and non-decreasing".into());
            }
        }
        Ok(())
    }
}

impl Invariants for DMat4 {
    fn check(&self) -> Result<(), String> {
        rigid(self, "the pose")
    }
}

/// A pose line's numbers: a rotation (sometimes off orthonormal) and a translation.
fn pose_numbers(tum: bool) -> impl Strategy<Value = Vec<String>> {
    let q = (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, prop::sample::select(&[0.0, 0.0, 1e-5, 1e-3, 0.1][..]));
    (q, prop::array::uniform3(-100.0f64..100.0), 0.0f64..1e4).prop_map(move |((x, y, z, w, noise), t, time)| {
        let q = DQuat::from_xyzw(x, y, z, w + 1e-3).normalize();
        if tum {
            [time, t[0], t[1], t[2], q.x + noise, q.y, q.z, q.w].iter().map(|v| v.to_string()).collect()
        } else {
            let m = DMat4::from_rotation_translation(q, DVec3::from_array(t));
            let rows = mat4_to_rows(&m);
            rows[..12].iter().enumerate().map(|(i, v)| (if i == 0 { v + noise } else { *v }).to_string()).collect()
        }
    })
}

/// Trajectory files: lines of valid poses, lines of 0 to 16 random numbers, comments
/// and blank lines.
fn trajectory_structured() -> impl Strategy<Value = Vec<u8>> {
    let line = prop_oneof![
        3 => any::<bool>().prop_flat_map(pose_numbers).prop_map(|w| w.join(" ")),
        2 => prop::sample::select(&[8usize, 12, 0, 1, 7, 9, 11, 13, 16][..]).prop_flat_map(|n| prop::collection::vec(number_text(), n)).prop_map(|w| w.join(" ")),
        1 => prop::sample::select(&["# comment", "", "   ", "#", "\t"][..]).prop_map(str::to_string),
    ];
    prop::collection::vec(line, 0..12).prop_map(|lines| lines.join("\n").into_bytes())
}

fn trajectory_seeds() -> Vec<Vec<u8>> {
    vec![
        b"1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0.5 0 1 0 0 0 0 1 1.5\n0 -1 0 2 1 0 0 0 0 0 1 3\n".to_vec(),
        b"# timestamp tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.5 1 0 0 0 0 0.7071068 0.7071068\n1.0 2 0 1 0.5 0.5 0.5 0.5\n".to_vec(),
    ]
}

/// The text in every format (detected, KITTI, TUM), then as the file `f.txt`
/// (`mvrefine render --trajectory f.txt`); the file's outcome is the result.
pub fn parse_trajectory(dir: &Path, bytes: &[u8]) -> Outcome {
    let text = String::from_utf8_lossy(bytes);
    for format in [None, Some(PoseFormat::Kitti), Some(PoseFormat::Tum)] {
        match outcome(Trajectory::parse(&text, format)) {
            Outcome::Parsed(Err(e)) => return Outcome::Parsed(Err(format!("format {format:?}: {e}"))),
            Outcome::Refused(m) if super::too_long(&m) => return Outcome::Refused(m),
            _ => {}
        }
    }
    outcome(Trajectory::load(&put(dir, "f.txt", bytes), None))
}

/// `mvrefine render-view --pose pose.txt`.
pub fn parse_pose(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(mvrefine::geometry::read_pose(&put(dir, "pose.txt", bytes)))
}

#[test]
fn trajectory() {
    fuzz("trajectory", trajectory_seeds(), Some(trajectory_structured().boxed()), parse_trajectory);
}

#[test]
fn pose() {
    let seed = b"0 -1 0 1.5\n1 0 0 -2\n0 0 1 0.25\n0 0 0 1\n".to_vec();
    let words = prop::collection::vec(number_text(), 0..20).prop_map(|w| w.join(" ").into_bytes());
    fuzz("pose", vec![seed], Some(words.boxed()), parse_pose);
}

impl Invariants for Rig {
    fn check(&self) -> Result<(), String> {
        self.validate()
    }
}

fn rig_seeds() -> Vec<Vec<u8>> {
    let shipped = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("rigs/default-48x144.toml")).unwrap();
    vec![Rig::default().to_toml().unwrap().into_bytes(), shipped]
}

/// `mvrefine render --rig rig.toml`.
pub fn parse_rig(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(Rig::load(&put(dir, "rig.toml", bytes)))
}

#[test]
fn rig() {
    fuzz("rig", rig_seeds(), None, parse_rig);
}

/// `mvrefine train --config config.toml`.
pub fn parse_train_config(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(TrainConfig::load(&put(dir, "config.toml", bytes)))
}

/// `mvrefine experiment --config experiment.toml`.
pub fn parse_experiment_config(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(ExperimentConfig::load(&put(dir, "experiment.toml", bytes)))
}

/// `mvrefine synth --config synth.toml`.
pub fn parse_synth_config(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(SynthConfig::load(&put(dir, "synth.toml", bytes)))
}

/// `mvrefine train --data DIR` with `DIR/index.json`.
pub fn parse_dataset_index(dir: &Path, bytes: &[u8]) -> Outcome {
    put(dir, "index.json", bytes);
    outcome(Dataset::open(dir))
}

impl Invariants for TrainConfig {
    fn check(&self) -> Result<(), String> {
        self.validate("fuzz").map_err(|e| e.to_string())
    }
}

#[test]
fn train_config() {
    let dir = super::scratch("train-config-seed");
    let model = mvrefine::model::ModelConfig::new("tiny".parse().unwrap(), "attention".parse().unwrap(), "fused".parse().unwrap());
    let mut config = TrainConfig::new("data".into(), model, 100);
    let path = dir.path().join("config.toml");
    config.save(&path).unwrap();
    let mut seeds = vec![std::fs::read(&path).unwrap()];
    config.val_data = Some("val".into());
    config.save(&path).unwrap();
    seeds.push(std::fs::read(&path).unwrap());
    fuzz("train_config", seeds, None, parse_train_config);
}

impl Invariants for ExperimentConfig {
    fn check(&self) -> Result<(), String> {
        let names: std::collections::HashSet<&str> = self.runs.iter().map(|r| r.name.as_str()).collect();
        if self.runs.is_empty() || names.len() != self.runs.len() {
            return Err("runs empty or names repeated".into());
        }
        Ok(())
    }
}

#[test]
fn experiment_config() {
    let seed = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/table2.toml")).unwrap();
    fuzz("experiment_config", vec![seed], None, parse_experiment_config);
}

impl Invariants for SynthConfig {
    fn check(&self) -> Result<(), String> {
        self.validate()
    }
}

#[test]
fn synth_config() {
    let full = toml::to_string(&SynthConfig::default()).unwrap().into_bytes();
    let partial = b"length = 20\nseed = 3\n[degradation]\ndepth_noise = 0.01\nfloating_blobs = 2\n".to_vec();
    fuzz("synth_config", vec![full, partial], None, parse_synth_config);
}

impl Invariants for Dataset {
    /// What the trainer and evaluator rely on: a valid rig and sampling, near < far,
    /// every view naming a rig view, a location and a perturbation that exist, valid
    /// intrinsics, a rigid pose, and files inside the dataset folder.
    fn check(&self) -> Result<(), String> {
        let i = &self.index;
        i.rig.validate()?;
        i.sampling.validate()?;
        if !(i.near.is_finite() && i.far.is_finite() && 0.0 < i.near && i.near < i.far) {
            return Err(format!("near {} far {}", i.near, i.far));
        }
        for (k, v) in i.views.iter().enumerate() {
            let rig_view = i.rig.views.get(v.view).ok_or(format!("view {k}: rig view {} missing", v.view))?;
            if rig_view.name != v.view_name || v.location >= i.locations || v.perturbation > i.sampling.perturbations {
                return Err(format!("view {k}: name, location or perturbation out of range"));
            }
            v.intrinsics.validate()?;
            rigid(&mvrefine::geometry::camera::mat4_from_rows(&v.world_from_camera), &format!("view {k}'s pose"))?;
            for f in [&v.lq_file, &v.hq_file] {
                let p = Path::new(f);
                let named = p.components().any(|c| matches!(c, std::path::Component::Normal(_)));
                if !named || p.is_absolute() || p.components().any(|c| !matches!(c, std::path::Component::Normal(_) | std::path::Component::CurDir)) {
                    return Err(format!("view {k}: file {f:?} outside the dataset"));
                }
            }
        }
        Ok(())
    }
}

fn index_seed() -> Vec<u8> {
    let rig = Rig::default();
    let views = (0..2)
        .flat_map(|location| {
            let rig = &rig;
            rig.views.iter().enumerate().map(move |(view, rv)| ViewEntry {
                location,
                view,
                view_name: rv.name.clone(),
                perturbation: 0,
                split: if location == 0 { Split::Train } else { Split::Test },
                intrinsics: rv.intrinsics,
                world_from_camera: mat4_to_rows(&DMat4::from_translation(DVec3::new(location as f64, 0.0, 0.0))),
                lq_file: format!("views/{location:06}_{}_p0.lq.exr", rv.name),
                hq_file: format!("views/{location:06}_{}_p0.hq.exr", rv.name),
            })
        })
        .collect();
    let index = Index {
        format: mvrefine::data::dataset::FORMAT.into(),
        ids: mvrefine::render::ids::RULE.into(),
        lq_mesh: "lq.ply".into(),
        hq_mesh: "hq.ply".into(),
        trajectory: "poses.kitti.txt".into(),
        rig,
        sampling: Sampling::default(),
        near: 0.1,
        far: 100.0,
        locations: 2,
        views,
    };
    serde_json::to_string_pretty(&index).unwrap().into_bytes()
}

#[test]
fn dataset_index() {
    fuzz("dataset_index", vec![index_seed()], None, parse_dataset_index);
}

/// The golden case whose arrays the `golden_case` target's case.json names.
const GOLDEN_SEED_CASE: &str = "tests/golden/elu_7x13";

impl Invariants for mvrefine::dev::harness::golden::LoadedCase {
    /// A known op, expected outputs, gradients that name an output or an input, and
    /// finite non-negative tolerances.
    fn check(&self) -> Result<(), String> {
        let known = mvrefine::dev::registry::golden_ops().iter().any(|(n, _)| *n == self.case.op);
        let names = |m: &std::collections::BTreeMap<String, mvrefine::dev::harness::golden::Array>, of: &dyn Fn(&str) -> bool| m.keys().all(|k| k.strip_prefix('d').is_some_and(of));
        let grads_ok = names(&self.case.upstream, &|b| self.outputs.contains_key(b)) && names(&self.expected_grads, &|b| self.case.inputs.contains_key(b));
        let tol_ok = [self.abs, self.rel].iter().all(|t| t.is_finite() && *t >= 0.0);
        if !(known && !self.outputs.is_empty() && grads_ok && tol_ok) {
            return Err(format!("op {:?}, {} outputs, gradients named right: {grads_ok}, tolerances {} {}", self.case.op, self.outputs.len(), self.abs, self.rel));
        }
        Ok(())
    }
}

/// `kernel-test --golden DIR` on a case folder: `case.json` beside the seed case's arrays.
pub fn parse_golden_case(dir: &Path, bytes: &[u8]) -> Outcome {
    let seed = Path::new(env!("CARGO_MANIFEST_DIR")).join(GOLDEN_SEED_CASE);
    for array in ["x.npy", "y.npy", "dx.npy", "dy.npy"] {
        put(dir, array, &std::fs::read(seed.join(array)).unwrap());
    }
    put(dir, "case.json", bytes);
    outcome(mvrefine::dev::registry::load_golden_case(dir))
}

#[test]
fn golden_case() {
    let seed = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(GOLDEN_SEED_CASE).join("case.json")).unwrap();
    fuzz("golden_case", vec![seed], None, parse_golden_case);
}
