//! Crashes mid-run: `render`, `train`, `experiment` and `refine` are killed (SIGKILL)
//! at seeded moments and run again; what they leave is never read back as good, and
//! the resumed result equals an uninterrupted run's file for file. Two processes on
//! one output folder: the second is refused with a message while the first runs. Two
//! processes sharing one pipeline-cache folder, and a damaged cache, change nothing.

mod common;

use common::{assert_same_files, checkpoint, files, metrics_rows};
use mvrefine::files::ScratchDir;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mvrefine"));
    c.args(args).env("MVREFINE_CACHE_DIR", Path::new(env!("CARGO_TARGET_TMPDIR")).join("test-cache"));
    c
}

fn run(args: &[&str]) -> Output {
    let o = command(args).output().expect("run mvrefine");
    assert!(o.status.success(), "mvrefine {}: {}", args.join(" "), String::from_utf8_lossy(&o.stderr));
    o
}

fn spawn(args: &[&str]) -> Child {
    command(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("start mvrefine")
}

/// SIGKILLs `child` as soon as `ready()` holds; false if it finished first.
fn kill_when(mut child: Child, ready: impl Fn() -> bool) -> bool {
    let started = Instant::now();
    while !ready() {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        assert!(started.elapsed() < Duration::from_secs(600), "never reached the kill point");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    true
}

/// Starts `args`, SIGKILLs it once `ready()` holds, and runs `args` again to the end;
/// whether the kill came before the first run finished.
fn kill_and_rerun(args: &[String], ready: impl Fn() -> bool) -> bool {
    let killed = kill_when(spawn(&as_strs(args)), ready);
    run(&as_strs(args));
    killed
}

/// Deterministic kill points in `1..=max` (a seeded LCG), sorted.
fn kill_points(seed: u64, count: usize, max: usize) -> Vec<usize> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut points: Vec<usize> = (0..count)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            1 + (s >> 33) as usize % max
        })
        .collect();
    points.sort_unstable();
    points
}

fn count_files(dir: &Path, suffix: &str) -> usize {
    std::fs::read_dir(dir).into_iter().flatten().flatten().filter(|e| e.file_name().to_string_lossy().ends_with(suffix)).count()
}

/// Every EXR under `dir` reads back whole: a killed run leaves no half file under a final name.
fn assert_every_view_reads_back(dir: &Path) {
    for (file, _) in files(dir).iter().filter(|(f, _)| f.extension().is_some_and(|e| e == "exr")) {
        let path = dir.join(file);
        let channels: Vec<(&str, bool)> = if file.to_string_lossy().ends_with(".hq.exr") { vec![("idepth", false), ("id", true)] } else { vec![("idepth", false)] };
        mvrefine::data::exr_io::read(&path, &channels).unwrap_or_else(|e| panic!("a killed run left a damaged file: {e}"));
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A 5 m synthetic street, written once for the tests of this file.
fn street() -> &'static Path {
    static STREET: OnceLock<ScratchDir> = OnceLock::new();
    STREET
        .get_or_init(|| {
            let dir = ScratchDir::new("crash-street").unwrap();
            run(&["synth", "--length", "5", "--seed", "2", "--out", s(dir.path())]);
            dir
        })
        .path()
}

fn rig() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("rigs/default-48x144.toml").to_string_lossy().into_owned()
}

fn render_args(out: &Path) -> Vec<String> {
    let st = street();
    ["render", "--perturbations", "1", "--rig", &rig(), "--lq", s(&st.join("lq.obj")), "--hq", s(&st.join("hq.obj")), "--trajectory", s(&st.join("trajectory.kitti.txt")), "--out", s(out)]
        .iter()
        .map(|a| a.to_string())
        .collect()
}

