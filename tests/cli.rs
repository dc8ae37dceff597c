//! The command line: `mvrefine info` and its errors.

use std::process::Command;

#[test]
fn info_lists_the_device_and_its_limits() {
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).arg("info").output().expect("run mvrefine info");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    for field in ["chosen:", "subgroup size", "shared memory", "max storage-buffer range", "workgroup", "float32 atomic add", "int64 atomics", "timestamps"] {
        assert!(stdout.contains(field), "`{field}` missing from:\n{stdout}");
    }
}

#[test]
fn info_says_who_specializes_the_kernels() {
    let info = |value: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).arg("info").env("MVREFINE_SPECIALIZE", value).output().expect("run mvrefine info");
        assert!(out.status.success());
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        stdout.lines().find(|l| l.contains("kernels specialized")).unwrap_or_else(|| panic!("no specialization line in:\n{stdout}")).to_string()
    };
    assert!(info("1").contains("ahead, by SPIRV-Tools"));
    assert!(info("0").contains("by the driver"));
}

#[test]
fn no_vulkan_driver_gives_a_clear_error_naming_the_packages() {
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine"))
        .arg("info")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .output()
        .expect("run mvrefine info");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("mesa-vulkan-drivers"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn an_unknown_device_override_is_an_error_with_exit_code_1() {
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).arg("info").env("MVREFINE_DEVICE", "no-such-gpu").output().expect("run");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("no-such-gpu"), "{stderr}");
}

#[test]
fn bench_convs_prints_the_totals_and_the_whole_sets() {
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(["bench", "convs", "--preset", "tiny", "--runs", "1"]).output().expect("run mvrefine bench convs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    for line in ["preset tiny, 4 views: 81 convs", "total forward:", "total grad-input:", "total grad-weight:", "startup (case by case): context", "whole forward set: 81 convs", "whole backward set:"] {
        assert!(stdout.contains(line), "`{line}` missing from:\n{stdout}");
    }
    // Startup alone: the whole sets' first runs, no per-case table.
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(["bench", "convs", "--preset", "tiny", "--startup"]).output().expect("run mvrefine bench convs --startup");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    for line in ["whole forward set: 81 convs", "whole backward set:", "startup (the whole sets, each in one submission): context"] {
        assert!(stdout.contains(line), "`{line}` missing from:\n{stdout}");
    }
    assert!(!stdout.contains("total forward:"), "{stdout}");
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(["bench", "convs", "--pass", "sideways"]).output().expect("run");
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("grad-weight"));
}

#[test]
fn bench_rates_memory_bound_cases_against_the_copies_of_the_same_run() {
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(["bench", "elu_backward/", "--runs", "1"]).output().expect("run mvrefine bench elu_backward/");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    // The copies come first whatever the filter, then the selected cases with their shares.
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(lines[2].starts_with("copy/4x16x96x288") && lines[3].starts_with("copy_buffer/4x16x96x288"), "{stdout}");
    let elu = lines.iter().find(|l| l.starts_with("elu_backward/4x16x96x288")).unwrap_or_else(|| panic!("{stdout}"));
    assert_eq!(elu.matches('%').count(), 2, "shares of the kernel and the driver copy: {elu}");
    assert!(stdout.contains("memory-bound cases at ≥ 50% of the copy:") && stdout.contains("of 1 against the copy kernel's"), "{stdout}");
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(["bench", "no-such-case", "--runs", "1"]).output().expect("run");
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no bench case matches"));
}

#[test]
fn bench_embed_times_the_rust_api_beside_the_c_abi() {
    let out = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(["bench", "embed", "--preset", "tiny", "--runs", "1"]).output().expect("run mvrefine bench embed");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("Rust API ms") && stdout.contains("C ABI ms") && stdout.contains("device:"), "{stdout}");
    let row = stdout.lines().find(|l| l.starts_with("tiny ")).unwrap_or_else(|| panic!("no tiny row in {stdout}"));
    let numbers: Vec<f64> = row.trim_end_matches('%').split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect();
    assert_eq!(numbers.len(), 4, "{row}");
    assert!(numbers[0] == 4.0 && numbers[1] > 0.0 && numbers[2] > 0.0, "{row}");
}
