//! The tail of every block of MODEL.md in one pass: `y = ELU(GN_a(a) + s)` (α = 1),
//! where the skip `s` is nothing (`ELU(GN(conv(x)))`), a residual tensor `r`
//! (Residual: `ELU(x + GN(conv(…)))`) or a second group norm `GN_b(b)` (Projection and
//! UpProjection: `ELU(main + shortcut)`).
//!
//! Separately these are a group-norm apply, an add and an ELU: three passes over the
//! tensor and two intermediates the tape keeps. Here the statistics come from
//! `group_norm_stats` and one kernel (`norm_elu_{plain,residual,normed}`) writes `y`,
//! reading its inputs through texel buffers; it evaluates in the separate ops' order,
//! so `y` has their bits. The backward needs only `y`: the ELU's derivative is 1 for
//! y > 0 and y + 1 = eᵛ otherwise (`norm_elu_backward`), and the group norms'
//! backwards take the gradient at the sum from there; `dr` is that gradient itself.
//!
//! [`Shuffled`]: `a` (no skip) or `b` (a normed skip) may be given before its pixel
//! shuffle by 2 (the UpProjection's convs to 4·C channels): the kernel reads it through
//! the shuffle's index, so the shuffle is no pass of its own in the forward; the
//! backward shuffles the saved input for its group norm's backward and unshuffles the
//! gradient (the two passes the shuffle's own forward and backward were).
//!
//! Precision: `Tolerance::NORM`, with the group norms' error scales
//! ([`group_norm::forward_scale`], [`group_norm::backward_scale`]).

use crate::autograd::{Backward, Tape, Var};
use crate::error::{Error, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::group_norm::{self, GroupNormParams, Layout};
use super::pixel_shuffle;

#[cfg(feature = "dev")]
pub(crate) mod checks;

/// The shuffle factor of [`Shuffled`] inputs.
const SHUFFLE: usize = 2;

/// Which input, if any, is given before its pixel shuffle by 2 (`[N, 4C, H/2, W/2]` for
/// a `y` of `[N, C, H, W]`): `a` with no skip, or `b` of a normed skip.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shuffled {
    Neither,
    A,
    B,
}

/// A group norm's input and affine parameters.
#[derive(Clone, Copy)]
pub struct Normed<'t> {
    pub x: &'t Tensor,
    pub gamma: &'t Tensor,
    pub beta: &'t Tensor,
}