fn as_strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn render_killed_at_seeded_moments_resumes_to_the_uninterrupted_dataset() {
    let scratch = ScratchDir::new("crash-render").unwrap();
    let whole = scratch.path().join("whole");
    run(&as_strs(&render_args(&whole)));
    let expected = files(&whole);
    let views = count_files(&whole.join("views"), ".exr");
    let mut survived = 0;
    for (k, point) in kill_points(6, 3, views - 1).into_iter().enumerate() {
        let out = scratch.path().join(format!("killed-{k}"));
        let dir = out.join("views");
        let killed = kill_when(spawn(&as_strs(&render_args(&out))), || count_files(&dir, ".exr") >= point);
        assert_every_view_reads_back(&out);
        run(&as_strs(&render_args(&out)));
        assert_same_files(&files(&out), &expected, &format!("render killed after {point} of {views} view files, then resumed"));
        survived += usize::from(killed);
    }
    println!("render: {survived} kill points survived (after {:?} of {views} view files)", kill_points(6, 3, views - 1));
    assert!(survived >= 2, "the renders finished before most kill points");
}

fn train_args(data: &Path, out: &Path) -> Vec<String> {
    ["train", "--data", s(data), "--preset", "tiny", "--aggregation", "attention", "--transform", "fused", "--steps", "6", "--batch", "1x2", "--val-every", "3", "--checkpoint-every", "2", "--seed", "3", "--out", s(out)]
        .iter()
        .map(|a| a.to_string())
        .collect()
}

#[test]
fn train_killed_at_seeded_moments_resumes_bit_for_bit() {
    let scratch = ScratchDir::new("crash-train").unwrap();
    let data = scratch.path().join("data");
    run(&as_strs(&render_args(&data)));
    let whole = scratch.path().join("whole");
    run(&as_strs(&train_args(&data, &whole)));
    let mut survived = 0;
    // Kill points in rows of metrics.csv (the header, then a row a step).
    for (k, point) in kill_points(1, 2, 6).into_iter().enumerate() {
        let out = scratch.path().join(format!("killed-{k}"));
        let killed = kill_when(spawn(&as_strs(&train_args(&data, &out))), || metrics_rows(&out).len() > point);
        run(&["train", "--resume", s(&out)]);
        assert_eq!(metrics_rows(&out), metrics_rows(&whole), "killed after step {point}");
        for file in ["last.safetensors", "best.safetensors"] {
            let (got, want) = (checkpoint(&out.join(file)), checkpoint(&whole.join(file)));
            assert_eq!(got.0, want.0, "{file}: metadata after a kill at step {point}");
            assert!(got.1 == want.1, "{file}: tensors differ after a kill at step {point}");
        }
        survived += usize::from(killed);
    }
    println!("train: {survived} kill points survived (after steps {:?} of 6)", kill_points(1, 2, 6));
    assert!(survived >= 1);
}

fn refine_args(out: &Path) -> Vec<String> {
    let st = street();
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/tiny-street.safetensors");
    ["refine", "--mesh", s(&st.join("lq.obj")), "--trajectory", s(&st.join("trajectory.kitti.txt")), "--weights", s(&weights), "--also-uncorrected", "--out", s(out)]
        .iter()
        .map(|a| a.to_string())
        .collect()
}

#[test]
fn refine_killed_at_seeded_moments_resumes_to_the_uninterrupted_meshes() {
    let scratch = ScratchDir::new("crash-refine").unwrap();
    let whole = scratch.path().join("whole");
    run(&as_strs(&refine_args(&whole)));
    let expected = files(&whole);
    let views = count_files(&whole.join("views"), ".exr");
    let mut survived = 0;
    for (k, point) in kill_points(3, 2, views).into_iter().enumerate() {
        let out = scratch.path().join(format!("killed-{k}"));
        let dir = out.join("views");
        let killed = kill_and_rerun(&refine_args(&out), || count_files(&dir, ".exr") >= point);
        assert_same_files(&files(&out), &expected, &format!("refine killed after {point} of {views} view files, then resumed"));
        survived += usize::from(killed);
    }
    println!("refine: {survived} kill points survived (after {:?} of {views} view files)", kill_points(3, 2, views));
    assert!(survived >= 1);
}

