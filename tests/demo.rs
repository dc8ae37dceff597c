//! `mvrefine demo`, the README's main job: with the shipped weights it corrects a street
//! they were not trained on (the corrected iMAE at least 15% below the uncorrected one), writes the
//! table and the four-row previews; `--train` trains a model of its own first; bad
//! options are errors that write nothing. Run with the validation layer on: a message
//! on stderr fails the test.

use std::path::{Path, PathBuf};
use std::process::Output;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-demo-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    d
}

fn demo(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["demo", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(&args).env("MVREFINE_VALIDATE", "1").output().expect("run mvrefine");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("vulkan:"), "validation messages:\n{stderr}");
    o
}

/// The `imae` of the table.csv row whose model starts with `model`.
fn imae(table: &Path, model: &str) -> f64 {
    let text = std::fs::read_to_string(table).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = header.iter().position(|c| *c == "imae").expect("an imae column");
    let row = lines.find(|l| l.trim_start_matches('"').starts_with(model)).unwrap_or_else(|| panic!("no row {model} in {text}"));
    // The numbers are the last columns, after the (possibly quoted) names.
    let fields: Vec<&str> = row.rsplit(',').collect();
    fields[header.len() - 1 - column].parse().unwrap()
}

/// Four rows of 48×144 previews, one PNG per view.
fn assert_previews(out: &Path, views: usize) {
    let pngs: Vec<PathBuf> = std::fs::read_dir(out.join("previews")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(pngs.len(), views, "{pngs:?}");
    for png in pngs {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
        let info = decoder.read_info().unwrap().info().clone();
        assert_eq!((info.width, info.height), (144, 4 * 48), "{}", png.display());
    }
}

#[test]
fn the_shipped_weights_correct_a_street_they_have_not_seen() {
    let out = scratch("shipped");
    let o = demo(&out, &["--locations", "3"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("| uncorrected |") && stdout.contains("tiny-street"), "{stdout}");
    let table = out.join("eval/table.csv");
    let (before, after) = (imae(&table, "uncorrected"), imae(&table, "tiny-street"));
    // Measured: 0.0188 against 0.0393 on these three locations (the issue asks ≥ 15%).
    assert!(after < 0.85 * before, "corrected iMAE {after} not 15% below the uncorrected {before}");
    // Two locations (the first and the middle one) of four views each.
    assert_previews(&out, 8);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn demo_train_trains_its_own_model_and_tests_it_on_the_test_split() {
    let out = scratch("train");
    let o = demo(&out, &["--train", "--steps", "2", "--locations", "10"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for file in ["train/config.toml", "train/metrics.csv", "train/curves.png", "train/best.safetensors", "eval/table.md"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    let text = std::fs::read_to_string(out.join("eval/table.csv")).unwrap();
    assert!(text.contains("(test)") && text.contains("best (tiny, attention, fused)"), "{text}");
    // Ten locations: the last one is the test split; one location of four views.
    assert_previews(&out, 4);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn bad_options_are_errors_that_write_nothing() {
    for (what, extra, needle) in [
        ("no locations", vec!["--locations", "0"], "--locations 0"),
        ("missing weights", vec!["--weights", "/nonexistent/w.safetensors"], "no such weights file"),
        ("weights and --train", vec!["--weights", "w.safetensors", "--train"], "exclude each other"),
    ] {
        let out = scratch("bad");
        let o = demo(&out, &extra);
        assert_eq!(o.status.code(), Some(1), "{what}");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(stderr.contains(needle), "{what}: `{needle}` missing from {stderr}");
        assert!(!out.exists(), "{what}: {} was written", out.display());
    }
}
