//! kernel-test's checks of `ops::relu` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, shapes, Check, CheckCx, Comparison, OpDev, Tolerance};

pub(crate) fn check_forward(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let x_data = cx.uniform(n);
    let x = cx.ctx.tensor_from_f32(dims, &x_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &x)?;
    rec.submit()?;
    let want: Vec<f64> = x_data.iter().map(|&v| reference(v.into())).collect();
    Ok(cx.compare(&y.download_f32()?, &want, None, Tolerance::EXACT))
}

pub(crate) fn check_backward(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (x_data, dy_data) = (cx.uniform(n), cx.uniform(n));
    let (x64, dy64) = (harness::to_f64(&x_data), harness::to_f64(&dy_data));
    let want: Vec<f64> = x64.iter().zip(&dy64).map(|(&x, &dy)| reference_backward(x, dy)).collect();
    // Central differences away from the kink at 0 (skipped there).
    harness::finite_difference_elementwise("relu_backward", &x64, &dy64, &want, reference)?;

    let x = cx.ctx.tensor_from_f32(dims, &x_data)?;
    let dy = cx.ctx.tensor_from_f32(dims, &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let dx = backward(&mut rec, &x, &dy)?;
    rec.submit()?;
    Ok(cx.compare(&dx.download_f32()?, &want, None, Tolerance::EXACT))
}

static CHECKS: &[Check] = &[
    Check { name: "relu", shapes: shapes::ELEMENTWISE, run: check_forward },
    Check { name: "relu_backward", shapes: shapes::ELEMENTWISE, run: check_backward },
];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };
