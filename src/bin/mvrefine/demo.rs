//! `mvrefine demo`: the main job end to end on a built-in synthetic street — write the
//! scene, render a stretch at the tiny preset's 48×144, correct it with the shipped
//! weights (or, with `--train`, with a tiny model trained here and now), print the
//! paper's table (uncorrected against corrected) and write previews whose fourth row
//! is the corrected error.

use super::{progress_bar, render, show_progress};
use mvrefine::data::dataset::{Dataset, Split, ViewEntry};
use mvrefine::data::preview;
use mvrefine::data::synth::{self, SynthConfig};
use mvrefine::eval::{self, EvalOptions};
use mvrefine::geometry::{Rig, Sampling};
use mvrefine::model::{Aggregation, Batch, Model, ModelConfig, Preset, Transform};
use mvrefine::train::config::TrainConfig;
use mvrefine::train::trainer::Trainer;
use mvrefine::vk::Context;
use mvrefine::{Error, Result};
use std::path::{Path, PathBuf};

/// The weights the repository ships (docs/weights.md), found in the source tree.
pub const SHIPPED_WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/tiny-street.safetensors");

/// The 48×144 rig the tiny and small presets run at (rigs/default-48x144.toml).
const TINY_RIG: &str = include_str!("../../../rigs/default-48x144.toml");

/// Error previews span ±this many m⁻¹.
const ERROR_SCALE: f32 = 0.05;

pub struct DemoOptions {
    pub out: PathBuf,
    /// Locations to render; None: 8, or with `train` every location of the street.
    pub locations: Option<usize>,
    /// Checkpoint to correct with; None: the shipped weights.
    pub weights: Option<PathBuf>,
    /// Train a tiny model for this many steps instead of using shipped weights.
    pub train: Option<u64>,
}

pub fn demo(opts: &DemoOptions) -> Result<()> {
    let started = std::time::Instant::now();
    if opts.locations == Some(0) {
        return Err(Error::InvalidArgument("--locations 0: expected at least 1 location".into()));
    }
    let weights = match (&opts.weights, opts.train) {
        (Some(_), Some(_)) => return Err(Error::InvalidArgument("--weights and --train exclude each other: --train trains its own".into())),
        (Some(w), None) => Some(w.clone()),
        (None, None) => Some(PathBuf::from(SHIPPED_WEIGHTS)),
        (None, Some(_)) => None,
    };
    if let Some(w) = &weights {
        if !w.is_file() {
            return Err(Error::file(w, "no such weights file: pass --weights W, or --train to train a tiny model here"));
        }
    }
    let rig = Rig::from_toml(TINY_RIG).map_err(|m| Error::Internal(format!("the built-in 48×144 rig: {m}")))?;

    // The shipped weights were trained on the street of seed 0: the demo corrects
    // another one (seed 1), which they have never seen. `--train` trains on seed 1's
    // train split and tests on its test split.
    let config = SynthConfig { length: 30.0, seed: 1, ..SynthConfig::default() };
    let written = synth::write(&config, &opts.out.join("scene"))?;
    println!("1. synthetic street ({} m, seed {}): {} ({} triangles), {} ({} triangles)", config.length, config.seed, written.hq.display(), written.hq_triangles, written.lq.display(), written.lq_triangles);
    let locations = opts.locations.or(if opts.train.is_some() { None } else { Some(8) });
    let sampling = Sampling { perturbations: 0, ..Sampling::default() };
    let views_dir = opts.out.join("views");
    let report = render(&mvrefine::cluster::Cluster::single(), &written.lq, &written.hq, &written.trajectory, rig, sampling, 0.1, 200.0, locations, &views_dir)?;
    let data = Dataset::open(&views_dir)?;
    println!("2. rendered {} views of {} locations at 48×144: {}", report.rendered + report.skipped, data.index.locations, report.index.display());

    let ctx = super::device_context()?;
    let (weights, split) = match (weights, opts.train) {
        (Some(w), _) => (w, None),
        (None, Some(steps)) => (train(&ctx, &data, steps, &opts.out.join("train"))?, Some(Split::Test)),
        (None, None) => unreachable!("weights are chosen above"),
    };
    let eval_dir = opts.out.join("eval");
    let bar = progress_bar("correcting {bar:30} {pos}/{len} locations ({elapsed}) {msg}");
    let evaluation = EvalOptions { data: views_dir.clone(), split, weights: vec![weights.clone()], out: Some(eval_dir.clone()), previews: 8, dead_zones: Vec::new() };
    let rows = eval::run(&ctx, &evaluation, &mut |done, total, what| show_progress(&bar, done, total, what))?;
    bar.finish_and_clear();
    println!("3. corrected with {} ({}), on {} ({}):", weights.display(), rows[1].model, views_dir.display(), split.map(eval::split_name).unwrap_or("every location"));
    print!("{}", eval::markdown(&rows));
    println!("   also in {}: table.csv, distance.png (error against distance), previews/", eval_dir.display());

    let previews = write_previews(&ctx, &data, &weights, split, &opts.out.join("previews"))?;
    println!("4. previews (top to bottom: low-quality inverse depth, high-quality, uncorrected error, corrected error; ±{ERROR_SCALE} 1/m):");
    for p in &previews {
        println!("   {}", p.display());
    }
    println!("done in {:.1} s; everything is under {}", started.elapsed().as_secs_f64(), opts.out.display());
    Ok(())
}

