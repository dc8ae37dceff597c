//! kernel-test's checks of `ops::subsample` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, Check, CheckCx, Comparison, OpDev, Tolerance};

/// Shapes of x: odd sides (a last row and column the stride does not reach evenly),
/// one pixel, and the paper preset's S1 shortcut input for 4 views.
const SHAPES: &[&[usize]] = &[&[1, 1, 1, 1], &[1, 3, 7, 13], &[2, 5, 6, 9], &[4, 16, 96, 288]];
/// Largest tensor whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;

fn check(cx: &mut CheckCx<'_>, dims: &[usize], stride: usize, backward_pass: bool) -> Result<Comparison> {
    let out = output_dims("subsample", dims, stride)?;
    let (n, m) = (dims.iter().product::<usize>(), out.iter().product::<usize>());
    let (got, want) = if backward_pass {
        let data = cx.uniform(m);
        let dy64 = harness::to_f64(&data);
        let want = reference_backward(&dy64, dims, stride);
        if n <= FINITE_DIFFERENCE_MAX {
            let point = harness::to_f64(&cx.uniform(n));
            harness::finite_difference("subsample_backward", &point, &want, |x| reference(x, dims, stride).iter().zip(&dy64).map(|(y, dy)| y * dy).sum())?;
        }
        let dy = cx.ctx.tensor_from_f32(&out, &data)?;
        let mut rec = cx.ctx.recorder()?;
        let dx = rec.tensor(dims, DType::F32)?;
        backward_into(&mut rec, &dy, stride, &dx)?;
        rec.submit()?;
        (dx.download_f32()?, want)
    } else {
        let data = cx.uniform(n);
        let x = cx.ctx.tensor_from_f32(dims, &data)?;
        let mut rec = cx.ctx.recorder()?;
        let y = forward(&mut rec, &x, stride)?;
        rec.submit()?;
        (y.download_f32()?, reference(&harness::to_f64(&data), dims, stride))
    };
    Ok(cx.compare(&got, &want, None, Tolerance::EXACT))
}

static CHECKS: &[Check] = &[
    Check { name: "subsample", shapes: SHAPES, run: |cx, d| check(cx, d, 2, false) },
    Check { name: "subsample[s=3]", shapes: SHAPES, run: |cx, d| check(cx, d, 3, false) },
    Check { name: "subsample_backward", shapes: SHAPES, run: |cx, d| check(cx, d, 2, true) },
    Check { name: "subsample_backward[s=3]", shapes: SHAPES, run: |cx, d| check(cx, d, 3, true) },
];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };
