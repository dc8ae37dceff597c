//! `mvrefine experiment`: a tiny version of experiments/table2.toml end to end —
//! render, train two configurations, evaluate them on the same test views — and again,
//! which skips the finished runs and gives the same table.

use std::path::Path;
use std::process::Command;

fn experiment(config: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(["experiment", "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap()]).output().unwrap()
}

#[test]
fn a_tiny_experiment_trains_evaluates_and_resumes() {
    let dir = std::env::temp_dir().join(format!("mvrefine-experiment-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    let config = dir.join("tiny.toml");
    std::fs::write(
        &config,
        format!(
            "[data]\nlength = 12.0\nrig = {rig:?}\n\n[train]\npreset = \"tiny\"\nsteps = 2\nlocations = 1\nviews = 2\nval_every = 2\ncheckpoint_every = 2\n\n\
             [[run]]\nname = \"baseline\"\naggregation = \"none\"\ntransform = \"off\"\n\n[[run]]\nname = \"attention-transform\"\naggregation = \"attention\"\ntransform = \"fused\"\n"
        ),
    )
    .unwrap();
    let out = dir.join("results");
    let o = experiment(&config, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 5, "header, rule, uncorrected and two runs:\n{table}");
    assert!(lines[2].starts_with("| uncorrected") && lines[3].contains("baseline (tiny, none, off)") && lines[4].contains("attention-transform (tiny, attention, fused)"), "{table}");
    for f in ["table.csv", "curves-baseline.png", "curves-attention-transform.png", "eval/distance.png", "runs/baseline/best.safetensors", "weights/attention-transform.safetensors"] {
        assert!(out.join(f).exists(), "{f}");
    }
    // Again: both runs are finished, so nothing trains, and the table is the same.
    let o = experiment(&config, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("baseline: trained already"));
    assert_eq!(std::fs::read_to_string(out.join("table.md")).unwrap(), table);
    // A config with an unknown key is an error naming it; the results stay.
    std::fs::write(&config, std::fs::read_to_string(&config).unwrap() + "\n[extra]\nx = 1\n").unwrap();
    let o = experiment(&config, &out);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("extra"), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(out.join("table.md")).unwrap(), table);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_on_the_fly_experiment_trains_on_several_streets_and_lists_its_runs() {
    let dir = std::env::temp_dir().join(format!("mvrefine-experiment-fly-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    let config = dir.join("fly.toml");
    std::fs::write(
        &config,
        format!(
            "[data]\nlength = 12.0\nrig = {rig:?}\non_the_fly = true\n\n[[data.street]]\nseed = 2\nlength = 12.0\n[data.street.degradation]\ndepth_noise = 0.002\n\n\
             [train]\npreset = \"tiny\"\nsteps = 2\nlocations = 2\nviews = 2\nval_every = 2\ncheckpoint_every = 2\n\n\
             [[run]]\nname = \"baseline\"\naggregation = \"none\"\ntransform = \"off\"\n\n[[run]]\nname = \"baseline-seed1\"\naggregation = \"none\"\ntransform = \"off\"\nseed = 1\n"
        ),
    )
    .unwrap();
    let out = dir.join("results");
    let o = experiment(&config, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run_config = std::fs::read_to_string(out.join("runs/baseline-seed1/config.toml")).unwrap();
    assert!(run_config.contains("seed = 1") && run_config.contains("scenes") && run_config.contains("street-1"), "{run_config}");
    assert!(out.join("data/street-1/lq.obj").exists(), "the second street is written");
    let runs = std::fs::read_to_string(out.join("runs.md")).unwrap();
    assert!(runs.starts_with("Device: ") && runs.contains("| baseline-seed1 | tiny, none, off | 1 | on the fly (scene,street-1) | 2 |"), "{runs}");
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert_eq!(table.lines().count(), 5, "{table}");
    // Further streets without on_the_fly are refused, naming the field.
    std::fs::write(&config, std::fs::read_to_string(&config).unwrap().replace("on_the_fly = true\n", "")).unwrap();
    let o = experiment(&config, &dir.join("other"));
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("on_the_fly"), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&dir).ok();
}
