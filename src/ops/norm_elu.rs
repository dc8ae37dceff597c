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
//! Precision: [`Tolerance::NORM`], with the group norms' error scales
//! ([`group_norm::forward_scale`], [`group_norm::backward_scale`]).

use crate::autograd::{Backward, Tape, Var};
use crate::check::{self, bench, Check, CheckCx, Comparison, Tolerance};
use crate::error::{Error, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::group_norm::{self, GroupNormParams, Layout};
use super::pixel_shuffle;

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

/// Per-element error scale of `y`: the group norms' scales plus |r|.
fn forward_scale(a: &[f64], l: Layout, gamma: &[f64], beta: &[f64], skip: &RefSkip<'_>, eps: f64) -> Vec<f64> {
    let mut scale = group_norm::forward_scale(a, l, gamma, beta, eps);
    let s = match skip {
        RefSkip::None => return scale,
        RefSkip::Residual(r) => r.iter().map(|v| v.abs()).collect(),
        RefSkip::Normed(b, gb, bb) => group_norm::forward_scale(b, l, gb, bb, eps),
    };
    scale.iter_mut().zip(s).for_each(|(x, s)| *x += s);
    scale
}

/// Error scales of the backward's outputs: the gradient at the sum is
/// `dy·ELU'(v)`, computed from the device's `y`, so its magnitude is bounded by
/// |dy|·(ELU'(v) + the error scale of y); the group norms' backward scales use it.
fn backward_scale(a: &[f64], l: Layout, gamma: &[f64], beta: &[f64], skip: &RefSkip<'_>, dy: &[f64], eps: f64) -> Vec<f64> {
    let v = reference_sum(a, l, gamma, beta, skip, eps);
    let fwd = forward_scale(a, l, gamma, beta, skip, eps);
    let dv: Vec<f64> = (0..v.len()).map(|i| dy[i].abs() * (super::elu::reference_backward(v[i], 1.0, 1.0) + fwd[i])).collect();
    let mut scale = group_norm::backward_scale(a, l, gamma, &dv, eps);
    match skip {
        RefSkip::None => {}
        RefSkip::Residual(_) => scale.extend(&dv),
        RefSkip::Normed(b, gb, _) => scale.extend(group_norm::backward_scale(b, l, gb, &dv, eps)),
    }
    scale
}

// ---------------------------------------------------------------- checks

/// Shapes `[N, C, H, W]` with groups min(8, C/2) as the presets pick them: one
/// channel, odd sides, one pixel, the tiny preset's S0, and the paper preset's S0 and
/// E for 4 views.
const SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[2, 6, 7, 13], &[3, 4, 1, 1], &[4, 4, 48, 144], &[4, 16, 96, 288], &[4, 256, 6, 18]];

/// Backward: the small shapes also against central differences.
const BACKWARD_SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[2, 6, 7, 13], &[3, 4, 1, 1], &[2, 8, 3, 5], &[4, 16, 96, 288], &[4, 256, 6, 18]];

const FINITE_DIFFERENCE_MAX: usize = 1024;

/// Shapes of `y` for a shuffled input (forward and backward; the small ones also by
/// finite differences): W not a multiple of 4 (scalar), quads, and the paper preset's
/// u3 and u0 outputs for 4 views (256 channels at 12×36, 32 at 96×288).
const SHUFFLED_SHAPES: &[&[usize]] = &[&[1, 2, 2, 6], &[2, 6, 4, 8], &[1, 16, 6, 4], &[4, 256, 12, 36], &[4, 32, 96, 288]];

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Plain,
    Residual,
    Normed,
}

/// Random a, γ_a, β_a and the skip's inputs (`r`, or `b`, γ_b, β_b); a shuffled input's
/// values are those before its shuffle.
struct Inputs {
    head: [Vec<f32>; 3],
    skip: Vec<Vec<f32>>,
    layout: Layout,
    params: GroupNormParams,
    shuffled: Shuffled,
}

