//! `mvrefine experiment`: the paper's Table II as it applies here, from one config
//! file: a synthetic street rendered (or an existing dataset reused), every
//! configuration trained with the same seed, data and number of steps, each evaluated
//! on the same test views, and one table. Resumable: a finished run is skipped, an
//! interrupted one resumes from its last checkpoint, rendered views are kept.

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
}

impl ExperimentConfig {
    pub fn load(path: &Path) -> Result<ExperimentConfig> {
        let text = crate::files::read_text(path, "experiment config")?;
        let config: ExperimentConfig = toml::from_str(&text).map_err(|e| Error::file(path, format!("not an experiment config: {}", shorten(e))))?;
        if config.runs.is_empty() {
            return Err(Error::file(path, "no [[run]]: at least one configuration to train is needed"));
        }
        for (i, run) in config.runs.iter().enumerate() {
            let valid = !run.name.is_empty() && run.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !valid || config.runs[..i].iter().any(|r| r.name == run.name) {
                return Err(Error::file(path, format!("run {i}: field `name` {}: expected a unique name of letters, digits, - and _", excerpt(&run.name))));
            }
            let train = config.train_config(Path::new("."), run).map_err(|e| Error::file(path, format!("run {}: {e}", excerpt(&run.name))))?;
            train.validate(&format!("{}, run {}", path.display(), excerpt(&run.name)))?;
        }
        Ok(config)
    }

    fn train_config(&self, data: &Path, run: &RunConfig) -> Result<TrainConfig> {
        let t = &self.train;
        let model = ModelConfig::new(t.preset.parse()?, run.aggregation.parse()?, run.transform.parse()?);
        let mut c = TrainConfig::new(data.to_path_buf(), model, t.steps);
        (c.locations, c.views, c.val_every, c.checkpoint_every, c.seed) = (t.locations, t.views, t.val_every, t.checkpoint_every, t.seed);
        Ok(c)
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
    let data = match &config.data.dataset {
        Some(d) => base.join(d),
        None => render_street(ctx, &config.data, base, &out, progress)?,
    };
    let data = std::fs::canonicalize(&data).map_err(|e| Error::file(&data, format!("cannot open the dataset: {e}")))?;

    let mut weights = Vec::new();
    std::fs::create_dir_all(out.join("runs")).map_err(|e| Error::file(&out, format!("cannot create runs/: {e}")))?;
    for run in &config.runs {
        let dir = out.join("runs").join(&run.name);
        let train = config.train_config(&data, run)?;
        let mut trainer = if dir.join("config.toml").exists() { Trainer::resume(ctx, &dir)? } else { Trainer::start(ctx, &dir, train)? };
        if trainer.optimizer.step >= trainer.config.steps {
            progress(Progress::Skipped(&run.name));
        } else {
            let steps = trainer.config.steps;
            trainer.run(&mut |r, _| progress(Progress::Training { run: &run.name, step: r.step, steps, loss: r.total }))?;
        }
        let curves = trainer.files.curves();
        if curves.exists() {
            let target = out.join(format!("curves-{}.png", run.name));
            let bytes = std::fs::read(&curves).map_err(|e| Error::file(&curves, format!("cannot read: {e}")))?;
            crate::files::write_atomically(&target, &bytes)?;
        }
        // Evaluated under the run's name (the table's Model column is the file's stem).
        let named = out.join("weights").join(format!("{}.safetensors", run.name));
        std::fs::create_dir_all(out.join("weights")).map_err(|e| Error::file(&out, format!("cannot create weights/: {e}")))?;
        let _ = std::fs::remove_file(&named);
        let best = trainer.files.best();
        std::fs::hard_link(&best, &named).or_else(|_| std::fs::copy(&best, &named).map(|_| ())).map_err(|e| Error::file(&named, format!("cannot link {}: {e}", best.display())))?;
        weights.push(named);
    }
    let opts = EvalOptions { data, split: Some(Split::Test), weights, out: Some(out.join("eval")), previews: 4 };
    let rows = super::run(ctx, &opts, &mut |done, total, _| progress(Progress::Evaluating(done, total)))?;
    crate::files::write_atomically(&out.join("table.md"), markdown(&rows).as_bytes())?;
    crate::files::write_atomically(&out.join("table.csv"), super::csv(&rows).as_bytes())?;
    Ok(rows)
}

/// Writes the street (if not there) and renders its views (resumable) under `out/data`.
fn render_street(ctx: &Context, data: &DataConfig, base: &Path, out: &Path, progress: &mut dyn FnMut(Progress<'_>)) -> Result<PathBuf> {
    let scene = out.join("data").join("scene");
    let synth_config = SynthConfig { seed: data.seed, length: data.length, ..SynthConfig::default() };
    synth_config.validate().map_err(Error::Invalid)?;
    if !scene.join("synth.json").exists() {
        synth::write(&synth_config, &scene)?;
    }
    let rig = match &data.rig {
        Some(path) => Rig::load(&base.join(path))?,
        None => Rig::default(),
    };
    let views = out.join("data").join("views");
    let sampling = Sampling { perturbations: data.perturbations, ..Sampling::default() };
    let (lq, hq, trajectory) = (scene.join("lq.obj"), scene.join("hq.obj"), scene.join("trajectory.kitti.txt"));
    let job = dataset::RenderJob { lq_mesh: &lq, hq_mesh: &hq, trajectory: &trajectory, rig, sampling, near: 0.1, far: 200.0, max_locations: None, out: &views };
    dataset::render(ctx, &job, |done, total| progress(Progress::Rendering(done, total)))?;
    Ok(views)
}
