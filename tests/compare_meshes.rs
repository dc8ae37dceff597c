//! `mvrefine compare-meshes`: a mesh against itself is 0 m and F-score 1; a plane against
//! a copy shifted 1 cm along its normal is 1 cm up to rounding (distances are to the
//! surface, not to its samples), precision and recall 0 below the shift and 1 above it,
//! and so is a tilted plane of two triangles at 100 samples, where nearest-sample
//! distances would read several times the shift; the outputs (markdown, CSV,
//! distance-coloured PLY with distinct names); every bad input an error naming it, exit
//! code 1, no panic, nothing written. No Vulkan device is used, except by `--seen-from`.

use mvrefine::data::preview::turbo;
use mvrefine::eval::compare_meshes;
use mvrefine::render::Mesh;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-compare-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mvrefine(args: &[&str]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_mvrefine")).arg("compare-meshes").args(args).output().expect("run mvrefine");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    o
}

fn ok(args: &[&str]) -> String {
    let o = mvrefine(args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

/// The unit square at height `z` in `k`×`k` quads (normal +z).
fn square(k: u32, z: f32) -> Mesh {
    let mut m = Mesh::default();
    for j in 0..=k {
        for i in 0..=k {
            m.positions.push([i as f32 / k as f32, j as f32 / k as f32, z]);
            m.colors.push([0.5; 3]);
        }
    }
    let at = |i: u32, j: u32| j * (k + 1) + i;
    for j in 0..k {
        for i in 0..k {
            m.triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            m.triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    m
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// compare.csv as one map from column to value per row.
fn read_csv(path: &Path) -> Vec<HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines.map(|l| header.iter().cloned().zip(l.split(',').map(String::from)).collect()).collect()
}

fn num(row: &HashMap<String, String>, column: &str) -> f64 {
    row[column].parse().unwrap_or_else(|_| panic!("{column}: {:?}", row[column]))
}

#[test]
fn a_mesh_against_itself_is_zero() {
    let d = scratch("self");
    let (hq, copy_dir) = (d.join("hq.ply"), d.join("copy"));
    std::fs::create_dir_all(&copy_dir).unwrap();
    square(6, 0.0).write_ply(&hq).unwrap();
    // The same surface as OBJ, under the same stem in another folder.
    let copy = copy_dir.join("hq.obj");
    square(6, 0.0).write_obj(&copy).unwrap();
    let out = d.join("out");
    let stdout = ok(&["--reference", s(&hq), "--mesh", s(&hq), "--mesh", s(&copy), "--samples", "20000", "--seed", "5", "--out", s(&out)]);
    assert!(stdout.contains("| mesh | accuracy | completeness | chamfer |"), "{stdout}");
    let rows = read_csv(&out.join("compare.csv"));
    assert_eq!(rows.len(), 2);
    for row in &rows {
        for c in ["accuracy", "completeness", "chamfer", "accuracy_median", "completeness_median"] {
            assert_eq!(num(row, c), 0.0, "{c} of {row:?}");
        }
        for c in ["precision", "recall", "fscore"] {
            assert_eq!(num(row, c), 1.0, "{c} of {row:?}");
        }
        assert_eq!(num(row, "samples"), 20000.0);
    }
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    assert!(md.contains("Turbo") && md.contains("hq-2_distance.ply"), "{md}");
    // Each mesh as it was read (tobj numbers the OBJ's vertices its own way), coloured.
    for (stem, source) in [("hq", &hq), ("hq-2", &copy)] {
        let (m, want) = (Mesh::load(&out.join(format!("{stem}_distance.ply"))).unwrap(), Mesh::load(source).unwrap());
        assert_eq!((m.positions, m.triangles), (want.positions, want.triangles));
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_shift_of_one_centimetre() {
    let d = scratch("shift");
    let (hq, lq) = (d.join("hq.ply"), d.join("lq.ply"));
    square(4, 0.0).write_ply(&hq).unwrap();
    square(4, 0.01).write_ply(&lq).unwrap();
    let samples = 100_000usize;
    // The square's triangles are exact in f32 and every point's foot lies inside them:
    // the distances are the shift up to f64 rounding.
    let h = f64::from(0.01f32);
    for (tau, close) in [("0.02", 1.0), ("0.005", 0.0)] {
        let out = d.join(format!("out-{tau}"));
        ok(&["--reference", s(&hq), "--mesh", s(&lq), "--samples", &samples.to_string(), "--tau", tau, "--out", s(&out)]);
        let row = &read_csv(&out.join("compare.csv"))[0];
        for c in ["accuracy", "completeness", "chamfer", "accuracy_median", "completeness_median"] {
            let v = num(row, c);
            assert!((v - h).abs() < 1e-12, "{c} = {v}, expected {h}");
        }
        for c in ["precision", "recall", "fscore"] {
            assert_eq!(num(row, c), close, "{c} at τ = {tau}");
        }
        let coloured = Mesh::load(&out.join("lq_distance.ply")).unwrap();
        if close == 0.0 {
            // Every vertex is farther than τ: the top of the colour map, clamped.
            let top = turbo(1.0).map(|c| c as f32 / 255.0);
            assert!(coloured.colors.iter().all(|&c| c == top), "{:?}", &coloured.colors[..3]);
        } else {
            // About τ/2: the middle of Turbo, greener than either end.
            assert!(coloured.colors.iter().all(|c| c[1] > c[0].max(c[2]) * 0.5), "{:?}", &coloured.colors[..3]);
        }
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_coarse_tilted_plane_at_a_few_samples() {
    // Two triangles: a 1 m square tilted 30° about x, and a copy 1 cm along its normal cut
    // along the other diagonal (the same triangles would get the same samples, each right
    // above its twin).
    let (sin, cos) = 30f64.to_radians().sin_cos();
    let plane = |offset: f64, triangles: Vec<[u32; 3]>| Mesh {
        positions: [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]].iter().map(|&[x, y]: &[f64; 2]| [x, y * cos - offset * sin, y * sin + offset * cos].map(|v| v as f32)).collect(),
        colors: vec![[0.5; 3]; 4],
        triangles,
    };
    let d = scratch("coarse");
    let (hq, lq, out) = (d.join("hq.ply"), d.join("lq.ply"), d.join("out"));
    plane(0.0, vec![[0, 1, 2], [0, 2, 3]]).write_ply(&hq).unwrap();
    plane(0.01, vec![[0, 1, 3], [1, 2, 3]]).write_ply(&lq).unwrap();
    let samples = 100;
    ok(&["--reference", s(&hq), "--mesh", s(&lq), "--samples", &samples.to_string(), "--tau", "0.02", "--out", s(&out)]);
    let row = &read_csv(&out.join("compare.csv"))[0];
    // The vertices are rounded to f32 (6e-8 m at 1 m), so the planes are parallel and 1 cm
    // apart to about 1e-7 m.
    for c in ["accuracy", "completeness", "chamfer", "accuracy_median", "completeness_median"] {
        let v = num(row, c);
        assert!((v - 0.01).abs() < 3e-7, "{c} = {v}, expected 0.01");
    }
    assert_eq!(num(row, "fscore"), 1.0);
    // Nearest-sample distances on the same 100 + 100 points: about √(h² + s²), s ≈ 5 cm.
    let [a, r] = [&lq, &hq].map(|m| compare_meshes::sample_surface(&Mesh::load(m).unwrap(), samples, 0).unwrap());
    let dist = |p: &[f64; 3], q: &[f64; 3]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
    let by_sample = a.iter().map(|p| r.iter().map(|q| dist(p, q)).fold(f64::INFINITY, f64::min)).sum::<f64>() / samples as f64;
    assert!(by_sample > 0.03, "nearest-sample accuracy {by_sample}");
    std::fs::remove_dir_all(&d).ok();
}

/// An error: exit code 1, `error:` and every one of `needles` on stderr.
fn fails(args: &[&str], needles: &[&str]) {
    let o = mvrefine(args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(stderr.contains("error:"), "{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: expected {n:?} in {stderr}");
    }
}

#[test]
fn bad_inputs_are_errors_that_write_nothing() {
    let d = scratch("bad");
    let (hq, lq) = (d.join("hq.ply"), d.join("lq.ply"));
    square(2, 0.0).write_ply(&hq).unwrap();
    square(2, 0.01).write_ply(&lq).unwrap();
    let garbage = d.join("garbage.ply");
    std::fs::write(&garbage, b"ply\nformat nonsense\n").unwrap();
    let flat = d.join("flat.ply");
    Mesh { positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], colors: vec![[0.5; 3]; 3], triangles: vec![[0, 1, 2]] }.write_ply(&flat).unwrap();
    let missing = d.join("missing.obj");
    let out = d.join("out");
    let base = |reference: &Path, mesh: &Path| vec!["--reference".to_string(), s(reference).into(), "--mesh".into(), s(&lq).into(), "--mesh".into(), s(mesh).into(), "--out".into(), s(&out).into()];
    let run = |args: Vec<String>, needles: &[&str]| fails(&args.iter().map(String::as_str).collect::<Vec<_>>(), needles);

    let small = |mut a: Vec<String>| {
        a.extend(["--samples".into(), "1000".into()]);
        a
    };
    run(small(base(&missing, &lq)), &["missing.obj"]);
    run(small(base(&hq, &missing)), &["missing.obj"]);
    run(small(base(&hq, &garbage)), &["garbage.ply", "header"]);
    run(small(base(&hq, &flat)), &["flat.ply", "no usable triangles"]);
    run(small(base(&flat, &lq)), &["flat.ply", "no usable triangles"]);
    for tau in ["0", "-1", "nan", "inf"] {
        let mut a = small(base(&hq, &lq));
        a.push(format!("--tau={tau}"));
        run(a, &["--tau", "greater than 0"]);
    }
    for n in ["0", "10000001"] {
        let mut a = base(&hq, &lq);
        a.extend(["--samples".into(), n.into()]);
        run(a, &["--samples", "10000000"]);
    }
    assert!(!out.exists(), "nothing is written on an error");

    // --out naming a file: an error, the file untouched.
    let file = d.join("a-file");
    std::fs::write(&file, b"keep").unwrap();
    fails(&["--reference", s(&hq), "--mesh", s(&lq), "--samples", "1000", "--out", s(&file)], &["a-file", "not a folder"]);
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
    let entries = std::fs::read_dir(&d).unwrap().count();
    assert_eq!(entries, 5, "no stray files beside the inputs");
    std::fs::remove_dir_all(&d).ok();
}

/// `--seen-from` (the one test here that uses the Vulkan device): on a short synthetic
/// street, only the reference's samples that the trajectory's test split sees count,
/// and only the mesh's samples inside its views; the street against itself is still 0.
#[test]
fn seen_from_counts_what_the_trajectory_sees() {
    let d = scratch("seen");
    let scene = mvrefine::data::synth::write(&mvrefine::data::synth::SynthConfig { length: 10.0, seed: 2, ..Default::default() }, &d.join("scene")).unwrap();
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    let out = d.join("out");
    let stdout = ok(&["--reference", s(&scene.hq), "--mesh", s(&scene.hq), "--mesh", s(&scene.lq), "--samples", "20000", "--seen-from", s(&scene.trajectory), "--rig", rig, "--split", "test", "--max-depth", "6", "--out", s(&out)]);
    assert!(stdout.contains("Only what the 8 views of") && stdout.contains("within 6 m"), "{stdout}");
    let rows = read_csv(&out.join("compare.csv"));
    let (own, lq) = (&rows[0], &rows[1]);
    for c in ["accuracy", "completeness", "chamfer"] {
        assert_eq!(num(own, c), 0.0, "{c} of {own:?}");
    }
    // The test split's 2 locations see a part of the street: fewer than all samples count,
    // the same reference samples for every mesh.
    let (counted, reference_counted) = (num(own, "samples_counted"), num(own, "reference_samples_counted"));
    assert!(reference_counted > 100.0 && reference_counted < counted && counted < 20000.0, "{own:?}");
    assert_eq!(num(lq, "reference_samples_counted"), reference_counted);
    assert!(num(lq, "accuracy") > 0.0 && num(lq, "samples_counted") < 20000.0, "{lq:?}");
    // A split with no location is an error, and nothing is written.
    let o = mvrefine(&["--reference", s(&scene.hq), "--mesh", s(&scene.lq), "--seen-from", s(&scene.trajectory), "--split", "nowhere", "--out", s(&d.join("none"))]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown split"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!d.join("none").exists());
    std::fs::remove_dir_all(&d).ok();
}
