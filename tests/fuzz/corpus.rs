//! The crashes fuzzing found, kept as regression tests: every file of
//! tests/bad_inputs/fuzz/ listed in its README.md table goes through its target's
//! parser, which must refuse it with the listed message fragment.

use super::{run_case, scratch, Outcome, PARSERS};
use std::path::Path;

/// The README table's rows: (file, target, error fragment).
fn rows(readme: &str) -> Vec<(String, String, String)> {
    readme
        .lines()
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(|c| c.trim().trim_matches('`')).collect();
            assert!(cells.len() >= 4, "README row {l:?}: expected | file | target | command | error | bug |");
            (cells[0].to_string(), cells[1].to_string(), cells[3].to_string())
        })
        .collect()
}

#[test]
fn corpus_files_give_their_errors() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad_inputs/fuzz");
    let readme = std::fs::read_to_string(dir.join("README.md")).expect("tests/bad_inputs/fuzz/README.md");
    let rows = rows(&readme);
    let mut listed: Vec<&str> = rows.iter().map(|(f, _, _)| f.as_str()).collect();
    listed.sort();
    let mut present: Vec<String> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n != "README.md").collect();
    present.sort();
    assert_eq!(listed, present, "every corpus file is listed in the README once, and every listed file exists");
    for (file, target, fragment) in &rows {
        let parse = PARSERS.iter().find(|(n, _)| n == target).unwrap_or_else(|| panic!("{file}: unknown target {target:?}")).1;
        let bytes = std::fs::read(dir.join(file)).unwrap();
        let work = scratch("corpus");
        let refused = std::cell::RefCell::new(None);
        run_case(target, &bytes, &|input| match parse(work.path(), input) {
            Outcome::Refused(m) => {
                *refused.borrow_mut() = Some(m.clone());
                Outcome::Refused(m)
            }
            parsed => parsed,
        })
        .unwrap_or_else(|e| panic!("{file} ({target}): {e}"));
        let message = refused.into_inner().unwrap_or_else(|| panic!("{file} ({target}): parsed, expected an error containing {fragment:?}"));
        assert!(message.contains(fragment.as_str()), "{file} ({target}): error {message:?} lacks {fragment:?}");
    }
}
