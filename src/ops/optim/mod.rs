//! Optimiser kernels: the Adam update (bias-corrected), the global gradient norm and
//! clipping factor, and scaling by a factor that lives on the device. A training step
//! records them after the backward pass; only the loss and the norm come back.

use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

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
