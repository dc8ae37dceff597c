//! `cargo test` runs the same registry of checks as `kernel-test`.

mod common;

use mvrefine::dev::harness::{format_row, header};
use mvrefine::dev::registry;

#[test]
fn every_registered_kernel_check_passes_with_validation_on() {
    let ctx = common::context();
    println!("{}", header());
    let rows = registry::run(&ctx, None, None, |row| println!("{}", format_row(row)));
    assert!(rows.len() >= 6 * 4, "the registry covers at least 6 kernels at several shapes, got {} rows", rows.len());
    let failed: Vec<String> = rows.iter().filter(|r| !r.passed()).map(format_row).collect();
    assert!(failed.is_empty(), "failing checks:\n{}", failed.join("\n"));
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_perturbed_kernel_result_fails_its_check_and_only_its_check() {
    let ctx = common::context();
    let rows = registry::run(&ctx, Some("elu"), Some("elu"), |_| {});
    let elu: Vec<_> = rows.iter().filter(|r| r.check == "elu").collect();
    assert!(!elu.is_empty());
    assert!(elu.iter().all(|r| !r.passed()), "every perturbed elu row must fail");
    assert!(rows.iter().filter(|r| r.check == "elu_backward").all(|r| r.passed()), "unperturbed checks still pass");
}

#[test]
fn kernel_test_binary_exits_nonzero_when_a_kernel_is_wrong() {
    let bin = env!("CARGO_BIN_EXE_kernel-test");
    let ok = std::process::Command::new(bin).args(["--filter", "binary_add"]).output().expect("run kernel-test");
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success(), "kernel-test --filter binary_add should pass:\n{stdout}");
    assert!(stdout.contains("binary_add") && stdout.contains("pass"));

    let bad = std::process::Command::new(bin).args(["--filter", "binary_add", "--perturb", "binary_add"]).output().expect("run kernel-test");
    let stdout = String::from_utf8_lossy(&bad.stdout);
    assert!(!bad.status.success(), "a perturbed result must make kernel-test exit non-zero:\n{stdout}");
    assert!(stdout.contains("FAIL"), "the failing row is shown:\n{stdout}");

    let none = std::process::Command::new(bin).args(["--filter", "no-such-kernel"]).output().expect("run kernel-test");
    assert!(!none.status.success(), "a filter that matches nothing is an error, not a silent pass");
}
