//! `mvrefine refine` end to end on a short synthetic street with the shipped weights
//! (validation layer on, as tools/test runs it): the views, the point clouds and the
//! meshes are written and read back with a PLY reader, a second run resumes every
//! location and writes the same files, and bad inputs are errors that leave the files
//! that were there unchanged.

use mvrefine::data::synth::{self, SynthConfig};
use mvrefine::render::Mesh;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-refine-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mvrefine(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).output().expect("run mvrefine")
}

fn text(o: &Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Every file under `dir` with its bytes, sorted by path.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = entry.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn ply_vertices(path: &Path) -> usize {
    let mut f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let ply = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new().read_ply(&mut f).unwrap();
    ply.payload["vertex"].len()
}

#[test]
fn refine_writes_views_points_and_meshes_and_resumes() {
    let d = dir("run");
    let scene = synth::write(&SynthConfig { length: 12.0, seed: 4, ..SynthConfig::default() }, &d.join("scene")).unwrap();
    let out = d.join("refined");
    let (lq, trajectory, out_s) = (scene.lq.to_str().unwrap(), scene.trajectory.to_str().unwrap(), out.to_str().unwrap());
    let args = ["refine", "--mesh", lq, "--trajectory", trajectory, "--locations", "2", "--voxel", "0.1", "--also-uncorrected", "--out", out_s];
    let o = mvrefine(&args);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(stdout.contains("refined 2 locations (8 views)") && stdout.contains("2 corrected now"), "{stdout}");
    assert!(!String::from_utf8_lossy(&o.stderr).contains("vulkan:"), "validation messages: {}", text(&o));
    for name in ["points.ply", "mesh.ply", "points_uncorrected.ply", "mesh_uncorrected.ply", "refine.json", "views/000000_left.exr", "views/000001_top.png"] {
        assert!(out.join(name).is_file(), "{name} missing:\n{stdout}");
    }
    // Both PLYs read back: the mesh through Mesh::load, the points through ply-rs-bw.
    let mesh = Mesh::load(&out.join("mesh.ply")).unwrap();
    assert!(mesh.triangles.len() > 100, "{} triangles", mesh.triangles.len());
    assert!(ply_vertices(&out.join("points.ply")) > 100 && ply_vertices(&out.join("points_uncorrected.ply")) > 100);
    // The fused surface lies where the low-quality mesh is (within a few voxels).
    let (lo, hi) = Mesh::load(&scene.lq).unwrap().bounds();
    let outside = mesh.positions.iter().filter(|p| (0..3).any(|k| p[k] < lo[k] - 0.5 || p[k] > hi[k] + 0.5)).count();
    assert!(outside == 0, "{outside} of {} vertices outside the scene's bounds {lo:?}..{hi:?}, e.g. {:?}", mesh.positions.len(), mesh.positions.iter().find(|p| (0..3).any(|k| p[k] < lo[k] - 0.5 || p[k] > hi[k] + 0.5)));

    // The manifest names the inputs relative to the run, no folder of this machine.
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("refine.json")).unwrap()).unwrap();
    for field in ["mesh", "trajectory", "weights"] {
        let path = manifest["options"][field].as_str().unwrap();
        assert!(Path::new(path).is_relative() && out.join(path).is_file(), "{field}: {path}");
    }
    assert_eq!(manifest["options"]["mesh"], "../scene/lq.obj");

    // Again with the same options: every location resumes from its files, same results.
    let before = snapshot(&out);
    let o = mvrefine(&args);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 corrected now, 2 resumed"), "{}", text(&o));
    assert_eq!(snapshot(&out), before, "a resumed run writes the same files");

    // Another run's options into the same folder: refused, nothing changed.
    let o = mvrefine(&["refine", "--mesh", lq, "--trajectory", trajectory, "--locations", "2", "--voxel", "0.2", "--out", out_s]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("holds another refine run") && text(&o).contains("voxel"), "{}", text(&o));
    assert_eq!(snapshot(&out), before);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_inputs_are_errors_that_write_nothing() {
    let d = dir("bad");
    let scene = synth::write(&SynthConfig { length: 8.0, seed: 5, ..SynthConfig::default() }, &d.join("scene")).unwrap();
    let (lq, trajectory) = (scene.lq.to_str().unwrap(), scene.trajectory.to_str().unwrap());
    // A trajectory far away from the mesh sees no surface.
    let far = d.join("far.txt");
    std::fs::write(&far, "1 0 0 10000 0 1 0 0 0 0 1 0\n1 0 0 10010 0 1 0 0 0 0 1 0\n").unwrap();
    // Weights of the paper preset (96×288) against the built-in 48×144 rig.
    let paper = d.join("paper.safetensors");
    let o = mvrefine(&["init", "--preset", "paper", "--out", paper.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let rig48 = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    let existing = d.join("existing");
    std::fs::create_dir_all(&existing).unwrap();
    std::fs::write(existing.join("notes.txt"), "mine").unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--trajectory", far.to_str().unwrap()], "sees a surface"),
        (vec!["--trajectory", trajectory, "--voxel", "0"], "--voxel"),
        (vec!["--trajectory", trajectory, "--voxel=-1"], "--voxel"),
        (vec!["--trajectory", trajectory, "--weights", paper.to_str().unwrap(), "--rig", rig48], "resolution"),
        (vec!["--trajectory", trajectory, "--near", "5", "--far", "1"], "--far"),
        (vec!["--trajectory", trajectory, "--locations", "0"], "--locations"),
        (vec!["--trajectory", trajectory, "--min-correction=-1"], "--min-correction"),
        (vec!["--trajectory", trajectory, "--consistency-tolerance", "0"], "--consistency-tolerance"),
        (vec!["--trajectory", trajectory, "--consistency-window", "0"], "--consistency-window"),
        (vec!["--trajectory", trajectory, "--split", "nowhere"], "unknown split"),
        (vec!["--trajectory", trajectory, "--weights", lq], "safetensors"),
        (vec!["--trajectory", trajectory, "--simplify=-0.01"], "--simplify"),
        // The voxel matched to the views: nothing within --max-depth to match it to, or
        // a truncation below it.
        (vec!["--trajectory", trajectory, "--max-depth", "0.05"], "pass --voxel"),
        (vec!["--trajectory", trajectory, "--truncation", "0.001"], "--truncation"),
    ];
    for (extra, expected) in cases {
        let out = d.join("out");
        let mut args = vec!["refine", "--mesh", lq, "--out", out.to_str().unwrap()];
        args.extend(&extra);
        let o = mvrefine(&args);
        assert_eq!(o.status.code(), Some(1), "{extra:?}: {}", text(&o));
        assert!(text(&o).contains(expected), "{extra:?}: expected {expected:?} in\n{}", text(&o));
        assert!(!text(&o).contains("panicked"), "{}", text(&o));
        assert!(!out.exists(), "{extra:?}: wrote {}", out.display());
    }
    // A folder holding other files is refused and left as it was.
    let o = mvrefine(&["refine", "--mesh", lq, "--trajectory", trajectory, "--out", existing.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("holds no refine run"), "{}", text(&o));
    assert_eq!(snapshot(&existing), vec![(existing.join("notes.txt"), b"mine".to_vec())]);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_gate_above_every_correction_fuses_exactly_the_control() {
    use mvrefine::data::exr_io::{self, Samples};
    let d = dir("gate");
    let scene = synth::write(&SynthConfig { length: 8.0, seed: 6, ..SynthConfig::default() }, &d.join("scene")).unwrap();
    let run = |gate: &str, out: &Path| {
        let o = mvrefine(&["refine", "--mesh", scene.lq.to_str().unwrap(), "--trajectory", scene.trajectory.to_str().unwrap(), "--locations", "2", "--voxel", "0.2", "--min-correction", gate, "--also-uncorrected", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}", text(&o));
        let image = exr_io::read(&out.join("views/000000_left.exr"), &[("idepth", false), ("idepth_lq", false)]).unwrap();
        let [Samples::F32(corrected), Samples::F32(lq)] = &image.channels[..] else { panic!("f32 channels") };
        (corrected.clone(), lq.clone())
    };
    // The view files hold the network's correction (0 where the low-quality mesh has no
    // surface), whatever the gate.
    let (corrected, lq) = run("0", &d.join("every-correction"));
    assert!(corrected.iter().zip(&lq).all(|(c, l)| *l > 0.0 || *c == 0.0), "no depth where the low-quality mesh has none");
    assert!(corrected.iter().zip(&lq).filter(|(c, l)| c != l).count() > lq.len() / 4, "the network corrects most pixels");
    let every = d.join("every-correction");
    assert_ne!(std::fs::read(every.join("mesh.ply")).unwrap(), std::fs::read(every.join("mesh_uncorrected.ply")).unwrap());
    // A gate above every correction leaves the low-quality depth everywhere: whatever the
    // consistency check drops falls back to it, so the fused files are the control's,
    // byte for byte (the control is what refine makes of a network that corrects nothing).
    let none = d.join("no-correction");
    run("1e9", &none);
    assert_eq!(std::fs::read(none.join("mesh.ply")).unwrap(), std::fs::read(none.join("mesh_uncorrected.ply")).unwrap());
    assert_eq!(std::fs::read(none.join("points.ply")).unwrap(), std::fs::read(none.join("points_uncorrected.ply")).unwrap());
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn split_picks_the_locations_of_render_s_split() {
    let d = dir("split");
    let scene = synth::write(&SynthConfig { length: 12.0, seed: 4, ..SynthConfig::default() }, &d.join("scene")).unwrap();
    let out = d.join("test-split");
    let o = mvrefine(&["refine", "--mesh", scene.lq.to_str().unwrap(), "--trajectory", scene.trajectory.to_str().unwrap(), "--split", "test", "--locations", "1", "--voxel", "0.2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let index = |name: String| name[..6].parse::<usize>().unwrap();
    let locations: std::collections::BTreeSet<usize> = std::fs::read_dir(out.join("views")).unwrap().map(|e| index(e.unwrap().file_name().to_string_lossy().into_owned())).collect();
    // 12 m at 0.65 m: 18 or 19 locations, the last 10% of them test; the first of those.
    let total = mvrefine::geometry::Trajectory::load(&scene.trajectory, None).unwrap().resample(0.65).unwrap().len();
    let first_test = (0..total).find(|&l| mvrefine::data::dataset::Split::of(l, total) == mvrefine::data::dataset::Split::Test).unwrap();
    assert!(first_test > 0);
    assert_eq!(locations.into_iter().collect::<Vec<_>>(), vec![first_test]);
    std::fs::remove_dir_all(&d).ok();
}
