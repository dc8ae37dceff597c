//! kernel-test's checks, golden runner and benches of `ops::softmax_views` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, golden, Check, CheckCx, Comparison, OpDev, Tolerance};

/// A mask that keeps about 70% of the entries, with every view masked at every 7th
/// position (so that fully masked pixels are always covered).
fn check_mask(cx: &mut CheckCx<'_>, views: usize, m: usize) -> Vec<u32> {
    let u = cx.uniform(views * m);
    (0..views * m).map(|e| u32::from(u[e] > -0.4 && e % m % 7 != 3)).collect()
}

/// Softmax shapes `[V, N, H, W]` (tensor `[V·N, 1, H, W]`).
fn softmax_dims(shape: &[usize]) -> Result<(usize, [usize; 4])> {
    let &[v, n, h, w] = shape else { return Err(mismatch("softmax_views check", "shape", "[V, N, H, W]", format!("{shape:?}"))) };
    Ok((v, [v * n, 1, h, w]))
}

pub(crate) fn check_forward(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let (views, dims) = softmax_dims(shape)?;
    let len: usize = dims.iter().product();
    let x_data = cx.uniform(len);
    let mask_data = check_mask(cx, views, len / views);
    let x = cx.ctx.tensor_from_f32(&dims, &x_data)?;
    let mask = cx.ctx.tensor_from_u32(&dims, &mask_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &x, &mask, views)?;
    rec.submit()?;
    let want = reference(&harness::to_f64(&x_data), &mask_data, views);
    Ok(cx.compare(&y.download_f32()?, &want, None, Tolerance::SOFTMAX))
}

/// Central differences only on inputs up to this many elements.
const FINITE_DIFFERENCE_ELEMENTS: usize = 1_000;

pub(crate) fn check_backward(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let (views, dims) = softmax_dims(shape)?;
    let len: usize = dims.iter().product();
    let (x_data, dy_data) = (cx.uniform(len), cx.uniform(len));
    let mask_data = check_mask(cx, views, len / views);
    let (x64, dy64) = (harness::to_f64(&x_data), harness::to_f64(&dy_data));
    let y64 = reference(&x64, &mask_data, views);
    let (want, scale) = reference_backward(&y64, &dy64, views);
    if len <= FINITE_DIFFERENCE_ELEMENTS {
        harness::finite_difference("softmax_views_backward", &x64, &want, |x| {
            reference(x, &mask_data, views).iter().zip(&dy64).map(|(y, dy)| y * dy).sum()
        })?;
    }
    // The device backward takes the device forward's y, as the network does.
    let x = cx.ctx.tensor_from_f32(&dims, &x_data)?;
    let mask = cx.ctx.tensor_from_u32(&dims, &mask_data)?;
    let dy = cx.ctx.tensor_from_f32(&dims, &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &x, &mask, views)?;
    let dx = backward(&mut rec, &y, &dy, views)?;
    rec.submit()?;
    Ok(cx.compare(&dx.download_f32()?, &want, Some(&scale), Tolerance::SOFTMAX))
}

/// Weighted-sum shapes `[V, N, C, H, W]`.
struct WeightedSumCase {
    dims: WeightedSumDims,
    a: Tensor,
    g: Tensor,
    a_data: Vec<f64>,
    g_data: Vec<f64>,
}

impl WeightedSumCase {
    fn new(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<WeightedSumCase> {
        let &[views, n, c, h, w] = shape else {
            return Err(mismatch("weighted_sum_views check", "shape", "[V, N, C, H, W]", format!("{shape:?}")));
        };
        let dims = WeightedSumDims { views, n, c, hw: h * w };
        let (a_data, g_data) = (cx.uniform(views * n * h * w), cx.uniform(views * n * c * h * w));
        let a = cx.ctx.tensor_from_f32(&[views * n, 1, h, w], &a_data)?;
        let g = cx.ctx.tensor_from_f32(&[views * n, c, h, w], &g_data)?;
        Ok(WeightedSumCase { dims, a, g, a_data: harness::to_f64(&a_data), g_data: harness::to_f64(&g_data) })
    }

    /// Σ dout·out, the loss of the finite-difference checks.
    fn loss(&self, a: &[f64], g: &[f64], dout: &[f64]) -> f64 {
        weighted_sum_reference(a, g, self.dims).0.iter().zip(dout).map(|(o, d)| o * d).sum()
    }

    /// The device backward with a random upstream gradient: (dout, grads).
    fn backward(&self, cx: &mut CheckCx<'_>) -> Result<(Vec<f64>, WeightedSumGrads)> {
        let dout_data = cx.uniform(self.dims.out_len());
        let dims = [self.dims.n, self.dims.c, self.g.dims()[2], self.g.dims()[3]];
        let dout = cx.ctx.tensor_from_f32(&dims, &dout_data)?;
        let mut rec = cx.ctx.recorder()?;
        let grads = weighted_sum_backward(&mut rec, &self.a, &self.g, &dout, self.dims.views)?;
        rec.submit()?;
        Ok((harness::to_f64(&dout_data), grads))
    }
}

pub(crate) fn check_weighted_sum(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let case = WeightedSumCase::new(cx, shape)?;
    let mut rec = cx.ctx.recorder()?;
    let out = weighted_sum(&mut rec, &case.a, &case.g, case.dims.views)?;
    rec.submit()?;
    let (want, scale) = weighted_sum_reference(&case.a_data, &case.g_data, case.dims);
    Ok(cx.compare(&out.download_f32()?, &want, Some(&scale), Tolerance::DOT))
}

pub(crate) fn check_weighted_sum_grad_weights(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let case = WeightedSumCase::new(cx, shape)?;
    let (dout, grads) = case.backward(cx)?;
    let (da, scale, _) = weighted_sum_reference_backward(&case.a_data, &case.g_data, &dout, case.dims);
    if case.g_data.len() <= FINITE_DIFFERENCE_ELEMENTS {
        harness::finite_difference("weighted_sum_views_backward (da)", &case.a_data, &da, |a| case.loss(a, &case.g_data, &dout))?;
    }
    Ok(cx.compare(&grads.da.download_f32()?, &da, Some(&scale), Tolerance::DOT))
}

pub(crate) fn check_weighted_sum_grad_maps(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let case = WeightedSumCase::new(cx, shape)?;
    let (dout, grads) = case.backward(cx)?;
    let (_, _, dg) = weighted_sum_reference_backward(&case.a_data, &case.g_data, &dout, case.dims);
    if case.g_data.len() <= FINITE_DIFFERENCE_ELEMENTS {
        harness::finite_difference("weighted_sum_views_backward (dg)", &case.g_data, &dg, |g| case.loss(&case.a_data, g, &dout))?;
    }
    Ok(cx.compare(&grads.dg.download_f32()?, &dg, None, Tolerance::ONE_ROUNDING))
}

/// Golden op `softmax_views` (x [V,N,1,H,W], mask [V,N,1,H,W] u32 → y; dy → dx).
fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let (x_dims, x_data) = case.input_f32("x")?;
    let (mask_dims, mask_data) = case.input_u32("mask")?;
    case.expect_dims("mask", mask_dims, x_dims)?;
    let &[views, n, c, h, w] = x_dims else {
        return Err(mismatch(&format!("golden case {}", case.name), "shape of `x`", "[V, N, 1, H, W]", x_dims));
    };
    let dims = [views * n, c, h, w];
    let x = ctx.tensor_from_f32(&dims, x_data)?;
    let mask = ctx.tensor_from_u32(&dims, mask_data)?;
    let dy = match case.upstream_f32("dy")? {
        Some((dy_dims, dy_data)) => {
            case.expect_dims("dy", dy_dims, x_dims)?;
            Some(ctx.tensor_from_f32(&dims, dy_data)?)
        }
        None => None,
    };
    let mut rec = ctx.recorder()?;
    let y = forward(&mut rec, &x, &mask, views)?;
    let dx = dy.map(|dy| backward(&mut rec, &y, &dy, views)).transpose()?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(x_dims, y.download_f32()?));
    if let Some(dx) = dx {
        result.grads.insert("dx".into(), golden::Array::f32(x_dims, dx.download_f32()?));
    }
    Ok(result)
}

/// `[V, N, H, W]`: one view, 7×13, one pixel, and the network's: 4 candidate views for
/// each of the 16 target maps (4 locations × 4 views) at 96×288.
const SOFTMAX_SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[3, 2, 5, 9], &[5, 3, 1, 1], &[4, 16, 7, 13], &[4, 16, 96, 288]];
/// `[V, N, C, H, W]`: one view and one channel, odd sizes, and the network's five
/// aggregated scales (4 candidates, 16 targets, C of S0..S3 and E).
const WEIGHTED_SUM_SHAPES: &[&[usize]] = &[
    &[1, 1, 1, 7, 13],
    &[3, 2, 5, 5, 9],
    &[4, 16, 16, 96, 288],
    &[4, 16, 32, 48, 144],
    &[4, 16, 64, 24, 72],
    &[4, 16, 128, 12, 36],
    &[4, 16, 256, 6, 18],
];

