//! The bad-input corpus (tests/bad_inputs/: cases.toml lists every case, README.md
//! says how): each damaged or hostile file goes through the command that reads it,
//! which must fail with exit code 1 and a message naming the file and what was wrong,
//! without a panic or a hang, leaving its output folder exactly as it was and the
//! input file unchanged. A case whose error is "OK" is a valid oddity that must work,
//! printing each of its `warnings` on one `warning:` line and no other about its file.
//! `MVREFINE_CORPUS_SHOW=1` prints every message (with `--nocapture`).

use mvrefine::files::ScratchDir;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    #[serde(default)]
    file: Option<String>,
    command: Vec<String>,
    error: String,
    #[serde(default)]
    setup: Option<String>,
    /// The file the error must name, where not the case's own.
    #[serde(default)]
    names: Option<String>,
    /// With error "OK": fragments of the warnings the command must print, each on
    /// exactly one `warning:` line (naming the case's file where it has one).
    #[serde(default)]
    warnings: Vec<String>,
    #[serde(default)]
    #[allow(dead_code)]
    note: Option<String>,
}

#[derive(Deserialize)]
struct Manifest {
    case: Vec<Case>,
}

/// A command that has not finished by then hangs.
const TIMEOUT: Duration = Duration::from_secs(180);
/// An error message longer than this repeats its input.
const MAX_MESSAGE: usize = 2000;

fn corpus() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad_inputs")
}

fn manifest() -> Vec<Case> {
    let path = corpus().join("cases.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    toml::from_str::<Manifest>(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display())).case
}

/// Every file under `dir`, relative to it, with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                files.insert(path.strip_prefix(dir).unwrap().join(""), Vec::new());
                stack.push(path);
            } else {
                files.insert(path.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&path).unwrap_or_default());
            }
        }
    }
    files
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Runs `binary args` with `env`; (exit code, stderr), or an error if it hung.
fn run(binary: &str, args: &[String], env: &[(String, String)]) -> Result<(Option<i32>, String), String> {
    let path = match binary {
        "mvrefine" => env!("CARGO_BIN_EXE_mvrefine"),
        "kernel-test" => env!("CARGO_BIN_EXE_kernel-test"),
        other => return Err(format!("unknown binary {other}")),
    };
    let cache = Path::new(env!("CARGO_TARGET_TMPDIR")).join("test-cache");
    let mut child = Command::new(path)
        .args(args)
        .envs(env.iter().cloned())
        .env("MVREFINE_CACHE_DIR", cache)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start {binary}: {e}"))?;
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut stderr, &mut text);
        text
    });
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().map_err(|e| e.to_string())? {
            break status;
        }
        if started.elapsed() > TIMEOUT {
            let _ = child.kill();
            return Err(format!("still running after {TIMEOUT:?}: it hangs"));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Ok((status.code(), reader.join().unwrap_or_default()))
}

/// A valid rendered dataset (a 5 m synthetic street, 2 locations of the tiny preset's
/// rig), that the dataset cases damage one file of; checked to evaluate cleanly.
fn good_dataset(scratch: &Path) -> PathBuf {
    let (street, data) = (scratch.join("street"), scratch.join("data"));
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let rig = s(&Path::new(env!("CARGO_MANIFEST_DIR")).join("rigs/default-48x144.toml"));
    let steps: [Vec<String>; 3] = [
        ["synth", "--length", "5", "--seed", "1", "--out"].iter().map(|a| a.to_string()).chain([s(&street)]).collect(),
        ["render", "--perturbations", "0", "--locations", "2", "--rig", &rig, "--lq", &s(&street.join("lq.obj")), "--hq", &s(&street.join("hq.obj"))]
            .iter()
            .map(|a| a.to_string())
            .chain(["--trajectory".into(), s(&street.join("trajectory.kitti.txt")), "--out".into(), s(&data)])
            .collect(),
        ["eval", "--split", "all", "--data", &s(&data), "--weights", &s(&weights())].iter().map(|a| a.to_string()).collect(),
    ];
    for args in steps {
        let (code, stderr) = run("mvrefine", &args, &[]).unwrap();
        assert_eq!(code, Some(0), "mvrefine {}: {stderr}", args.join(" "));
    }
    data
}

fn weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/tiny-street.safetensors")
}

/// Runs one case in its own scratch folder; what went wrong, if anything.
fn check(case: &Case, dataset: &Path) -> Result<(), String> {
    let scratch = ScratchDir::new("bad-input").map_err(|e| e.to_string())?;
    let out = scratch.path().to_path_buf();
    std::fs::write(out.join("existing.exr"), b"an existing file: it must survive\n").unwrap();
    let file = case.file.as_ref().map(|f| corpus().join(f));
    let mut env = Vec::new();
    // The file a setup puts the case's file at, whose name the error must give.
    let mut named = file.as_ref().and_then(|f| f.file_name()).map(|n| n.to_string_lossy().into_owned());
    if let Some(setup) = &case.setup {
        let (kind, arg) = setup.split_once(':').unwrap_or((setup, ""));
        let source = || file.clone().expect("a setup needs a file");
        match kind {
            "index" | "run" => {
                let folder = out.join(if kind == "index" { "data" } else { "run" });
                std::fs::create_dir_all(&folder).unwrap();
                std::fs::copy(source(), folder.join(arg)).unwrap();
                named = Some(arg.to_string());
            }
            "dataset" => {
                copy_dir(dataset, &out.join("data"));
                let index: serde_json::Value = serde_json::from_slice(&std::fs::read(dataset.join("index.json")).unwrap()).unwrap();
                let first = index["views"][0]["lq_file"].as_str().unwrap().to_string();
                std::fs::copy(source(), out.join("data").join(&first)).unwrap();
                named = Path::new(&first).file_name().map(|n| n.to_string_lossy().into_owned());
            }
            "golden" => {
                // A valid golden case (tests/golden/elu_7x13) with the case's file as `arg`.
                let folder = out.join("golden").join("case");
                copy_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/elu_7x13"), &folder);
                std::fs::copy(source(), folder.join(arg)).unwrap();
                named = Some(arg.to_string());
            }
            "env" => {
                let (k, v) = arg.split_once('=').expect("env:KEY=VALUE");
                env.push((k.to_string(), v.to_string()));
            }
            other => return Err(format!("unknown setup {other:?}")),
        }
    }
    if let Some(n) = &case.names {
        named = Some(n.clone());
    }
    let before = snapshot(&out);
    let corpus_before = snapshot(&corpus());
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let args: Vec<String> = case.command[1..]
        .iter()
        .map(|a| {
            let mut a = a.replace("{out}", &s(&out)).replace("{good}", &s(&corpus().join("good"))).replace("{here}", &s(&corpus())).replace("{weights}", &s(&weights()));
            if let Some(f) = &file {
                let parent = s(f.parent().unwrap());
                a = a.replace("{file_dir}", &parent).replace("{file}", &s(f)).replace("{dir}", &parent);
            }
            a
        })
        .collect();
    let (code, stderr) = run(&case.command[0], &args, &env)?;
    if std::env::var_os("MVREFINE_CORPUS_SHOW").is_some() {
        println!("--- {}\n{}", case.name, stderr.trim_end());
    }
    let said = || format!("exit {code:?}, stderr:\n{}", stderr.chars().take(3000).collect::<String>());
    if stderr.contains("panicked") || code.is_none() || code == Some(101) {
        return Err(format!("crashed: {}", said()));
    }
    if snapshot(&corpus()) != corpus_before {
        return Err("the corpus changed: a command wrote into its input's folder".into());
    }
    if case.error == "OK" {
        if code != Some(0) {
            return Err(format!("a valid input failed: {}", said()));
        }
        return check_warnings(case, named.as_deref(), &stderr).map_err(|e| format!("{e}: {}", said()));
    }
    if !case.warnings.is_empty() {
        return Err("`warnings` belong to a case whose error is \"OK\"".into());
    }
    if code != Some(1) {
        return Err(format!("expected exit code 1: {}", said()));
    }
    if !stderr.contains(&case.error) {
        return Err(format!("the error does not say {:?}: {}", case.error, said()));
    }
    if let Some(name) = named.filter(|n| !n.starts_with('.')) {
        let shown = if case.name.starts_with("golden/") { case.name.split('/').nth(1).unwrap().to_string() } else { name };
        if !stderr.contains(&shown) {
            return Err(format!("the error does not name {shown:?}: {}", said()));
        }
    }
    if stderr.len() > MAX_MESSAGE {
        return Err(format!("a {}-byte message: it repeats its input", stderr.len()));
    }
    let after = snapshot(&out);
    if after != before {
        let changed: Vec<String> = after.keys().chain(before.keys()).filter(|k| after.get(*k) != before.get(*k)).map(|k| k.display().to_string()).collect();
        return Err(format!("the failed command left its output folder changed ({}): {}", changed.join(", "), said()));
    }
    Ok(())
}

/// A valid input's warnings: each of the case's on exactly one `warning:` line, which
/// names `named` (the case's file) where given; without any, no warning names `named`.
fn check_warnings(case: &Case, named: Option<&str>, stderr: &str) -> Result<(), String> {
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("warning: ")).collect();
    for want in &case.warnings {
        let hits: Vec<&&str> = lines.iter().filter(|l| l.contains(want.as_str())).collect();
        if hits.len() != 1 {
            return Err(format!("expected one warning line saying {want:?}, got {}", hits.len()));
        }
        if let Some(name) = named.filter(|n| !hits[0].contains(n)) {
            return Err(format!("the warning {:?} does not name {name:?}", hits[0]));
        }
    }
    if let Some(name) = named.filter(|_| case.warnings.is_empty()) {
        if let Some(line) = lines.iter().find(|l| l.contains(name)) {
            return Err(format!("a valid input without warnings warned: {line:?}"));
        }
    }
    Ok(())
}

#[test]
fn every_bad_input_gives_a_clear_error_and_leaves_everything_as_it_was() {
    let cases = manifest();
    let scratch = ScratchDir::new("bad-input-dataset").unwrap();
    let dataset = good_dataset(scratch.path());
    let next = AtomicUsize::new(0);
    let failures = std::sync::Mutex::new(Vec::new());
    let started = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(case) = cases.get(i) else { break };
                if let Err(e) = check(case, &dataset) {
                    failures.lock().unwrap().push(format!("{}: {} {}\n  {e}", case.name, case.command[0], case.command[1]));
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    let with_file = cases.iter().filter(|c| c.file.is_some()).count();
    println!("{} cases ({with_file} files, {} command-line values) in {:.1} s; {} failed", cases.len(), cases.len() - with_file, started.elapsed().as_secs_f64(), failures.len());
    assert!(failures.is_empty(), "{} of {} cases failed:\n{}", failures.len(), cases.len(), failures.join("\n"));
}

#[test]
fn the_corpus_has_forty_files_across_every_format_and_each_is_a_case() {
    let cases = manifest();
    let listed: std::collections::BTreeSet<PathBuf> = cases.iter().filter_map(|c| c.file.as_ref()).map(PathBuf::from).collect();
    // A golden case is a folder: its case.json is listed, its arrays go with it.
    let folders: std::collections::BTreeSet<PathBuf> = listed.iter().filter(|f| f.starts_with("golden")).map(|f| f.parent().unwrap().to_path_buf()).collect();
    let mut unlisted = Vec::new();
    for (file, _) in snapshot(&corpus()) {
        let top = file.components().next().unwrap().as_os_str().to_string_lossy().into_owned();
        let is_dir = file.to_string_lossy().ends_with('/');
        let readme = file.file_name().is_some_and(|n| n == "README.md");
        if is_dir || readme || file.parent() == Some(Path::new("")) || top == "good" {
            continue;
        }
        if !listed.contains(&file) && !file.parent().is_some_and(|p| folders.contains(p)) {
            unlisted.push(file.display().to_string());
        }
    }
    assert!(unlisted.is_empty(), "corpus files no case reads (add them to generate.py): {unlisted:?}");
    let formats: std::collections::BTreeSet<&str> = listed.iter().filter_map(|f| f.iter().next()?.to_str()).collect();
    for format in ["obj", "ply", "exr", "safetensors", "trajectory", "rig", "index", "config", "golden", "pose"] {
        assert!(formats.contains(format), "no {format} case");
    }
    assert!(listed.len() >= 40, "{} files", listed.len());
}

/// A file from elsewhere cannot make mvrefine run anything: the engine starts no process
/// and loads no library at all, so a name in a file (obj/mtllib_shell_command.obj's
/// material library `$(touch …)`) is only ever a path to read.
#[test]
fn the_engine_starts_no_process_and_loads_no_library() {
    let mut found = Vec::new();
    let mut stack = vec![Path::new(env!("CARGO_MANIFEST_DIR")).join("src")];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            for (n, line) in text.lines().enumerate() {
                if ["process::Command", "Command::new", "libloading", "dlopen"].iter().any(|w| line.contains(w)) {
                    found.push(format!("{}:{}: {}", path.display(), n + 1, line.trim()));
                }
            }
        }
    }
    assert!(found.is_empty(), "the engine must start no process and load no library (docs/reliability.md, \"Untrusted files\"):\n{}", found.join("\n"));
}
