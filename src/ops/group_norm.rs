//! Group norm over NCHW tensors, with affine parameters: the channels are split into
//! `groups` contiguous blocks of C/groups channels (as in PyTorch), and each (view n,
//! group g) is normalised over its (C/groups)·H·W values:
//!
//! `y = (x − μ_{n,g}) / sqrt(σ²_{n,g} + eps) · γ_c + β_c`, with the population variance.
//!
//! The forward records two kernels: `group_norm_stats` (one workgroup per (n, g), one
//! pass over x: the sums of x − K and of its square together, in f32 with the blocked
//! workgroup sums of `kernels/include/stats.glsl`, shifted by K, the mean of the
//! group's first 256 values (or quads), so that E[d²] − E[d]² keeps its bits; four values
//! a fetch where the groups hold whole quads) and `group_norm_apply`
//! (element-wise). The statistics, `(μ, 1/sqrt(σ² + eps))` per (n, g), are an output of
//! the forward that the backward reads, so it needs neither a second reduction over
//! `x` nor `y`. The backward gives `dx`, `dγ` and `dβ` in three deterministic passes
//! (per-(n, c) sums, per-channel and per-group totals, element-wise `dx`).
//!
//! Precision: [`Tolerance::NORM`], with the per-element scale of [`forward_scale`] and
//! [`backward_scale`] (the magnitudes that the rounding errors of the statistics are
//! proportional to).

use crate::check::{self, bench, golden, Check, CheckCx, Comparison, Tolerance};
use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::expect_dims;

pub const DEFAULT_EPS: f32 = 1e-5;

/// Up to this many pixels per channel, the backward's per-(n, c) sums are one
/// invocation each (`group_norm_backward_reduce_serial`, ≤ 32 + 1024/32 roundings),
/// not one workgroup each: on lavapipe a workgroup's barriers cost more than the sum.
const SERIAL_REDUCE_MAX_HW: u32 = 1024;

/// Number of groups and the epsilon added to the variance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupNormParams {
    pub groups: usize,
    pub eps: f32,
}

impl GroupNormParams {
    pub fn new(groups: usize) -> GroupNormParams {
        GroupNormParams { groups, eps: DEFAULT_EPS }
    }

}

/// The gradients of the group norm's inputs.
pub struct GroupNormGrads {
    pub dx: Tensor,
    pub dgamma: Tensor,
    pub dbeta: Tensor,
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    pub(crate) struct Push for
        GROUP_NORM_STATS, GROUP_NORM_STATS_QUADS, GROUP_NORM_APPLY, GROUP_NORM_BACKWARD_REDUCE,
        GROUP_NORM_BACKWARD_REDUCE_SERIAL, GROUP_NORM_BACKWARD_FINISH, GROUP_NORM_BACKWARD_APPLY,
        NORM_ELU_PLAIN, NORM_ELU_PLAIN_QUADS, NORM_ELU_RESIDUAL, NORM_ELU_RESIDUAL_QUADS,
        NORM_ELU_NORMED, NORM_ELU_NORMED_QUADS, NORM_ELU_PLAIN_SHUFFLED, NORM_ELU_PLAIN_SHUFFLED_QUADS,
        NORM_ELU_NORMED_SHUFFLED, NORM_ELU_NORMED_SHUFFLED_QUADS
    {
        pub(crate) total: u32,
        pub(crate) hw: u32,
        pub(crate) channels: u32,
        group_channels: u32,
        groups: u32,
        pub(crate) views: u32,
        eps: f32,
        range_begin: u32,
        range_end: u32,
        resume: u32,
        last: u32,
        /// W (norm_elu's shuffled variants read their input through the shuffle by it).
        pub(crate) width: u32,
    }
}

/// Most views (and channels of a group) one backward finish dispatch adds: an
/// invocation vector can hold both kinds of finisher, so a range costs up to
/// 2·(FINISH_RANGE + 1) loop iterations, within [`super::LOOP_ITERATIONS_MAX`].
const FINISH_RANGE: usize = 16384;

