//! Scaling and axpy: `y = α·x` and `y += α·x` (gradient accumulation, optimiser steps).

use crate::check::{shapes, Check, CheckCx, Comparison, Tolerance};
use crate::autograd::{Backward, Tape, Var};
use crate::error::Result;
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::CountAndScalar;

/// `y = alpha · x`.
pub fn scale_into(rec: &mut Recorder<'_>, x: &Tensor, alpha: f32, y: &Tensor) -> Result<()> {
    x.expect_dtype("scale", DType::F32)?;
    x.expect_same("scale", y)?;
    let n = super::count(x);
    super::elementwise(rec, ids::AXPY_SCALE, &[x, y], bytemuck::bytes_of(&CountAndScalar { n, alpha }), n)
}

/// `y += alpha · x`.
pub fn axpy(rec: &mut Recorder<'_>, alpha: f32, x: &Tensor, y: &Tensor) -> Result<()> {
    x.expect_dtype("axpy", DType::F32)?;
    x.expect_same("axpy", y)?;
    let n = super::count(x);
    super::elementwise(rec, ids::AXPY_ACCUMULATE, &[x, y], bytemuck::bytes_of(&CountAndScalar { n, alpha }), n)
}

/// `alpha · x` into a new tensor.
pub fn scale(rec: &mut Recorder<'_>, x: &Tensor, alpha: f32) -> Result<Tensor> {
    let y = rec.tensor(x.dims(), DType::F32)?;
    scale_into(rec, x, alpha, &y)?;
    Ok(y)
}

struct ScaleBackward {
    alpha: f32,
}

impl Backward for ScaleBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(scale(rec, dy, self.alpha)?)])
    }
}

/// `alpha · x` on the tape.
pub fn scale_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, alpha: f32) -> Result<Var> {
    let y = scale(rec, x.value(), alpha)?;
    Ok(tape.record(&[x], y, || ScaleBackward { alpha }))
}

pub(crate) fn check_scale(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (x_data, alpha) = (cx.uniform(n), cx.uniform(1)[0]);
    let x = cx.ctx.tensor_from_f32(dims, &x_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = rec.tensor(dims, DType::F32)?;
    scale_into(&mut rec, &x, alpha, &y)?;
    rec.submit()?;
    let want: Vec<f64> = x_data.iter().map(|&v| f64::from(alpha) * f64::from(v)).collect();
    Ok(cx.compare(&y.download_f32()?, &want, None, Tolerance::ONE_ROUNDING))
}

pub(crate) fn check_axpy(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (x_data, y_data, alpha) = (cx.uniform(n), cx.uniform(n), cx.uniform(1)[0]);
    let x = cx.ctx.tensor_from_f32(dims, &x_data)?;
    let y = cx.ctx.tensor_from_f32(dims, &y_data)?;
    let mut rec = cx.ctx.recorder()?;
    axpy(&mut rec, alpha, &x, &y)?;
    rec.submit()?;
    let a = f64::from(alpha);
    let want: Vec<f64> = x_data.iter().zip(&y_data).map(|(&x, &y)| a * f64::from(x) + f64::from(y)).collect();
    // Vulkan may evaluate fma as a rounded multiply then a rounded add, so the error
    // is bounded by the magnitudes of the terms, not of the result.
    let terms: Vec<f64> = x_data.iter().zip(&y_data).map(|(&x, &y)| (a * f64::from(x)).abs() + f64::from(y).abs()).collect();
    Ok(cx.compare(&y.download_f32()?, &want, Some(&terms), Tolerance::TWO_ROUNDINGS))
}

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "axpy_scale", shapes: shapes::ELEMENTWISE, run: check_scale },
    Check { name: "axpy_accumulate", shapes: shapes::ELEMENTWISE, run: check_axpy },
];
