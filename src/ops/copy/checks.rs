//! kernel-test's checks and benches of `ops::copy` (the `dev` feature only).

use super::*;
use crate::dev::harness::{bench, Check, CheckCx, Comparison, OpDev, Tolerance};

pub(crate) fn check(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let (src_data, dst_data) = (cx.uniform(n), cx.uniform(n));
    let src = cx.ctx.tensor_from_f32(dims, &src_data)?;
    let dst = cx.ctx.tensor_from_f32(dims, &dst_data)?;
    // A whole copy (in quads where n is a multiple of 4), then the middle third copied
    // over itself shifted (a range copy; in quads where its offset and length allow).
    let (offset, len) = (n / 3, n / 3);
    let mut rec = cx.ctx.recorder()?;
    copy(&mut rec, &src, &dst)?;
    if len > 0 {
        copy_range(&mut rec, &src, 0, &dst, offset, len)?;
    }
    rec.submit()?;
    let src64: Vec<f64> = src_data.iter().map(|&v| f64::from(v)).collect();
    let mut want = vec![0.0; n];
    reference(&src64, 0, &mut want, 0, n);
    reference(&src64, 0, &mut want, offset, len);
    Ok(cx.compare(&dst.download_f32()?, &want, None, Tolerance::EXACT))
}

/// The element-wise shapes, and 12 (offset and length 4: the range copy in quads too).
const COPY_SHAPES: &[&[usize]] = &[&[1], &[7, 13], &[12], &[256], &[257], &[1, 3, 7, 13], &[65535 * 256 + 1]];

static CHECKS: &[Check] = &[
    Check { name: "copy", shapes: COPY_SHAPES, run: check },
];

/// The copy bandwidth that `mvrefine bench` rates the other memory-bound kernels
/// against: this kernel (one 32-bit word an invocation), and the driver's own
/// `vkCmdCopyBuffer` of the same bytes.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "copy/4x16x96x288", prepare: |ctx| bench_case(ctx, false) },
    bench::OpBench { name: "copy_buffer/4x16x96x288", prepare: |ctx| bench_case(ctx, true) },
];

fn bench_case(ctx: &crate::vk::Context, driver_copy: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [4, 16, 96, 288];
    let n: usize = dims.iter().product();
    let src = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let dst = ctx.tensor(&dims, crate::tensor::DType::F32)?;
    let work = bench::Work::Bytes(2.0 * 4.0 * n as f64);
    let run: bench::RecordRun = Box::new(move |rec| {
        if driver_copy {
            rec.copy_buffer(src.buffer(), dst.buffer(), src.bytes());
            Ok(())
        } else {
            copy(rec, &src, &dst)
        }
    });
    Ok((work, run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[] };
