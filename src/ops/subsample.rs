//! Subsampling by a stride: `y[n, c, i, j] = x[n, c, s·i, s·j]`, from `[N, C, H, W]` to
//! `[N, C, ⌈H/s⌉, ⌈W/s⌉]`: what a stride-s 1×1 conv without padding reads (conv2d runs
//! one as a subsample and a stride-1 1×1 conv). The backward scatters dy back with
//! zeros between. Both are gathers, one invocation per output element: bit-exact.

use crate::check::{self, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Result};
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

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
        let dy64 = check::to_f64(&data);
        let want = reference_backward(&dy64, dims, stride);
        if n <= FINITE_DIFFERENCE_MAX {
            let point = check::to_f64(&cx.uniform(n));
            check::finite_difference("subsample_backward", &point, &want, |x| reference(x, dims, stride).iter().zip(&dy64).map(|(y, dy)| y * dy).sum())?;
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
        (y.download_f32()?, reference(&check::to_f64(&data), dims, stride))
    };
    Ok(cx.compare(&got, &want, None, Tolerance::EXACT))
}

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "subsample", shapes: SHAPES, run: |cx, d| check(cx, d, 2, false) },
    Check { name: "subsample[s=3]", shapes: SHAPES, run: |cx, d| check(cx, d, 3, false) },
    Check { name: "subsample_backward", shapes: SHAPES, run: |cx, d| check(cx, d, 2, true) },
    Check { name: "subsample_backward[s=3]", shapes: SHAPES, run: |cx, d| check(cx, d, 3, true) },
];
