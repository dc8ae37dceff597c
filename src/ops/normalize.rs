//! Per-view input normalisation (MODEL.md, "Input"): for the network input
//! `[N, C, H, W]` (C = 8, channel 0 = d_lq; any C ≥ 1 is accepted), per view n, the
//! mean and population std of channel 0 over all H·W pixels (background included),
//! std clamped below at [`MIN_STD`]. The output is the input with channel 0 replaced by
//! `(d − mean)/std`; the other channels are copied. The statistics stay on the device
//! (`[N, 2]`: mean, std) for the scale-back of the network output, `Δ* = std·Δ̂` (the
//! mean is not added back: Δ is an error, not a depth), whose backward is
//! `dΔ̂ = std·dΔ*`.
//!
//! Gradients: none flow into the statistics. The input is data, not a parameter, so
//! [`normalize_input`] has no backward, and the scale-back's backward treats `std` as a
//! constant (no gradient through std to d_lq). Both directions of the scale-back are
//! the kernel `normalize_scale_back`.
//!
//! Precision: the statistics as group norm's ([`Tolerance::NORM`], blocked f32 sums
//! over H·W values, two passes); the scale-back is one multiply
//! ([`Tolerance::ONE_ROUNDING`]).

use crate::autograd::{Backward, Tape, Var};
use crate::check::{self, bench, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

/// The lower clamp of each view's std (MODEL.md).
pub const MIN_STD: f32 = 1e-6;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for NORMALIZE_STATS, NORMALIZE_APPLY {
        total: u32,
        hw: u32,
        channels: u32,
        views: u32,
        min_std: f32,
    }
}

fn nchw(op: &str, what: &str, t: &Tensor) -> Result<[usize; 4]> {
    t.expect_dtype(op, DType::F32)?;
    match *t.dims() {
        [n, c, h, w] => Ok([n, c, h, w]),
        _ => Err(mismatch(op, &format!("shape of {what}"), "[N, C, H, W]", t.shape())),
    }
}

fn expect_stats(op: &str, stats: &Tensor, views: usize) -> Result<()> {
    stats.expect_dtype(op, DType::F32)?;
    if stats.dims() != [views, 2] {
        return Err(mismatch(op, "shape of stats", format!("[{views}, 2] (mean, std per view)"), stats.shape()));
    }
    Ok(())
}

/// `out` (as `x`) and `stats` (`[N, 2]`: mean, std of channel 0 per view) from `x`.
pub fn normalize_input_into(rec: &mut Recorder<'_>, x: &Tensor, out: &Tensor, stats: &Tensor) -> Result<()> {
    let op = "normalize_input";
    let [n, c, h, w] = nchw(op, "x", x)?;
    x.expect_same(op, out)?;
    expect_stats(op, stats, n)?;
    let push = Push { total: x.numel() as u32, hw: (h * w) as u32, channels: c as u32, views: n as u32, min_std: MIN_STD };
    let bytes = bytemuck::bytes_of(&push);
    let grid = super::grid(rec, n as u64)?;
    rec.dispatch(ids::NORMALIZE_STATS, &[x, stats], bytes, grid)?;
    super::elementwise(rec, ids::NORMALIZE_APPLY, &[x, stats, out], bytes, push.total)
}

/// The allocating form of [`normalize_input_into`]: `(out, stats)`.
pub fn normalize_input(rec: &mut Recorder<'_>, x: &Tensor) -> Result<(Tensor, Tensor)> {
    let [n, ..] = nchw("normalize_input", "x", x)?;
    let out = rec.tensor(x.dims(), DType::F32)?;
    let stats = rec.tensor(&[n, 2], DType::F32)?;
    normalize_input_into(rec, x, &out, &stats)?;
    Ok((out, stats))
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct ScaleBackPush for NORMALIZE_SCALE_BACK {
        total: u32,
        per_view: u32,
    }
}

fn scale_by_std(rec: &mut Recorder<'_>, op: &str, x: &Tensor, stats: &Tensor, out: &Tensor) -> Result<()> {
    let [n, ..] = nchw(op, "input", x)?;
    x.expect_same(op, out)?;
    expect_stats(op, stats, n)?;
    let push = ScaleBackPush { total: x.numel() as u32, per_view: (x.numel() / n) as u32 };
    super::elementwise(rec, ids::NORMALIZE_SCALE_BACK, &[x, stats, out], bytemuck::bytes_of(&push), push.total)
}