/// What is added to `GN_a(a)` before the ELU.
#[derive(Clone, Copy)]
pub enum Skip<'t> {
    None,
    Residual(&'t Tensor),
    Normed(Normed<'t>),
}

/// `y` and what its backward needs beside it: the statistics of `a` and of `b`.
pub struct NormElu {
    pub y: Tensor,
    pub stats_a: Tensor,
    pub stats_b: Option<Tensor>,
}

/// `x` as the group norm sees it: itself, or where `shuffled`, its pixel shuffle's
/// shape over the same memory (the statistics' groups are the same values either way).
fn normed_view(op: &str, x: &Tensor, shuffled: bool) -> Result<Tensor> {
    if !shuffled {
        return Ok(x.clone());
    }
    x.reshape(&pixel_shuffle::output_dims(op, x.dims(), SHUFFLE)?)
}

pub fn forward(rec: &mut Recorder<'_>, a: Normed<'_>, skip: Skip<'_>, params: GroupNormParams, shuffled: Shuffled) -> Result<NormElu> {
    let op = "norm_elu";
    let (skip_name, takes) = match skip {
        Skip::None => ("no skip", Shuffled::A),
        Skip::Residual(_) => ("a residual skip", Shuffled::Neither),
        Skip::Normed(_) => ("a normed skip", Shuffled::B),
    };
    if shuffled != Shuffled::Neither && shuffled != takes {
        return Err(Error::InvalidArgument(format!(
            "norm_elu: Shuffled::{shuffled:?} with {skip_name}: the input given before its pixel shuffle is `a` with no skip or `b` of a normed skip"
        )));
    }
    let a_view = normed_view(op, a.x, shuffled == Shuffled::A)?;
    let push = group_norm::validate(op, &a_view, params, &[("gamma", a.gamma), ("beta", a.beta)])?;
    let stats_dims = group_norm::stats_dims(&a_view, params);
    let stats_a = rec.tensor(&stats_dims, DType::F32)?;
    group_norm::record_stats(rec, &a_view, &push, &stats_a)?;
    let y = rec.tensor(a_view.dims(), DType::F32)?;
    let head = [a.x, &stats_a, a.gamma, a.beta];
    let push_bytes = bytemuck::bytes_of(&push);
    let planes = u64::from(push.views) * u64::from(push.channels);
    // Four values an invocation where a plane holds whole quads (and, read through a
    // shuffle, a quad's pairs of neighbours lie in one row of the unshuffled input).
    let quads = push.hw % 4 == 0 && (shuffled == Shuffled::Neither || push.width % 4 == 0);
    let plane_len = if quads { push.hw / 4 } else { push.hw };
    let kernel = |scalar, quad| if quads { quad } else { scalar };
    let stats_b = match skip {
        Skip::None => {
            let id = if shuffled == Shuffled::A { kernel(ids::NORM_ELU_PLAIN_SHUFFLED, ids::NORM_ELU_PLAIN_SHUFFLED_QUADS) } else { kernel(ids::NORM_ELU_PLAIN, ids::NORM_ELU_PLAIN_QUADS) };
            super::planewise(rec, id, &[&head[..], &[&y]].concat(), push_bytes, planes, plane_len)?;
            None
        }
        Skip::Residual(r) => {
            a.x.expect_same(op, r)?;
            super::planewise(rec, kernel(ids::NORM_ELU_RESIDUAL, ids::NORM_ELU_RESIDUAL_QUADS), &[&head[..], &[r, &y]].concat(), push_bytes, planes, plane_len)?;
            None
        }
        Skip::Normed(b) => {
            let b_view = normed_view(op, b.x, shuffled == Shuffled::B)?;
            group_norm::validate(op, &b_view, params, &[("gamma of b", b.gamma), ("beta of b", b.beta)])?;
            a_view.expect_same(op, &b_view)?;
            let stats_b = rec.tensor(&stats_dims, DType::F32)?;
            group_norm::record_stats(rec, &b_view, &push, &stats_b)?;
            let id = if shuffled == Shuffled::B { kernel(ids::NORM_ELU_NORMED_SHUFFLED, ids::NORM_ELU_NORMED_SHUFFLED_QUADS) } else { kernel(ids::NORM_ELU_NORMED, ids::NORM_ELU_NORMED_QUADS) };
            super::planewise(rec, id, &[&head[..], &[b.x, &stats_b, b.gamma, b.beta, &y]].concat(), push_bytes, planes, plane_len)?;
            Some(stats_b)
        }
    };
    Ok(NormElu { y, stats_a, stats_b })
}

/// The gradient at the sum `GN_a(a) + s` from the output `y` and its gradient `dy`.
pub fn backward_elu(rec: &mut Recorder<'_>, y: &Tensor, dy: &Tensor) -> Result<Tensor> {
    y.expect_dtype("norm_elu_backward", DType::F32)?;
    y.expect_same("norm_elu_backward", dy)?;
    let dv = rec.tensor(y.dims(), DType::F32)?;
    let n = super::count(y);
    super::elementwise(rec, ids::NORM_ELU_BACKWARD, &[y, dy, &dv], bytemuck::bytes_of(&super::Count { n }), n)?;
    Ok(dv)
}

/// What the tape keeps of one norm_elu: its inputs, statistics and output.
struct NormEluBackward {
    a: (Tensor, Tensor),
    stats_a: Tensor,
    skip: SavedSkip,
    y: Tensor,
    params: GroupNormParams,
    shuffled: Shuffled,
}

enum SavedSkip {
    None,
    Residual,
    Normed { b: Tensor, gamma: Tensor, stats: Tensor },
}

/// The group norm's backward for its input `x` as given: where `shuffled`, `x` is
/// shuffled for it and the gradient unshuffled back to `x`'s shape.
fn group_norm_backward(rec: &mut Recorder<'_>, x: &Tensor, stats: &Tensor, gamma: &Tensor, dv: &Tensor, params: GroupNormParams, shuffled: bool) -> Result<group_norm::GroupNormGrads> {
    if !shuffled {
        return group_norm::backward(rec, x, stats, gamma, dv, params);
    }
    let x_shuffled = pixel_shuffle::forward(rec, x, SHUFFLE)?;
    let mut grads = group_norm::backward(rec, &x_shuffled, stats, gamma, dv, params)?;
    grads.dx = pixel_shuffle::backward(rec, &grads.dx, SHUFFLE)?;
    Ok(grads)
}

impl Backward for NormEluBackward {
    /// Inputs `[a, γ_a, β_a]`, then `[r]` or `[b, γ_b, β_b]`.
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let dv = backward_elu(rec, &self.y, dy)?;
        let ga = group_norm_backward(rec, &self.a.0, &self.stats_a, &self.a.1, &dv, self.params, self.shuffled == Shuffled::A)?;
        let mut grads = vec![Some(ga.dx), Some(ga.dgamma), Some(ga.dbeta)];
        match &self.skip {
            SavedSkip::None => {}
            SavedSkip::Residual => grads.push(Some(dv)),
            SavedSkip::Normed { b, gamma, stats } => {
                let gb = group_norm_backward(rec, b, stats, gamma, &dv, self.params, self.shuffled == Shuffled::B)?;
                grads.extend([Some(gb.dx), Some(gb.dgamma), Some(gb.dbeta)]);
            }
        }
        Ok(grads.into_iter().zip(needs).map(|(g, &n)| g.filter(|_| n)).collect())
    }
}

