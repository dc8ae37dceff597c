//! `mvrefine bench train-step`: one training step of the network (forward, the whole
//! loss of MODEL.md, backward, gradient clipping and Adam) on one batch of `locations`
//! × `views` views of [`sample::wall`], timed as the trainer runs it (record, submit,
//! wait; the batch and the targets already on the device), per configuration, the
//! configurations alternating run by run as in `bench forward`. The targets are for
//! timing only: d_hq = 1.01·d_lq (the pixel set V is the wall's, as a dataset's would be).
//! `tools/torch-bench/bench.py --train` times the same step in PyTorch.

use crate::dev::harness::bench::BenchDevice;
use crate::error::{Error, Result};
use crate::model::{sample, Aggregation, Preset, Step, Transform};
use crate::train::loss::{self, Targets};
use crate::nn::Optimizer;
use crate::vk::Context;

pub struct Options {
    pub preset: Preset,
    pub locations: usize,
    pub views: usize,
    pub aggregations: Vec<Aggregation>,
    pub transforms: Vec<Transform>,
    pub runs: usize,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    pub preset: String,
    pub locations: usize,
    pub views: usize,
    pub aggregation: String,
    pub transform: String,
    pub runs: usize,
    /// The first step (it creates the pipelines the step needs).
    pub first_ms: f64,
    pub median_ms: f64,
    /// The median step's time over the baseline's (`none`).
    pub ratio_to_baseline: f64,
    pub dispatches: usize,
    /// The total loss of the first step (the weights of `Model::init(.., 0)`).
    pub first_loss: f32,
}

/// The multiplier that makes the bench's high-quality target from d_lq.
pub const TARGET_SCALE: f32 = 1.01;

/// Runs the benchmark; `progress(done, total, what)` and `print(line)` report as it goes.
pub fn run(ctx: &Context, opts: &Options, progress: &mut dyn FnMut(usize, usize, &str), print: &mut dyn FnMut(&str)) -> Result<Vec<Row>> {
    if opts.locations == 0 || opts.views == 0 || opts.runs == 0 {
        return Err(Error::InvalidArgument("bench train-step: --locations, --views and --runs must be positive".into()));
    }
    let (h, w) = opts.preset.image_size();
    let (b, v) = (opts.locations, opts.views);
    let configs = super::forward_bench::configurations(opts.preset, &opts.aggregations, &opts.transforms);
    let input = sample::wall(b, v, h, w);
    let batch = input.upload(ctx)?;
    let hw = h * w;
    let channels = input.features.len() / (b * v * hw);
    let d_lq: Vec<f32> = (0..b * v).flat_map(|i| input.features[i * channels * hw..i * channels * hw + hw].iter().copied()).collect();
    let d_hq: Vec<f32> = d_lq.iter().map(|&d| TARGET_SCALE * d).collect();
    let targets = Targets::new(ctx, &d_lq, &d_hq, [b * v, 1, h, w])?;
    let mut models = configs.iter().map(|&c| crate::model::Model::init(ctx, c, 0).and_then(|m| Optimizer::new(ctx, &m.params).map(|o| (m, o)))).collect::<Result<Vec<_>>>()?;

    print(&format!("{}; {} preset at {h}×{w}, {b} locations × {v} views a step; median of {} steps, the configurations alternating", BenchDevice::of(ctx.info()).header(), opts.preset, opts.runs));
    print(&format!("{:<10} {:<8} {:>10} {:>10} {:>8} {:>6} {:>12}", "aggregation", "transform", "first ms", "median ms", "ratio", "disp.", "first loss"));
    let total = configs.len() * (opts.runs + 1);
    let mut done = 0;
    let (mut times, mut firsts, mut dispatches, mut losses) = (vec![Vec::new(); configs.len()], Vec::new(), Vec::new(), Vec::new());
    for run in 0..=opts.runs {
        for (i, (model, optimizer)) in models.iter_mut().enumerate() {
            progress(done, total, &format!("{} {}: step {}/{}", configs[i].aggregation, configs[i].transform, run, opts.runs));
            let started = std::time::Instant::now();
            let mut step = Step::training(ctx, &model.params)?;
            step.rec.set_timestamps(false);
            let output = model.forward(&mut step, &batch)?;
            let parts = loss::record(&mut step, &model.params, &batch, &output, &targets)?;
            let grads = step.backward(&parts.total)?;
            step.optimize(optimizer, &model.params, &grads)?;
            let count = step.rec.dispatch_count();
            step.submit()?;
            ctx.wait_idle()?;
            let seconds = started.elapsed().as_secs_f64();
            if run == 0 {
                firsts.push(seconds);
                dispatches.push(count);
                losses.push(parts.total.value().download_f32()?[0]);
            } else {
                times[i].push(seconds);
            }
            done += 1;
        }
    }
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let base = median(&times[0]);
    let mut rows = Vec::new();
    for (i, config) in configs.iter().enumerate() {
        let row = Row {
            preset: opts.preset.name().into(),
            locations: b,
            views: v,
            aggregation: config.aggregation.name().into(),
            transform: if config.aggregation == Aggregation::None { "-".into() } else { config.transform.name().into() },
            runs: opts.runs,
            first_ms: firsts[i] * 1e3,
            median_ms: median(&times[i]) * 1e3,
            ratio_to_baseline: median(&times[i]) / base,
            dispatches: dispatches[i],
            first_loss: losses[i],
        };
        print(&format!("{:<10} {:<8} {:>10.1} {:>10.1} {:>8.3} {:>6} {:>12.6}", row.aggregation, row.transform, row.first_ms, row.median_ms, row.ratio_to_baseline, row.dispatches, row.first_loss));
        rows.push(row);
    }
    progress(total, total, "done");
    Ok(rows)
}
