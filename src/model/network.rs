//! The whole network on the device: per-view input normalisation, the encoder, the
//! aggregation of every location's views at S0..S3 and E, the decoder and the output,
//! recorded into one [`Step`]; its parameters, checkpoints and optimiser are
//! [`crate::nn`]'s.

use super::aggregation;
use super::arch::{self, Architecture, Init, INPUT_CHANNELS, SIZE_MULTIPLE};
use super::blocks;
use super::config::ModelConfig;
use super::geometry::{LocationGeometry, LocationPairs, LocationViews, Pose};
use super::transform;
use crate::autograd::Var;
use crate::error::{bad_argument, mismatch, Error, Result};
use crate::ops::conv2d::Conv2dParams;
use crate::ops::{concat, copy, normalize};
use crate::tensor::{DType, Tensor};
use crate::nn::checkpoint::{self, CheckpointInfo, SavedMoments};
use crate::nn::{Optimizer, Parameters, Step};
use crate::vk::Context;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// A batch of B locations × V views, on the device (location-major: view v of
/// location b is `b·V + v`). Made by [`Batch::new`], which checks it and uploads what
/// each location's geometry needs from the host.
pub struct Batch {
    pub locations: usize,
    pub views: usize,
    /// `[B·V, 8, H, W]`: the raw channels as rendered (the network normalises d_lq).
    pub features: Tensor,
    /// `[B·V, 1, H, W]` u32 triangle ids, full resolution.
    pub ids: Tensor,
    /// fx, fy, cx, cy per view.
    pub intrinsics: Vec<[f64; 4]>,
    /// world_from_camera per view.
    pub poses: Vec<Pose>,
    /// Per location (where V ≥ 2): its pairs and the MLP's pose inputs.
    pub pairs: Vec<LocationPairs>,
}

impl Batch {
    pub fn new(ctx: &Context, locations: usize, views: usize, features: Tensor, ids: Tensor, intrinsics: Vec<[f64; 4]>, poses: Vec<Pose>) -> Result<Batch> {
        let mut batch = Batch { locations, views, features, ids, intrinsics, poses, pairs: Vec::new() };
        batch.check_tensors()?;
        if views > 1 {
            for b in 0..locations {
                let range = b * views..(b + 1) * views;
                batch.pairs.push(LocationPairs::new(ctx, &batch.intrinsics[range.clone()], &batch.poses[range])?);
            }
        }
        Ok(batch)
    }

    /// The network's batch of a dataset batch of `locations` locations (its views
    /// location-major, V = views / locations each): features, ids and geometry.
    pub fn from_dataset(ctx: &Context, data: &crate::data::dataset::Batch, locations: usize) -> Result<Batch> {
        let n = data.views.len();
        if locations == 0 || !n.is_multiple_of(locations) {
            return Err(mismatch("batch", "views of the dataset batch", format!("a multiple of {locations} locations"), n));
        }
        let intrinsics = data.views.iter().map(|v| [v.intrinsics.fx, v.intrinsics.fy, v.intrinsics.cx, v.intrinsics.cy]).collect();
        let poses = data.views.iter().map(|v| std::array::from_fn(|r| std::array::from_fn(|c| v.world_from_camera[4 * r + c]))).collect();
        Batch::new(ctx, locations, n / locations, data.lq.clone(), data.lq_ids.clone(), intrinsics, poses)
    }

    /// Checks that the tensors, the geometry and the pairs agree with B and V.
    fn check(&self) -> Result<()> {
        self.check_tensors()?;
        if self.pairs.len() != if self.views > 1 { self.locations } else { 0 } {
            return Err(mismatch("batch", "pairs", "one set per location (made by Batch::new)", self.pairs.len()));
        }
        Ok(())
    }

    fn check_tensors(&self) -> Result<()> {
        let n = self.locations * self.views;
        if n == 0 {
            return Err(Error::InvalidArgument("batch: at least one location of at least one view is needed".into()));
        }
        let &[fn_, c, h, w] = self.features.dims() else {
            return Err(mismatch("batch", "shape of features", "[B·V, 8, H, W]", self.features.shape()));
        };
        if fn_ != n || c != INPUT_CHANNELS {
            return Err(mismatch("batch", "shape of features", format!("[{n}, {INPUT_CHANNELS}, H, W]"), self.features.shape()));
        }
        if h % SIZE_MULTIPLE != 0 || w % SIZE_MULTIPLE != 0 {
            return Err(mismatch("batch", "image size H×W", format!("sides that are multiples of {SIZE_MULTIPLE} (four stride-2 stages)"), format!("{h}×{w}")));
        }
        if self.ids.dims() != [n, 1, h, w] || self.ids.dtype() != DType::U32 {
            return Err(mismatch("batch", "ids", format!("u32 [{n}, 1, {h}, {w}]"), format!("{} {}", self.ids.dtype(), self.ids.shape())));
        }
        if self.intrinsics.len() != n || self.poses.len() != n {
            return Err(mismatch("batch", "intrinsics and poses", format!("{n} each"), format!("{} and {}", self.intrinsics.len(), self.poses.len())));
        }
        Ok(())
    }
}