impl Inputs {
    /// Where the shuffled input is among `[a, γ_a, β_a, skip…]` (and, the parts being
    /// those lengths, in the concatenated gradients).
    fn shuffled_part(&self) -> Option<usize> {
        match self.shuffled {
            Shuffled::Neither => None,
            Shuffled::A => Some(0),
            Shuffled::B => Some(3),
        }
    }
}

/// The shape of a shuffled input for `y` of `dims`.
fn unshuffled_dims(dims: &[usize]) -> [usize; 4] {
    [dims[0], dims[1] * SHUFFLE * SHUFFLE, dims[2] / SHUFFLE, dims[3] / SHUFFLE]
}

/// The reference's inputs from the device's, in f64: the shuffled one shuffled.
fn reference_parts(inp: &Inputs, parts: &[&[f64]], dims: &[usize]) -> Vec<Vec<f64>> {
    let mut out: Vec<Vec<f64>> = parts.iter().map(|p| p.to_vec()).collect();
    if let Some(k) = inp.shuffled_part() {
        out[k] = pixel_shuffle::reference(&out[k], &unshuffled_dims(dims), SHUFFLE);
    }
    out
}

/// Per-input values in the reference's order (the shuffled input's after its shuffle),
/// back to the device's: that input's part unshuffled.
fn device_order(inp: &Inputs, mut values: Vec<f64>, dims: &[usize]) -> Vec<f64> {
    if let Some(k) = inp.shuffled_part() {
        let (n, c) = (inp.head[0].len(), dims[1]);
        let begin = if k == 0 { 0 } else { n + 2 * c };
        let part = pixel_shuffle::reference_backward(&values[begin..begin + n], &unshuffled_dims(dims), SHUFFLE);
        values[begin..begin + n].copy_from_slice(&part);
    }
    values
}

fn inputs(cx: &mut CheckCx<'_>, dims: &[usize], kind: Kind, shuffled: Shuffled) -> Inputs {
    let (n, c) = (dims.iter().product::<usize>(), dims[1]);
    let params = GroupNormParams::new(8.min(c / 2).max(1));
    let head = [cx.uniform(n), cx.uniform(c), cx.uniform(c)];
    let skip = match kind {
        Kind::Plain => vec![],
        Kind::Residual => vec![cx.uniform(n)],
        Kind::Normed => vec![cx.uniform(n), cx.uniform(c), cx.uniform(c)],
    };
    Inputs { head, skip, layout: Layout::new(dims, params.groups), params, shuffled }
}

fn ref_skip<'d>(skip: &'d [Vec<f64>]) -> RefSkip<'d> {
    match skip {
        [] => RefSkip::None,
        [r] => RefSkip::Residual(r),
        [b, g, beta] => RefSkip::Normed(b, g, beta),
        _ => unreachable!("a skip has 0, 1 or 3 inputs"),
    }
}

