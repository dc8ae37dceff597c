//! `mvrefine train`: a short run lowers the loss on a fixed batch; resuming is bitwise
//! identical to an uninterrupted run, also after SIGKILL; bad inputs are clear errors
//! that leave existing files unchanged.

mod common;

use common::metrics_rows;
use mvrefine::model::{Aggregation, ModelConfig, Preset, Transform};
use mvrefine::train::config::TrainConfig;
use mvrefine::train::trainer::Trainer;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn mvrefine(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).output().expect("run mvrefine")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-train-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small street rendered at 48×144: 10 locations (8 train, 1 validation, 1 test).
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch("data");
        let scene = d.join("scene");
        let o = mvrefine(&["synth", "--out", scene.to_str().unwrap(), "--length", "15"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let views = d.join("views");
        let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
        let (lq, hq, t) = (scene.join("lq.obj"), scene.join("hq.obj"), scene.join("trajectory.kitti.txt"));
        let o = mvrefine(&[
            "render", "--lq", lq.to_str().unwrap(), "--hq", hq.to_str().unwrap(), "--trajectory", t.to_str().unwrap(), "--rig", rig, "--perturbations", "0", "--locations", "10", "--out",
            views.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        views
    })
}

fn config(steps: u64) -> TrainConfig {
    let mut c = TrainConfig::new(dataset().to_path_buf(), ModelConfig::new(Preset::Tiny, Aggregation::Average, Transform::Fused), steps);
    (c.locations, c.views, c.val_every, c.checkpoint_every, c.seed) = (1, 2, 3, 2, 5);
    c
}

#[test]
fn a_short_run_lowers_the_loss_on_a_fixed_batch() {
    let ctx = common::context();
    let run = scratch("fixed");
    let mut c = config(30);
    // A larger learning rate than MODEL.md's 1e-4 start, so that 20 steps show it.
    (c.lr_start, c.lr_end) = (1e-3, 1e-3);
    let mut trainer = Trainer::start(&ctx, &run, c).unwrap();
    let item = vec![trainer.train_items()[0].clone()];
    let losses: Vec<f32> = (0..20).map(|_| trainer.step_on(&item).unwrap().total).collect();
    println!("losses: {losses:?}");
    assert!(losses.iter().all(|l| l.is_finite()));
    assert!(losses[19] < 0.8 * losses[0], "20 steps on one batch: {} → {}", losses[0], losses[19]);
    common::assert_no_validation_messages(&ctx);
}

/// The weights and moments of a checkpoint, by name.
fn tensors(path: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<u8>)> = file.tensors().into_iter().map(|(n, t)| (n, t.data().to_vec())).collect();
    out.sort();
    out
}

