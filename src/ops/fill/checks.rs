//! kernel-test's checks of `ops::fill` (the `dev` feature only).

use super::*;
use crate::dev::harness::{shapes, Check, CheckCx, Comparison, OpDev, Tolerance};

pub(crate) fn check(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let value = cx.uniform(1)[0];
    let t = cx.ctx.tensor(dims, DType::F32)?;
    let mut rec = cx.ctx.recorder()?;
    fill(&mut rec, &t, value)?;
    rec.submit()?;
    let want = reference(t.numel(), f64::from(value));
    Ok(cx.compare(&t.download_f32()?, &want, None, Tolerance::EXACT))
}

static CHECKS: &[Check] = &[
    Check { name: "fill", shapes: shapes::ELEMENTWISE_LARGE, run: check },
];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };
