//! kernel-test's checks and benches of `ops::optim` (the `dev` feature only).

use super::*;
use crate::dev::harness::{bench, shapes, Check, CheckCx, Comparison, OpDev, Tolerance};

fn check_adam(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (p0, g0, m0) = (cx.uniform(n), cx.uniform(n), cx.uniform(n));
    let v0: Vec<f32> = cx.uniform(n).iter().map(|v| v.abs()).collect();
    let (adam, lr, step, factor) = (Adam::default(), 1e-2f32, 3, 0.7f32);
    let ctx = cx.ctx;
    let (param, grad, m, v) =
        (ctx.tensor_from_f32(dims, &p0)?, ctx.tensor_from_f32(dims, &g0)?, ctx.tensor_from_f32(dims, &m0)?, ctx.tensor_from_f32(dims, &v0)?);
    let clip = ctx.tensor_from_f32(&[2], &[1.0, factor])?;
    let mut rec = ctx.recorder()?;
    adam_step(&mut rec, adam, lr, step, &param, &grad, &m, &v, &clip)?;
    rec.submit()?;
    let (mut got, mut want, mut scale) = (Vec::new(), Vec::new(), Vec::new());
    for ((&p, &g), (&mi, &vi)) in p0.iter().zip(&g0).zip(m0.iter().zip(&v0)) {
        let (p, g, mi, vi) = (f64::from(p), f64::from(g), f64::from(mi), f64::from(vi));
        let (p1, m1, v1) = reference_adam(adam, f64::from(lr), step, p, g, mi, vi, f64::from(factor));
        let g = g * f64::from(factor);
        want.extend([p1, m1, v1]);
        scale.extend([p.abs() + (p1 - p).abs(), (0.9 * mi).abs() + (0.1 * g).abs(), (0.999 * vi).abs() + 0.001 * g * g]);
    }
    let (p, mm, vv) = (param.download_f32()?, m.download_f32()?, v.download_f32()?);
    for i in 0..n {
        got.extend([p[i], mm[i], vv[i]]);
    }
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::ADAM))
}

/// Three gradients; `max_norm` below the norm (clipping) or far above it (factor 1).
fn check_clip(cx: &mut CheckCx<'_>, dims: &[usize], clipping: bool) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let data: Vec<Vec<f32>> = [n, 7, n].iter().map(|&len| cx.uniform(len)).collect();
    let grads: Vec<Tensor> = data.iter().map(|d| cx.ctx.tensor_from_f32(&[d.len()], d)).collect::<Result<_>>()?;
    let data64: Vec<Vec<f64>> = data.iter().map(|d| crate::dev::harness::to_f64(d)).collect();
    let norm = reference_clip(&data64, 1.0).0;
    let max_norm = if clipping { (norm / 2.0) as f32 } else { 1e6 };
    let mut rec = cx.ctx.recorder()?;
    let out = clip_factor(&mut rec, &grads.iter().collect::<Vec<_>>(), max_norm)?;
    rec.submit()?;
    let (norm, factor) = reference_clip(&data64, f64::from(max_norm));
    Ok(cx.compare(&out.download_f32()?, &[norm, factor], None, Tolerance::GRAD_NORM))
}

/// The three variants at once: in place, into a new tensor with alpha, broadcast.
fn check_scale_by_factor(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (x0, f, alpha) = (cx.uniform(n), cx.uniform(3), cx.uniform(1)[0]);
    let x = cx.ctx.tensor_from_f32(dims, &x0)?;
    let factor = cx.ctx.tensor_from_f32(&[3], &f)?;
    let mut rec = cx.ctx.recorder()?;
    let into = scaled_by_factor(&mut rec, &x, &factor, 1, alpha)?;
    let broadcast = broadcast_factor(&mut rec, dims, &factor, 0, alpha)?;
    scale_by_factor(&mut rec, &x, &factor, 2)?;
    rec.submit()?;
    let (a, f64s) = (f64::from(alpha), crate::dev::harness::to_f64(&f));
    let mut want: Vec<f64> = x0.iter().map(|&v| f64::from(v) * f64s[2]).collect();
    want.extend(x0.iter().map(|&v| a * f64s[1] * f64::from(v)));
    want.extend(std::iter::repeat_n(a * f64s[0], n));
    let mut got = x.download_f32()?;
    got.extend(into.download_f32()?);
    got.extend(broadcast.download_f32()?);
    Ok(cx.compare(&got, &want, None, Tolerance::TWO_ROUNDINGS))
}

static CHECKS: &[Check] = &[
    Check { name: "adam", shapes: shapes::ELEMENTWISE, run: check_adam },
    Check { name: "clip_factor[clipping]", shapes: shapes::REDUCTION, run: |cx, d| check_clip(cx, d, true) },
    Check { name: "clip_factor[no clip]", shapes: &[&[1], &[7, 13], &[300_001]], run: |cx, d| check_clip(cx, d, false) },
    Check { name: "scale_by_factor_*", shapes: shapes::ELEMENTWISE, run: check_scale_by_factor },
];

/// The paper preset has 14.0 M parameters: one Adam step over that many, and the norm
/// of as many gradients.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "adam/14M", prepare: |ctx| bench_case(ctx, true) },
    bench::OpBench { name: "clip_factor/14M", prepare: |ctx| bench_case(ctx, false) },
];

fn bench_case(ctx: &crate::vk::Context, adam: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let n = 14_000_000;
    let values = bench::inputs(n);
    let (param, grad, m) = (ctx.tensor_from_f32(&[n], &values)?, ctx.tensor_from_f32(&[n], &values)?, ctx.tensor_from_f32(&[n], &values)?);
    let v = ctx.tensor_from_f32(&[n], &vec![0.5; n])?;
    let clip = ctx.tensor_from_f32(&[2], &[1.0, 1.0])?;
    let mut step = 0;
    let bytes = if adam { 7.0 * 4.0 * n as f64 } else { 4.0 * n as f64 };
    let run: bench::RecordRun = Box::new(move |rec| {
        step += 1;
        if adam { adam_step(rec, Adam::default(), 1e-4, step, &param, &grad, &m, &v, &clip) } else { clip_factor(rec, &[&grad], 80.0).map(|_| ()) }
    });
    Ok((bench::Work::Bytes(bytes), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[] };
