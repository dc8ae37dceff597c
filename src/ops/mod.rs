//! One module per op: the launch of its kernels, its backward where it has one, its
//! f64 CPU reference, and (with the `dev` feature) its `checks` module: kernel-test's
//! rows, golden runner and benches, listed in its `checks::DEV` (crate::dev::registry).

pub mod binary;
pub mod concat;
pub mod conv2d;
pub mod copy;
pub mod dynamic_filter;
pub mod elu;
pub mod fill;
pub mod group_norm;
pub mod linear;
pub mod losses;
pub mod norm_elu;
pub mod normalize;
pub mod optim;
pub mod pixel_shuffle;
pub mod reduce;
pub mod relu;
pub mod scale;
pub mod softmax_views;
pub mod subsample;

use crate::error::{mismatch, Result};
use crate::kernels::KernelId;
use crate::tensor::Tensor;
use crate::vk::Recorder;

/// The workgroup width of a kernel dispatched over one axis (reflected from its
/// `local_size_x`, `WG_SIZE` in kernels/include/common.glsl for the element-wise ones).
pub(crate) fn workgroup_width(kernel: KernelId) -> u32 {
    kernel.info().workgroup_size[0]
}

/// The 2-D grid of workgroups that covers `groups` workgroups (the kernels linearise
/// it, see `linear_index` in common.glsl), staying within the device's per-axis limit.
pub fn grid(rec: &Recorder<'_>, groups: u64) -> Result<[u32; 3]> {
    let max_x = u64::from(rec.device_info().max_workgroup_count[0]);
    let max_y = u64::from(rec.device_info().max_workgroup_count[1]);
    let groups = groups.max(1);
    let y = groups.div_ceil(max_x);
    if y > max_y {
        return Err(mismatch("grid", "workgroups", format!("at most {}", max_x * max_y), groups));
    }
    let x = groups.div_ceil(y);
    Ok([x as u32, y as u32, 1])
}

/// Fails unless `t` is f32 with shape `dims` (`what` names it in the message).
pub(crate) fn expect_dims(op: &str, what: &str, t: &Tensor, dims: &[usize]) -> Result<()> {
    t.expect_dtype(op, crate::tensor::DType::F32)?;
    if t.dims() != dims {
        return Err(mismatch(op, &format!("shape of {what}"), format!("{dims:?}"), t.shape()));
    }
    Ok(())
}

/// Element count as the u32 the kernels take (shapes are limited to 2^32 elements).
pub(crate) fn count(t: &Tensor) -> u32 {
    t.numel() as u32
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct ChunkSumPush for SUM_CHUNKS {
        total: u32,
        per_item: u32,
        chunks: u32,
    }
}

/// `out[n, e] = Σ_c partial[n, c, e]` over `chunks` chunks in order (kernels/sum_chunks.comp),
/// for `out` of `N · per_item` elements: the deterministic second pass of chunked
/// gradient sums.
pub(crate) fn sum_chunks(rec: &mut Recorder<'_>, partial: &Tensor, out: &Tensor, per_item: usize, chunks: usize) -> Result<()> {
    let total = count(out);
    let push = ChunkSumPush { total, per_item: per_item as u32, chunks: chunks as u32 };
    elementwise(rec, crate::kernels::ids::SUM_CHUNKS, &[partial, out], bytemuck::bytes_of(&push), total)
}

/// Most loop iterations a launcher lets one invocation run, all its loops together:
/// llvmpipe (lavapipe) silently ends every loop of an invocation after 65535 iterations
/// in all (`LP_MAX_TGSI_LOOP_ITERATIONS`, kernels/include/common.glsl). A loop of n trips
/// costs n + 1; loops of a constant trip count are unrolled and cost nothing. Launchers
/// split longer loops into ranges or blocks, or refuse the shape (`loop_budget`).
pub const LOOP_ITERATIONS_MAX: usize = 60_000;

/// Refuses a shape whose loops would run `iterations` in one invocation of `op`'s
/// kernel, more than [`LOOP_ITERATIONS_MAX`]; `what` names the field and its value
/// (made only for the message: launches call this on every dispatch).
pub(crate) fn loop_budget(op: &str, what: impl FnOnce() -> String, iterations: usize) -> Result<()> {
    if iterations > LOOP_ITERATIONS_MAX {
        let what = what();
        return Err(crate::error::Error::InvalidArgument(format!(
            "{op}: {what} needs {iterations} loop iterations in one invocation; at most {LOOP_ITERATIONS_MAX} are supported \
             (llvmpipe silently ends an invocation's loops after 65535 in all)"
        )));
    }
    Ok(())
}

/// Records an element-wise kernel over `n` elements.
pub(crate) fn elementwise(rec: &mut Recorder<'_>, kernel: KernelId, bindings: &[&Tensor], push: &[u8], n: u32) -> Result<()> {
    let groups = grid(rec, u64::from(n).div_ceil(u64::from(workgroup_width(kernel))))?;
    rec.dispatch(kernel, bindings, push, groups)
}

/// Dispatches `kernel` over `planes` planes of `plane_len` elements (the (n, c) planes
/// of an NCHW tensor): workgroups `[ceil(plane_len / width), planes split over y and z]`,
/// read by `plane_index()` and `plane_element()` of common.glsl. Everything that is the
/// same across a plane (its channel, its group's statistics, γ, β) is then computed
/// once per workgroup, not divided out of a linear index per element: on lavapipe an
/// integer division per element costs more than the loads.
pub(crate) fn planewise(rec: &mut Recorder<'_>, kernel: KernelId, bindings: &[&Tensor], push: &[u8], planes: u64, plane_len: u32) -> Result<()> {
    let limits = rec.device_info().max_workgroup_count;
    let x = plane_len.div_ceil(workgroup_width(kernel)).max(1);
    let planes = planes.max(1);
    let z = planes.div_ceil(u64::from(limits[1]));
    if x > limits[0] || z > u64::from(limits[2]) {
        return Err(mismatch("planewise", "workgroups", format!("at most {limits:?}"), format!("{planes} planes of {plane_len}")));
    }
    let y = planes.div_ceil(z);
    rec.dispatch(kernel, bindings, push, [x, y as u32, z as u32])
}

crate::push_constants! {
    /// Push constants of the kernels that take only a length.
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    pub(crate) struct Count for
        RELU, RELU_BACKWARD, BINARY_ADD, BINARY_MUL, LOSS_BACKWARD_BERHU, LOSS_BACKWARD_MEAN, NORM_ELU_BACKWARD
    {
        pub n: u32,
    }
}

crate::push_constants! {
    /// Push constants of the kernels that take a length and one f32.
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    pub(crate) struct CountAndScalar for
        ELU_PLAIN, ELU_BACKWARD_PLAIN, ELU_ADD_REPEATED, ELU_BACKWARD_ADD_REPEATED, AXPY_SCALE,
        AXPY_ACCUMULATE
    {
        pub n: u32,
        pub alpha: f32,
    }
}