/// Trains the tiny attention + fused model on `data`'s train split for `steps` (a run
/// already in `run` continues), printing validation and the curves; its best weights.
fn train(ctx: &Context, data: &Dataset, steps: u64, run: &Path) -> Result<PathBuf> {
    let model = ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused);
    let dir = std::fs::canonicalize(&data.dir).map_err(|e| Error::file(&data.dir, format!("cannot open: {e}")))?;
    let mut config = TrainConfig::new(dir, model, steps);
    (config.val_every, config.checkpoint_every) = ((steps / 4).max(1), (steps / 4).max(1));
    let mut trainer = if run.join("config.toml").exists() { Trainer::resume(ctx, run)? } else { Trainer::start(ctx, run, config)? };
    println!("   training {} for {} steps in {} (4 × 4 views a batch)", trainer.model.config, trainer.config.steps, run.display());
    let bar = progress_bar("training {bar:30} step {pos}/{len} {msg} ({eta} left)");
    bar.set_length(trainer.config.steps);
    trainer.run(&mut |r, val| {
        bar.set_position(r.step);
        bar.set_message(format!("loss {:.4}", r.total));
        if let Some(m) = val {
            bar.suspend(|| println!("   step {}: validation iMAE {:.5}", r.step, m.imae()));
        }
    })?;
    bar.finish_and_clear();
    println!("   curves: {}", trainer.files.curves().display());
    Ok(trainer.files.best())
}

/// One PNG per view of two locations (the first and the middle one of what was
/// evaluated): d_lq, d_hq, d_lq − d_hq, d* − d_hq, stacked.
fn write_previews(ctx: &Context, data: &Dataset, weights: &Path, split: Option<Split>, dir: &Path) -> Result<Vec<PathBuf>> {
    let model = Model::load(ctx, weights)?;
    let views: Vec<&ViewEntry> = data.index.views.iter().filter(|v| v.perturbation == 0 && split.is_none_or(|s| v.split == s)).collect();
    let mut locations: Vec<usize> = views.iter().map(|v| v.location).collect();
    locations.sort_unstable();
    locations.dedup();
    let chosen = [locations[0], locations[locations.len() / 2]];
    mvrefine::files::create_dir_all(dir)?;
    let mut written = Vec::new();
    for (k, &location) in chosen.iter().enumerate() {
        if k == 1 && chosen[0] == chosen[1] {
            break;
        }
        let mut item: Vec<&ViewEntry> = views.iter().copied().filter(|v| v.location == location).collect();
        item.sort_by_key(|v| v.view);
        let loaded = data.load_batch(ctx, std::slice::from_ref(&item))?;
        let (lq, hq) = (loaded.lq.download_f32()?, loaded.hq_idepth.download_f32()?);
        let batch = Batch::from_dataset(ctx, &loaded, 1)?;
        let corrected = model.predict(ctx, &batch)?;
        let (w, h) = (item[0].intrinsics.width as usize, item[0].intrinsics.height as usize);
        let hw = w * h;
        let features = lq.len() / (item.len() * hw);
        for (v, entry) in item.iter().enumerate() {
            let (d_lq, d_hq, d_star) = (&lq[v * features * hw..(v * features + 1) * hw], &hq[v * hw..(v + 1) * hw], &corrected[v * hw..(v + 1) * hw]);
            let top = d_lq.iter().chain(d_hq).cloned().fold(0.0f32, f32::max);
            let valid: Vec<bool> = d_hq.iter().map(|&d| d > 0.0).collect();
            let error = |d: &[f32]| -> Vec<f32> { d.iter().zip(d_hq).map(|(a, b)| a - b).collect() };
            let mut rgb = preview::idepth_rgb(d_lq, Some(top));
            rgb.extend(preview::idepth_rgb(d_hq, Some(top)));
            rgb.extend(preview::error_rgb(&error(d_lq), &valid, ERROR_SCALE));
            rgb.extend(preview::error_rgb(&error(d_star), &valid, ERROR_SCALE));
            let path = dir.join(format!("{:06}_{}.png", entry.location, entry.view_name));
            preview::write_png(&path, w, 4 * h, &rgb)?;
            written.push(path);
        }
    }
    Ok(written)
}
