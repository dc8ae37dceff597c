//! kernel-test's checks of `geometry::pyramid` (the `dev` feature only).

use super::*;
use crate::dev::harness::{Check, CheckCx, Comparison, OpDev, Tolerance};

/// Levels 0..4 of [N, C, H, W], compared element for element.
fn check(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let data = cx.uniform(dims.iter().product());
    let x = cx.ctx.tensor_from_f32(dims, &data)?;
    let mut rec = cx.ctx.recorder()?;
    let levels = pyramid(&mut rec, &x, 4)?;
    rec.submit()?;
    let x64 = crate::dev::harness::to_f64(&data);
    let (mut got, mut want) = (Vec::new(), Vec::new());
    for (s, level) in levels.iter().enumerate() {
        got.extend(level.download_f32()?);
        want.extend(reference(&x64, dims[0] * dims[1], dims[2], dims[3], s as u32));
    }
    Ok(cx.compare(&got, &want, None, Tolerance::EXACT))
}

static CHECKS: &[Check] = &[Check { name: "subsample", shapes: &[&[1, 1, 7, 13], &[2, 3, 17, 31], &[16, 1, 96, 288]], run: check }];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };
