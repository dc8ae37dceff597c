//! kernel-test's checks and benches of `ops::norm_elu` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, Check, CheckCx, Comparison, OpDev, Tolerance};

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
    let dv: Vec<f64> = (0..v.len()).map(|i| dy[i].abs() * (crate::ops::elu::reference_backward(v[i], 1.0, 1.0) + fwd[i])).collect();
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
    let raw: Vec<Vec<f64>> = inp.head.iter().chain(&inp.skip).map(|v| harness::to_f64(v)).collect();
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
    let dy = harness::to_f64(&dy_data);
    let (l, eps) = (inp.layout, f64::from(inp.params.eps));
    let want = device_order(&inp, reference_backward(&a, l, &g, &b, &ref_skip(&skip), &dy, eps), dims);
    if a.len() <= FINITE_DIFFERENCE_MAX {
        // Loss Σ dy·y as a function of every input as the device takes it (a shuffled
        // one before its shuffle), concatenated in `want`'s order.
        let raw: Vec<Vec<f64>> = inp.head.iter().chain(&inp.skip).map(|v| harness::to_f64(v)).collect();
        let lens: Vec<usize> = raw.iter().map(|p| p.len()).collect();
        let point: Vec<f64> = raw.concat();
        harness::finite_difference("norm_elu_backward", &point, &want, |p| {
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

static CHECKS: &[Check] = &[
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
static BENCHES: &[bench::OpBench] = &[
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

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[] };
