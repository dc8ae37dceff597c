//! `mvrefine bench forward`: the network's forward of one location, per number of views
//! and mode, timed as the product runs it (record, submit, wait; inputs already on the
//! device), with the rate's ratio to the single-view baseline (`none`) at the same V
//! measured in the same run — the configurations of one V alternate run by run, so a
//! change in the machine's speed hits them alike — the peak device memory of the
//! activations, and the split of the device time into encoder, geometry, aggregation
//! and decoder from timestamps (in separate runs: timestamps cost time), and from the
//! same timestamps the share of the device time outside the convolutions.

use crate::dev::harness::bench::BenchDevice;
use crate::error::{Error, Result};
use crate::model::{sample, Aggregation, Batch, Model, ModelConfig, Preset, Step, Transform};
use crate::vk::Context;

pub struct Options {
    pub preset: Preset,
    pub views: Vec<usize>,
    pub aggregations: Vec<Aggregation>,
    pub transforms: Vec<Transform>,
    pub runs: usize,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    pub preset: String,
    pub views: usize,
    pub aggregation: String,
    pub transform: String,
    pub runs: usize,
    pub median_ms: f64,
    pub rate_hz: f64,
    /// This rate over the baseline's (`none`) at the same V.
    pub ratio_to_baseline: f64,
    /// Device memory the forward's activations took at their peak (bytes).
    pub peak_activation_bytes: u64,
    pub parameter_bytes: u64,
    pub dispatches: usize,
    /// Device time per phase (ms) from timestamps, in a separate run.
    pub split_ms: Vec<(String, f64)>,
    /// Of the same run's device time: the convolutions' share (every `conv2d*` kernel,
    /// Winograd's transforms included) and the rest's.
    pub conv_ms: f64,
    pub non_conv_ms: f64,
    pub non_conv_share: f64,
}

/// Whether a kernel belongs to a convolution (the conv2d op's kernels, Winograd's
/// input, weight and output transforms included).
pub fn is_conv_kernel(name: &str) -> bool {
    name.starts_with("conv2d")
}

/// The configurations a bench compares: the baseline first, then every aggregation ×
/// transform.
pub(crate) fn configurations(preset: Preset, aggregations: &[Aggregation], transforms: &[Transform]) -> Vec<ModelConfig> {
    let mut out = vec![ModelConfig::new(preset, Aggregation::None, Transform::Off)];
    for &a in aggregations.iter().filter(|&&a| a != Aggregation::None) {
        out.extend(transforms.iter().map(|&t| ModelConfig::new(preset, a, t)));
    }
    out
}

