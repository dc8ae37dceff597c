//! kernel-test's checks, golden runner and benches of `ops::group_norm` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, golden, Check, CheckCx, Comparison, OpDev, Tolerance};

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
    let (x, gamma, beta) = (harness::to_f64(&inp.x), harness::to_f64(&inp.gamma), harness::to_f64(&inp.beta));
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
    let (x, gamma, beta, dy) = (harness::to_f64(&inp.x), harness::to_f64(&inp.gamma), harness::to_f64(&inp.beta), harness::to_f64(&dy_data));
    let (l, eps) = (inp.layout, f64::from(inp.params.eps));
    let (dx, dgamma, dbeta) = reference_backward(&x, l, &gamma, &dy, eps);
    let want: Vec<f64> = [dx, dgamma, dbeta].concat();
    if x.len() <= FINITE_DIFFERENCE_MAX {
        // Loss Σ dy·y as a function of [x; γ; β].
        let (nx, c) = (x.len(), l.c);
        let point: Vec<f64> = [x.clone(), gamma.clone(), beta.clone()].concat();
        harness::finite_difference("group_norm_backward", &point, &want, |p| {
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

static CHECKS: &[Check] = &[
    Check { name: "group_norm", shapes: SHAPES, run: |cx, d| check_forward(cx, d, 0.0) },
    Check { name: "group_norm[mean 3]", shapes: OFFSET_SHAPES, run: |cx, d| check_forward(cx, d, OFFSET_MEAN) },
    Check { name: "group_norm_backward", shapes: BACKWARD_SHAPES, run: check_backward },
];

// ---------------------------------------------------------------- golden

/// Golden op `group_norm` (groups, eps; x [N,C,H,W], weight [C], bias [C] → y;
/// dy → dx, dweight, dbias).
fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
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
static BENCHES: &[bench::OpBench] = &[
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

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("group_norm", golden)] };
