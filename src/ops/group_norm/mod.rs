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
//! Precision: `Tolerance::NORM`, with the per-element scale of [`forward_scale`] and
//! [`backward_scale`] (the magnitudes that the rounding errors of the statistics are
//! proportional to).

use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::expect_dims;

#[cfg(feature = "dev")]
pub(crate) mod checks;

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