static CHECKS: &[Check] = &[
    Check { name: "softmax_views", shapes: SOFTMAX_SHAPES, run: check_forward },
    Check { name: "softmax_views_backward", shapes: SOFTMAX_SHAPES, run: check_backward },
    Check { name: "weighted_sum_views", shapes: WEIGHTED_SUM_SHAPES, run: check_weighted_sum },
    Check { name: "weighted_sum_views_grad_weights", shapes: WEIGHTED_SUM_SHAPES, run: check_weighted_sum_grad_weights },
    Check { name: "weighted_sum_views_grad_maps", shapes: WEIGHTED_SUM_SHAPES, run: check_weighted_sum_grad_maps },
];

/// S0 of the paper preset: 4 candidates × 16 target maps at 96×288, C = 16.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "softmax_views/4x16x96x288", prepare: |ctx| bench_softmax(ctx, false) },
    bench::OpBench { name: "softmax_views_backward/4x16x96x288", prepare: |ctx| bench_softmax(ctx, true) },
    bench::OpBench { name: "weighted_sum_views/4x16x16x96x288", prepare: |ctx| bench_weighted_sum(ctx, false) },
    bench::OpBench { name: "weighted_sum_views_backward/4x16x16x96x288", prepare: |ctx| bench_weighted_sum(ctx, true) },
];

const BENCH_VIEWS: usize = 4;
const BENCH_DIMS: [usize; 4] = [BENCH_VIEWS * 16, 1, 96, 288];

fn bench_softmax(ctx: &crate::vk::Context, backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let len: usize = BENCH_DIMS.iter().product();
    let x = ctx.tensor_from_f32(&BENCH_DIMS, &bench::inputs(len))?;
    let mask = ctx.tensor_from_u32(&BENCH_DIMS, &bench::inputs(len).iter().map(|&u| u32::from(u > -0.4)).collect::<Vec<_>>())?;
    let dy = ctx.tensor_from_f32(&BENCH_DIMS, &bench::inputs(len))?;
    let y = ctx.tensor(&BENCH_DIMS, DType::F32)?;
    let dx = ctx.tensor(&BENCH_DIMS, DType::F32)?;
    // Bytes moved: x, mask, y (forward); y, dy, dx (backward).
    let work = bench::Work::Bytes(3.0 * 4.0 * len as f64);
    let run: bench::RecordRun = Box::new(move |rec| {
        if backward_pass { backward_into(rec, &y, &dy, BENCH_VIEWS, &dx) } else { forward_into(rec, &x, &mask, BENCH_VIEWS, &y) }
    });
    Ok((work, run))
}

fn bench_weighted_sum(ctx: &crate::vk::Context, backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let c = 16;
    let [vn, _, h, w] = BENCH_DIMS;
    let (a_len, g_len) = (vn * h * w, vn * c * h * w);
    let a = ctx.tensor_from_f32(&BENCH_DIMS, &bench::inputs(a_len))?;
    let g = ctx.tensor_from_f32(&[vn, c, h, w], &bench::inputs(g_len))?;
    let out_dims = [vn / BENCH_VIEWS, c, h, w];
    let dout = ctx.tensor_from_f32(&out_dims, &bench::inputs(g_len / BENCH_VIEWS))?;
    let out = ctx.tensor(&out_dims, DType::F32)?;
    let grads = WeightedSumGrads { da: ctx.tensor(a.dims(), DType::F32)?, dg: ctx.tensor(g.dims(), DType::F32)? };
    // Bytes moved: a, g, out (forward); g, dout, da, then a, dout, dg (backward).
    let out_len = g_len / BENCH_VIEWS;
    let bytes = if backward_pass { 2 * g_len + 2 * a_len + 2 * out_len } else { a_len + g_len + out_len };
    let run: bench::RecordRun = Box::new(move |rec| {
        if backward_pass {
            weighted_sum_backward_into(rec, &a, &g, &dout, BENCH_VIEWS, &grads)
        } else {
            weighted_sum_into(rec, &a, &g, BENCH_VIEWS, &out)
        }
    });
    Ok((bench::Work::Bytes(4.0 * bytes as f64), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("softmax_views", golden)] };