/// The device's `y` (and with `dy`, its gradients in [`reference_backward`]'s order,
/// through the backward the tape records).
fn run_device(cx: &mut CheckCx<'_>, dims: &[usize], inp: &Inputs, dy: Option<&[f32]>) -> Result<Vec<f32>> {
    let (per_channel, unshuffled) = ([dims[1]], unshuffled_dims(dims));
    let shuffled_part = inp.shuffled_part();
    let upload = |k: usize, data: &[f32]| {
        let shape = if data.len() == dims[1] { &per_channel[..] } else if shuffled_part == Some(k) { &unshuffled[..] } else { dims };
        cx.ctx.tensor_from_f32(shape, data)
    };
    let head: Vec<Tensor> = inp.head.iter().enumerate().map(|(k, d)| upload(k, d)).collect::<Result<_>>()?;
    let skip: Vec<Tensor> = inp.skip.iter().enumerate().map(|(k, d)| upload(3 + k, d)).collect::<Result<_>>()?;
    let dy = dy.map(|d| cx.ctx.tensor_from_f32(dims, d)).transpose()?;
    let mut rec = cx.ctx.recorder()?;
    fn normed(t: &[Tensor]) -> Normed<'_> {
        Normed { x: &t[0], gamma: &t[1], beta: &t[2] }
    }
    let skip_op = match skip.as_slice() {
        [] => Skip::None,
        [r] => Skip::Residual(r),
        b => Skip::Normed(normed(b)),
    };
    let out = forward(&mut rec, normed(&head), skip_op, inp.params, inp.shuffled)?;
    let Some(dy) = dy else {
        rec.submit()?;
        return out.y.download_f32();
    };
    let saved = match (skip.as_slice(), &out.stats_b) {
        ([], _) => SavedSkip::None,
        ([_], _) => SavedSkip::Residual,
        (b, Some(stats)) => SavedSkip::Normed { b: b[0].clone(), gamma: b[1].clone(), stats: stats.clone() },
        (_, None) => unreachable!("a normed skip has statistics"),
    };
    let node = NormEluBackward { a: (head[0].clone(), head[1].clone()), stats_a: out.stats_a, skip: saved, y: out.y, params: inp.params, shuffled: inp.shuffled };
    let grads = node.backward(&mut rec, &dy, &vec![true; head.len() + skip.len()])?;
    rec.submit()?;
    let mut got = Vec::new();
    for g in grads {
        got.extend(g.expect("every input's gradient").download_f32()?);
    }
    Ok(got)
}

/// The inputs in f64 as the reference takes them: `[a, γ_a, β_a]` and the skip's.
fn reference_inputs(inp: &Inputs, dims: &[usize]) -> ([Vec<f64>; 3], Vec<Vec<f64>>) {
    let raw: Vec<Vec<f64>> = inp.head.iter().chain(&inp.skip).map(|v| check::to_f64(v)).collect();
    let mut parts = reference_parts(inp, &raw.iter().map(|v| &v[..]).collect::<Vec<_>>(), dims).into_iter();
    let head = [(); 3].map(|_| parts.next().expect("three head inputs"));
    (head, parts.collect())
}

fn check_forward(cx: &mut CheckCx<'_>, dims: &[usize], kind: Kind, shuffled: Shuffled) -> Result<Comparison> {
    let inp = inputs(cx, dims, kind, shuffled);
    let ([a, g, b], skip) = reference_inputs(&inp, dims);
    let (l, eps) = (inp.layout, f64::from(inp.params.eps));
    let want = reference(&a, l, &g, &b, &ref_skip(&skip), eps);
    let scale = forward_scale(&a, l, &g, &b, &ref_skip(&skip), eps);
    let got = run_device(cx, dims, &inp, None)?;
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::NORM))
}