/// One forward of `batch`, submitted and waited for; returns (seconds, dispatches).
fn forward_once(ctx: &Context, model: &Model, batch: &Batch, timestamps: bool) -> Result<(f64, usize)> {
    let started = std::time::Instant::now();
    let mut step = Step::inference(ctx, &model.params)?;
    step.rec.set_timestamps(timestamps);
    let out = model.forward(&mut step, batch)?;
    let dispatches = step.rec.dispatch_count();
    step.submit()?;
    ctx.wait_idle()?;
    drop(out);
    Ok((started.elapsed().as_secs_f64(), dispatches))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs the benchmark; `progress(done, total, what)` and `print(line)` report as it goes.
pub fn run(ctx: &Context, opts: &Options, progress: &mut dyn FnMut(usize, usize, &str), print: &mut dyn FnMut(&str)) -> Result<Vec<Row>> {
    if opts.views.contains(&0) || opts.runs == 0 {
        return Err(Error::InvalidArgument("bench forward: --views and --runs must be positive".into()));
    }
    let (h, w) = opts.preset.image_size();
    let configs = configurations(opts.preset, &opts.aggregations, &opts.transforms);
    let total = opts.views.len() * configs.len() * (opts.runs + 2);
    let mut done = 0;
    let mut rows = Vec::new();
    print(&format!("{}; {} preset at {h}×{w}, one location; median of {} runs, the modes of each V alternating", BenchDevice::of(ctx.info()).header(), opts.preset, opts.runs));
    print(&format!("{:>2} {:<10} {:<8} {:>10} {:>8} {:>8} {:>10} {:>6} {:>9}  split (device ms: encoder / geometry / aggregation / decoder)", "V", "aggregation", "transform", "median ms", "Hz", "ratio", "peak MiB", "disp.", "non-conv"));
    for &v in &opts.views {
        let batch = sample::wall(1, v, h, w).upload(ctx)?;
        let models = configs.iter().map(|&c| Model::init(ctx, c, 0)).collect::<Result<Vec<_>>>()?;
        // Warm-up (pipelines) and the peak memory of each, from an emptied pool.
        let mut peaks = Vec::new();
        let mut dispatches = Vec::new();
        for (model, config) in models.iter().zip(&configs) {
            progress(done, total, &format!("V={v} {} {}: warm-up", config.aggregation, config.transform));
            ctx.wait_idle()?;
            ctx.trim_pool()?;
            let before = ctx.memory().allocated_bytes;
            let mut step = Step::inference(ctx, &model.params)?;
            step.rec.set_timestamps(false);
            let out = model.forward(&mut step, &batch)?;
            dispatches.push(step.rec.dispatch_count());
            peaks.push(ctx.memory().allocated_bytes.saturating_sub(before));
            step.submit()?;
            ctx.wait_idle()?;
            drop(out);
            done += 1;
        }
        let mut times = vec![Vec::new(); models.len()];
        for run in 0..opts.runs {
            for (i, model) in models.iter().enumerate() {
                progress(done, total, &format!("V={v}: run {}/{}", run + 1, opts.runs));
                times[i].push(forward_once(ctx, model, &batch, false)?.0);
                done += 1;
            }
        }
        let (mut splits, mut kernel_times) = (Vec::new(), Vec::new());
        for model in &models {
            let (_, _) = (ctx.take_phase_times(), ctx.take_kernel_times());
            forward_once(ctx, model, &batch, true)?;
            splits.push(ctx.take_phase_times().unwrap_or_default());
            kernel_times.push(ctx.take_kernel_times().unwrap_or_default());
            done += 1;
        }
        let base_rate = 1.0 / median(times[0].clone());
        for (i, config) in configs.iter().enumerate() {
            let median_s = median(times[i].clone());
            let split_ms: Vec<(String, f64)> = ["encoder", "geometry", "aggregation", "decoder"]
                .iter()
                .map(|&p| (p.to_string(), splits[i].iter().filter(|s| s.0 == p).fold(0.0, |sum, s| sum + s.2 * 1e-6)))
                .collect();
            let device_ms = |conv: bool| kernel_times[i].iter().filter(|k| is_conv_kernel(k.0) == conv).fold(0.0, |sum, k| sum + k.2 * 1e-6);
            let (conv_ms, non_conv_ms) = (device_ms(true), device_ms(false));
            let row = Row {
                preset: opts.preset.name().into(),
                views: v,
                aggregation: config.aggregation.name().into(),
                transform: if config.aggregation == Aggregation::None { "-".into() } else { config.transform.name().into() },
                runs: opts.runs,
                median_ms: median_s * 1e3,
                rate_hz: 1.0 / median_s,
                ratio_to_baseline: (1.0 / median_s) / base_rate,
                peak_activation_bytes: peaks[i],
                parameter_bytes: models[i].params.iter().map(|p| p.value.bytes()).sum(),
                dispatches: dispatches[i],
                split_ms,
                conv_ms,
                non_conv_ms,
                non_conv_share: non_conv_ms / (conv_ms + non_conv_ms).max(f64::MIN_POSITIVE),
            };
            let split: Vec<String> = row.split_ms.iter().map(|(_, ms)| format!("{ms:.1}")).collect();
            print(&format!(
                "{:>2} {:<10} {:<8} {:>10.1} {:>8.2} {:>8.3} {:>10.1} {:>6} {:>8.1}%  {}",
                v,
                row.aggregation,
                row.transform,
                row.median_ms,
                row.rate_hz,
                row.ratio_to_baseline,
                row.peak_activation_bytes as f64 / (1 << 20) as f64,
                row.dispatches,
                100.0 * row.non_conv_share,
                split.join(" / ")
            ));
            rows.push(row);
        }
    }
    progress(total, total, "done");
    Ok(rows)
}
