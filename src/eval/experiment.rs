//! `mvrefine experiment`: the paper's Table II as it applies here, from one config
//! file: a synthetic street rendered (or an existing dataset reused), every
//! configuration trained with the same seed, data and number of steps, each evaluated
//! on the same test views, and one table. Resumable: a finished run is skipped, an
//! interrupted one resumes from its last checkpoint, rendered views are kept.
//!
//! With `on_the_fly = true` the runs train on views rendered on the fly from the street
//! (and from any further `[[data.street]]`), fresh poses and perturbations every step;
//! validation and test stay on the rendered views of the first street, so the table is
//! comparable with a run on the rendered set. `runs.md` lists every run's steps, time per
//! step and device.

use super::{markdown, EvalOptions, Row};
use crate::data::dataset::{self, Split};
use crate::data::synth::{self, SynthConfig};
use crate::error::{shorten, Error, Result};
use crate::files::excerpt;
use crate::geometry::{Rig, Sampling};
use crate::model::ModelConfig;
use crate::train::config::TrainConfig;
use crate::train::trainer::Trainer;
use crate::vk::Context;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    pub data: DataConfig,
    pub train: TrainSettings,
    #[serde(rename = "run")]
    pub runs: Vec<RunConfig>,
}

/// Where the views come from: an existing dataset, or a synthetic street to render.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// An existing `mvrefine render` dataset (relative to the config file); if set, the
    /// street fields are not used.
    pub dataset: Option<PathBuf>,
    #[serde(default = "default_length")]
    pub length: f64,
    #[serde(default)]
    pub seed: u64,
    /// Rig file (relative to the config file) [default: the paper's rig].
    pub rig: Option<PathBuf>,
    #[serde(default)]
    pub perturbations: usize,
    /// Train on views rendered on the fly (crate::data::scene) instead of the rendered set.
    #[serde(default)]
    pub on_the_fly: bool,
    /// Further streets to train on (on the fly only): their own seeds, lengths and
    /// degradations; the first street alone gives the validation and test views.
    #[serde(default, rename = "street")]
    pub streets: Vec<SynthConfig>,
}

fn default_length() -> f64 {
    60.0
}

/// What every run shares.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSettings {
    pub preset: String,
    pub steps: u64,
    pub locations: usize,
    pub views: usize,
    pub val_every: u64,
    pub checkpoint_every: u64,
    #[serde(default)]
    pub seed: u64,
}

#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub name: String,
    pub aggregation: String,
    pub transform: String,
    /// The run's seed (initialisation and data) [default: `[train]`'s].
    pub seed: Option<u64>,
}

impl ExperimentConfig {
    pub fn load(path: &Path) -> Result<ExperimentConfig> {
        let text = crate::files::read_text(path, "experiment config")?;
        let config: ExperimentConfig = toml::from_str(&text).map_err(|e| Error::file(path, format!("not an experiment config: {}", shorten(e))))?;
        if config.runs.is_empty() {
            return Err(Error::file(path, "no [[run]]: at least one configuration to train is needed"));
        }
        if !config.data.streets.is_empty() && !config.data.on_the_fly {
            return Err(Error::file(path, "[[data.street]]: further streets are trained on the fly only: set `on_the_fly = true` in [data]"));
        }
        for (i, street) in config.data.streets.iter().enumerate() {
            street.validate().map_err(|m| Error::file(path, format!("data.street {i}: {m}")))?;
        }
        for (i, run) in config.runs.iter().enumerate() {
            let valid = !run.name.is_empty() && run.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !valid || config.runs[..i].iter().any(|r| r.name == run.name) {
                return Err(Error::file(path, format!("run {i}: field `name` {}: expected a unique name of letters, digits, - and _", excerpt(&run.name))));
            }
            let train = config.train_config(Path::new("."), &[PathBuf::from("scene")], &Rig::default(), run).map_err(|e| Error::file(path, format!("run {}: {e}", excerpt(&run.name))))?;
            train.validate(&format!("{}, run {}", path.display(), excerpt(&run.name)))?;
        }
        Ok(config)
    }

