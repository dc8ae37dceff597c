//! The shipped C library carries none of the checks, benches or golden runners:
//! `libmvrefine.so` and `libmvrefine.a` built without the `dev` feature (as tools/install
//! builds them, `cargo build --release --lib`) define no symbol of `mvrefine::dev` nor of
//! any op's `checks` module, and do define every function that include/mvrefine.h
//! declares. The same scan of this test's own executable, which links the registry of
//! the `dev` build the tests get, finds such symbols, so the names it looks for are the
//! real ones. (A `.so` never kept them, `dev` or not: the linker drops code that no
//! exported function reaches; the `.a`, plain object code, carried them before the
//! feature.)
//!
//! The library is built in this test's own profile, not in release: which code a
//! feature compiles does not depend on the profile, and the dependencies are then the
//! ones the tests were built with, so only the crate itself is compiled again (a
//! release build of a fresh clone would add a quarter of an hour to tools/test). Only
//! `--lib`: a `--bin mvrefine` without `dev` would replace the CLI the other tests run.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Demangled symbol names that only the `dev` feature compiles.
const DEV_ONLY: &[&str] = &["mvrefine::dev::", "::checks::"];

/// The target folder this test was built in (`<target>/debug/deps/<this test>`).
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's path");
    exe.ancestors().nth(3).expect("the test runs from <target>/<profile>/deps").to_path_buf()
}

struct Shipped {
    so: PathBuf,
    a: PathBuf,
}

/// Builds the library without features, in this test's profile.
fn build_shipped() -> Shipped {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let out = Command::new(cargo)
        .args(["build", "--lib", "--message-format=json-render-diagnostics", "--manifest-path"])
        .arg(&manifest)
        .arg("--target-dir")
        .arg(target_dir())
        .output()
        .expect("run cargo build --lib");
    assert!(out.status.success(), "cargo build --lib failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let (mut so, mut a) = (None, None);
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Ok(message) = serde_json::from_str::<serde_json::Value>(line) else { continue };
        if message["reason"] != "compiler-artifact" || message["target"]["name"] != "mvrefine" {
            continue;
        }
        for file in message["filenames"].as_array().into_iter().flatten().filter_map(|f| f.as_str()) {
            if file.ends_with(".so") {
                so = Some(PathBuf::from(file));
            } else if file.ends_with(".a") {
                a = Some(PathBuf::from(file));
            }
        }
    }
    Shipped {
        so: so.expect("cargo reported no libmvrefine.so"),
        a: a.expect("cargo reported no libmvrefine.a"),
    }
}

/// `nm --defined-only -C [extra] FILE`, one symbol a line.
fn defined_symbols(file: &Path, extra: &[&str]) -> Vec<String> {
    let out = Command::new("nm").args(["--defined-only", "-C"]).args(extra).arg(file).output().expect("run nm (binutils)");
    assert!(out.status.success(), "nm {}: {}", file.display(), String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().map(str::to_owned).collect()
}

fn dev_only(symbols: &[String]) -> Vec<&String> {
    symbols.iter().filter(|s| DEV_ONLY.iter().any(|d| s.contains(d))).collect()
}

/// Every `mvr_*` function that include/mvrefine.h declares.
fn c_api_functions() -> Vec<String> {
    let header = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("include/mvrefine.h")).expect("read include/mvrefine.h");
    let mut names: Vec<String> = Vec::new();
    for (at, _) in header.match_indices("mvr_") {
        let name: String = header[at..].chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
        if header[at + name.len()..].starts_with('(') {
            names.push(name);
        }
    }
    names.sort();
    names.dedup();
    names
}

fn assert_defines_the_c_api(what: &str, symbols: &[String]) {
    let functions = c_api_functions();
    assert!(functions.len() >= 30, "include/mvrefine.h declares {} mvr_* functions", functions.len());
    let missing: Vec<&String> = functions.iter().filter(|f| !symbols.iter().any(|s| s.split_whitespace().last() == Some(f.as_str()))).collect();
    assert!(missing.is_empty(), "{what} lacks {missing:?}");
}

#[test]
fn the_shipped_library_carries_the_c_api_and_no_checks() {
    let Shipped { so, a } = build_shipped();
    let dynamic = defined_symbols(&so, &["-D"]);
    assert_defines_the_c_api(&format!("{} (nm -D)", so.display()), &dynamic);
    for (file, symbols) in [(&so, defined_symbols(&so, &[])), (&a, defined_symbols(&a, &[]))] {
        let found = dev_only(&symbols);
        assert!(found.is_empty(), "{} defines {} symbols of the dev feature, e.g. {:?}", file.display(), found.len(), &found[..found.len().min(5)]);
    }
    assert_defines_the_c_api(&a.display().to_string(), &defined_symbols(&a, &[]));
}

#[test]
fn the_dev_build_has_the_symbols_the_scan_looks_for() {
    // Linking the registry links every op's checks::DEV and the checks it names.
    let checks = std::hint::black_box(mvrefine::dev::registry::checks().count());
    assert!(checks > 100, "{checks} checks");
    assert!(std::hint::black_box(mvrefine::dev::harness::header()).starts_with("tolerances"));
    let exe = std::env::current_exe().expect("the test's path");
    let symbols = defined_symbols(&exe, &[]);
    let found = dev_only(&symbols);
    for wanted in ["mvrefine::dev::registry::", "mvrefine::dev::harness::", "mvrefine::ops::elu::checks::", "mvrefine::ops::conv2d::checks::"] {
        assert!(found.iter().any(|s| s.contains(wanted)), "{} has no symbol of {wanted}", exe.display());
    }
}
