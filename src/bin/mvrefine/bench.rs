//! `mvrefine bench`: the ops at the network's shapes (rated against the copy bandwidth
//! of the same run), and its modes: the convs, the whole forward, the training step.

use super::{progress_bar, show_progress};
use clap::Subcommand;
use mvrefine::dev::harness::bench::{BenchDevice, BenchReport};
use mvrefine::vk::{self, Context};
use mvrefine::Error;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum BenchMode {
    /// The network's forward of one location per number of views and mode: median time,
    /// rate, ratio to the single-view baseline at the same V (alternating runs), peak
    /// activation memory, and the device time of encoder, geometry, aggregation, decoder.
    Forward {
        /// paper, small or tiny (MODEL.md).
        #[arg(long, default_value = "paper")]
        preset: String,
        /// Comma-separated numbers of views per location.
        #[arg(long, default_value = "1,2,4,8")]
        views: String,
        /// Comma-separated aggregations (the baseline `none` is always measured).
        #[arg(long, default_value = "none,average,attention")]
        aggregation: String,
        /// Comma-separated feature transforms of the aggregated modes.
        #[arg(long, default_value = "off,fused,literal")]
        transform: String,
        /// Timed runs per configuration.
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Also write the rows as JSON.
        #[arg(long, value_name = "FILE")]
        json: Option<PathBuf>,
    },
    /// Every conv of one 4-view forward of a preset, per distinct shape and pass (median
    /// ms, GFLOP/s, kernel), the totals, the pipelines' startup cost, and the whole
    /// forward and backward sets each in one submission.
    Convs {
        /// paper, small or tiny (MODEL.md).
        #[arg(long, default_value = "paper")]
        preset: String,
        /// Timed runs per case.
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// all, or a comma-separated list of forward, grad-input, grad-weight.
        #[arg(long, default_value = "all")]
        pass: String,
        /// Only the startup figure: the whole forward and backward sets, each recorded into
        /// one submission as the network runs, first run against the next (no per-case table).
        #[arg(long)]
        startup: bool,
        /// Print each distinct conv's plan per pass (its kernels, specialization constants
        /// and workgroups on this device) instead of timing them.
        #[arg(long)]
        plans: bool,
    },
    /// One training step (forward, loss, backward, clipping, Adam) of a batch of
    /// `locations` × `views` views per configuration, the configurations alternating:
    /// first and median step time, ratio to the baseline's step.
    TrainStep {
        /// paper, small or tiny (MODEL.md).
        #[arg(long, default_value = "paper")]
        preset: String,
        /// Locations per batch (MODEL.md's training batch: 4).
        #[arg(long, default_value_t = 4)]
        locations: usize,
        /// Views per location (MODEL.md's training batch: 4).
        #[arg(long, default_value_t = 4)]
        views: usize,
        /// Comma-separated aggregations (the baseline `none` is always measured).
        #[arg(long, default_value = "none,average,attention")]
        aggregation: String,
        /// Comma-separated feature transforms of the aggregated modes.
        #[arg(long, default_value = "fused")]
        transform: String,
        /// Timed steps per configuration (after one that creates the pipelines).
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Also write the rows as JSON.
        #[arg(long, value_name = "FILE")]
        json: Option<PathBuf>,
    },
    /// The per-location latency of an embedding (render a rig's 4 views of a synthetic
    /// street, correct them in one forward) through the Rust API and through the C ABI,
    /// alternating runs: medians and the C ABI's overhead (docs/embedding.md).
    Embed {
        /// Comma-separated presets (freshly initialised weights).
        #[arg(long, default_value = "tiny,paper")]
        preset: String,
        /// Timed locations per side and preset (after one that creates the pipelines).
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Also write the rows as JSON.
        #[arg(long, value_name = "FILE")]
        json: Option<PathBuf>,
    },
}