/// The skip of [`norm_elu_var`]: nothing, a residual, or a second group norm
/// `(b, γ_b, β_b)`.
pub enum SkipVar<'v> {
    None,
    Residual(&'v Var),
    Normed(&'v Var, &'v Var, &'v Var),
}

/// `ELU(GN(a; γ, β) + skip)` on the tape, `shuffled` as in [`forward`].
pub fn norm_elu_var(tape: &mut Tape, rec: &mut Recorder<'_>, a: (&Var, &Var, &Var), skip: SkipVar<'_>, params: GroupNormParams, shuffled: Shuffled) -> Result<Var> {
    let head = Normed { x: a.0.value(), gamma: a.1.value(), beta: a.2.value() };
    let (out, inputs, saved) = match skip {
        SkipVar::None => (forward(rec, head, Skip::None, params, shuffled)?, vec![a.0, a.1, a.2], SavedSkip::None),
        SkipVar::Residual(r) => (forward(rec, head, Skip::Residual(r.value()), params, shuffled)?, vec![a.0, a.1, a.2, r], SavedSkip::Residual),
        SkipVar::Normed(b, gamma, beta) => {
            let out = forward(rec, head, Skip::Normed(Normed { x: b.value(), gamma: gamma.value(), beta: beta.value() }), params, shuffled)?;
            let stats = out.stats_b.clone().expect("a normed skip has statistics");
            (out, vec![a.0, a.1, a.2, b, gamma, beta], SavedSkip::Normed { b: b.value().clone(), gamma: gamma.value().clone(), stats })
        }
    };
    let NormElu { y, stats_a, .. } = out;
    let saved = NormEluBackward { a: (a.0.value().clone(), a.1.value().clone()), stats_a, skip: saved, y: y.clone(), params, shuffled };
    Ok(tape.record(&inputs, y, || saved))
}

// ---------------------------------------------------------------- f64 reference

/// The reference's skip: a residual's values, or a group norm's `(b, γ_b, β_b)`.
pub enum RefSkip<'d> {
    None,
    Residual(&'d [f64]),
    Normed(&'d [f64], &'d [f64], &'d [f64]),
}

/// `GN_a(a) + s` before the ELU.
fn reference_sum(a: &[f64], l: Layout, gamma: &[f64], beta: &[f64], skip: &RefSkip<'_>, eps: f64) -> Vec<f64> {
    let mut v = group_norm::reference(a, l, gamma, beta, eps);
    let s = match skip {
        RefSkip::None => return v,
        RefSkip::Residual(r) => r.to_vec(),
        RefSkip::Normed(b, gb, bb) => group_norm::reference(b, l, gb, bb, eps),
    };
    v.iter_mut().zip(s).for_each(|(v, s)| *v += s);
    v
}

pub fn reference(a: &[f64], l: Layout, gamma: &[f64], beta: &[f64], skip: &RefSkip<'_>, eps: f64) -> Vec<f64> {
    reference_sum(a, l, gamma, beta, skip, eps).into_iter().map(|v| super::elu::reference(v, 1.0)).collect()
}

/// The gradients of Σ dy·y: `[da; dγ_a; dβ_a]`, then `[dr]` or `[db; dγ_b; dβ_b]`.
pub fn reference_backward(a: &[f64], l: Layout, gamma: &[f64], beta: &[f64], skip: &RefSkip<'_>, dy: &[f64], eps: f64) -> Vec<f64> {
    let v = reference_sum(a, l, gamma, beta, skip, eps);
    let dv: Vec<f64> = v.iter().zip(dy).map(|(&v, &d)| super::elu::reference_backward(v, d, 1.0)).collect();
    let (da, dga, dba) = group_norm::reference_backward(a, l, gamma, &dv, eps);
    let mut out = [da, dga, dba].concat();
    match skip {
        RefSkip::None => {}
        RefSkip::Residual(_) => out.extend(&dv),
        RefSkip::Normed(b, gb, _) => {
            let (db, dgb, dbb) = group_norm::reference_backward(b, l, gb, &dv, eps);
            out.extend([db, dgb, dbb].concat());
        }
    }
    out
}
