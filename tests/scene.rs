//! The scene side end to end: a synthetic street written and read back, its trajectory
//! sampled through the default rig, and bad input files refused with errors that name
//! the file.

use mvrefine::data::synth::{self, SynthConfig};
use mvrefine::files::ScratchDir;
use mvrefine::geometry::{read_pose, sample_views, Rig, Sampling, Trajectory};
use mvrefine::render::Mesh;
use std::path::Path;

fn all_finite(m: &Mesh) -> bool {
    m.positions.iter().flatten().all(|v| v.is_finite()) && m.colors.iter().flatten().all(|v| (0.0..=1.0).contains(v))
}

#[test]
fn synthetic_street_round_trips() {
    let dir = ScratchDir::new("synth").unwrap();
    let config = SynthConfig { length: 20.0, seed: 3, ..SynthConfig::default() };
    let written = synth::write(&config, dir.path()).unwrap();

    let hq = Mesh::load(&dir.path().join("hq.obj")).unwrap();
    let lq = Mesh::load(&dir.path().join("lq.obj")).unwrap();
    assert!(!hq.triangles.is_empty() && !lq.triangles.is_empty());
    assert_eq!((hq.triangles.len(), lq.triangles.len()), (written.hq_triangles, written.lq_triangles));
    assert!(all_finite(&hq) && all_finite(&lq));
    assert!(lq.triangles.len() < hq.triangles.len(), "LQ {} vs HQ {}", lq.triangles.len(), hq.triangles.len());
    assert!(lq.positions.len() < hq.positions.len());

    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("synth.json")).unwrap()).unwrap();
    assert_eq!(json["config"]["seed"], 3);
    assert_eq!(json["config"]["degradation"]["cluster_size"], 0.35);

    // The trajectory reads back and samples every 0.65 m ± 1 cm.
    let trajectory = Trajectory::load(&dir.path().join("trajectory.kitti.txt"), None).unwrap();
    assert_eq!(trajectory.poses.len(), 201);
    let samples = trajectory.resample(0.65).unwrap();
    assert_eq!(samples.len(), (20.0f64 / 0.65).floor() as usize + 1);
    for w in samples.windows(2) {
        let d = (w[1].w_axis - w[0].w_axis).truncate().length();
        assert!((d - 0.65).abs() < 0.01, "{d}");
    }
    let rig = Rig::default();
    let views = sample_views(&trajectory, &rig, &Sampling::default()).unwrap();
    assert_eq!(views.len(), samples.len() * 4 * 4);
    // Every default camera sits above the road (z up in the synthetic world), top highest.
    for v in views.iter().filter(|v| v.perturbation == 0) {
        let z = v.world_from_camera.w_axis.z;
        assert!(if v.view == 3 { (z - 4.7).abs() < 1e-9 } else { (z - 1.7).abs() < 1e-9 }, "view {} at z {z}", v.view);
    }
}

#[test]
fn default_rig_round_trips_through_toml() {
    let dir = ScratchDir::new("rig").unwrap();
    let rig = Rig::default();
    let path = dir.write("rig.toml", rig.to_toml().unwrap().as_bytes()).unwrap();
    assert_eq!(Rig::load(&path).unwrap(), rig);
    let e = Rig::load(&dir.write("bad.toml", b"pose_frame = \"camera\"\n[[view]]\nname = \"x\"\n").unwrap()).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("rotation"), "{e}");
}

fn error_of<T: std::fmt::Debug>(r: mvrefine::Result<T>) -> String {
    r.unwrap_err().to_string()
}

#[test]
fn bad_files_name_the_file() {
    let dir = ScratchDir::new("bad").unwrap();
    let check = |path: &Path, message: String, want: &str| {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert!(message.contains(&name) && message.contains(want), "{name}: {message}");
    };

    let p = dir.write("malformed.obj", b"v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    check(&p, error_of(Mesh::load(&p)), "line 2 (vertex 2)");
    let p = dir.write("nan.obj", b"v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n").unwrap();
    check(&p, error_of(Mesh::load(&p)), "line 3 (vertex 3): position");
    let p = dir.write("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap();
    check(&p, error_of(Mesh::load(&p)), "line 4 (face 1): vertex index \"4\" is out of range");

    let header = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";
    let p = dir.write("malformed.ply", format!("{header}0 0 0\n1 0\n0 1 0\n3 0 1 2\n").as_bytes()).unwrap();
    check(&p, error_of(Mesh::load(&p)), "element `vertex`");
    let p = dir.write("index.ply", format!("{header}0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n").as_bytes()).unwrap();
    check(&p, error_of(Mesh::load(&p)), "face 0: vertex index 3 is out of range");
    let p = dir.write("garbage.ply", b"not a ply file\n").unwrap();
    check(&p, error_of(Mesh::load(&p)), "PLY header");

    let p = dir.write("pose.txt", b"1 0 0 0\n0 1 0 0\n0 0 1 0\n").unwrap();
    check(&p, error_of(read_pose(&p)), "exactly 16 numbers");
    let p = dir.write("skew.txt", b"1 0 0 0\n0 1 0.5 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    check(&p, error_of(read_pose(&p)), "not orthonormal");

    let p = dir.write("run.kitti.txt", b"1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 oops\n").unwrap();
    check(&p, error_of(Trajectory::load(&p, None)), "line 2: field `tz`");
    let p = dir.write("run.tum", b"# t tx ty tz qx qy qz qw\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0\n").unwrap();
    check(&p, error_of(Trajectory::load(&p, None)), "line 3: expected 8 numbers");
}

#[test]
fn synth_command_writes_and_reports_errors() {
    let dir = ScratchDir::new("cli").unwrap();
    let exe = env!("CARGO_BIN_EXE_mvrefine");
    let out = dir.path().join("street");
    let run = std::process::Command::new(exe).args(["synth", "--length", "8", "--seed", "2", "--out"]).arg(&out).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("hq.obj") && stdout.contains("trajectory.kitti.txt"), "{stdout}");
    for f in ["hq.obj", "lq.obj", "trajectory.kitti.txt", "synth.json"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let config = dir.write("synth.toml", b"[degradation]\ncluster_sise = 0.3\n").unwrap();
    let run = std::process::Command::new(exe).args(["synth", "--out"]).arg(&out).arg("--config").arg(&config).output().unwrap();
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.starts_with("error: ") && stderr.contains("synth.toml") && stderr.contains("cluster_sise"), "{stderr}");
    let run = std::process::Command::new(exe).args(["synth", "--length=-3", "--out"]).arg(&out).output().unwrap();
    assert_eq!(run.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&run.stderr).contains("length"));
}