/// Runs `mvrefine bench [MODE]`.
pub fn bench(mode: Option<BenchMode>, filter: Option<&str>, runs: usize) -> mvrefine::Result<()> {
    match mode {
        Some(BenchMode::Convs { preset, runs, pass, startup, plans }) => bench_convs(&preset, runs, &pass, startup, plans),
        Some(BenchMode::Forward { preset, views, aggregation, transform, runs, json }) => bench_forward(&preset, &views, &aggregation, &transform, runs, json.as_deref()),
        Some(BenchMode::TrainStep { preset, locations, views, aggregation, transform, runs, json }) => {
            let opts = mvrefine::dev::train_bench::Options { preset: preset.parse()?, locations, views, aggregations: list("aggregation", &aggregation)?, transforms: list("transform", &transform)?, runs };
            bench_train_step(&opts, json.as_deref())
        }
        Some(BenchMode::Embed { preset, runs, json }) => {
            let (device, rows) = mvrefine::api::embed_bench::run(&list("preset", &preset)?, runs, &mut |line| println!("{line}"))?;
            write_json(json.as_deref(), &device, &rows)
        }
        None => bench_ops(filter, runs),
    }
}

fn bench_ops(filter: Option<&str>, runs: usize) -> mvrefine::Result<()> {
    use mvrefine::dev::harness::bench::{is_copy, measure, Measured, Work};
    use mvrefine::dev::registry::benches;
    let ctx = super::device_context()?;
    println!("{}; median of {runs} runs each (record, submit, wait)", BenchDevice::of(ctx.info()).header());
    println!("{:<40} {:>12} {:>16} {:>9} {:>9}  kernels", "case", "median ms", "rate", "of kernel", "of driver");
    let row = |m: &Measured, shares: Option<(f64, f64)>| {
        let (rate, unit) = m.rate();
        let (kernel, driver) = shares.map(|(k, d)| (format!("{:.0}%", 100.0 * k), format!("{:.1}%", 100.0 * d))).unwrap_or_default();
        println!("{:<40} {:>12.3} {:>8.2} {unit:<7} {kernel:>9} {driver:>9}  {}", m.name, m.median_seconds * 1e3, rate, m.kernels.join(" "));
    };
    // The copy bandwidths first, in the same run: the yardsticks of the memory-bound
    // cases (the copy kernel, and the driver's vkCmdCopyBuffer).
    let copies = measure(&ctx, benches().filter(|c| is_copy(c.name)), runs, |m| row(m, None))?;
    let copy_rate = |driver: bool| copies.iter().filter(|m| m.name.starts_with("copy_buffer/") == driver).map(|m| m.rate().0).fold(0.0, f64::max);
    let (kernel_rate, driver_rate) = (copy_rate(false), copy_rate(true));
    let shares = |m: &Measured| matches!(m.work, Work::Bytes(_)).then(|| (m.rate().0 / kernel_rate, m.rate().0 / driver_rate));
    let selected = |name: &str| !is_copy(name) && filter.is_none_or(|f| name.contains(f));
    let measured = measure(&ctx, benches().filter(|c| selected(c.name)), runs, |m| row(m, shares(m)))?;
    if measured.is_empty() && !filter.is_some_and(|f| copies.iter().any(|m| m.name.contains(f))) {
        return Err(Error::InvalidArgument(format!("no bench case matches {:?}", filter.unwrap_or_default())));
    }
    let all: Vec<(f64, f64)> = measured.iter().filter_map(shares).collect();
    if !all.is_empty() {
        let at_half = |pick: fn(&(f64, f64)) -> f64| all.iter().filter(|s| pick(s) >= 0.5).count();
        println!(
            "memory-bound cases at ≥ 50% of the copy: {} of {} against the copy kernel's {kernel_rate:.2} GB/s, {} against the driver copy's {driver_rate:.2} GB/s",
            at_half(|s| s.0),
            all.len(),
            at_half(|s| s.1)
        );
    }
    Ok(())
}