/// `Δ* = std·Δ̂` per view, for `delta_hat` `[N, C, H, W]` (C = 1 for the network) and
/// the stats of [`normalize_input`].
pub fn scale_back_into(rec: &mut Recorder<'_>, delta_hat: &Tensor, stats: &Tensor, out: &Tensor) -> Result<()> {
    scale_by_std(rec, "scale_back", delta_hat, stats, out)
}

pub fn scale_back(rec: &mut Recorder<'_>, delta_hat: &Tensor, stats: &Tensor) -> Result<Tensor> {
    let out = rec.tensor(delta_hat.dims(), DType::F32)?;
    scale_back_into(rec, delta_hat, stats, &out)?;
    Ok(out)
}

/// The backward of [`scale_back_into`]: `dΔ̂ = std·dΔ*` (std is a constant).
pub fn scale_back_backward_into(rec: &mut Recorder<'_>, d_out: &Tensor, stats: &Tensor, d_delta_hat: &Tensor) -> Result<()> {
    scale_by_std(rec, "scale_back_backward", d_out, stats, d_delta_hat)
}

pub fn scale_back_backward(rec: &mut Recorder<'_>, d_out: &Tensor, stats: &Tensor) -> Result<Tensor> {
    let d = rec.tensor(d_out.dims(), DType::F32)?;
    scale_back_backward_into(rec, d_out, stats, &d)?;
    Ok(d)
}

/// Backward of the scale-back: `dΔ̂ = std·dΔ*` (no gradient into the statistics).
struct ScaleBackBackward {
    stats: Tensor,
}

impl Backward for ScaleBackBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(scale_back_backward(rec, dy, &self.stats)?)])
    }
}

/// `Δ* = std·Δ̂` on the tape; `stats` (`[N, 2]` of [`normalize_input`]) is a constant.
pub fn scale_back_var(tape: &mut Tape, rec: &mut Recorder<'_>, delta_hat: &Var, stats: &Tensor) -> Result<Var> {
    let y = scale_back(rec, delta_hat.value(), stats)?;
    Ok(tape.record(&[delta_hat], y, || ScaleBackBackward { stats: stats.clone() }))
}

// ---------------------------------------------------------------- f64 reference

/// Per view: (mean, clamped population std, mean |d|) of channel 0.
pub fn reference_stats(x: &[f64], dims: &[usize]) -> Vec<(f64, f64, f64)> {
    let (c, hw) = (dims[1], dims[2] * dims[3]);
    x.chunks(c * hw)
        .map(|view| {
            let d = &view[..hw];
            let mean = d.iter().sum::<f64>() / hw as f64;
            let var = d.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / hw as f64;
            (mean, var.sqrt().max(f64::from(MIN_STD)), d.iter().map(|v| v.abs()).sum::<f64>() / hw as f64)
        })
        .collect()
}

pub fn reference(x: &[f64], dims: &[usize]) -> Vec<f64> {
    let (c, hw) = (dims[1], dims[2] * dims[3]);
    let stats = reference_stats(x, dims);
    (0..x.len())
        .map(|i| {
            let (mean, std, _) = stats[i / (c * hw)];
            if (i / hw) % c == 0 { (x[i] - mean) / std } else { x[i] }
        })
        .collect()
}

/// `std[n]·x` per view (the scale-back, and its backward on a gradient).
pub fn reference_scale_back(x: &[f64], std: &[f64]) -> Vec<f64> {
    let per_view = x.len() / std.len();
    x.iter().enumerate().map(|(i, v)| std[i / per_view] * v).collect()
}

// ---------------------------------------------------------------- checks

/// Input shapes: one channel, odd sides, one pixel per view (std clamped), and the
/// presets' inputs (8 channels) for 4 views at 96×288 (paper) and 48×144 (small, tiny).
const SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[2, 8, 7, 13], &[3, 8, 1, 1], &[4, 8, 48, 144], &[4, 8, 96, 288]];
/// Scale-back shapes: the network output Δ̂ is one channel; also several channels.
const SCALE_SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[3, 1, 5, 3], &[2, 3, 7, 13], &[4, 1, 96, 288]];

/// Largest tensor whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;

fn check_normalize(cx: &mut CheckCx<'_>, dims: &[usize], constant_first_view: bool) -> Result<Comparison> {
    let mut data = cx.uniform(dims.iter().product());
    if constant_first_view {
        // A view whose d_lq is constant (all background): std is clamped, output 0.
        data[..dims[2] * dims[3]].fill(0.5);
    }
    let x = cx.ctx.tensor_from_f32(dims, &data)?;
    let mut rec = cx.ctx.recorder()?;
    let (out, stats) = normalize_input(&mut rec, &x)?;
    rec.submit()?;
    let x64 = check::to_f64(&data);
    let (c, hw) = (dims[1], dims[2] * dims[3]);
    let ref_stats = reference_stats(&x64, dims);
    let mut want = reference(&x64, dims);
    // Channel 0: the error of (d − mean)/std is relative to |out| (std's error) and to
    // (|d| + |mean| + mean|d|)/std (rounding of d − mean, the mean's error).
    let mut scale: Vec<f64> = (0..x64.len())
        .map(|i| {
            let (mean, std, mean_abs) = ref_stats[i / (c * hw)];
            if (i / hw) % c == 0 { want[i].abs() + (x64[i].abs() + mean.abs() + mean_abs) / std } else { x64[i].abs() }
        })
        .collect();
    for &(mean, std, mean_abs) in &ref_stats {
        want.extend([mean, std]);
        scale.extend([mean_abs, std + mean_abs + mean.abs()]);
    }
    let mut got = out.download_f32()?;
    got.extend(stats.download_f32()?);
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::NORM))
}

fn check_scale_back(cx: &mut CheckCx<'_>, dims: &[usize], backward_pass: bool) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let data = cx.uniform(n);
    // Stats as normalize_input leaves them: any mean, a positive std.
    let stats_data: Vec<f32> = cx.uniform(2 * dims[0]).chunks(2).flat_map(|p| [p[0], 0.1 + p[1].abs()]).collect();
    let std: Vec<f64> = stats_data.chunks(2).map(|p| f64::from(p[1])).collect();
    let x64 = check::to_f64(&data);
    let want = reference_scale_back(&x64, &std);
    if backward_pass && n <= FINITE_DIFFERENCE_MAX {
        // `data` is dΔ* here; the loss Σ dΔ*·(std·Δ̂) as a function of Δ̂.
        let point = check::to_f64(&cx.uniform(n));
        check::finite_difference("scale_back_backward", &point, &want, |p| {
            reference_scale_back(p, &std).iter().zip(&x64).map(|(y, d)| y * d).sum()
        })?;
    }
    let x = cx.ctx.tensor_from_f32(dims, &data)?;
    let stats = cx.ctx.tensor_from_f32(&[dims[0], 2], &stats_data)?;
    let mut rec = cx.ctx.recorder()?;
    let out = if backward_pass { scale_back_backward(&mut rec, &x, &stats)? } else { scale_back(&mut rec, &x, &stats)? };
    rec.submit()?;
    Ok(cx.compare(&out.download_f32()?, &want, None, Tolerance::ONE_ROUNDING))
}

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "normalize_input", shapes: SHAPES, run: |cx, d| check_normalize(cx, d, false) },
    Check { name: "normalize_input[flat view]", shapes: &[&[2, 8, 7, 13], &[1, 1, 96, 288]], run: |cx, d| check_normalize(cx, d, true) },
    Check { name: "scale_back", shapes: SCALE_SHAPES, run: |cx, d| check_scale_back(cx, d, false) },
    Check { name: "scale_back_backward", shapes: SCALE_SHAPES, run: |cx, d| check_scale_back(cx, d, true) },
];

// ---------------------------------------------------------------- benches

/// The paper preset's input (4 views × 8 channels at 96×288) and output (1 channel);
/// GB/s counts input and output.
pub(crate) static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "normalize_input/4x8x96x288", prepare: bench_normalize },
    bench::OpBench { name: "scale_back/4x1x96x288", prepare: bench_scale_back },
];

fn bench_normalize(ctx: &crate::vk::Context) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [4, 8, 96, 288];
    let n: usize = dims.iter().product();
    let x = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let out = ctx.tensor(&dims, DType::F32)?;
    let stats = ctx.tensor(&[4, 2], DType::F32)?;
    let run: bench::RecordRun = Box::new(move |rec| normalize_input_into(rec, &x, &out, &stats));
    Ok((bench::Work::Bytes(2.0 * 4.0 * n as f64), run))
}

fn bench_scale_back(ctx: &crate::vk::Context) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [4, 1, 96, 288];
    let n: usize = dims.iter().product();
    let x = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let stats = ctx.tensor_from_f32(&[4, 2], &[0.0, 1.5, 0.1, 0.5, -0.2, 2.0, 0.3, 0.7])?;
    let out = ctx.tensor(&dims, DType::F32)?;
    let run: bench::RecordRun = Box::new(move |rec| scale_back_into(rec, &x, &stats, &out));
    Ok((bench::Work::Bytes(2.0 * 4.0 * n as f64), run))
}
