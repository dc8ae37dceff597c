//! `mvrefine degrade` end to end on a small synthetic street: a PLY written atomically,
//! the same bytes for the same seed, other bytes for another, fewer triangles than the
//! input; bad arguments refused with exit 1, a message naming the option, field or
//! file, and nothing written. Also the `--dead-zone` option of forward, eval and refine
//! refused out of range (its effect: tests/eval.rs, tests/embed.rs).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn mvrefine(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).env("XDG_RUNTIME_DIR", "/tmp").output().expect("run mvrefine")
}

fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    stdout
}

/// Exit code 1 and a stderr holding every one of `words`, no panic.
fn refused(out: &Output, words: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for w in words {
        assert!(stderr.contains(w), "{w:?} missing from: {stderr}");
    }
}

fn scratch() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("degrade-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn degrade_is_deterministic_and_refuses_bad_arguments() {
    let dir = scratch();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let scene = dir.join("scene");
    ok(&mvrefine(&["synth", "--out", &s(&scene), "--length", "8", "--seed", "4"]));
    let (hq, trajectory) = (s(&scene.join("hq.obj")), s(&scene.join("trajectory.kitti.txt")));
    let degrade = |out: &Path, extra: &[&str]| {
        let mut args = vec!["degrade", "--mesh", hq.as_str(), "--trajectory", trajectory.as_str()];
        let out = s(out);
        args.extend(["--out", out.as_str()]);
        args.extend(extra);
        mvrefine(&args)
    };
    let (a, b, c) = (dir.join("a.ply"), dir.join("b.ply"), dir.join("c.ply"));
    let said = ok(&degrade(&a, &["--seed", "7"]));
    assert!(said.contains("after decimation") && said.contains("a.ply"), "{said}");
    ok(&degrade(&b, &["--seed", "7"]));
    ok(&degrade(&c, &["--seed", "8"]));
    let bytes = |p: &Path| std::fs::read(p).unwrap();
    assert_eq!(bytes(&a), bytes(&b), "the same seed gives the same mesh");
    assert_ne!(bytes(&a), bytes(&c), "another seed gives another mesh");
    let (lq, full) = (mvrefine::Mesh::load(&a).unwrap(), mvrefine::Mesh::load(&scene.join("hq.obj")).unwrap());
    assert!(lq.triangles.len() < full.triangles.len() / 2, "{} of {} triangles", lq.triangles.len(), full.triangles.len());
    // OBJ too, by the extension.
    ok(&degrade(&dir.join("d.obj"), &[]));
    assert!(!mvrefine::Mesh::load(&dir.join("d.obj")).unwrap().triangles.is_empty());

    let bad = dir.join("bad.ply");
    refused(&degrade(&bad, &["--keep-fraction", "0"]), &["`keep_fraction`", "expected a number in (0, 1]", "got 0"]);
    refused(&degrade(&bad, &["--noise-per-metre=-1"]), &["`noise_per_metre`"]);
    refused(&degrade(&bad, &["--max-range", "0.01"]), &["hq.obj", "max_range", "does not see the mesh"]);
    refused(&degrade(&dir.join("bad.stl"), &[]), &["bad.stl", "expected a file name ending in .ply or .obj"]);
    refused(&degrade(&dir.join("no-folder/bad.ply"), &[]), &["no-folder", "does not exist"]);
    let config = dir.join("recipe.toml");
    std::fs::write(&config, "keep_fraction = 0.5\nnoise = 0.1\n").unwrap();
    refused(&degrade(&bad, &["--config", &s(&config)]), &["recipe.toml", "unknown field `noise`"]);
    let out = mvrefine(&["degrade", "--mesh", &hq, "--trajectory", &s(&dir.join("missing.txt")), "--out", &s(&bad)]);
    refused(&out, &["missing.txt"]);
    let empty = dir.join("empty.kitti.txt");
    std::fs::write(&empty, "").unwrap();
    refused(&mvrefine(&["degrade", "--mesh", &hq, "--trajectory", &s(&empty), "--out", &s(&bad)]), &["empty.kitti.txt"]);
    // Nothing written by a refused run, no temporary left.
    let left: Vec<String> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with("bad") || n.contains(".tmp")).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn dead_zone_options_out_of_range_are_refused() {
    let dir = scratch().join("zone");
    std::fs::create_dir_all(&dir).unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let expected = "dead zone: expected a fraction of the inverse depth in [0, 1)";
    let missing = s(&dir.join("missing"));
    refused(&mvrefine(&["forward", "--weights", &missing, "--input", &missing, "--out", &s(&dir.join("o.safetensors")), "--dead-zone", "1.5"]), &["--dead-zone 1.5", expected]);
    refused(&mvrefine(&["eval", "--data", &missing, "--weights", &missing, "--dead-zone", "0,abc"]), &["--dead-zone", "expected 2 numbers"]);
    let scene = dir.join("scene");
    ok(&mvrefine(&["synth", "--out", &s(&scene), "--length", "5"]));
    let args = ["refine", "--mesh", &s(&scene.join("lq.obj")), "--trajectory", &s(&scene.join("trajectory.kitti.txt")), "--dead-zone=-0.5", "--out", &s(&dir.join("run"))];
    refused(&mvrefine(&args), &["dead-zone", expected]);
    assert!(!dir.join("run").exists(), "a refused run creates nothing");
}