/// What one forward gives: Δ* and d* = max(d_lq + Δ*, 0), both `[B·V, 1, H, W]`.
pub struct Output {
    pub delta: Var,
    pub idepth: Var,
    /// Each location's geometry (masks included), for the losses and the tests.
    pub geometry: Vec<LocationGeometry>,
}

/// How the final conv (`decoder.out.conv`, → Δ̂) starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputInit {
    /// PyTorch's default, like every other conv.
    Default,
    /// Weight and bias zero: the untrained model returns Δ* = 0, i.e. d* = d_lq, so
    /// training starts from the uncorrected error instead of from noise of the size of
    /// each view's d_lq spread (the training default; docs/model.md).
    Zero,
}

impl std::str::FromStr for OutputInit {
    type Err = Error;
    fn from_str(s: &str) -> Result<OutputInit> {
        match s {
            "default" => Ok(OutputInit::Default),
            "zero" => Ok(OutputInit::Zero),
            _ => Err(bad_argument("`output_init`", "`default` or `zero`", crate::files::excerpt(s))),
        }
    }
}

pub struct Model {
    pub config: ModelConfig,
    pub arch: Architecture,
    pub params: Parameters,
}

impl Model {
    /// Freshly initialised weights (PyTorch's defaults, MODEL.md's MLP exception),
    /// drawn in [`arch::parameters`] order from a ChaCha8 stream seeded by `seed`.
    pub fn init(ctx: &Context, config: ModelConfig, seed: u64) -> Result<Model> {
        Model::init_with(ctx, config, seed, OutputInit::Default)
    }

    /// [`Model::init`], with the final conv's initialisation chosen by `output`
    /// (the same stream is drawn either way, so every other weight is the same).
    pub fn init_with(ctx: &Context, config: ModelConfig, seed: u64, output: OutputInit) -> Result<Model> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut params = Parameters::new();
        for spec in arch::parameters(&config) {
            let n: usize = spec.dims.iter().product();
            let mut uniform = |bound: f32| -> Vec<f32> { (0..n).map(|_| bound * (2.0 * rng.random::<f32>() - 1.0)).collect() };
            let values = match spec.init {
                Init::KaimingUniform { fan_in } | Init::Bias { fan_in } => uniform(1.0 / (fan_in as f32).sqrt()),
                Init::ScaledKaimingUniform { fan_in, scale } => uniform(1.0 / (fan_in as f32).sqrt()).into_iter().map(|v| v * scale).collect(),
                Init::Ones => vec![1.0; n],
                Init::Zeros => vec![0.0; n],
                Init::IdentityFilter => {
                    let cols = arch::AGGREGATION_WIDTH + arch::POINT_CHANNELS;
                    (0..n).map(|e| if e % cols == e / cols { 1.0 } else { 0.0 }).collect()
                }
            };
            let values = if output == OutputInit::Zero && arch::output_conv().contains(&spec.name) { vec![0.0; n] } else { values };
            params.add(ctx, &spec.name, &spec.dims, &values, spec.regularised)?;
        }
        Ok(Model { config, arch: Architecture::new(config.preset), params })
    }

    /// The model a checkpoint holds: its config from the metadata, then its weights.
    pub fn load(ctx: &Context, path: &Path) -> Result<Model> {
        Model::load_with_info(ctx, path).map(|(model, _)| model)
    }

    /// [`Model::load`], with the checkpoint's step and config metadata (Adam's moments,
    /// if the file has them, are not read).
    pub fn load_with_info(ctx: &Context, path: &Path) -> Result<(Model, CheckpointInfo)> {
        let model = Model::of_checkpoint(ctx, path)?;
        let info = checkpoint::load(path, &model.params, None)?;
        Ok((model, info))
    }

    /// The model of a checkpoint and an optimiser (at the checkpoint's step) with the
    /// checkpoint's Adam moments (zero where the file has the weights alone), to go on
    /// training.
    pub fn load_for_training(ctx: &Context, path: &Path) -> Result<(Model, Optimizer, CheckpointInfo)> {
        let model = Model::of_checkpoint(ctx, path)?;
        let mut optimizer = Optimizer::new(ctx, &model.params)?;
        let info = checkpoint::load(path, &model.params, Some(optimizer.moments()))?;
        optimizer.step = info.step;
        Ok((model, optimizer, info))
    }

    /// The model of a checkpoint's `config.model` metadata, its weights not yet read.
    fn of_checkpoint(ctx: &Context, path: &Path) -> Result<Model> {
        let config = checkpoint::read_config(path)?;
        let model_config = config.get("model").ok_or_else(|| Error::file(path, "metadata field `config.model` is missing: not a model checkpoint"))?;
        Model::init(ctx, ModelConfig::from_json(model_config, path)?, 0)
    }

    /// Writes the weights with zero Adam moments (a fresh optimiser's) and `step`
    /// atomically: a checkpoint that training starts from as from these weights.
    pub fn save(&self, path: &Path, step: u64) -> Result<()> {
        self.save_with(path, step, serde_json::Value::Null, SavedMoments::Zero)
    }

    /// Writes the weights, `moments`, `step` and a training run's state under
    /// `config.train` (if not null) atomically. With [`SavedMoments::None`], the weights
    /// alone: what is shipped, a third of a checkpoint's size.
    pub fn save_with(&self, path: &Path, step: u64, train: serde_json::Value, moments: SavedMoments<'_>) -> Result<()> {
        checkpoint::save(path, &self.params, moments, step, &self.metadata(train))
    }

    /// A checkpoint's `config` metadata: the model, and the run's state if not null.
    fn metadata(&self, train: serde_json::Value) -> serde_json::Value {
        let mut config = serde_json::json!({ "model": self.config.to_json() });
        if !train.is_null() {
            config["train"] = train;
        }
        config
    }

    /// d* of `batch` (inference: one submission, downloaded), for evaluation.
    pub fn predict(&self, ctx: &Context, batch: &Batch) -> Result<Vec<f32>> {
        let mut step = Step::inference(ctx, &self.params)?;
        let output = self.forward(&mut step, batch)?;
        step.submit()?;
        output.idepth.value().download_f32()
    }

    /// Records the forward of `batch` into `step`.
    pub fn forward(&self, step: &mut Step<'_>, batch: &Batch) -> Result<Output> {
        batch.check()?;
        let (b, v) = (batch.locations, batch.views);
        let rec = &mut step.rec;
        rec.set_phase("encoder");
        let (normalised, stats) = normalize::normalize_input(rec, &batch.features)?;
        let d_lq = concat::channel(rec, &batch.features, 0)?;

        // Geometry and the transform's filters, per location.
        let mut geometry = Vec::new();
        let mut filters = Vec::new();
        if self.config.aggregation != super::Aggregation::None && v > 1 {
            step.rec.set_phase("geometry");
            for loc in 0..b {
                let (idepth, ids) = (location_views(&mut step.rec, &d_lq, loc, v)?, location_views(&mut step.rec, &batch.ids, loc, v)?);
                let views = LocationViews { idepth: &idepth, ids: &ids };
                let pairs = &batch.pairs[loc];
                let g = LocationGeometry::new(&mut step.rec, pairs, &views, self.arch.stages.len() as u32)?;
                // The transform's W per pair, shared by the five scales: part of the aggregation.
                step.rec.set_phase("aggregation");
                let w = if self.config.has_transform() { pairs.pose_entries.iter().map(|p| transform::filters(step, p)).collect::<Result<Vec<_>>>()? } else { Vec::new() };
                step.rec.set_phase("geometry");
                geometry.push(g);
                filters.push(w);
            }
        }

        // Encoder per view; every stage's output aggregated per location.
        let mut x = step.data(normalised);
        let mut skips = Vec::new();
        for stage in &self.arch.stages {
            step.rec.set_phase("encoder");
            for block in &stage.blocks {
                x = blocks::forward(step, block, &x)?;
            }
            step.rec.set_phase("aggregation");
            let aggregated = if geometry.is_empty() {
                x.clone()
            } else {
                let per_location = if b == 1 { vec![x.clone()] } else { step.split_batch(&x, &vec![v; b])? };
                let mut outs = Vec::with_capacity(b);
                for (loc, f) in per_location.iter().enumerate() {
                    outs.push(aggregation::aggregate(step, &self.config, stage, &geometry[loc], &filters[loc], f)?);
                }
                if b == 1 { outs.swap_remove(0) } else { step.concat_batch(&outs.iter().collect::<Vec<_>>())? }
            };
            skips.push(aggregated);
        }

        // Decoder: up-projections, each concatenated with its aggregated skip.
        step.rec.set_phase("decoder");
        let mut y = skips.pop().expect("five stages");
        for up in &self.arch.ups {
            let u = blocks::forward(step, &up.block, &y)?;
            y = step.concat(&[&u, &skips[up.skip]])?;
        }
        for block in &self.arch.out_blocks {
            y = blocks::forward(step, block, &y)?;
        }
        let delta_hat = step.conv(&y, &arch::output_conv(), Conv2dParams::same(3, 1), true)?;
        let delta = step.scale_back(&delta_hat, &stats)?;
        let d_lq = step.data(d_lq);
        let sum = step.add(&d_lq, &delta)?;
        let idepth = step.relu(&sum)?;
        step.rec.set_phase("");
        Ok(Output { delta, idepth, geometry })
    }
}

/// Views `loc·V .. (loc+1)·V` of a `[B·V, ...]` tensor (the tensor itself if B = 1),
/// a copy recorded into `rec`: the data of one location (not on the tape).
pub fn location_views(rec: &mut crate::vk::Recorder<'_>, t: &Tensor, loc: usize, v: usize) -> Result<Tensor> {
    let n = t.dims()[0];
    if n == v {
        return Ok(t.clone());
    }
    let mut dims = t.dims().to_vec();
    dims[0] = v;
    let out = rec.tensor(&dims, t.dtype())?;
    let per = t.numel() / n;
    copy::copy_range(rec, t, loc * v * per, &out, 0, v * per)?;
    Ok(out)
}
