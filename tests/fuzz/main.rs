//! Property-based fuzzing of every parser (docs/reliability.md): for each file format a
//! user can hand the engine, mutations of valid seed files and structured near-valid
//! files go through the parser, which must return (no panic, no allocation abort, no
//! hang) and, on `Ok`, give a result that keeps the format's promises.
//!
//! `MVREFINE_FUZZ_CASES=N` sets the cases per target (default: a few seconds in all),
//! `MVREFINE_FUZZ_SEED=S` the seed (default fixed, so runs repeat). A failure is shrunk
//! by proptest and its input written to `$CARGO_TARGET_TMPDIR/fuzz-failures/`; every
//! such input becomes a file of `tests/bad_inputs/fuzz/` (see its README.md), which
//! [`corpus_files_give_their_errors`] re-parses.

mod binary;
mod corpus;
mod mesh;
mod mutate;
mod text;

use proptest::strategy::{BoxedStrategy, Strategy};
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Cases per target unless `MVREFINE_FUZZ_CASES` says otherwise.
const DEFAULT_CASES: u32 = 1000;
/// A case slower than this fails as a hang (debug build, inputs of at most ~100 KiB).
const CASE_LIMIT: Duration = Duration::from_secs(5);
/// A case running this long is stuck: the watchdog prints it and aborts the process.
const WATCHDOG_LIMIT: Duration = Duration::from_secs(60);
/// Longest error message accepted (besides the file's path): messages quote at most a
/// few short pieces of the input, never a whole line of it.
const MESSAGE_LIMIT: usize = 1000;

fn cases() -> u32 {
    std::env::var("MVREFINE_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(DEFAULT_CASES)
}

fn seed() -> u64 {
    std::env::var("MVREFINE_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(23)
}

/// What a parser made of an input: `Ok` with whether its result keeps the format's
/// invariants, or the parser's error message.
pub enum Outcome {
    Parsed(Result<(), String>),
    Refused(String),
}

/// The [`Outcome`] of a parser's result.
pub fn outcome<T: Invariants, E: std::fmt::Display>(r: Result<T, E>) -> Outcome {
    match r {
        Ok(v) => Outcome::Parsed(v.check()),
        Err(e) => Outcome::Refused(e.to_string()),
    }
}

/// What a parsed value promises; checked on every `Ok`.
pub trait Invariants {
    fn check(&self) -> Result<(), String>;
}

thread_local! {
    /// Set while a case runs, so the panic hook stays quiet about panics it catches.
    static IN_CASE: Cell<bool> = const { Cell::new(false) };
}

/// The cases now running, for the watchdog: (target, start, input).
static RUNNING: Mutex<Vec<(String, Instant, Vec<u8>)>> = Mutex::new(Vec::new());

fn install_hooks() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CASE.with(Cell::get) {
                default(info);
            }
        }));
        std::thread::spawn(|| loop {
            std::thread::sleep(Duration::from_millis(500));
            let running = RUNNING.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((target, start, input)) = running.iter().find(|(_, s, _)| s.elapsed() > WATCHDOG_LIMIT) {
                let file = save_failure(target, "hang", input);
                eprintln!("fuzz target {target}: a case of {} bytes (written to {}) has run {:?}: a hang; aborting", input.len(), file.display(), start.elapsed());
                std::process::abort();
            }
        });
    });
}

/// Writes the input of a failing case to `$CARGO_TARGET_TMPDIR/fuzz-failures/<target>.<kind>`.
fn save_failure(target: &str, kind: &str, input: &[u8]) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures");
    let _ = std::fs::create_dir_all(&dir);
    let file = dir.join(format!("{target}.{kind}"));
    let _ = std::fs::write(&file, input);
    file
}

/// Longest error message accepted: [`MESSAGE_LIMIT`] and room for the file's path.
pub fn too_long(message: &str) -> bool {
    message.len() > MESSAGE_LIMIT + 200
}

/// Runs `parse` on one input under `catch_unwind` and the time limits, and checks the
/// outcome: no panic, no hang, invariants on `Ok`, a bounded message on `Err`.
pub fn run_case(target: &str, input: &[u8], parse: &dyn Fn(&[u8]) -> Outcome) -> Result<(), String> {
    let start = Instant::now();
    RUNNING.lock().unwrap_or_else(|e| e.into_inner()).push((target.to_string(), start, input.to_vec()));
    IN_CASE.with(|c| c.set(true));
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parse(input)));
    IN_CASE.with(|c| c.set(false));
    RUNNING.lock().unwrap_or_else(|e| e.into_inner()).retain(|(t, s, _)| !(t == target && *s == start));
    let elapsed = start.elapsed();
    let outcome = outcome.map_err(|p| {
        let msg = p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
        format!("panicked: {msg}")
    })?;
    if elapsed > CASE_LIMIT {
        return Err(format!("took {elapsed:?} (limit {CASE_LIMIT:?}): a hang"));
    }
    match outcome {
        Outcome::Parsed(invariants) => invariants.map_err(|e| format!("Ok, but {e}")),
        Outcome::Refused(m) if too_long(&m) => Err(format!("error message of {} bytes: {}…", m.len(), m.chars().take(300).collect::<String>())),
        Outcome::Refused(_) => Ok(()),
    }
}

