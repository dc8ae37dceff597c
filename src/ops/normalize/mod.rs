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
//! Precision: the statistics as group norm's (`Tolerance::NORM`, blocked f32 sums
//! over H·W values, two passes); the scale-back is one multiply
//! (`Tolerance::ONE_ROUNDING`).

use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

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
