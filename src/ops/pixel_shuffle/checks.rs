//! kernel-test's checks, golden runner and benches of `ops::pixel_shuffle` (the `dev` feature only).

use super::*;
use crate::error::Error;
use crate::dev::harness::{self, bench, golden, Check, CheckCx, Comparison, OpDev, Tolerance};

/// Shapes of x, `[N, C·r², H, W]`: one channel group, odd sides, and the paper preset's
/// up-projections for 4 views: E (1024 = 4·256 channels at 6×18) and U1 → U0
/// (128 = 4·32 channels at 48×144).
const SHAPES: &[&[usize]] = &[&[1, 4, 1, 1], &[1, 4, 7, 13], &[2, 12, 5, 3], &[4, 1024, 6, 18], &[4, 128, 48, 144]];
/// Largest tensor whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;
const SHAPES_R3: &[&[usize]] = &[&[1, 9, 1, 1], &[2, 18, 7, 13]];

fn check(cx: &mut CheckCx<'_>, dims: &[usize], r: usize, backward_pass: bool) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let data = cx.uniform(n);
    let x64: Vec<f64> = data.iter().map(|&v| f64::from(v)).collect();
    let out = output_dims("pixel_shuffle", dims, r)?;
    let (got, want) = if backward_pass {
        // `data` is dy here. The reference backward against central differences of
        // the loss Σ dy·y(x), and the device's dx shuffled forward must give dy back.
        let want = reference_backward(&x64, dims, r);
        if n <= FINITE_DIFFERENCE_MAX {
            let point = harness::to_f64(&cx.uniform(n));
            harness::finite_difference("pixel_shuffle_backward", &point, &want, |x| {
                reference(x, dims, r).iter().zip(&x64).map(|(y, dy)| y * dy).sum()
            })?;
        }
        let dy = cx.ctx.tensor_from_f32(&out, &data)?;
        let mut rec = cx.ctx.recorder()?;
        let dx = backward(&mut rec, &dy, r)?;
        let back = forward(&mut rec, &dx, r)?;
        rec.submit()?;
        if back.download_f32()? != data {
            return Err(Error::Internal("pixel_shuffle_backward: shuffling dx does not give dy back".into()));
        }
        (dx.download_f32()?, want)
    } else {
        let x = cx.ctx.tensor_from_f32(dims, &data)?;
        let mut rec = cx.ctx.recorder()?;
        let y = forward(&mut rec, &x, r)?;
        rec.submit()?;
        (y.download_f32()?, reference(&x64, dims, r))
    };
    Ok(cx.compare(&got, &want, None, Tolerance::EXACT))
}

static CHECKS: &[Check] = &[
    Check { name: "pixel_shuffle", shapes: SHAPES, run: |cx, d| check(cx, d, 2, false) },
    Check { name: "pixel_shuffle[r=3]", shapes: SHAPES_R3, run: |cx, d| check(cx, d, 3, false) },
    Check { name: "pixel_shuffle_backward", shapes: SHAPES, run: |cx, d| check(cx, d, 2, true) },
    Check { name: "pixel_shuffle_backward[r=3]", shapes: SHAPES_R3, run: |cx, d| check(cx, d, 3, true) },
];

/// Golden op `pixel_shuffle` (factor; x → y; dy → dx).
fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let r = case.param_usize("factor", None)?;
    let (dims, data) = case.input_f32("x")?;
    let out = output_dims("pixel_shuffle", dims, r)?;
    let x = ctx.tensor_from_f32(dims, data)?;
    let dy = case.upstream_tensor(ctx, "dy", &out)?;
    let mut rec = ctx.recorder()?;
    let y = forward(&mut rec, &x, r)?;
    let dx = dy.map(|dy| backward(&mut rec, &dy, r)).transpose()?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(&out, y.download_f32()?));
    if let Some(dx) = dx {
        result.grads.insert("dx".into(), golden::Array::f32(dims, dx.download_f32()?));
    }
    Ok(result)
}

/// The paper preset's up-projections of E and U1 for 4 views; GB/s counts x and y.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "pixel_shuffle/4x1024x6x18", prepare: |ctx| bench_case(ctx, &[4, 1024, 6, 18], false) },
    bench::OpBench { name: "pixel_shuffle/4x128x48x144", prepare: |ctx| bench_case(ctx, &[4, 128, 48, 144], false) },
    bench::OpBench { name: "pixel_shuffle_backward/4x128x48x144", prepare: |ctx| bench_case(ctx, &[4, 128, 48, 144], true) },
];

fn bench_case(ctx: &crate::vk::Context, dims: &[usize], backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let n: usize = dims.iter().product();
    let out = output_dims("pixel_shuffle", dims, 2)?;
    let x = ctx.tensor_from_f32(dims, &bench::inputs(n))?;
    let y = ctx.tensor_from_f32(&out, &bench::inputs(n))?;
    let run: bench::RecordRun =
        Box::new(move |rec| if backward_pass { backward_into(rec, &y, 2, &x) } else { forward_into(rec, &x, 2, &y) });
    Ok((bench::Work::Bytes(2.0 * 4.0 * n as f64), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("pixel_shuffle", golden)] };
