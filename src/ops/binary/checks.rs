//! kernel-test's checks of `ops::binary` (the `dev` feature only).

use super::*;
use crate::dev::harness::{shapes, Check, CheckCx, Comparison, OpDev, Tolerance};

fn check(cx: &mut CheckCx<'_>, dims: &[usize], op: BinaryOp) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (a_data, b_data) = (cx.uniform(n), cx.uniform(n));
    let a = cx.ctx.tensor_from_f32(dims, &a_data)?;
    let b = cx.ctx.tensor_from_f32(dims, &b_data)?;
    let mut rec = cx.ctx.recorder()?;
    let out = match op {
        BinaryOp::Add => add(&mut rec, &a, &b)?,
        BinaryOp::Mul => mul(&mut rec, &a, &b)?,
    };
    rec.submit()?;
    let want: Vec<f64> = a_data.iter().zip(&b_data).map(|(&x, &y)| op.reference(x.into(), y.into())).collect();
    // Both are correctly rounded in Vulkan: one rounding of the exact result.
    Ok(cx.compare(&out.download_f32()?, &want, None, Tolerance::ONE_ROUNDING))
}

pub(crate) fn check_add(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    check(cx, dims, BinaryOp::Add)
}

pub(crate) fn check_mul(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    check(cx, dims, BinaryOp::Mul)
}

static CHECKS: &[Check] = &[
    Check { name: "binary_add", shapes: shapes::ELEMENTWISE, run: check_add },
    Check { name: "binary_mul", shapes: shapes::ELEMENTWISE, run: check_mul },
];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };
