//! `mvrefine train`: the training loop of MODEL.md on a rendered dataset or on views
//! rendered on the fly from scene folders ([`data`]), one
//! submission per step (forward, the whole loss, backward, clipping, Adam; only the
//! loss parts and the gradient norm come back), with validation, checkpoints and
//! resuming.
//!
//! A run folder holds `config.toml` (all that is needed to repeat the run),
//! `metrics.csv` (a row per step; validation columns every `val_every` steps),
//! `curves.png`, `last.safetensors` (every `checkpoint_every` steps) and
//! `best.safetensors` (best validation iMAE). Checkpoints are written to a temporary
//! file and renamed, so the last complete one survives a `kill -9` at any moment.
//!
//! Resuming is bitwise identical to an uninterrupted run: the batch of a step is a pure
//! function of the seed and the step (each epoch a seeded shuffle of a dataset's train
//! items, or the poses and perturbations drawn for the step), and a checkpoint holds the weights, Adam's moments, the step and the best
//! validation iMAE — there is no other state.
//!
//! As ranks of an MPI job ([`Trainer::start_on`], `mpirun -np N mvrefine train`),
//! every rank takes its share of each global batch and the gradients are averaged
//! ([`distributed`]); rank 0 alone validates and writes the run's files.

pub mod data;
mod distributed;

use super::config::TrainConfig;
use crate::cluster::Cluster;
use super::loss::{self, Targets};
use crate::data::scene::{Item, Scenes};
use data::TrainData;
use crate::error::{Error, Result};
use crate::metrics::{Metrics, THRESHOLDS};
use crate::model::{Batch, Model};
use crate::nn::checkpoint::SavedMoments;
use crate::nn::{Optimizer, Step};
use crate::vk::Context;
use std::path::{Path, PathBuf};

/// The files of a run folder.
pub struct RunFiles {
    pub dir: PathBuf,
}

impl RunFiles {
    pub fn config(&self) -> PathBuf {
        self.dir.join("config.toml")
    }
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.csv")
    }
    pub fn curves(&self) -> PathBuf {
        self.dir.join("curves.png")
    }
    pub fn last(&self) -> PathBuf {
        self.dir.join("last.safetensors")
    }
    pub fn best(&self) -> PathBuf {
        self.dir.join("best.safetensors")
    }
}

/// What one step reports.
#[derive(Clone, Debug)]
pub struct StepReport {
    pub step: u64,
    pub total: f32,
    pub data: f32,
    pub gradient: f32,
    pub consistency: f32,
    pub regulariser: f32,
    pub lr: f32,
    /// Of the unclipped gradients.
    pub grad_norm: f32,
    pub seconds: f64,
    /// Of `seconds`, the time spent reading or rendering the batch's views.
    pub data_seconds: f64,
}

const CSV_HEADER: &str = "step,total,data,gradient,consistency,regulariser,lr,grad_norm,seconds,val_imae,val_irmse,val_thacc1.05,val_thacc1.15,val_thacc1.25,val_thacc1.56,val_thacc1.95";

pub struct Trainer<'c> {
    ctx: &'c Context,
    pub config: TrainConfig,
    pub model: Model,
    pub optimizer: Optimizer,
    pub files: RunFiles,
    train: TrainData,
    /// Validation views from another dataset (`None`: `train`'s validation split).
    val: Option<TrainData>,
    val_items: Vec<Item>,
    /// Best validation iMAE so far (kept in the checkpoints).
    pub best_val_imae: Option<f64>,
    /// Points of the curves: (step, training loss) and (step, validation iMAE).
    loss_curve: Vec<(f64, f64)>,
    val_curve: Vec<(f64, f64)>,
    /// The job's ranks, for data-parallel training (`None`: this process alone).
    cluster: Option<&'c Cluster>,
    /// Held while the trainer lives: one process writes into a run at a time (rank 0's).
    _lock: Option<crate::files::FolderLock>,
}

fn file_error(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::file(path, message)
}

impl<'c> Trainer<'c> {
    /// A new run in `dir` (created; it must not hold a run already).
    pub fn start(ctx: &'c Context, dir: &Path, config: TrainConfig) -> Result<Trainer<'c>> {
        Trainer::start_on(ctx, None, dir, config)
    }

    /// [`start`](Self::start) as one rank of `cluster`: every rank builds the same model
    /// from the seed; rank 0 alone checks and writes the run folder.
    pub fn start_on(ctx: &'c Context, cluster: Option<&'c Cluster>, dir: &Path, config: TrainConfig) -> Result<Trainer<'c>> {
        config.validate_for("train", cluster.map_or(1, Cluster::size))?;
        let files = RunFiles { dir: dir.to_path_buf() };
        let root = cluster.is_none_or(Cluster::is_root);
        if root && files.config().exists() {
            return Err(file_error(&files.config(), "a run is already here: `mvrefine train --resume` continues it, or choose another --out"));
        }
        if root {
            crate::files::check_output_dir(dir)?;
        }
        let model = Model::init_with(ctx, config.model()?, config.seed, config.output_init()?)?;
        let optimizer = Optimizer::new(ctx, &model.params)?;
        let trainer = Trainer::with(ctx, cluster, files, config, model, optimizer, None)?;
        if root {
            trainer.config.save(&trainer.files.config())?;
            crate::files::write_atomically(&trainer.files.metrics(), format!("{CSV_HEADER}\n").as_bytes())?;
        }
        Ok(trainer)
    }

    /// Continues the run in `dir` from its last checkpoint (from the start if it has none).
    pub fn resume(ctx: &'c Context, dir: &Path) -> Result<Trainer<'c>> {
        Trainer::resume_on(ctx, None, dir)
    }

    /// [`resume`](Self::resume) as one rank of `cluster`: every rank reads the config and
    /// the last checkpoint; rank 0 alone rewrites the metrics.
    pub fn resume_on(ctx: &'c Context, cluster: Option<&'c Cluster>, dir: &Path) -> Result<Trainer<'c>> {
        let files = RunFiles { dir: dir.to_path_buf() };
        if !files.config().exists() {
            return Err(file_error(dir, "not a training run: no config.toml (start one with `mvrefine train --data … --out`)"));
        }
        let config = TrainConfig::load_for(&files.config(), cluster.map_or(1, Cluster::size))?;
        let (model, optimizer, best) = if files.last().exists() {
            let (model, optimizer, info) = Model::load_for_training(ctx, &files.last())?;
            if model.config != config.model()? {
                return Err(file_error(&files.last(), format!("holds a {} model, config.toml a {}", model.config, config.model()?)));
            }
            let best = info.config.get("train").and_then(|t| t.get("best_val_imae")).and_then(|v| v.as_f64());
            (model, optimizer, best)
        } else {
            let model = Model::init_with(ctx, config.model()?, config.seed, config.output_init()?)?;
            let optimizer = Optimizer::new(ctx, &model.params)?;
            (model, optimizer, None)
        };
        let step = optimizer.step;
        let mut trainer = Trainer::with(ctx, cluster, files, config, model, optimizer, best)?;
        if trainer.is_root() {
            trainer.truncate_metrics(step)?;
        }
        Ok(trainer)
    }

    /// Whether this process writes the run's files: rank 0, or the only process.
    pub fn is_root(&self) -> bool {
        self.cluster.is_none_or(Cluster::is_root)
    }

