//! kernel-test's checks of `ops::scale` (the `dev` feature only).

use super::*;
use crate::dev::harness::{shapes, Check, CheckCx, Comparison, OpDev, Tolerance};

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

static CHECKS: &[Check] = &[
    Check { name: "axpy_scale", shapes: shapes::ELEMENTWISE, run: check_scale },
    Check { name: "axpy_accumulate", shapes: shapes::ELEMENTWISE, run: check_axpy },
];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };
