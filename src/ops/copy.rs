//! Copy 32-bit elements between tensors, whole or a range (concat and split build on it).

use crate::check::{bench, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::Tensor;
use crate::vk::Recorder;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for COPY_QUADS, COPY_WORDS {
        n: u32,
        src_offset: u32,
        dst_offset: u32,
    }
}

/// `dst = src`: same element count and dtype (shapes may differ).
pub fn copy(rec: &mut Recorder<'_>, src: &Tensor, dst: &Tensor) -> Result<()> {
    if src.numel() != dst.numel() {
        return Err(mismatch("copy", "number of elements of dst", src.numel(), dst.numel()));
    }
    copy_range(rec, src, 0, dst, 0, src.numel())
}

/// `dst[dst_offset + i] = src[src_offset + i]` for `i < n`.
pub fn copy_range(rec: &mut Recorder<'_>, src: &Tensor, src_offset: usize, dst: &Tensor, dst_offset: usize, n: usize) -> Result<()> {
    if src.dtype() != dst.dtype() {
        return Err(mismatch("copy", "dtype of dst", src.dtype(), dst.dtype()));
    }
    if src_offset + n > src.numel() || dst_offset + n > dst.numel() {
        return Err(mismatch(
            "copy",
            "range",
            format!("within {} source and {} destination elements", src.numel(), dst.numel()),
            format!("{n} elements from {src_offset} to {dst_offset}"),
        ));
    }
    // Whole aligned quads move four words an invocation.
    let (kernel, unit) = if n % 4 == 0 && src_offset % 4 == 0 && dst_offset % 4 == 0 { (ids::COPY_QUADS, 4) } else { (ids::COPY_WORDS, 1) };
    let push = Push { n: (n / unit) as u32, src_offset: (src_offset / unit) as u32, dst_offset: (dst_offset / unit) as u32 };
    super::elementwise(rec, kernel, &[src, dst], bytemuck::bytes_of(&push), push.n)
}

/// The reference of `copy_range` on host data.
pub fn reference(src: &[f64], src_offset: usize, dst: &mut [f64], dst_offset: usize, n: usize) {
    dst[dst_offset..dst_offset + n].copy_from_slice(&src[src_offset..src_offset + n]);
}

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

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "copy", shapes: COPY_SHAPES, run: check },
];

/// The copy bandwidth that `mvrefine bench` rates the other memory-bound kernels
/// against: this kernel (one 32-bit word an invocation), and the driver's own
/// `vkCmdCopyBuffer` of the same bytes.
pub(crate) static BENCHES: &[bench::OpBench] = &[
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
