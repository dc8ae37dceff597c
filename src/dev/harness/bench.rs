//! Benchmarks of the ops at the network's shapes, which `mvrefine bench ops` and the
//! criterion bench (`cargo bench --bench ops`) run. Each op module lists its cases in
//! its `checks::DEV` (`dev::registry::benches` gathers them); a case prepares its
//! tensors once and returns a closure that records one run of the op.

use crate::error::Result;
use crate::vk::{Context, Recorder};

/// The device a benchmark ran on, as its header and JSON name it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchDevice {
    pub name: String,
    /// Driver name and version (`llvmpipe Mesa 25.0.7 (LLVM 15.0.6)`).
    pub driver: String,
}

impl BenchDevice {
    pub fn of(info: &crate::vk::DeviceInfo) -> BenchDevice {
        BenchDevice { name: info.name.clone(), driver: info.driver_line() }
    }

    /// `device: NAME (DRIVER)`, the first line of every benchmark.
    pub fn header(&self) -> String {
        format!("device: {} ({})", self.name, self.driver)
    }
}

/// What `--json` writes: the device beside the rows.
#[derive(serde::Serialize)]
pub struct BenchReport<'a, R: serde::Serialize> {
    pub device: &'a BenchDevice,
    pub rows: &'a [R],
}

/// How much work one run does, for GFLOP/s or GB/s.
#[derive(Clone, Copy, Debug)]
pub enum Work {
    Flops(f64),
    Bytes(f64),
}

/// Records one run of the op on tensors prepared in advance.
pub type RecordRun = Box<dyn FnMut(&mut Recorder<'_>) -> Result<()>>;

pub struct OpBench {
    /// `op/shape`, e.g. `elu/2x16x96x288`.
    pub name: &'static str,
    pub prepare: fn(&Context) -> Result<(Work, RecordRun)>,
}

/// Uniform values in [-1, 1] from a fixed seed, for benchmark inputs.
pub fn inputs(n: usize) -> Vec<f32> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(super::SEED);
    (0..n).map(|_| rng.random_range(-1.0f32..=1.0)).collect()
}

/// A tensor of `dims` filled with [`inputs`].
pub fn input_tensor(ctx: &Context, dims: &[usize]) -> Result<crate::tensor::Tensor> {
    ctx.tensor_from_f32(dims, &inputs(dims.iter().product()))
}

/// One measured bench case (from [`measure`]).
pub struct Measured {
    pub name: &'static str,
    pub work: Work,
    /// Median wall time of one run (record, submit, wait), in seconds.
    pub median_seconds: f64,
    pub runs: usize,
    /// The kernels that one run dispatches (the variants the op picked).
    pub kernels: Vec<&'static str>,
}

impl Measured {
    /// GFLOP/s or GB/s, with its unit.
    pub fn rate(&self) -> (f64, &'static str) {
        match self.work {
            Work::Flops(f) => (f / self.median_seconds * 1e-9, "GFLOP/s"),
            Work::Bytes(b) => (b / self.median_seconds * 1e-9, "GB/s"),
        }
    }
}

/// Runs each of `cases`: one warm-up run (pipelines are compiled on first use), then
/// `runs` timed runs; reports the median.
pub fn measure<'c>(ctx: &Context, cases: impl Iterator<Item = &'c OpBench>, runs: usize, mut on_case: impl FnMut(&Measured)) -> Result<Vec<Measured>> {
    let mut out = Vec::new();
    for case in cases {
        let (work, mut run) = (case.prepare)(ctx)?;
        let t = time_runs(ctx, runs, &mut run)?;
        let m = Measured { name: case.name, work, median_seconds: t.median_seconds, runs: t.runs, kernels: t.kernels };
        on_case(&m);
        out.push(m);
    }
    Ok(out)
}

/// The copy cases (ops::copy's kernel and the driver's buffer copy), whose best
/// bandwidth `mvrefine bench` rates every other memory-bound case against.
pub fn is_copy(name: &str) -> bool {
    name.starts_with("copy/") || name.starts_with("copy_buffer/")
}

/// What [`time_runs`] measured.
pub struct Timing {
    /// The first run (record, submit, wait), which creates the pipelines it needs.
    pub first_seconds: f64,
    /// Median of the timed runs after it.
    pub median_seconds: f64,
    pub runs: usize,
    /// The host's part of the first and the median run: recording and submitting, with
    /// waiting for the pipelines a submission needs (less noisy than the device's part).
    pub first_host_seconds: f64,
    pub median_host_seconds: f64,
    /// The kernels that one run dispatches, and how many dispatches it records.
    pub kernels: Vec<&'static str>,
    pub dispatches: usize,
}

/// Times `run`: one first (warm-up) run, then `runs` (at least 1) timed runs, each
/// recorded into one recorder, submitted and waited for.
pub fn time_runs(ctx: &Context, runs: usize, run: &mut dyn FnMut(&mut Recorder<'_>) -> Result<()>) -> Result<Timing> {
    let (mut kernels, mut dispatches) = (Vec::new(), 0);
    let mut once = || -> Result<(f64, f64)> {
        let started = std::time::Instant::now();
        let host_seconds;
        (kernels, dispatches, host_seconds) = run_once(ctx, run)?;
        Ok((started.elapsed().as_secs_f64(), host_seconds))
    };
    let (first_seconds, first_host_seconds) = once()?;
    let timed = (0..runs.max(1)).map(|_| once()).collect::<Result<Vec<(f64, f64)>>>()?;
    let median = |pick: fn(&(f64, f64)) -> f64| {
        let mut v: Vec<f64> = timed.iter().map(pick).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Ok(Timing {
        first_seconds,
        median_seconds: median(|t| t.0),
        runs: timed.len(),
        first_host_seconds,
        median_host_seconds: median(|t| t.1),
        kernels,
        dispatches,
    })
}

/// Records `run` into one recorder, submits it and waits for the device; returns the
/// kernels it dispatched (each once, in order), the number of dispatches, and the
/// seconds until it was submitted.
pub fn run_once(ctx: &Context, run: &mut dyn FnMut(&mut Recorder<'_>) -> Result<()>) -> Result<(Vec<&'static str>, usize, f64)> {
    let started = std::time::Instant::now();
    let mut rec = ctx.recorder()?;
    run(&mut rec)?;
    let (kernels, dispatches) = (rec.kernel_names().to_vec(), rec.dispatch_count());
    rec.submit()?;
    let host_seconds = started.elapsed().as_secs_f64();
    ctx.wait_idle()?;
    Ok((kernels, dispatches, host_seconds))
}