    /// The trainer of `model`, `optimizer` (at its step, with its moments) and `config`
    /// (which sets the optimiser's schedule and clipping).
    fn with(ctx: &'c Context, cluster: Option<&'c Cluster>, files: RunFiles, config: TrainConfig, model: Model, mut optimizer: Optimizer, best: Option<f64>) -> Result<Trainer<'c>> {
        let (h, w) = model.config.preset.image_size();
        let train = match (&config.data, config.scenes.is_empty()) {
            (Some(dir), true) => TrainData::rendered(dir, config.views, config.locations)?,
            (None, false) => TrainData::OnTheFly(Scenes::open(ctx, &config.scenes, config.scene_rig(h, w)?, config.scene_sampling())?),
            _ => return Err(Error::InvalidArgument("train: expected either a dataset (--data) or scene folders (--scene), not both".into())),
        };
        let val = config.val_data.as_deref().map(|dir| TrainData::rendered(dir, config.views, 0)).transpose()?;
        let val_items = val.as_ref().unwrap_or(&train).validation_items(config.views)?;
        let train_items = train.batch_items(config.seed, 1, 1, config.views);
        for (source, items) in [(&train, &train_items), (val.as_ref().unwrap_or(&train), &val_items)] {
            match source.image_size(items) {
                Some(size) if size != (h, w) => {
                    let what = if matches!(source, TrainData::OnTheFly(_)) { "the rig's views are" } else { "views of the dataset are" };
                    return Err(file_error(
                        source.source(),
                        format!(
                            "{what} {}×{}, but the {} preset runs at {h}×{w}: use a rig of that size (rigs/default-48x144.toml for tiny and small; the default rig for paper)",
                            size.0, size.1, model.config.preset
                        ),
                    ));
                }
                _ => {}
            }
        }
        (optimizer.schedule, optimizer.clip_norm) = (config.schedule(), config.clip_norm);
        // Last of the checks, first of the writes (it creates the folder).
        let _lock = if cluster.is_none_or(Cluster::is_root) { Some(crate::files::FolderLock::acquire(&files.dir)?) } else { None };
        Ok(Trainer { ctx, config, model, optimizer, files, train, val, val_items, best_val_imae: best, loss_curve: Vec::new(), val_curve: Vec::new(), cluster, _lock })
    }

    /// The train items of a rendered dataset (each a location's first V views), in the
    /// dataset's order; none for on-the-fly data.
    pub fn train_items(&self) -> &[Item] {
        match &self.train {
            TrainData::Rendered { items, .. } => items,
            TrainData::OnTheFly(_) => &[],
        }
    }

    /// The items of the batch of step `step` (counting from 1).
    pub fn batch_items(&self, step: u64) -> Vec<Item> {
        self.train.batch_items(self.config.seed, step, self.config.locations, self.config.views)
    }

    /// The views of the batch of step `step`, as device tensors: read, or rendered.
    pub fn batch(&self, step: u64) -> Result<crate::data::dataset::Batch> {
        self.train.load(self.ctx, &self.batch_items(step))
    }

    /// One training step (the next one) on its batch.
    pub fn step(&mut self) -> Result<StepReport> {
        let items = self.batch_items(self.optimizer.step + 1);
        match self.cluster.filter(|c| c.size() > 1) {
            Some(cluster) => self.step_distributed(cluster, &items),
            None => self.step_on(&items),
        }
    }

    /// One training step on the batch of `items`: one submission, the scalars back.
    pub fn step_on(&mut self, items: &[Item]) -> Result<StepReport> {
        let started = std::time::Instant::now();
        let step = self.optimizer.step + 1;
        let data = self.train.load(self.ctx, items)?;
        let data_seconds = started.elapsed().as_secs_f64();
        let batch = Batch::from_dataset(self.ctx, &data, items.len())?;
        let targets = Targets::from_dataset(self.ctx, &data)?;
        let mut s = Step::training(self.ctx, &self.model.params)?;
        let output = self.model.forward(&mut s, &batch)?;
        let parts = loss::record(&mut s, &self.model.params, &batch, &output, &targets)?;
        let grads = s.backward(&parts.total)?;
        let clip = s.optimize(&mut self.optimizer, &self.model.params, &grads)?;
        s.submit()?;
        let scalar = |v: &crate::autograd::Var| -> Result<f32> { Ok(v.value().download_f32()?[0]) };
        let total = scalar(&parts.total)?;
        let parts = [scalar(&parts.data)?, scalar(&parts.gradient)?, scalar(&parts.consistency)?, scalar(&parts.regulariser)?];
        self.report(step, total, parts, clip.download_f32()?[0], started, data_seconds)
    }

    /// The report of step `step` from its scalars (`parts`: data, gradient,
    /// consistency, regulariser); an error if the loss is not finite.
    fn report(&self, step: u64, total: f32, parts: [f32; 4], grad_norm: f32, started: std::time::Instant, data_seconds: f64) -> Result<StepReport> {
        let [data, gradient, consistency, regulariser] = parts;
        let seconds = started.elapsed().as_secs_f64();
        let report = StepReport { step, total, data, gradient, consistency, regulariser, lr: self.optimizer.schedule.lr(step), grad_norm, seconds, data_seconds };
        if !report.total.is_finite() {
            return Err(Error::InvalidArgument(format!("train: step {step}: the loss is {} (the last checkpoint is intact)", report.total)));
        }
        Ok(report)
    }

    /// The metrics of the current weights on the validation split (one location at a time).
    pub fn validate(&self) -> Result<Metrics> {
        let mut metrics = Metrics::default();
        let source = self.val.as_ref().unwrap_or(&self.train);
        for item in &self.val_items {
            let data = source.load(self.ctx, std::slice::from_ref(item))?;
            let batch = Batch::from_dataset(self.ctx, &data, 1)?;
            metrics.add(&self.model.predict(self.ctx, &batch)?, &data.hq_idepth.download_f32()?);
        }
        Ok(metrics)
    }

    /// Writes `path` with the weights, moments, step and the run's state.
    fn checkpoint(&self, path: &Path) -> Result<()> {
        let train = serde_json::json!({ "data": self.config.data_name(), "best_val_imae": self.best_val_imae });
        self.model.save_with(path, self.optimizer.step, train, SavedMoments::Of(self.optimizer.moments()))
    }

    /// Keeps the rows of metrics.csv up to `step` (those of steps after the checkpoint
    /// are run again), dropping a half-written last line: one without its newline, or
    /// with fewer fields.
    fn truncate_metrics(&mut self, step: u64) -> Result<()> {
        let path = self.files.metrics();
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let complete = &text[..text.rfind('\n').map_or(0, |end| end + 1)];
        let mut kept = vec![CSV_HEADER.to_string()];
        for line in complete.lines().skip(1) {
            let fields: Vec<&str> = line.split(',').collect();
            let Some(s) = fields.first().and_then(|f| f.parse::<u64>().ok()) else { continue };
            if fields.len() == CSV_HEADER.split(',').count() && s <= step {
                kept.push(line.to_string());
                if let Ok(loss) = fields[1].parse::<f64>() {
                    self.loss_curve.push((s as f64, loss));
                }
                if let Ok(imae) = fields[9].parse::<f64>() {
                    self.val_curve.push((s as f64, imae));
                }
            }
        }
        crate::files::write_atomically(&path, (kept.join("\n") + "\n").as_bytes())
    }

    fn append_metrics(&self, r: &StepReport, val: Option<&Metrics>) -> Result<()> {
        let path = self.files.metrics();
        let mut line = format!("{},{},{},{},{},{},{},{},{:.4}", r.step, r.total, r.data, r.gradient, r.consistency, r.regulariser, r.lr, r.grad_norm, r.seconds);
        match val {
            Some(m) => {
                line += &format!(",{},{}", m.imae(), m.irmse());
                for i in 0..THRESHOLDS.len() {
                    line += &format!(",{}", m.thacc(i));
                }
            }
            None => line += &",".repeat(2 + THRESHOLDS.len()),
        }
        crate::files::append_line(&path, &line)
    }

    /// Trains up to the configured number of steps; `report` sees every step (and the
    /// validation metrics on the steps that have them).
    pub fn run(&mut self, report: &mut dyn FnMut(&StepReport, Option<&Metrics>)) -> Result<()> {
        self.run_until(self.config.steps, report)
    }

    /// [`Trainer::run`] up to step `last` (at most the configured steps).
    pub fn run_until(&mut self, last: u64, report: &mut dyn FnMut(&StepReport, Option<&Metrics>)) -> Result<()> {
        while self.optimizer.step < last.min(self.config.steps) {
            let r = self.step()?;
            let step = r.step;
            if !self.is_root() {
                // Rank 0 alone validates and writes; the others go on to the next step.
                report(&r, None);
                continue;
            }
            let val = if step % self.config.val_every == 0 || step == self.config.steps { Some(self.validate()?) } else { None };
            self.append_metrics(&r, val.as_ref())?;
            self.loss_curve.push((step as f64, f64::from(r.total)));
            if let Some(m) = &val {
                self.val_curve.push((step as f64, m.imae()));
                if self.best_val_imae.is_none_or(|best| m.imae() < best) {
                    self.best_val_imae = Some(m.imae());
                    self.checkpoint(&self.files.best())?;
                }
                crate::plot::curves_plot(&self.files.curves(), &self.loss_curve, &self.val_curve)?;
            }
            if step % self.config.checkpoint_every == 0 || step == self.config.steps {
                self.checkpoint(&self.files.last())?;
            }
            report(&r, val.as_ref());
        }
        Ok(())
    }
}