#[test]
fn experiment_killed_while_rendering_and_while_training_resumes_to_the_same_table() {
    let scratch = ScratchDir::new("crash-experiment").unwrap();
    let config = scratch.path().join("tiny.toml");
    std::fs::write(&config, common::tiny_experiment_config(&rig())).unwrap();
    let args = |out: &Path| vec!["experiment".to_string(), "--config".into(), s(&config).into(), "--out".into(), s(out).into()];
    let whole = scratch.path().join("whole");
    run(&as_strs(&args(&whole)));
    // The table names the run's dataset folder, the one thing that differs.
    let table = |out: &Path| std::fs::read_to_string(out.join("table.csv")).unwrap().replace(s(out), "OUT");
    let expected = table(&whole);
    let moments: [(&str, Box<dyn Fn(&Path) -> bool>); 2] = [
        ("while rendering", Box::new(|out: &Path| count_files(&out.join("data/views/views"), ".exr") >= 3)),
        ("while training", Box::new(|out: &Path| metrics_rows(&out.join("runs/baseline")).len() > 2)),
    ];
    let mut survived = 0;
    for (k, (when, ready)) in moments.iter().enumerate() {
        let out = scratch.path().join(format!("killed-{k}"));
        let killed = kill_and_rerun(&args(&out), || ready(&out));
        assert_eq!(table(&out), expected, "killed {when}");
        survived += usize::from(killed);
    }
    println!("experiment: {survived} kill points survived");
    assert!(survived >= 1);
}

#[test]
fn a_second_process_on_the_same_output_folder_is_refused_while_the_first_runs() {
    let scratch = ScratchDir::new("crash-lock").unwrap();
    let out = scratch.path().join("refined");
    let first = spawn(&as_strs(&refine_args(&out)));
    let started = Instant::now();
    while count_files(&out.join("views"), ".exr") == 0 {
        assert!(started.elapsed() < Duration::from_secs(600));
        std::thread::sleep(Duration::from_millis(10));
    }
    let second = command(&as_strs(&refine_args(&out))).output().unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    let mut first = first;
    let first_still_running = first.try_wait().unwrap().is_none();
    let _ = first.kill();
    let _ = first.wait();
    if first_still_running {
        assert_eq!(second.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains("another mvrefine process is writing into this folder"), "{stderr}");
    }
    // Either way, once the first is gone the folder is free and the run completes.
    run(&as_strs(&refine_args(&out)));
    assert!(out.join("mesh.ply").is_file());
}

#[test]
fn processes_sharing_a_cache_folder_and_a_damaged_cache_change_nothing() {
    let scratch = ScratchDir::new("crash-cache").unwrap();
    let cache = scratch.path().join("cache");
    let mesh = street().join("hq.obj");
    let pose = scratch.path().join("pose.txt");
    std::fs::write(&pose, "1 0 0 0\n0 0 1 2\n0 -1 0 1.7\n0 0 0 1\n").unwrap();
    let view = |name: &str| {
        let out = scratch.path().join(name);
        let mut c = Command::new(env!("CARGO_BIN_EXE_mvrefine"));
        c.args(["render-view", "--mesh", s(&mesh), "--intrinsics", "72,72,71.5,23.5", "--size", "144x48", "--pose", s(&pose), "--out", s(&out)])
            .env("MVREFINE_CACHE_DIR", &cache)
            .env("MVREFINE_SPECIALIZE", "1");
        (c, out)
    };
    let (mut a, a_out) = view("a.exr");
    let (mut b, b_out) = view("b.exr");
    let (a, b) = (a.stdout(Stdio::null()).spawn().unwrap(), b.stdout(Stdio::null()).spawn().unwrap());
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(a.status.success() && b.status.success());
    assert!(std::fs::read(&a_out).unwrap() == std::fs::read(&b_out).unwrap(), "two processes sharing a cache rendered different views");
    // Every cache file cut to half its length: ignored, never trusted.
    let cached: Vec<PathBuf> = files(&cache).into_keys().map(|f| cache.join(f)).collect();
    assert!(!cached.is_empty(), "the runs cached nothing in {}", cache.display());
    for f in &cached {
        let bytes = std::fs::read(f).unwrap();
        std::fs::write(f, &bytes[..bytes.len() / 2]).unwrap();
    }
    let (mut c, c_out) = view("c.exr");
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::read(&c_out).unwrap() == std::fs::read(&a_out).unwrap(), "a damaged cache changed the view");
    println!("{} cache files shared by two processes, then damaged", cached.len());
}