fn bench_convs(preset: &str, runs: usize, pass: &str, startup_only: bool, plans: bool) -> mvrefine::Result<()> {
    use mvrefine::dev::conv_bench::{self, Pass};
    let (preset, passes) = (preset.parse()?, Pass::parse_list(pass)?);
    let started = std::time::Instant::now();
    let ctx = super::device_context()?;
    if plans {
        conv_bench::plan_lines(ctx.info(), preset, &passes)?.iter().for_each(|line| println!("{line}"));
        return Ok(());
    }
    let opts = conv_bench::Options { preset, runs, passes, startup_only, context_seconds: started.elapsed().as_secs_f64() };
    let bar = progress_bar("{bar:30} {pos}/{len} ({elapsed}) {msg}");
    let mut progress = |done: usize, total: usize, case: &str| show_progress(&bar, done, total, case);
    conv_bench::report(&ctx, &opts, &mut progress, &mut |line| bar.suspend(|| println!("{line}")))?;
    bar.finish_and_clear();
    Ok(())
}

fn bench_forward(preset: &str, views: &str, aggregation: &str, transform: &str, runs: usize, json: Option<&Path>) -> mvrefine::Result<()> {
    use mvrefine::dev::forward_bench;
    let views = views
        .split(',')
        .map(|v| v.trim().parse::<usize>().ok().filter(|&v| (1..=64).contains(&v)).ok_or_else(|| Error::InvalidArgument(format!("--views {views:?}: expected numbers from 1 to 64, comma-separated"))))
        .collect::<mvrefine::Result<Vec<_>>>()?;
    let opts = forward_bench::Options { preset: preset.parse()?, views, aggregations: list("aggregation", aggregation)?, transforms: list("transform", transform)?, runs };
    let mut options = vk::Options::from_env();
    options.profile = true;
    let ctx = Context::with_options(options)?;
    let bar = progress_bar("{bar:30} {pos}/{len} ({elapsed}, {eta} left) {msg}");
    let mut progress = |done: usize, total: usize, what: &str| show_progress(&bar, done, total, what);
    let rows = forward_bench::run(&ctx, &opts, &mut progress, &mut |line| bar.suspend(|| println!("{line}")))?;
    bar.finish_and_clear();
    println!("the paper (Titan V): 11.3 Hz with 4 views aggregated against 12.6 Hz for the baseline, a ratio of 0.897");
    write_json(json, &BenchDevice::of(ctx.info()), &rows)
}

fn bench_train_step(opts: &mvrefine::dev::train_bench::Options, json: Option<&Path>) -> mvrefine::Result<()> {
    let ctx = super::device_context()?;
    let bar = progress_bar("{bar:30} {pos}/{len} ({elapsed}, {eta} left) {msg}");
    let mut progress = |done: usize, total: usize, what: &str| show_progress(&bar, done, total, what);
    let rows = mvrefine::dev::train_bench::run(&ctx, opts, &mut progress, &mut |line| bar.suspend(|| println!("{line}")))?;
    bar.finish_and_clear();
    write_json(json, &BenchDevice::of(ctx.info()), &rows)
}

/// Writes the device and the rows as JSON where `--json` asks for it (atomically).
fn write_json<R: serde::Serialize>(path: Option<&Path>, device: &BenchDevice, rows: &[R]) -> mvrefine::Result<()> {
    if let Some(path) = path {
        let text = serde_json::to_string_pretty(&BenchReport { device, rows }).map_err(|e| Error::Internal(format!("cannot write JSON: {e}")))?;
        mvrefine::files::write_atomically(path, text.as_bytes())?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// A comma-separated list of values of `T`, naming the option on error.
fn list<T: std::str::FromStr<Err = Error>>(option: &str, text: &str) -> mvrefine::Result<Vec<T>> {
    text.split(',').map(|p| p.trim().parse::<T>().map_err(|e| Error::InvalidArgument(format!("--{option}: {e}")))).collect()
}
