//! kernel-test's checks, golden runner and benches of `ops::elu` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, golden, shapes, Check, CheckCx, Comparison, OpDev, Tolerance};

pub(crate) fn check_forward(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let x_data = cx.uniform(n);
    let x = cx.ctx.tensor_from_f32(dims, &x_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &x, DEFAULT_ALPHA)?;
    rec.submit()?;
    let want: Vec<f64> = x_data.iter().map(|&v| reference(v.into(), DEFAULT_ALPHA.into())).collect();
    Ok(cx.compare(&y.download_f32()?, &want, None, Tolerance::EXP))
}

pub(crate) fn check_backward(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (x_data, dy_data) = (cx.uniform(n), cx.uniform(n));
    let alpha = f64::from(DEFAULT_ALPHA);
    // The analytic reference must agree with central differences of the forward.
    let x64: Vec<f64> = x_data.iter().map(|&v| v.into()).collect();
    let dy64: Vec<f64> = dy_data.iter().map(|&v| v.into()).collect();
    let want: Vec<f64> = x64.iter().zip(&dy64).map(|(&x, &dy)| reference_backward(x, dy, alpha)).collect();
    harness::finite_difference_elementwise("elu_backward", &x64, &dy64, &want, |x| reference(x, alpha))?;

    let x = cx.ctx.tensor_from_f32(dims, &x_data)?;
    let dy = cx.ctx.tensor_from_f32(dims, &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let dx = backward(&mut rec, &x, &dy, DEFAULT_ALPHA)?;
    rec.submit()?;
    Ok(cx.compare(&dx.download_f32()?, &want, None, Tolerance::EXP))
}

/// Golden op `elu` (alpha; x → y; dy → dx).
fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let alpha = case.param_f64("alpha", Some(f64::from(DEFAULT_ALPHA)))? as f32;
    let (dims, data) = case.input_f32("x")?;
    let x = ctx.tensor_from_f32(dims, data)?;
    let dy = match case.upstream_f32("dy")? {
        Some((dy_dims, dy_data)) => {
            case.expect_dims("dy", dy_dims, dims)?;
            Some(ctx.tensor_from_f32(dims, dy_data)?)
        }
        None => None,
    };
    let mut rec = ctx.recorder()?;
    let y = forward(&mut rec, &x, alpha)?;
    let dx = dy.map(|dy| backward(&mut rec, &x, &dy, alpha)).transpose()?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(dims, y.download_f32()?));
    if let Some(dx) = dx {
        result.grads.insert("dx".into(), golden::Array::f32(dims, dx.download_f32()?));
    }
    Ok(result)
}

/// `ELU(a + b)` with `b` (the shape's rest) repeated along a `[K, …]`, forward and
/// backward (`da`, and `db` in the normalised measure of its sum over the repeats)
/// against the reference, whose derivative the plain backward's check ties to
/// central differences.
pub(crate) fn check_add_repeated(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let m = n / dims[0];
    let (a_data, b_data, dy_data) = (cx.uniform(n), cx.uniform(m), cx.uniform(n));
    let alpha = f64::from(DEFAULT_ALPHA);
    let a = cx.ctx.tensor_from_f32(dims, &a_data)?;
    let b = cx.ctx.tensor_from_f32(&dims[1..], &b_data)?;
    let dy = cx.ctx.tensor_from_f32(dims, &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = rec.tensor(dims, DType::F32)?;
    add_repeated_into(&mut rec, &a, &b, DEFAULT_ALPHA, &y)?;
    let grads = AddRepeatedBackward { a: a.clone(), b: b.clone(), alpha: DEFAULT_ALPHA }.backward(&mut rec, &dy, &[true, true])?;
    rec.submit()?;
    // The sum a + b is one f32 rounding: its reference is that rounding, in f64.
    let pre: Vec<f64> = (0..n).map(|i| f64::from(a_data[i] + b_data[i % m])).collect();
    let da: Vec<f64> = pre.iter().zip(&dy_data).map(|(&x, &g)| reference_backward(x, g.into(), alpha)).collect();
    let mut want: Vec<f64> = pre.iter().map(|&x| reference(x, alpha)).collect();
    let mut scale: Vec<f64> = want.iter().map(|v| v.abs()).collect();
    want.extend(&da);
    scale.extend(da.iter().map(|v| v.abs()));
    for j in 0..m {
        let terms = (0..n / m).map(|k| da[k * m + j]);
        want.push(terms.clone().sum());
        scale.push(terms.map(f64::abs).sum());
    }
    let mut got = y.download_f32()?;
    for g in grads.iter().flatten() {
        got.extend(g.download_f32()?);
    }
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::EXP))
}

static CHECKS: &[Check] = &[
    Check { name: "elu", shapes: shapes::ELEMENTWISE, run: check_forward },
    Check { name: "elu_backward", shapes: shapes::ELEMENTWISE, run: check_backward },
    Check { name: "elu_add_repeated", shapes: &[&[1, 7, 13], &[3, 5, 9, 11], &[4, 128, 96, 288]], run: check_add_repeated },
];

/// A network-sized feature map: 4 views × 16 channels at 96×288 (S0 of the paper preset).
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "elu/4x16x96x288", prepare: |ctx| bench_case(ctx, false) },
    bench::OpBench { name: "elu_backward/4x16x96x288", prepare: |ctx| bench_case(ctx, true) },
];

fn bench_case(ctx: &crate::vk::Context, backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [4, 16, 96, 288];
    let n: usize = dims.iter().product();
    let x = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let dy = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let out = ctx.tensor(&dims, DType::F32)?;
    let tensors = if backward_pass { 3.0 } else { 2.0 };
    let work = bench::Work::Bytes(tensors * 4.0 * n as f64);
    let run: bench::RecordRun = Box::new(move |rec| {
        if backward_pass { backward_into(rec, &x, &dy, DEFAULT_ALPHA, &out) } else { forward_into(rec, &x, DEFAULT_ALPHA, &out) }
    });
    Ok((work, run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("elu", golden)] };
