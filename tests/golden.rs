//! `kernel-test --golden`: the shipped cases pass, and broken cases fail clearly.

mod common;

use mvrefine::dev::registry::run_golden_dir;
use std::path::Path;

#[test]
fn the_shipped_golden_cases_pass() {
    let ctx = common::context();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let cases = run_golden_dir(&ctx, &dir).unwrap();
    assert!(!cases.is_empty());
    for case in &cases {
        let report = case.as_ref().unwrap_or_else(|e| panic!("{e}"));
        assert!(report.passed, "{report:?}");
    }
    common::assert_no_validation_messages(&ctx);
}

fn broken_case(name: &str, edit: impl FnOnce(&Path)) -> String {
    let ctx = common::context();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/elu_7x13");
    let dir = std::env::temp_dir().join(format!("mvrefine-golden-{name}-{}", std::process::id()));
    let case = dir.join("case_a");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&case).unwrap();
    for f in std::fs::read_dir(&src).unwrap().flatten() {
        std::fs::copy(f.path(), case.join(f.file_name())).unwrap();
    }
    edit(&case);
    let result = run_golden_dir(&ctx, &dir).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    result.into_iter().next().unwrap().expect_err("a broken case must fail")
}

#[test]
fn broken_cases_are_clear_errors_naming_the_case() {
    let err = broken_case("missing", |c| std::fs::remove_file(c.join("x.npy")).unwrap());
    assert!(err.contains("case_a") && err.contains("x.npy"), "{err}");

    let err = broken_case("op", |c| {
        let text = std::fs::read_to_string(c.join("case.json")).unwrap().replace("\"elu\"", "\"no_such_op\"");
        std::fs::write(c.join("case.json"), text).unwrap();
    });
    assert!(err.contains("unknown op `no_such_op`") && err.contains("elu"), "{err}");

    let err = broken_case("shape", |c| {
        let other = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/elu_nchw_alpha0.5/dy.npy");
        std::fs::copy(other, c.join("dy.npy")).unwrap();
    });
    assert!(err.contains("case_a") && err.contains("`dy` has shape [2, 3, 5, 9], expected [7, 13]"), "{err}");

    let err = broken_case("truncated", |c| {
        let bytes = std::fs::read(c.join("x.npy")).unwrap();
        std::fs::write(c.join("x.npy"), &bytes[..bytes.len() - 8]).unwrap();
    });
    assert!(err.contains("x.npy") && err.contains("truncated"), "{err}");
}
