//! Copy 32-bit elements between tensors, whole or a range (concat and split build on it).

use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::Tensor;
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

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