#[test]
fn resuming_is_bitwise_identical_to_an_uninterrupted_run() {
    let ctx = common::context();
    let (whole, parts) = (scratch("whole"), scratch("parts"));
    Trainer::start(&ctx, &whole, config(6)).unwrap().run(&mut |_, _| {}).unwrap();
    {
        let mut first = Trainer::start(&ctx, &parts, config(6)).unwrap();
        first.run_until(3, &mut |_, _| {}).unwrap(); // the last checkpoint is step 2
    }
    let mut resumed = Trainer::resume(&ctx, &parts).unwrap();
    assert_eq!(resumed.optimizer.step, 2, "resumes from the last checkpoint");
    resumed.run(&mut |_, _| {}).unwrap();
    assert_eq!(tensors(&whole.join("last.safetensors")), tensors(&parts.join("last.safetensors")));
    assert_eq!(tensors(&whole.join("best.safetensors")), tensors(&parts.join("best.safetensors")));
    assert_eq!(metrics_rows(&whole), metrics_rows(&parts));
    assert!(whole.join("curves.png").exists() && whole.join("config.toml").exists());
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_killed_run_resumes_from_its_last_checkpoint_and_matches() {
    let data = dataset().to_str().unwrap().to_string();
    let (whole, killed) = (scratch("cli-whole"), scratch("cli-killed"));
    let args = |out: &Path| {
        ["train", "--data", &data, "--preset", "tiny", "--aggregation", "average", "--transform", "fused", "--steps", "8", "--batch", "1x2", "--val-every", "4", "--checkpoint-every", "2", "--seed", "5", "--out"]
            .iter()
            .map(|s| s.to_string())
            .chain([out.to_str().unwrap().to_string()])
            .collect::<Vec<_>>()
    };
    let o = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args(&whole)).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut child = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args(&killed)).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();
    // Kill it once it has checkpointed and gone on (mid-step or mid-write, whatever it is doing).
    let started = std::time::Instant::now();
    while metrics_rows(&killed).len() < 4 && started.elapsed().as_secs() < 300 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(metrics_rows(&killed).len() < 9, "killed before the end");
    let o = mvrefine(&["train", "--resume", killed.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(tensors(&whole.join("last.safetensors")), tensors(&killed.join("last.safetensors")));
    assert_eq!(metrics_rows(&whole), metrics_rows(&killed));
}

#[test]
fn bad_inputs_are_clear_errors_and_leave_files_unchanged() {
    let ctx = common::context();
    let expect_err = |what: &str, r: mvrefine::Result<Trainer<'_>>, needle: &str| match r {
        Ok(_) => panic!("{what}: accepted"),
        Err(e) => assert!(e.to_string().contains(needle), "{what}: `{needle}` missing from: {e}"),
    };
    // Zero steps; views of another preset's size.
    expect_err("zero steps", Trainer::start(&ctx, &scratch("zero"), config(0)), "field `steps`");
    let mut paper = config(3);
    paper.preset = "paper".into();
    expect_err("paper preset on 48×144 views", Trainer::start(&ctx, &scratch("paper"), paper), "rigs/default-48x144.toml");
    let mut init = config(3);
    init.output_init = "ones".into();
    expect_err("an unknown output_init", Trainer::start(&ctx, &scratch("init"), init), "`output_init`: expected `default` or `zero`");
    // A folder that is not a run.
    expect_err("not a run", Trainer::resume(&ctx, &scratch("empty")), "not a training run");
    // A config with an unknown key: the run's files stay as they were.
    let run = scratch("unknown");
    Trainer::start(&ctx, &run, config(2)).unwrap().run(&mut |_, _| {}).unwrap();
    let before: Vec<(PathBuf, Vec<u8>)> = ["config.toml", "metrics.csv", "last.safetensors"].iter().map(|f| (run.join(f), std::fs::read(run.join(f)).unwrap())).collect();
    let text = std::fs::read_to_string(run.join("config.toml")).unwrap() + "dropout = 0.5\n";
    std::fs::write(run.join("config.toml"), &text).unwrap();
    expect_err("unknown key", Trainer::resume(&ctx, &run), "dropout");
    for (path, bytes) in &before[1..] {
        assert_eq!(&std::fs::read(path).unwrap(), bytes, "{} changed", path.display());
    }
    std::fs::write(run.join("config.toml"), &before[0].1).unwrap();
    // Weights of another model than the config's.
    let mut other = config(2);
    other.aggregation = "attention".into();
    let other_run = scratch("other");
    Trainer::start(&ctx, &other_run, other).unwrap().run(&mut |_, _| {}).unwrap();
    std::fs::copy(other_run.join("last.safetensors"), run.join("last.safetensors")).unwrap();
    expect_err("another model's weights", Trainer::resume(&ctx, &run), "holds a");
    // An existing run is not overwritten by a new one.
    expect_err("a run already there", Trainer::start(&ctx, &run, config(2)), "already");
    // A dataset missing a view file: a clear error naming it at the step that reads it.
    let broken = scratch("broken-data");
    fn copy(from: &Path, to: &Path) {
        for entry in std::fs::read_dir(from).unwrap() {
            let entry = entry.unwrap();
            if entry.file_type().unwrap().is_dir() {
                std::fs::create_dir_all(to.join(entry.file_name())).unwrap();
                copy(&entry.path(), &to.join(entry.file_name()));
            } else {
                std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
            }
        }
    }
    copy(dataset(), &broken);
    let index: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(broken.join("index.json")).unwrap()).unwrap();
    let victim = index["views"][0]["lq_file"].as_str().unwrap().to_string();
    std::fs::remove_file(broken.join(&victim)).unwrap();
    let mut c = config(1);
    c.data = Some(broken.clone());
    let mut t = Trainer::start(&ctx, &scratch("broken"), c).unwrap();
    let item = vec![t.train_items()[0].clone()];
    let err = t.step_on(&item).expect_err("a missing view file is an error");
    assert!(err.to_string().contains(&victim), "{err}");
}