impl Push {
    fn views_groups(&self) -> u64 {
        u64::from(self.views) * u64::from(self.groups)
    }
}

/// Checks `x` ([N, C, H, W], f32), the params and a per-channel tensor; the push constants.
pub(crate) fn validate(op: &str, x: &Tensor, params: GroupNormParams, per_channel: &[(&str, &Tensor)]) -> Result<Push> {
    x.expect_dtype(op, DType::F32)?;
    let &[n, c, h, w] = x.dims() else {
        return Err(mismatch(op, "shape of x", "[N, C, H, W]", x.shape()));
    };
    if params.groups == 0 || c % params.groups != 0 {
        return Err(mismatch(op, "groups", format!("a number that divides the {c} channels of x (shape {})", x.shape()), params.groups));
    }
    if !(params.eps.is_finite() && params.eps > 0.0) {
        return Err(mismatch(op, "eps", "a positive finite number", params.eps.to_string()));
    }
    for (name, t) in per_channel {
        t.expect_dtype(op, DType::F32)?;
        if t.dims() != [c] {
            return Err(mismatch(op, &format!("shape of {name}"), format!("[{c}] (the channels of x)"), t.shape()));
        }
    }
    Ok(Push {
        total: x.numel() as u32,
        hw: (h * w) as u32,
        channels: c as u32,
        group_channels: (c / params.groups) as u32,
        groups: params.groups as u32,
        views: n as u32,
        eps: params.eps,
        range_begin: 0,
        range_end: 0,
        resume: 0,
        last: 0,
        width: w as u32,
    })
}

/// Shape of the statistics tensor: `[N, groups, 2]`, (mean, 1/sqrt(var + eps)).
pub fn stats_dims(x: &Tensor, params: GroupNormParams) -> [usize; 3] {
    [x.dims()[0], params.groups, 2]
}

/// `y` and the statistics (`[N, groups, 2]`) from `x`, `gamma` and `beta` (`[C]`).
pub fn forward_into(
    rec: &mut Recorder<'_>,
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    params: GroupNormParams,
    y: &Tensor,
    stats: &Tensor,
) -> Result<()> {
    let push = validate("group_norm", x, params, &[("gamma", gamma), ("beta", beta)])?;
    x.expect_same("group_norm", y)?;
    expect_dims("group_norm", "stats", stats, &stats_dims(x, params))?;
    record_stats(rec, x, &push, stats)?;
    super::elementwise(rec, ids::GROUP_NORM_APPLY, &[x, stats, gamma, beta, y], bytemuck::bytes_of(&push), push.total)
}

/// Records `group_norm_stats`: (mean, 1/sqrt(var + eps)) of every (n, g) of `x` into
/// `stats` (`[N, groups, 2]`), for `push` from [`validate`].
pub(crate) fn record_stats(rec: &mut Recorder<'_>, x: &Tensor, push: &Push, stats: &Tensor) -> Result<()> {
    let grid = super::grid(rec, push.views_groups())?;
    // Four values a fetch where every group holds whole quads (then every group starts
    // on one too).
    let kernel = if (push.group_channels * push.hw).is_multiple_of(4) { ids::GROUP_NORM_STATS_QUADS } else { ids::GROUP_NORM_STATS };
    rec.dispatch(kernel, &[x, stats], bytemuck::bytes_of(push), grid)
}

/// The allocating form of [`forward_into`]: `(y, stats)`.
pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, gamma: &Tensor, beta: &Tensor, params: GroupNormParams) -> Result<(Tensor, Tensor)> {
    validate("group_norm", x, params, &[("gamma", gamma), ("beta", beta)])?;
    let y = rec.tensor(x.dims(), DType::F32)?;
    let stats = rec.tensor(&stats_dims(x, params), DType::F32)?;
    forward_into(rec, x, gamma, beta, params, &y, &stats)?;
    Ok((y, stats))
}

/// `dx`, `dgamma`, `dbeta` from the forward's input `x`, its `stats`, `gamma` and the
/// upstream gradient `dy`.
#[allow(clippy::too_many_arguments)]
pub fn backward_into(
    rec: &mut Recorder<'_>,
    x: &Tensor,
    stats: &Tensor,
    gamma: &Tensor,
    dy: &Tensor,
    params: GroupNormParams,
    grads: &GroupNormGrads,
) -> Result<()> {
    let op = "group_norm_backward";
    let push = validate(op, x, params, &[("gamma", gamma), ("dgamma", &grads.dgamma), ("dbeta", &grads.dbeta)])?;
    x.expect_same(op, dy)?;
    x.expect_same(op, &grads.dx)?;
    expect_dims(op, "stats", stats, &stats_dims(x, params))?;
    let push_bytes = bytemuck::bytes_of(&push);
    let (n, c) = (push.views as usize, push.channels as usize);
    let sums = rec.tensor(&[n, c, 2], DType::F32)?;
    let ab = rec.tensor(&[n, params.groups, 2], DType::F32)?;
    if push.hw <= SERIAL_REDUCE_MAX_HW {
        super::elementwise(rec, ids::GROUP_NORM_BACKWARD_REDUCE_SERIAL, &[x, dy, stats, &sums], push_bytes, (n * c) as u32)?;
    } else {
        let grid = super::grid(rec, (n * c) as u64)?;
        rec.dispatch(ids::GROUP_NORM_BACKWARD_REDUCE, &[x, dy, stats, &sums], push_bytes, grid)?;
    }
    let finishers = (c as u64 + push.views_groups()) as u32;
    // The finish pass sums over the views (dgamma, dbeta) and a group's channels (A, B),
    // in ranges.
    let len = n.max(push.group_channels as usize);
    for begin in (0..len).step_by(FINISH_RANGE) {
        let range = Push { range_begin: begin as u32, range_end: (begin + FINISH_RANGE) as u32, resume: u32::from(begin > 0), last: u32::from(begin + FINISH_RANGE >= len), ..push };
        super::elementwise(rec, ids::GROUP_NORM_BACKWARD_FINISH, &[&sums, gamma, &grads.dgamma, &grads.dbeta, &ab], bytemuck::bytes_of(&range), finishers)?;
    }
    super::elementwise(rec, ids::GROUP_NORM_BACKWARD_APPLY, &[x, dy, stats, gamma, &ab, &grads.dx], push_bytes, push.total)
}

/// The allocating form of [`backward_into`].
pub fn backward(
    rec: &mut Recorder<'_>,
    x: &Tensor,
    stats: &Tensor,
    gamma: &Tensor,
    dy: &Tensor,
    params: GroupNormParams,
) -> Result<GroupNormGrads> {
    let grads = GroupNormGrads {
        dx: rec.tensor(x.dims(), DType::F32)?,
        dgamma: rec.tensor(gamma.dims(), DType::F32)?,
        dbeta: rec.tensor(gamma.dims(), DType::F32)?,
    };
    backward_into(rec, x, stats, gamma, dy, params, &grads)?;
    Ok(grads)
}

struct GroupNormBackward {
    x: Tensor,
    stats: Tensor,
    gamma: Tensor,
    params: GroupNormParams,
}

impl Backward for GroupNormBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let g = backward(rec, &self.x, &self.stats, &self.gamma, dy, self.params)?;
        Ok([g.dx, g.dgamma, g.dbeta].into_iter().zip(needs).map(|(t, &n)| n.then_some(t)).collect())
    }
}

/// Group norm on the tape (inputs x, gamma, beta).
pub fn group_norm_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, gamma: &Var, beta: &Var, params: GroupNormParams) -> Result<Var> {
    let (y, stats) = forward(rec, x.value(), gamma.value(), beta.value(), params)?;
    Ok(tape.record(&[x, gamma, beta], y, || GroupNormBackward { x: x.value().clone(), stats, gamma: gamma.value().clone(), params }))
}

// ---------------------------------------------------------------- f64 reference

/// Statistics of the reference: per (n, g), in `n * groups + g` order.
pub struct Stats {
    pub mean: Vec<f64>,
    pub rstd: Vec<f64>,
    /// Mean of |x| over the group (for the tolerance scale).
    pub mean_abs: Vec<f64>,
}

/// The layout of an NCHW tensor split into groups.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    pub n: usize,
    pub c: usize,
    pub hw: usize,
    pub groups: usize,
}

impl Layout {
    pub fn new(dims: &[usize], groups: usize) -> Layout {
        Layout { n: dims[0], c: dims[1], hw: dims[2] * dims[3], groups }
    }
    fn group_len(&self) -> usize {
        self.c / self.groups * self.hw
    }
    /// (channel, n·groups + g) of element `i`.
    fn at(&self, i: usize) -> (usize, usize) {
        let c = (i / self.hw) % self.c;
        (c, (i / (self.hw * self.c)) * self.groups + c / (self.c / self.groups))
    }
}

pub fn reference_stats(x: &[f64], l: Layout, eps: f64) -> Stats {
    let m = l.group_len();
    let mut s = Stats { mean: Vec::new(), rstd: Vec::new(), mean_abs: Vec::new() };
    for block in x.chunks(m) {
        let mean = block.iter().sum::<f64>() / m as f64;
        let var = block.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / m as f64;
        s.mean.push(mean);
        s.rstd.push(1.0 / (var + eps).sqrt());
        s.mean_abs.push(block.iter().map(|v| v.abs()).sum::<f64>() / m as f64);
    }
    s
}

pub fn reference(x: &[f64], l: Layout, gamma: &[f64], beta: &[f64], eps: f64) -> Vec<f64> {
    let s = reference_stats(x, l, eps);
    (0..x.len())
        .map(|i| {
            let (c, g) = l.at(i);
            (x[i] - s.mean[g]) * s.rstd[g] * gamma[c] + beta[c]
        })
        .collect()
}

/// `(dx, dgamma, dbeta)` of the loss Σ dy·y.
#[allow(clippy::needless_range_loop)] // x, dy and the element's (channel, group) share i
pub fn reference_backward(x: &[f64], l: Layout, gamma: &[f64], dy: &[f64], eps: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let s = reference_stats(x, l, eps);
    let xhat = |i: usize, g: usize| (x[i] - s.mean[g]) * s.rstd[g];
    let (mut dgamma, mut dbeta) = (vec![0.0; l.c], vec![0.0; l.c]);
    let (mut a, mut b) = (vec![0.0; l.n * l.groups], vec![0.0; l.n * l.groups]);
    for i in 0..x.len() {
        let (c, g) = l.at(i);
        dbeta[c] += dy[i];
        dgamma[c] += dy[i] * xhat(i, g);
        a[g] += gamma[c] * dy[i];
        b[g] += gamma[c] * dy[i] * xhat(i, g);
    }
    let m = l.group_len() as f64;
    let dx = (0..x.len())
        .map(|i| {
            let (c, g) = l.at(i);
            s.rstd[g] * (gamma[c] * dy[i] - a[g] / m - xhat(i, g) * b[g] / m)
        })
        .collect();
    (dx, dgamma, dbeta)
}

/// The magnitude that bounds the error of x̂ = (x − μ)·r for element `i`: |x̂| (for the
/// relative error of r) plus r·(|x| + |μ| + mean|x|) (rounding of x − μ and the error
/// of μ, which is relative to the group's mean |x|).
fn xhat_scale(x: &[f64], s: &Stats, i: usize, g: usize) -> f64 {
    ((x[i] - s.mean[g]) * s.rstd[g]).abs() + s.rstd[g] * (x[i].abs() + s.mean[g].abs() + s.mean_abs[g])
}

/// Per-element scale of `y`'s error: |γ|·(error scale of x̂) + |β|.
pub fn forward_scale(x: &[f64], l: Layout, gamma: &[f64], beta: &[f64], eps: f64) -> Vec<f64> {
    let s = reference_stats(x, l, eps);
    (0..x.len())
        .map(|i| {
            let (c, g) = l.at(i);
            gamma[c].abs() * xhat_scale(x, &s, i, g) + beta[c].abs()
        })
        .collect()
}

/// Per-element scales of `[dx; dgamma; dbeta]`'s errors: the sums of the magnitudes of
/// the terms (with each x̂ weighted by its own error scale).
pub fn backward_scale(x: &[f64], l: Layout, gamma: &[f64], dy: &[f64], eps: f64) -> Vec<f64> {
    let s = reference_stats(x, l, eps);
    let (mut dgamma, mut dbeta) = (vec![0.0; l.c], vec![0.0; l.c]);
    let groups = l.n * l.groups;
    // Per group: mean |γ dy|, mean |γ dy x̂|, mean |γ dy|·scale(x̂).
    let (mut a, mut b, mut e) = (vec![0.0; groups], vec![0.0; groups], vec![0.0; groups]);
    for i in 0..x.len() {
        let (c, g) = l.at(i);
        let xh = ((x[i] - s.mean[g]) * s.rstd[g]).abs();
        let sx = xhat_scale(x, &s, i, g);
        dbeta[c] += dy[i].abs();
        dgamma[c] += dy[i].abs() * (xh + sx);
        a[g] += (gamma[c] * dy[i]).abs();
        b[g] += (gamma[c] * dy[i]).abs() * xh;
        e[g] += (gamma[c] * dy[i]).abs() * sx;
    }
    let m = l.group_len() as f64;
    let mut scale: Vec<f64> = (0..x.len())
        .map(|i| {
            let (c, g) = l.at(i);
            let xh = ((x[i] - s.mean[g]) * s.rstd[g]).abs();
            s.rstd[g] * ((gamma[c] * dy[i]).abs() + a[g] / m + xhat_scale(x, &s, i, g) * b[g] / m + xh * e[g] / m)
        })
        .collect();
    scale.extend(dgamma);
    scale.extend(dbeta);
    scale
}

// ---------------------------------------------------------------- checks

/// Shapes `[N, C, H, W]`, with groups by the tiny preset's rule min(8, C/2) (8 for the
/// paper preset's shapes, as there): one channel, odd sides,
/// one pixel, 3 groups of 2, groups of two quads (the smallest the statistics' quads
/// variant takes), the tiny preset's S0 (4 channels, 2 groups), and the
/// paper preset's S0 (16 channels at 96×288) and E (256 channels at 6×18) for 4 views.
const SHAPES: &[&[usize]] =
    &[&[1, 1, 7, 13], &[2, 6, 7, 13], &[3, 4, 1, 1], &[1, 16, 5, 3], &[2, 8, 2, 2], &[4, 4, 48, 144], &[4, 16, 96, 288], &[4, 256, 6, 18]];

/// Backward: the small shapes are also checked against central differences.
const BACKWARD_SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[2, 6, 7, 13], &[3, 4, 1, 1], &[2, 8, 3, 5], &[4, 16, 96, 288], &[4, 256, 6, 18]];

/// Largest tensor whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;

struct Inputs {
    x: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    layout: Layout,
    params: GroupNormParams,
}

/// A mean of x far from 0 against its spread (U(−1, 1) shifted by this): the one-pass
/// statistics' variance E[d²] − E[d]² must keep its bits there too (the statistics are
/// compared within NORM of 1/std).
const OFFSET_MEAN: f32 = 3.0;

/// Shapes of the offset check: a small one, and the paper preset's S0 and E for 4 views.
const OFFSET_SHAPES: &[&[usize]] = &[&[2, 6, 7, 13], &[4, 16, 96, 288], &[4, 256, 6, 18]];

fn inputs(cx: &mut CheckCx<'_>, dims: &[usize], offset: f32) -> Inputs {
    let n = dims.iter().product::<usize>();
    // Groups as the tiny preset picks them (model::arch::gn_groups): min(8, C/2), at least 1.
    let params = GroupNormParams::new(8.min(dims[1] / 2).max(1));
    let x = cx.uniform(n).into_iter().map(|v| v + offset).collect();
    Inputs { x, gamma: cx.uniform(dims[1]), beta: cx.uniform(dims[1]), layout: Layout::new(dims, params.groups), params }
}

pub(crate) fn check_forward(cx: &mut CheckCx<'_>, dims: &[usize], offset: f32) -> Result<Comparison> {
    let inp = inputs(cx, dims, offset);
    let (x, gamma, beta) = (check::to_f64(&inp.x), check::to_f64(&inp.gamma), check::to_f64(&inp.beta));
    let eps = f64::from(inp.params.eps);
    let xt = cx.ctx.tensor_from_f32(dims, &inp.x)?;
    let gt = cx.ctx.tensor_from_f32(&[dims[1]], &inp.gamma)?;
    let bt = cx.ctx.tensor_from_f32(&[dims[1]], &inp.beta)?;
    let mut rec = cx.ctx.recorder()?;
    let (y, stats) = forward(&mut rec, &xt, &gt, &bt, inp.params)?;
    rec.submit()?;
    // y, then the statistics: the mean's error scale is mean|x|, rstd's is rstd.
    let s = reference_stats(&x, inp.layout, eps);
    let mut got = y.download_f32()?;
    got.extend(stats.download_f32()?);
    let mut want = reference(&x, inp.layout, &gamma, &beta, eps);
    let mut scale = forward_scale(&x, inp.layout, &gamma, &beta, eps);
    for g in 0..s.mean.len() {
        want.extend([s.mean[g], s.rstd[g]]);
        scale.extend([s.mean_abs[g], s.rstd[g]]);
    }
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::NORM))
}

pub(crate) fn check_backward(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let inp = inputs(cx, dims, 0.0);
    let dy_data = cx.uniform(inp.x.len());
    let (x, gamma, beta, dy) = (check::to_f64(&inp.x), check::to_f64(&inp.gamma), check::to_f64(&inp.beta), check::to_f64(&dy_data));
    let (l, eps) = (inp.layout, f64::from(inp.params.eps));
    let (dx, dgamma, dbeta) = reference_backward(&x, l, &gamma, &dy, eps);
    let want: Vec<f64> = [dx, dgamma, dbeta].concat();
    if x.len() <= FINITE_DIFFERENCE_MAX {
        // Loss Σ dy·y as a function of [x; γ; β].
        let (nx, c) = (x.len(), l.c);
        let point: Vec<f64> = [x.clone(), gamma.clone(), beta.clone()].concat();
        check::finite_difference("group_norm_backward", &point, &want, |p| {
            let y = reference(&p[..nx], l, &p[nx..nx + c], &p[nx + c..], eps);
            y.iter().zip(&dy).map(|(y, d)| y * d).sum()
        })?;
    }
    let xt = cx.ctx.tensor_from_f32(dims, &inp.x)?;
    let gt = cx.ctx.tensor_from_f32(&[dims[1]], &inp.gamma)?;
    let bt = cx.ctx.tensor_from_f32(&[dims[1]], &inp.beta)?;
    let dyt = cx.ctx.tensor_from_f32(dims, &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let (_, stats) = forward(&mut rec, &xt, &gt, &bt, inp.params)?;
    let grads = backward(&mut rec, &xt, &stats, &gt, &dyt, inp.params)?;
    rec.submit()?;
    let got = [grads.dx.download_f32()?, grads.dgamma.download_f32()?, grads.dbeta.download_f32()?].concat();
    let scale = backward_scale(&x, l, &gamma, &dy, eps);
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::NORM))
}

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "group_norm", shapes: SHAPES, run: |cx, d| check_forward(cx, d, 0.0) },
    Check { name: "group_norm[mean 3]", shapes: OFFSET_SHAPES, run: |cx, d| check_forward(cx, d, OFFSET_MEAN) },
    Check { name: "group_norm_backward", shapes: BACKWARD_SHAPES, run: check_backward },
];

// ---------------------------------------------------------------- golden

/// Golden op `group_norm` (groups, eps; x [N,C,H,W], weight [C], bias [C] → y;
/// dy → dx, dweight, dbias).
pub(crate) fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let groups = case.param_usize("groups", None)?;
    let eps = case.param_f64("eps", Some(f64::from(DEFAULT_EPS)))? as f32;
    let params = GroupNormParams { groups, eps };
    let (dims, x_data) = case.input_f32("x")?;
    let (w_dims, w_data) = case.input_f32("weight")?;
    let (b_dims, b_data) = case.input_f32("bias")?;
    let x = ctx.tensor_from_f32(dims, x_data)?;
    let gamma = ctx.tensor_from_f32(w_dims, w_data)?;
    let beta = ctx.tensor_from_f32(b_dims, b_data)?;
    let dy = case.upstream_tensor(ctx, "dy", dims)?;
    let mut rec = ctx.recorder()?;
    let (y, stats) = forward(&mut rec, &x, &gamma, &beta, params)?;
    let grads = dy.map(|dy| backward(&mut rec, &x, &stats, &gamma, &dy, params)).transpose()?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(dims, y.download_f32()?));
    if let Some(g) = grads {
        result.grads.insert("dx".into(), golden::Array::f32(dims, g.dx.download_f32()?));
        result.grads.insert("dweight".into(), golden::Array::f32(w_dims, g.dgamma.download_f32()?));
        result.grads.insert("dbias".into(), golden::Array::f32(b_dims, g.dbeta.download_f32()?));
    }
    Ok(result)
}

// ---------------------------------------------------------------- benches

/// The paper preset's S0 (4 views × 16 channels at 96×288) and E (256 channels at 6×18),
/// 8 groups. GB/s counts the least traffic: x and y (forward), x, dy and dx (backward).
pub(crate) static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "group_norm/4x16x96x288", prepare: |ctx| bench_case(ctx, &[4, 16, 96, 288], false) },
    bench::OpBench { name: "group_norm_backward/4x16x96x288", prepare: |ctx| bench_case(ctx, &[4, 16, 96, 288], true) },
    bench::OpBench { name: "group_norm/4x256x6x18", prepare: |ctx| bench_case(ctx, &[4, 256, 6, 18], false) },
    bench::OpBench { name: "group_norm_backward/4x256x6x18", prepare: |ctx| bench_case(ctx, &[4, 256, 6, 18], true) },
];

fn bench_case(ctx: &crate::vk::Context, dims: &[usize], backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let n: usize = dims.iter().product();
    let params = GroupNormParams::new(8);
    let x = ctx.tensor_from_f32(dims, &bench::inputs(n))?;
    let dy = ctx.tensor_from_f32(dims, &bench::inputs(n))?;
    let gamma = ctx.tensor_from_f32(&[dims[1]], &bench::inputs(dims[1]))?;
    let beta = ctx.tensor_from_f32(&[dims[1]], &bench::inputs(dims[1]))?;
    let y = ctx.tensor(dims, DType::F32)?;
    let stats = ctx.tensor(&stats_dims(&x, params), DType::F32)?;
    let mut rec = ctx.recorder()?;
    forward_into(&mut rec, &x, &gamma, &beta, params, &y, &stats)?;
    rec.submit()?;
    let grads = GroupNormGrads { dx: ctx.tensor(dims, DType::F32)?, dgamma: ctx.tensor(&[dims[1]], DType::F32)?, dbeta: ctx.tensor(&[dims[1]], DType::F32)? };
    let tensors = if backward_pass { 3.0 } else { 2.0 };
    let run: bench::RecordRun = Box::new(move |rec| {
        if backward_pass {
            backward_into(rec, &x, &stats, &gamma, &dy, params, &grads)
        } else {
            forward_into(rec, &x, &gamma, &beta, params, &y, &stats)
        }
    });
    Ok((bench::Work::Bytes(tensors * 4.0 * n as f64), run))
}
