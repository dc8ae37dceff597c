//! kernel-test's checks, golden runner and benches of `ops::linear` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, golden, Check, CheckCx, Comparison, OpDev, Tolerance};

// ---------------------------------------------------------------- checks

/// Linear shapes `[B, in, out]`: one element, odd sizes, sizes past one 64-tile, and
/// the feature transform's MLP (12→128→128→128→1152) on 48 view pairs (4 locations ×
/// 4 views × 3 others).
const SHAPES: &[&[usize]] = &[&[1, 1, 1], &[7, 13, 5], &[65, 70, 67], &[48, 12, 128], &[48, 128, 128], &[48, 128, 1152]];
const BACKWARD_SHAPES: &[&[usize]] = &[&[1, 1, 1], &[3, 4, 5], &[7, 13, 5], &[65, 70, 67], &[48, 12, 128], &[48, 128, 1152]];
/// Batched shapes `[Z, M, K, N]`: odd sizes, and the feature transform's 32×36 filter
/// on 36-channel features: every pair at S3 (12×36 pixels), 4 pairs at S0 (96×288).
const BATCHED_SHAPES: &[&[usize]] = &[&[1, 1, 1, 1], &[3, 7, 13, 5], &[2, 65, 17, 70], &[48, 32, 36, 432], &[4, 32, 36, 27648]];

/// Largest number of parameters whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;

fn check_forward(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<Comparison> {
    let (batch, inputs, outputs) = (shape[0], shape[1], shape[2]);
    let (x_data, w_data, b_data) = (cx.uniform(batch * inputs), cx.uniform(outputs * inputs), cx.uniform(outputs));
    let x = cx.ctx.tensor_from_f32(&[batch, inputs], &x_data)?;
    let w = cx.ctx.tensor_from_f32(&[outputs, inputs], &w_data)?;
    let b = cx.ctx.tensor_from_f32(&[outputs], &b_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &x, &w, with_bias.then_some(&b))?;
    rec.submit()?;
    let b64 = harness::to_f64(&b_data);
    let indices = sample_indices(batch * outputs);
    let (want, scale) = reference(&harness::to_f64(&x_data), &harness::to_f64(&w_data), with_bias.then_some(&b64[..]), batch, inputs, &indices);
    let y = y.download_f32()?;
    let got: Vec<f32> = indices.iter().map(|&i| y[i]).collect();
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::DOT))
}

fn check_backward(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<Comparison> {
    let (batch, inputs, outputs) = (shape[0], shape[1], shape[2]);
    let (x_data, w_data, b_data) = (cx.uniform(batch * inputs), cx.uniform(outputs * inputs), cx.uniform(outputs));
    let dy_data = cx.uniform(batch * outputs);
    let (x64, w64, b64, dy64) = (harness::to_f64(&x_data), harness::to_f64(&w_data), harness::to_f64(&b_data), harness::to_f64(&dy_data));
    let (want, scale) = reference_backward(&x64, &w64, &dy64, batch, inputs, with_bias);
    let params = x64.len() + w64.len() + if with_bias { outputs } else { 0 };
    if params <= FINITE_DIFFERENCE_MAX {
        let point: Vec<f64> = [&x64[..], &w64[..], if with_bias { &b64[..] } else { &[] }].concat();
        let all: Vec<usize> = (0..batch * outputs).collect();
        let (nx, nw) = (x64.len(), w64.len());
        harness::finite_difference("linear_backward", &point, &want, |p| {
            let bias = with_bias.then(|| &p[nx + nw..]);
            let (y, _) = reference(&p[..nx], &p[nx..nx + nw], bias, batch, inputs, &all);
            y.iter().zip(&dy64).map(|(y, d)| y * d).sum()
        })?;
    }
    let x = cx.ctx.tensor_from_f32(&[batch, inputs], &x_data)?;
    let w = cx.ctx.tensor_from_f32(&[outputs, inputs], &w_data)?;
    let dy = cx.ctx.tensor_from_f32(&[batch, outputs], &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let grads = backward(&mut rec, &x, &w, &dy, with_bias)?;
    rec.submit()?;
    let mut got = grads.dx.download_f32()?;
    got.extend(grads.dweight.download_f32()?);
    if let Some(db) = &grads.dbias {
        got.extend(db.download_f32()?);
    }
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::DOT))
}

fn check_batched(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let d = Dims { batches: shape[0], m: shape[1], k: shape[2], n: shape[3] };
    let (a_data, b_data) = (cx.uniform(d.batches * d.m * d.k), cx.uniform(d.batches * d.k * d.n));
    let a = cx.ctx.tensor_from_f32(&[d.batches, d.m, d.k], &a_data)?;
    let b = cx.ctx.tensor_from_f32(&[d.batches, d.k, d.n], &b_data)?;
    let mut rec = cx.ctx.recorder()?;
    let c = matmul_batched(&mut rec, &a, &b)?;
    rec.submit()?;
    let indices = sample_indices(d.batches * d.m * d.n);
    let (sa, sb) = (Strides::row_major(d.m, d.k), Strides::row_major(d.k, d.n));
    let (want, scale) = reference_matmul(d, &harness::to_f64(&a_data), sa, &harness::to_f64(&b_data), sb, None, &indices);
    let c = c.download_f32()?;
    let got: Vec<f32> = indices.iter().map(|&i| c[i]).collect();
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::DOT))
}

static CHECKS: &[Check] = &[
    Check { name: "linear", shapes: SHAPES, run: |cx, s| check_forward(cx, s, true) },
    Check { name: "linear[no bias]", shapes: &[&[7, 13, 5], &[48, 128, 128]], run: |cx, s| check_forward(cx, s, false) },
    Check { name: "linear_backward", shapes: BACKWARD_SHAPES, run: |cx, s| check_backward(cx, s, true) },
    Check { name: "linear_backward[no bias]", shapes: &[&[3, 4, 5], &[48, 128, 128]], run: |cx, s| check_backward(cx, s, false) },
    Check { name: "matmul_batched", shapes: BATCHED_SHAPES, run: check_batched },
];

// ---------------------------------------------------------------- golden

/// Golden op `linear` (x [B, in], weight [out, in], bias [out] (optional) → y;
/// dy → dx, dweight, dbias).
fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let (x_dims, x_data) = case.input_f32("x")?;
    let (w_dims, w_data) = case.input_f32("weight")?;
    let x = ctx.tensor_from_f32(x_dims, x_data)?;
    let w = ctx.tensor_from_f32(w_dims, w_data)?;
    let bias = if case.inputs.contains_key("bias") {
        let (b_dims, b_data) = case.input_f32("bias")?;
        Some(ctx.tensor_from_f32(b_dims, b_data)?)
    } else {
        None
    };
    let (batch, _, outputs) = linear_dims("linear", &x, &w)?;
    let dy = case.upstream_tensor(ctx, "dy", &[batch, outputs])?;
    let mut rec = ctx.recorder()?;
    let y = forward(&mut rec, &x, &w, bias.as_ref())?;
    let grads = dy.map(|dy| backward(&mut rec, &x, &w, &dy, bias.is_some())).transpose()?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(&[batch, outputs], y.download_f32()?));
    if let Some(g) = grads {
        result.grads.insert("dx".into(), golden::Array::f32(x_dims, g.dx.download_f32()?));
        result.grads.insert("dweight".into(), golden::Array::f32(w_dims, g.dweight.download_f32()?));
        if let Some(db) = g.dbias {
            result.grads.insert("dbias".into(), golden::Array::f32(&[outputs], db.download_f32()?));
        }
    }
    Ok(result)
}

// ---------------------------------------------------------------- benches

/// The feature transform's MLP layers on 48 view pairs, and its per-pair 32×36 filter
/// at S3 for every pair. GFLOP/s counts 2 flops per multiply-add.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "linear/48x12x128", prepare: |ctx| bench_linear(ctx, [48, 12, 128], false) },
    bench::OpBench { name: "linear/48x128x128", prepare: |ctx| bench_linear(ctx, [48, 128, 128], false) },
    bench::OpBench { name: "linear/48x128x1152", prepare: |ctx| bench_linear(ctx, [48, 128, 1152], false) },
    bench::OpBench { name: "linear_backward/48x128x1152", prepare: |ctx| bench_linear(ctx, [48, 128, 1152], true) },
    bench::OpBench { name: "matmul_batched/48x32x36x432", prepare: bench_batched },
];

fn bench_linear(ctx: &crate::vk::Context, [batch, inputs, outputs]: [usize; 3], backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let x = ctx.tensor_from_f32(&[batch, inputs], &bench::inputs(batch * inputs))?;
    let w = ctx.tensor_from_f32(&[outputs, inputs], &bench::inputs(outputs * inputs))?;
    let b = ctx.tensor_from_f32(&[outputs], &bench::inputs(outputs))?;
    let dy = ctx.tensor_from_f32(&[batch, outputs], &bench::inputs(batch * outputs))?;
    let y = ctx.tensor(&[batch, outputs], DType::F32)?;
    let grads = LinearGrads {
        dx: ctx.tensor(&[batch, inputs], DType::F32)?,
        dweight: ctx.tensor(&[outputs, inputs], DType::F32)?,
        dbias: Some(ctx.tensor(&[outputs], DType::F32)?),
    };
    let flops = 2.0 * (batch * inputs * outputs) as f64 * if backward_pass { 2.0 } else { 1.0 };
    let run: bench::RecordRun =
        Box::new(move |rec| if backward_pass { backward_into(rec, &x, &w, &dy, &grads) } else { forward_into(rec, &x, &w, Some(&b), &y) });
    Ok((bench::Work::Flops(flops), run))
}

fn bench_batched(ctx: &crate::vk::Context) -> Result<(bench::Work, bench::RecordRun)> {
    let (z, m, k, n) = (48, 32, 36, 432);
    let a = ctx.tensor_from_f32(&[z, m, k], &bench::inputs(z * m * k))?;
    let b = ctx.tensor_from_f32(&[z, k, n], &bench::inputs(z * k * n))?;
    let c = ctx.tensor(&[z, m, n], DType::F32)?;
    let run: bench::RecordRun = Box::new(move |rec| matmul_batched_into(rec, &a, &b, &c));
    Ok((bench::Work::Flops(2.0 * (z * m * k * n) as f64), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("linear", golden)] };
