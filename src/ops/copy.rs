//! Copy 32-bit elements between tensors, whole or a range (concat and split build on it).

use crate::check::{shapes, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::Tensor;
use crate::vk::Recorder;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    src_offset: u32,
    dst_offset: u32,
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
    let push = Push { n: n as u32, src_offset: src_offset as u32, dst_offset: dst_offset as u32 };
    super::elementwise(rec, ids::COPY, &[src, dst], bytemuck::bytes_of(&push), n as u32)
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
    // A whole copy, then the middle third copied over itself shifted (a range copy).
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

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "copy", shapes: shapes::ELEMENTWISE_LARGE, run: check },
];
