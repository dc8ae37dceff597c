//! Soak: device memory and host memory (RSS) stay flat over many training steps and
//! forward passes (a tiny attention model, one location of two views). By default a
//! short run (20 steps, 60 forwards) that still has to
//! be flat after its warm-up; `MVREFINE_SOAK=1` runs the 2 000 steps and
//! 10 000 forwards (`cargo test --release --test soak -- --nocapture` prints the figures).
//!
//! The memory is traced without the validation layer: the Khronos layer (1.3.239,
//! Debian bookworm) keeps about 100 KiB of its own state per training submission that
//! it never frees (heaptrack: allocations inside libVkLayer_khronos_validation.so,
//! reached from `Recorder::submit`), while mvrefine itself stays flat
//! (docs/reliability.md, "Soak").
//! The same loops then run a few iterations with the layer on, so that a validation
//! message still fails the test.

mod common;

use mvrefine::data::dataset::Dataset;
use mvrefine::files::ScratchDir;
use mvrefine::model::{Aggregation, Batch, Model, ModelConfig, Preset, Step, Transform};
use mvrefine::train::config::TrainConfig;
use mvrefine::train::trainer::Trainer;
use mvrefine::vk::Context;
use std::path::{Path, PathBuf};
use std::process::Command;

fn long() -> bool {
    std::env::var_os("MVREFINE_SOAK").is_some_and(|v| v != "0")
}

fn mvrefine(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).output().expect("run mvrefine");
    assert!(o.status.success(), "mvrefine {}: {}", args.join(" "), String::from_utf8_lossy(&o.stderr));
}

/// A 10 m street at 48×144 (the tiny preset's size), no perturbations.
fn dataset(scratch: &Path) -> PathBuf {
    let (scene, views) = (scratch.join("scene"), scratch.join("views"));
    let p = |p: &Path| p.to_str().unwrap().to_string();
    mvrefine(&["synth", "--length", "10", "--seed", "4", "--out", &p(&scene)]);
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    mvrefine(&[
        "render", "--rig", rig, "--perturbations", "0", "--lq", &p(&scene.join("lq.obj")), "--hq", &p(&scene.join("hq.obj")), "--trajectory", &p(&scene.join("trajectory.kitti.txt")), "--out",
        &p(&views),
    ]);
    views
}

/// Resident host memory of this process, bytes (Linux).
fn rss() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    statm.split_whitespace().nth(1).and_then(|p| p.parse::<u64>().ok()).unwrap_or(0) * 4096
}

/// (iteration, device bytes allocated, host RSS) samples of a loop.
struct Trace {
    what: &'static str,
    samples: Vec<(usize, u64, u64)>,
}

impl Trace {
    fn sample(&mut self, ctx: &Context, i: usize) {
        self.samples.push((i, ctx.memory().allocated_bytes, rss()));
    }

    /// After the first quarter (warm-up: first validation, first checkpoint, pool
    /// filled), device memory never grows and host memory grows by at most 16 MiB.
    fn assert_flat(&self) {
        let mib = |b: u64| b as f64 / (1 << 20) as f64;
        let warm = self.samples.len() / 4;
        let (_, device0, rss0) = self.samples[warm];
        let device_max = self.samples[warm..].iter().map(|s| s.1).max().unwrap();
        let rss_max = self.samples[warm..].iter().map(|s| s.2).max().unwrap();
        let (last, device_end, rss_end) = *self.samples.last().unwrap();
        println!(
            "{}: {} iterations; device {:.1} MiB after warm-up, {:.1} MiB at most, {:.1} MiB at the end; host RSS {:.1} → {:.1} MiB (at most {:.1})",
            self.what,
            last,
            mib(device0),
            mib(device_max),
            mib(device_end),
            mib(rss0),
            mib(rss_end),
            mib(rss_max)
        );
        if last > self.samples[warm].0 {
            println!("  host RSS after warm-up: {:.1} KiB an iteration", (rss_end as f64 - rss0 as f64) / 1024.0 / (last - self.samples[warm].0) as f64);
        }
        assert!(device_max <= device0, "{}: device memory grew from {device0} to {device_max} bytes", self.what);
        assert!(rss_max <= rss0 + (16 << 20), "{}: host memory grew from {:.1} to {:.1} MiB", self.what, mib(rss0), mib(rss_max));
    }
}

#[test]
fn device_and_host_memory_stay_flat_over_training_and_forward_passes() {
    let (steps, forwards) = if long() { (2000, 10_000) } else { (20, 60) };
    // MVREFINE_SOAK_STEPS / MVREFINE_SOAK_FORWARDS: other counts, to look at one part.
    let count = |name: &str, default: usize| std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    let (steps, forwards) = (count("MVREFINE_SOAK_STEPS", steps).max(4), count("MVREFINE_SOAK_FORWARDS", forwards).max(4));
    let scratch = ScratchDir::new("soak").unwrap();
    let data = dataset(scratch.path());

    let mut unvalidated = common::options();
    unvalidated.validate = false;
    let ctx = Context::with_options(unvalidated).unwrap();
    soak(&ctx, &data, &scratch.path().join("run"), steps, forwards, true);
    drop(ctx);

    let ctx = common::context();
    soak(&ctx, &data, &scratch.path().join("validated-run"), 4, 4, false);
    common::assert_no_validation_messages(&ctx);
}

/// `steps` training steps, then `forwards` forward passes; with `trace`, asserts that
/// memory stays flat over each.
fn soak(ctx: &Context, data: &Path, run: &Path, steps: usize, forwards: usize, trace_memory: bool) {
    let mut config = TrainConfig::new(data.to_path_buf(), ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused), steps as u64);
    let every = (steps as u64 / 10).max(1);
    (config.locations, config.views, config.val_every, config.checkpoint_every) = (1, 2, every, every);
    let mut trainer = Trainer::start(ctx, run, config).unwrap();
    let mut trace = Trace { what: "training", samples: Vec::new() };
    let mut step = 0;
    trainer
        .run(&mut |r, _| {
            step = r.step as usize;
            if step % (steps / 40).max(1) == 0 {
                trace.sample(ctx, step);
            }
        })
        .unwrap();
    drop(trainer);
    if trace_memory {
        trace.assert_flat();
    }

    let model = Model::load(ctx, Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/weights/tiny-street.safetensors"))).unwrap();
    let dataset = Dataset::open(data).unwrap();
    let mut item = dataset.items(mvrefine::data::dataset::Split::Train).into_iter().next().unwrap();
    item.truncate(2);
    let loaded = dataset.load_batch(ctx, &[item]).unwrap();
    let batch = Batch::from_dataset(ctx, &loaded, 1).unwrap();
    let mut trace = Trace { what: "forward", samples: Vec::new() };
    let mut first = None;
    for i in 1..=forwards {
        let mut step = Step::inference(ctx, &model.params).unwrap();
        let output = model.forward(&mut step, &batch).unwrap();
        step.submit().unwrap();
        let d = output.idepth.value().download_f32().unwrap();
        // The same input gives the same output every time.
        assert_eq!(*first.get_or_insert_with(|| d.clone()), d, "forward {i}");
        if i % (forwards / 40).max(1) == 0 {
            trace.sample(ctx, i);
        }
    }
    if trace_memory {
        trace.assert_flat();
    }
}