fn check_backward(cx: &mut CheckCx<'_>, dims: &[usize], kind: Kind, shuffled: Shuffled) -> Result<Comparison> {
    let inp = inputs(cx, dims, kind, shuffled);
    let dy_data = cx.uniform(inp.head[0].len());
    let ([a, g, b], skip) = reference_inputs(&inp, dims);
    let dy = check::to_f64(&dy_data);
    let (l, eps) = (inp.layout, f64::from(inp.params.eps));
    let want = device_order(&inp, reference_backward(&a, l, &g, &b, &ref_skip(&skip), &dy, eps), dims);
    if a.len() <= FINITE_DIFFERENCE_MAX {
        // Loss Σ dy·y as a function of every input as the device takes it (a shuffled
        // one before its shuffle), concatenated in `want`'s order.
        let raw: Vec<Vec<f64>> = inp.head.iter().chain(&inp.skip).map(|v| check::to_f64(v)).collect();
        let lens: Vec<usize> = raw.iter().map(|p| p.len()).collect();
        let point: Vec<f64> = raw.concat();
        check::finite_difference("norm_elu_backward", &point, &want, |p| {
            let mut split = Vec::new();
            let mut rest = p;
            for &n in &lens {
                let (head, tail) = rest.split_at(n);
                split.push(head);
                rest = tail;
            }
            let split = reference_parts(&inp, &split, dims);
            let y = reference(&split[0], l, &split[1], &split[2], &ref_skip(&split[3..]), eps);
            y.iter().zip(&dy).map(|(y, d)| y * d).sum()
        })?;
    }
    let scale = device_order(&inp, backward_scale(&a, l, &g, &b, &ref_skip(&skip), &dy, eps), dims);
    let got = run_device(cx, dims, &inp, Some(&dy_data))?;
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::NORM))
}

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "norm_elu", shapes: SHAPES, run: |cx, d| check_forward(cx, d, Kind::Plain, Shuffled::Neither) },
    Check { name: "norm_elu_residual", shapes: SHAPES, run: |cx, d| check_forward(cx, d, Kind::Residual, Shuffled::Neither) },
    Check { name: "norm_elu_normed", shapes: SHAPES, run: |cx, d| check_forward(cx, d, Kind::Normed, Shuffled::Neither) },
    Check { name: "norm_elu_shuffled", shapes: SHUFFLED_SHAPES, run: |cx, d| check_forward(cx, d, Kind::Plain, Shuffled::A) },
    Check { name: "norm_elu_normed_shuffled", shapes: SHUFFLED_SHAPES, run: |cx, d| check_forward(cx, d, Kind::Normed, Shuffled::B) },
    Check { name: "norm_elu_backward", shapes: BACKWARD_SHAPES, run: |cx, d| check_backward(cx, d, Kind::Plain, Shuffled::Neither) },
    Check { name: "norm_elu_residual_backward", shapes: BACKWARD_SHAPES, run: |cx, d| check_backward(cx, d, Kind::Residual, Shuffled::Neither) },
    Check { name: "norm_elu_normed_backward", shapes: BACKWARD_SHAPES, run: |cx, d| check_backward(cx, d, Kind::Normed, Shuffled::Neither) },
    Check { name: "norm_elu_shuffled_backward", shapes: SHUFFLED_SHAPES, run: |cx, d| check_backward(cx, d, Kind::Plain, Shuffled::A) },
    Check { name: "norm_elu_normed_shuffled_backward", shapes: SHUFFLED_SHAPES, run: |cx, d| check_backward(cx, d, Kind::Normed, Shuffled::B) },
];

// ---------------------------------------------------------------- benches

/// The paper preset's S0 (4 views × 16 channels at 96×288), 8 groups, each skip.
/// GB/s counts the least traffic: the inputs and y.
pub(crate) static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "norm_elu/4x16x96x288", prepare: |ctx| bench_case(ctx, Kind::Plain) },
    bench::OpBench { name: "norm_elu_residual/4x16x96x288", prepare: |ctx| bench_case(ctx, Kind::Residual) },
    bench::OpBench { name: "norm_elu_normed/4x16x96x288", prepare: |ctx| bench_case(ctx, Kind::Normed) },
];

fn bench_case(ctx: &crate::vk::Context, kind: Kind) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [4, 16, 96, 288];
    let n: usize = dims.iter().product();
    let params = GroupNormParams::new(8);
    let tensor = |len: usize| ctx.tensor_from_f32(if len == n { &dims[..] } else { &[16][..] }, &bench::inputs(len));
    let (a, gamma, beta, b) = (tensor(n)?, tensor(16)?, tensor(16)?, tensor(n)?);
    let tensors = match kind {
        Kind::Plain => 2.0,
        Kind::Residual | Kind::Normed => 3.0,
    };
    let run: bench::RecordRun = Box::new(move |rec| {
        let head = Normed { x: &a, gamma: &gamma, beta: &beta };
        let skip = match kind {
            Kind::Plain => Skip::None,
            Kind::Residual => Skip::Residual(&b),
            Kind::Normed => Skip::Normed(Normed { x: &b, gamma: &gamma, beta: &beta }),
        };
        forward(rec, head, skip, params, Shuffled::Neither).map(|_| ())
    });
    Ok((bench::Work::Bytes(tensors * 4.0 * n as f64), run))
}
