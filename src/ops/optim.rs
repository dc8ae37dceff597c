//! Optimiser kernels: the Adam update (bias-corrected), the global gradient norm and
//! clipping factor, and scaling by a factor that lives on the device. A training step
//! records them after the backward pass; only the loss and the norm come back.

use crate::check::{bench, shapes, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

/// Adam's constants (MODEL.md: β1 0.9, β2 0.999, ε 1e-8).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Adam {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Default for Adam {
    fn default() -> Adam {
        Adam { beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct AdamPush for ADAM {
        n: u32,
        lr: f32,
        beta1: f32,
        beta2: f32,
        eps: f32,
        bias_correction1: f32,
        bias_correction2: f32,
    }
}

/// The output of [`clip_factor`]: `[norm, factor]` on the device.
pub const CLIP_NORM: usize = 0;
pub const CLIP_FACTOR: usize = 1;

/// Records one Adam step (`step` counts from 1) on `param` with moments `m`, `v`,
/// using `grad · clip[1]` as the gradient (`clip` from [`clip_factor`]).
#[allow(clippy::too_many_arguments)]
pub fn adam_step(rec: &mut Recorder<'_>, adam: Adam, lr: f32, step: u64, param: &Tensor, grad: &Tensor, m: &Tensor, v: &Tensor, clip: &Tensor) -> Result<()> {
    param.expect_dtype("adam", DType::F32)?;
    for (name, t) in [("grad", grad), ("m", m), ("v", v)] {
        if t.shape() != param.shape() || t.dtype() != DType::F32 {
            return Err(mismatch("adam", &format!("shape of {name}"), param.shape(), t.shape()));
        }
    }
    if clip.numel() != 2 || clip.dtype() != DType::F32 {
        return Err(mismatch("adam", "clip tensor", "2 f32 values [norm, factor]", clip.shape()));
    }
    if step == 0 {
        return Err(mismatch("adam", "step", "≥ 1", step));
    }
    let t = step as i32;
    let push = AdamPush {
        n: super::count(param),
        lr,
        beta1: adam.beta1,
        beta2: adam.beta2,
        eps: adam.eps,
        bias_correction1: (1.0 - f64::from(adam.beta1).powi(t)) as f32,
        bias_correction2: (1.0 - f64::from(adam.beta2).powi(t)) as f32,
    };
    super::elementwise(rec, ids::ADAM, &[param, grad, m, v, clip], bytemuck::bytes_of(&push), push.n)
}

/// Records the global norm of `grads` and the factor `min(1, max_norm / (norm + 1e-6))`
/// that clips them, into a new `[2]` tensor `[norm, factor]`.
pub fn clip_factor(rec: &mut Recorder<'_>, grads: &[&Tensor], max_norm: f32) -> Result<Tensor> {
    let sum_squares = super::reduce::sum_of_squares(rec, grads)?;
    let out = rec.tensor(&[2], DType::F32)?;
    rec.dispatch(ids::CLIP_FACTOR, &[&sum_squares, &out], bytemuck::bytes_of(&ClipPush { max_norm }), [1, 1, 1])?;
    Ok(out)
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct ClipPush for CLIP_FACTOR {
        max_norm: f32,
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct FactorPush for SCALE_BY_FACTOR_BROADCAST, SCALE_BY_FACTOR_INPLACE, SCALE_BY_FACTOR_INTO {
        n: u32,
        index: u32,
        alpha: f32,
    }
}

fn factor_push(op: &str, n: &Tensor, factor: &Tensor, index: usize, alpha: f32) -> Result<FactorPush> {
    factor.expect_dtype(op, DType::F32)?;
    n.expect_dtype(op, DType::F32)?;
    if index >= factor.numel() {
        return Err(mismatch(op, "factor index", format!("< {}", factor.numel()), index));
    }
    Ok(FactorPush { n: super::count(n), index: index as u32, alpha })
}

/// `x *= factor[index]`, with the factor read on the device.
pub fn scale_by_factor(rec: &mut Recorder<'_>, x: &Tensor, factor: &Tensor, index: usize) -> Result<()> {
    let push = factor_push("scale_by_factor", x, factor, index, 1.0)?;
    super::elementwise(rec, ids::SCALE_BY_FACTOR_INPLACE, &[factor, x], bytemuck::bytes_of(&push), push.n)
}

/// `y = alpha · factor[index] · x`.
pub fn scaled_by_factor(rec: &mut Recorder<'_>, x: &Tensor, factor: &Tensor, index: usize, alpha: f32) -> Result<Tensor> {
    let push = factor_push("scaled_by_factor", x, factor, index, alpha)?;
    let y = rec.tensor(x.dims(), DType::F32)?;
    super::elementwise(rec, ids::SCALE_BY_FACTOR_INTO, &[factor, x, &y], bytemuck::bytes_of(&push), push.n)?;
    Ok(y)
}

/// A new tensor of shape `dims` filled with `alpha · factor[index]`.
pub fn broadcast_factor(rec: &mut Recorder<'_>, dims: &[usize], factor: &Tensor, index: usize, alpha: f32) -> Result<Tensor> {
    let y = rec.tensor(dims, DType::F32)?;
    let push = factor_push("broadcast_factor", &y, factor, index, alpha)?;
    super::elementwise(rec, ids::SCALE_BY_FACTOR_BROADCAST, &[factor, &y], bytemuck::bytes_of(&push), push.n)?;
    Ok(y)
}

/// The f64 reference of one Adam step on one element: (param, m, v) after it.
pub fn reference_adam(adam: Adam, lr: f64, step: u64, param: f64, grad: f64, m: f64, v: f64, factor: f64) -> (f64, f64, f64) {
    let (b1, b2) = (f64::from(adam.beta1), f64::from(adam.beta2));
    let g = grad * factor;
    let m = b1 * m + (1.0 - b1) * g;
    let v = b2 * v + (1.0 - b2) * g * g;
    let m_hat = m / (1.0 - b1.powi(step as i32));
    let v_hat = v / (1.0 - b2.powi(step as i32));
    (param - lr * m_hat / (v_hat.sqrt() + f64::from(adam.eps)), m, v)
}

pub fn reference_clip(grads: &[Vec<f64>], max_norm: f64) -> (f64, f64) {
    let norm = grads.iter().flatten().map(|g| g * g).sum::<f64>().sqrt();
    (norm, (max_norm / (norm + 1e-6)).min(1.0))
}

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
    let data64: Vec<Vec<f64>> = data.iter().map(|d| crate::check::to_f64(d)).collect();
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
    let (a, f64s) = (f64::from(alpha), crate::check::to_f64(&f));
    let mut want: Vec<f64> = x0.iter().map(|&v| f64::from(v) * f64s[2]).collect();
    want.extend(x0.iter().map(|&v| a * f64s[1] * f64::from(v)));
    want.extend(std::iter::repeat_n(a * f64s[0], n));
    let mut got = x.download_f32()?;
    got.extend(into.download_f32()?);
    got.extend(broadcast.download_f32()?);
    Ok(cx.compare(&got, &want, None, Tolerance::TWO_ROUNDINGS))
}

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "adam", shapes: shapes::ELEMENTWISE, run: check_adam },
    Check { name: "clip_factor[clipping]", shapes: shapes::REDUCTION, run: |cx, d| check_clip(cx, d, true) },
    Check { name: "clip_factor[no clip]", shapes: &[&[1], &[7, 13], &[300_001]], run: |cx, d| check_clip(cx, d, false) },
    Check { name: "scale_by_factor_*", shapes: shapes::ELEMENTWISE, run: check_scale_by_factor },
];

/// The paper preset has 14.0 M parameters: one Adam step over that many, and the norm
/// of as many gradients.
pub(crate) static BENCHES: &[bench::OpBench] = &[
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
