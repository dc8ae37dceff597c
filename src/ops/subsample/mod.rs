//! Subsampling by a stride: `y[n, c, i, j] = x[n, c, s·i, s·j]`, from `[N, C, H, W]` to
//! `[N, C, ⌈H/s⌉, ⌈W/s⌉]`: what a stride-s 1×1 conv without padding reads (conv2d runs
//! one as a subsample and a stride-1 1×1 conv). The backward scatters dy back with
//! zeros between. Both are gathers, one invocation per output element: bit-exact.

use crate::error::{mismatch, Result};
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for SUBSAMPLE_FORWARD, SUBSAMPLE_BACKWARD {
        total: u32,
        stride: u32,
        h: u32,
        w: u32,
        ho: u32,
        wo: u32,
    }
}

/// The subsampled shape of `dims` (`[N, C, H, W]`) by `stride`.
pub fn output_dims(op: &str, dims: &[usize], stride: usize) -> Result<[usize; 4]> {
    let &[n, c, h, w] = dims else {
        return Err(mismatch(op, "shape of x", "[N, C, H, W]", format!("{dims:?}")));
    };
    if stride == 0 {
        return Err(mismatch(op, "stride", "at least 1", stride));
    }
    Ok([n, c, h.div_ceil(stride), w.div_ceil(stride)])
}

/// Records `kernel` (op `op`) from `src` into `dst` after checking that `sub` is
/// `full` subsampled by `stride` (both f32).
fn record(rec: &mut Recorder<'_>, (op, kernel): (&str, KernelId), [full, sub]: [&Tensor; 2], stride: usize, [src, dst]: [&Tensor; 2]) -> Result<()> {
    full.expect_dtype(op, DType::F32)?;
    sub.expect_dtype(op, DType::F32)?;
    let out = output_dims(op, full.dims(), stride)?;
    if sub.dims() != out {
        return Err(mismatch(op, "subsampled shape", format!("{out:?} for {}", full.shape()), sub.shape()));
    }
    let u = |v: usize| v as u32;
    let total = dst.numel() as u32;
    let push = Push { total, stride: u(stride), h: u(full.dims()[2]), w: u(full.dims()[3]), ho: u(out[2]), wo: u(out[3]) };
    super::elementwise(rec, kernel, &[src, dst], bytemuck::bytes_of(&push), total)
}

/// `y = x[:, :, ::stride, ::stride]` into `y`.
pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, stride: usize, y: &Tensor) -> Result<()> {
    record(rec, ("subsample", ids::SUBSAMPLE_FORWARD), [x, y], stride, [x, y])
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, stride: usize) -> Result<Tensor> {
    let y = rec.tensor(&output_dims("subsample", x.dims(), stride)?, DType::F32)?;
    forward_into(rec, x, stride, &y)?;
    Ok(y)
}

/// `dx` (the forward's input shape) from `dy` (the subsampled shape): dy where the
/// forward read, zero elsewhere.
pub fn backward_into(rec: &mut Recorder<'_>, dy: &Tensor, stride: usize, dx: &Tensor) -> Result<()> {
    record(rec, ("subsample_backward", ids::SUBSAMPLE_BACKWARD), [dx, dy], stride, [dy, dx])
}

/// The reference forward, `x` of shape `dims`.
pub fn reference(x: &[f64], dims: &[usize], stride: usize) -> Vec<f64> {
    let (h, w) = (dims[2], dims[3]);
    let (ho, wo) = (h.div_ceil(stride), w.div_ceil(stride));
    let planes = dims[0] * dims[1];
    (0..planes * ho * wo).map(|o| x[((o / (ho * wo)) * h + (o / wo) % ho * stride) * w + o % wo * stride]).collect()
}

/// The reference backward: `dx` (shape `dims`, the forward's input) from `dy`.
pub fn reference_backward(dy: &[f64], dims: &[usize], stride: usize) -> Vec<f64> {
    // The forward picks elements: scatter dy back through the same picks.
    let n = dims.iter().product::<usize>();
    let index: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let mut dx = vec![0.0; n];
    for (o, &src) in reference(&index, dims, stride).iter().enumerate() {
        dx[src as usize] = dy[o];
    }
    dx
}