    /// A run's training config: on the rendered views `data`, or on the fly from
    /// `scenes` with validation on `data`.
    fn train_config(&self, data: &Path, scenes: &[PathBuf], rig: &Rig, run: &RunConfig) -> Result<TrainConfig> {
        let t = &self.train;
        let model = ModelConfig::new(t.preset.parse()?, run.aggregation.parse()?, run.transform.parse()?);
        let mut c = if self.data.on_the_fly {
            let mut c = TrainConfig::on_the_fly(scenes.to_vec(), model, t.steps);
            (c.val_data, c.rig) = (Some(data.to_path_buf()), Some(rig.clone()));
            c
        } else {
            TrainConfig::new(data.to_path_buf(), model, t.steps)
        };
        (c.locations, c.views, c.val_every, c.checkpoint_every, c.seed) = (t.locations, t.views, t.val_every, t.checkpoint_every, run.seed.unwrap_or(t.seed));
        Ok(c)
    }

    /// The rig of the views (its path relative to the config file's folder `base`).
    fn rig(&self, base: &Path) -> Result<Rig> {
        match &self.data.rig {
            Some(path) => Rig::load(&base.join(path)),
            None => Ok(Rig::default()),
        }
    }
}

/// What [`run`] reports as it goes.
pub enum Progress<'a> {
    Rendering(usize, usize),
    Training { run: &'a str, step: u64, steps: u64, loss: f32 },
    Skipped(&'a str),
    Evaluating(usize, usize),
}

/// Runs the experiment of the config at `config_path` into `out`; returns the table's rows.
pub fn run(ctx: &Context, config_path: &Path, out: &Path, progress: &mut dyn FnMut(Progress<'_>)) -> Result<Vec<Row>> {
    let config = ExperimentConfig::load(config_path)?;
    let base = config_path.parent().unwrap_or(Path::new("."));
    let _lock = crate::files::FolderLock::acquire(out)?;
    let out = std::fs::canonicalize(out).map_err(|e| Error::file(out, format!("cannot open: {e}")))?;
    let rig = config.rig(base)?;
    let data = match &config.data.dataset {
        Some(d) => base.join(d),
        None => render_street(ctx, &config.data, &rig, &out, progress)?,
    };
    let data = std::fs::canonicalize(&data).map_err(|e| Error::file(&data, format!("cannot open the dataset: {e}")))?;
    let scenes = if config.data.on_the_fly { training_streets(&config.data, &out)? } else { Vec::new() };

    let mut weights = Vec::new();
    let mut timings = Vec::new();
    crate::files::create_dir_all(&out.join("runs"))?;
    for run in &config.runs {
        let dir = out.join("runs").join(&run.name);
        let train = config.train_config(&data, &scenes, &rig, run)?;
        let mut trainer = if dir.join("config.toml").exists() { Trainer::resume(ctx, &dir)? } else { Trainer::start(ctx, &dir, train)? };
        if trainer.optimizer.step >= trainer.config.steps {
            progress(Progress::Skipped(&run.name));
        } else {
            let steps = trainer.config.steps;
            trainer.run(&mut |r, _| progress(Progress::Training { run: &run.name, step: r.step, steps, loss: r.total }))?;
        }
        timings.push(RunTiming::of(&run.name, &trainer.config, &trainer.files.metrics())?);
        let curves = trainer.files.curves();
        if curves.exists() {
            let target = out.join(format!("curves-{}.png", run.name));
            let bytes = std::fs::read(&curves).map_err(|e| Error::file(&curves, format!("cannot read: {e}")))?;
            crate::files::write_atomically(&target, &bytes)?;
        }
        // Evaluated under the run's name (the table's Model column is the file's stem).
        let named = out.join("weights").join(format!("{}.safetensors", run.name));
        crate::files::create_dir_all(&out.join("weights"))?;
        let _ = std::fs::remove_file(&named);
        let best = trainer.files.best();
        // A link where the file system has them (no space needed), else an atomic copy.
        if std::fs::hard_link(&best, &named).is_err() {
            crate::files::write_atomically(&named, &crate::files::read_bytes(&best, "checkpoint")?)?;
        }
        weights.push(named);
    }
    crate::files::write_atomically(&out.join("runs.md"), runs_markdown(&timings, &ctx.info().driver_line(), &ctx.info().name).as_bytes())?;
    let opts = EvalOptions { data, split: Some(Split::Test), weights, out: Some(out.join("eval")), previews: 4, dead_zones: Vec::new() };
    let rows = super::run(ctx, &opts, &mut |done, total, _| progress(Progress::Evaluating(done, total)))?;
    crate::files::write_atomically(&out.join("table.md"), markdown(&rows).as_bytes())?;
    crate::files::write_atomically(&out.join("table.csv"), super::csv(&rows).as_bytes())?;
    Ok(rows)
}

/// The first street's folder and its synthesis.
fn first_street(data: &DataConfig, out: &Path) -> (PathBuf, SynthConfig) {
    (out.join("data").join("scene"), SynthConfig { seed: data.seed, length: data.length, ..SynthConfig::default() })
}

/// Writes a street into `dir` unless it is there.
fn write_street(config: &SynthConfig, dir: &Path) -> Result<()> {
    config.validate().map_err(Error::InvalidArgument)?;
    if !dir.join("synth.json").exists() {
        synth::write(config, dir)?;
    }
    Ok(())
}

/// The scene folders the runs train on, on the fly: the first street, then each
/// `[[data.street]]` (written under `out/data/street-N` unless there).
fn training_streets(data: &DataConfig, out: &Path) -> Result<Vec<PathBuf>> {
    let mut scenes = vec![first_street(data, out).0];
    for (i, street) in data.streets.iter().enumerate() {
        let dir = out.join("data").join(format!("street-{}", i + 1));
        write_street(street, &dir)?;
        scenes.push(dir);
    }
    Ok(scenes)
}

/// Writes the street (if not there) and renders its views (resumable) under `out/data`.
fn render_street(ctx: &Context, data: &DataConfig, rig: &Rig, out: &Path, progress: &mut dyn FnMut(Progress<'_>)) -> Result<PathBuf> {
    let (scene, synth_config) = first_street(data, out);
    write_street(&synth_config, &scene)?;
    let rig = rig.clone();
    let views = out.join("data").join("views");
    let sampling = Sampling { perturbations: data.perturbations, ..Sampling::default() };
    let (lq, hq, trajectory) = (scene.join("lq.obj"), scene.join("hq.obj"), scene.join("trajectory.kitti.txt"));
    let job = dataset::RenderJob { lq_mesh: &lq, hq_mesh: &hq, trajectory: &trajectory, rig, sampling, near: 0.1, far: 200.0, max_locations: None, out: &views };
    dataset::render(ctx, &job, |done, total| progress(Progress::Rendering(done, total)))?;
    Ok(views)
}

/// A run's steps and time, from its metrics.csv.
struct RunTiming {
    name: String,
    model: String,
    seed: u64,
    data: String,
    steps: usize,
    median_seconds: f64,
    total_hours: f64,
}

impl RunTiming {
    fn of(name: &str, config: &TrainConfig, metrics: &Path) -> Result<RunTiming> {
        let curve = super::compare_runs::read(metrics.parent().unwrap_or(Path::new(".")), Some(name))?;
        let (median_seconds, total_hours) = (curve.median_seconds, curve.total_seconds / 3600.0);
        let data = if config.scenes.is_empty() { format!("rendered views ({})", config.data_name()) } else { format!("on the fly ({})", config.data_name()) };
        let model = format!("{}, {}, {}", config.preset, config.aggregation, config.transform);
        Ok(RunTiming { name: name.into(), model, seed: config.seed, data, steps: curve.steps, median_seconds, total_hours })
    }
}

/// `runs.md`: every run's steps, median time a step and training time, and the device.
fn runs_markdown(runs: &[RunTiming], driver: &str, device: &str) -> String {
    let mut s = format!("Device: {device} ({driver}).\n\n| run | model | seed | data | steps | median s a step | training hours |\n|---|---|---|---|---|---|---|\n");
    for r in runs {
        s += &format!("| {} | {} | {} | {} | {} | {:.2} | {:.2} |\n", r.name, r.model, r.seed, r.data, r.steps, r.median_seconds, r.total_hours);
    }
    s
}