/// Fuzzes `parse` for [`cases`] cases with mutations of `seeds` (each must parse) and,
/// where given, `structured` inputs (file bytes), half each; a failure is shrunk,
/// written by [`save_failure`] and reported with its input.
pub fn fuzz(target: &str, seeds: Vec<Vec<u8>>, structured: Option<BoxedStrategy<Vec<u8>>>, parse: Parse) {
    install_hooks();
    let dir = scratch(target);
    for (i, seed) in seeds.iter().enumerate() {
        match parse(dir.path(), seed) {
            Outcome::Parsed(Ok(())) => {}
            Outcome::Parsed(Err(e)) => panic!("fuzz target {target}: seed {i} parses but {e}"),
            Outcome::Refused(m) => panic!("fuzz target {target}: seed {i} is refused: {m}"),
        }
    }
    let strategy = match structured {
        Some(structured) => mutate::inputs(seeds, structured).boxed(),
        None => mutate::mutations(seeds).boxed(),
    };
    let parse = |input: &[u8]| parse(dir.path(), input);
    let cases = cases();
    let config = Config { cases, failure_persistence: None, max_shrink_iters: 2000, ..Config::default() };
    let mut seed_bytes = [0u8; 32];
    seed_bytes[..8].copy_from_slice(&seed().to_le_bytes());
    seed_bytes[8..8 + target.len().min(24)].copy_from_slice(&target.as_bytes()[..target.len().min(24)]);
    let mut runner = TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &seed_bytes));
    let start = Instant::now();
    let result = runner.run(&strategy, |input| run_case(target, &input, &parse).map_err(TestCaseError::fail));
    println!("fuzz target {target}: {cases} cases in {:.1?} (seed {})", start.elapsed(), seed());
    if let Err(e) = result {
        match e {
            TestError::Fail(why, input) => {
                let file = save_failure(target, "bin", &input);
                panic!("fuzz target {target}: {why}\ninput ({} bytes, written to {}): {}", input.len(), file.display(), show(&input));
            }
            TestError::Abort(why) => panic!("fuzz target {target}: aborted: {why}"),
        }
    }
}

/// An input for a failure report: escaped, cut after 2000 bytes.
fn show(bytes: &[u8]) -> String {
    let cut = &bytes[..bytes.len().min(2000)];
    let mut s: String = cut.escape_ascii().to_string();
    if bytes.len() > cut.len() {
        s.push_str(&format!("… ({} more bytes)", bytes.len() - cut.len()));
    }
    s
}

/// A parser under test: writes the input into the folder it is given (as the file the
/// parser reads, beside whatever other files it needs) and parses it.
pub type Parse = fn(&Path, &[u8]) -> Outcome;

/// Every target's parser by name: the `target` column of tests/bad_inputs/fuzz/README.md.
pub const PARSERS: &[(&str, Parse)] = &[
    ("obj", mesh::parse_obj),
    ("mtl", mesh::parse_mtl),
    ("ply", mesh::parse_ply),
    ("trajectory", text::parse_trajectory),
    ("pose", text::parse_pose),
    ("rig", text::parse_rig),
    ("train_config", text::parse_train_config),
    ("experiment_config", text::parse_experiment_config),
    ("synth_config", text::parse_synth_config),
    ("dataset_index", text::parse_dataset_index),
    ("golden_case", text::parse_golden_case),
    ("forward_input", binary::parse_forward_input),
    ("checkpoint", binary::parse_checkpoint),
    ("checkpoint_config", binary::parse_checkpoint_config),
    ("exr", binary::parse_exr),
    ("npy", binary::parse_npy),
];

/// Writes `bytes` to `dir/name` and returns the path.
pub fn put(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("scratch file");
    path
}

/// A scratch folder for a target's files.
pub fn scratch(tag: &str) -> mvrefine::files::ScratchDir {
    mvrefine::files::ScratchDir::new(&format!("fuzz-{tag}")).expect("scratch folder")
}
