//! Pixel shuffle by a factor r, in PyTorch's channel order:
//! `y[n, c, h·r + i, w·r + j] = x[n, c·r² + i·r + j, h, w]`, from `[N, C·r², H, W]` to
//! `[N, C, H·r, W·r]`. The backward is the inverse permutation (a pixel unshuffle of
//! `dy`). Both are gathers, one invocation per output element: bit-exact.

use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for PIXEL_SHUFFLE, PIXEL_SHUFFLE_BACKWARD {
        total: u32,
        out_height: u32,
        out_width: u32,
        in_height: u32,
        in_width: u32,
    }
}

/// Records `kernel` (the forward or backward gather, factor `r` as its specialization
/// constant) over `total` elements, between the shuffled (`[.., H·r, W·r]`) and the
/// unshuffled (`[.., H, W]`) sides.
fn gather(rec: &mut Recorder<'_>, kernel: crate::kernels::KernelId, r: usize, shuffled: &[usize], bindings: [&Tensor; 2]) -> Result<()> {
    let total = bindings[1].numel() as u32;
    let (h, w) = (shuffled[2], shuffled[3]);
    let push = Push { total, out_height: h as u32, out_width: w as u32, in_height: (h / r) as u32, in_width: (w / r) as u32 };
    let groups = super::grid(rec, u64::from(total).div_ceil(u64::from(super::workgroup_width(kernel))))?;
    rec.dispatch_specialized(kernel, &kernel.specialize(&[("R", r as u32)])?, &bindings, bytemuck::bytes_of(&push), groups)
}

/// The output shape of a pixel shuffle of `dims` (`[N, C·r², H, W]`) by `r`.
pub fn output_dims(op: &str, dims: &[usize], r: usize) -> Result<[usize; 4]> {
    let &[n, c, h, w] = dims else {
        return Err(mismatch(op, "shape of x", "[N, C·r², H, W]", format!("{dims:?}")));
    };
    if r == 0 {
        return Err(mismatch(op, "factor", "at least 1", r));
    }
    let (Some(r2), Some(ho), Some(wo)) = (r.checked_mul(r), h.checked_mul(r), w.checked_mul(r)) else {
        return Err(mismatch(op, "factor", "a factor whose output fits in memory", r));
    };
    if c % r2 != 0 {
        return Err(mismatch(op, &format!("channels of x (shape {dims:?})"), format!("a multiple of factor² = {r2}"), c));
    }
    Ok([n, c / r2, ho, wo])
}

/// `y = pixel_shuffle(x, r)`.
pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, r: usize, y: &Tensor) -> Result<()> {
    let op = "pixel_shuffle";
    x.expect_dtype(op, DType::F32)?;
    y.expect_dtype(op, DType::F32)?;
    let out = output_dims(op, x.dims(), r)?;
    if y.dims() != out {
        return Err(mismatch(op, "shape of y", format!("{out:?}"), y.shape()));
    }
    gather(rec, ids::PIXEL_SHUFFLE, r, &out, [x, y])
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, r: usize) -> Result<Tensor> {
    let y = rec.tensor(&output_dims("pixel_shuffle", x.dims(), r)?, DType::F32)?;
    forward_into(rec, x, r, &y)?;
    Ok(y)
}

/// `dx` (shape of the forward's input, `[N, C·r², H, W]`) from `dy` (`[N, C, H·r, W·r]`).
pub fn backward_into(rec: &mut Recorder<'_>, dy: &Tensor, r: usize, dx: &Tensor) -> Result<()> {
    let op = "pixel_shuffle_backward";
    dy.expect_dtype(op, DType::F32)?;
    dx.expect_dtype(op, DType::F32)?;
    let out = output_dims(op, dx.dims(), r)?;
    if dy.dims() != out {
        return Err(mismatch(op, "shape of dy", format!("{out:?} (the forward's output for dx {})", dx.shape()), dy.shape()));
    }
    gather(rec, ids::PIXEL_SHUFFLE_BACKWARD, r, &out, [dy, dx])
}

/// The allocating form of [`backward_into`]; `dy` is `[N, C, H·r, W·r]`.
pub fn backward(rec: &mut Recorder<'_>, dy: &Tensor, r: usize) -> Result<Tensor> {
    let &[n, c, h, w] = dy.dims() else {
        return Err(mismatch("pixel_shuffle_backward", "shape of dy", "[N, C, H·r, W·r]", dy.shape()));
    };
    if r == 0 || h % r != 0 || w % r != 0 {
        return Err(mismatch("pixel_shuffle_backward", "shape of dy", format!("the output of a pixel shuffle by {r}: [N, C, H·{r}, W·{r}]"), dy.shape()));
    }
    let dx = rec.tensor(&[n, c * r * r, h / r, w / r], DType::F32)?;
    backward_into(rec, dy, r, &dx)?;
    Ok(dx)
}

/// The reference: `y` for `x` of shape `dims` (`[N, C·r², H, W]`).
struct PixelShuffleBackward {
    r: usize,
}

impl Backward for PixelShuffleBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(backward(rec, dy, self.r)?)])
    }
}

/// Pixel shuffle by `r` on the tape.
pub fn pixel_shuffle_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, r: usize) -> Result<Var> {
    let y = forward(rec, x.value(), r)?;
    Ok(tape.record(&[x], y, || PixelShuffleBackward { r }))
}

pub fn reference(x: &[f64], dims: &[usize], r: usize) -> Vec<f64> {
    let (c, h, w) = (dims[1] / (r * r), dims[2], dims[3]);
    let mut y = vec![0.0; x.len()];
    for (o, out) in y.iter_mut().enumerate() {
        let (ow, oh, ch, b) = (o % (w * r), (o / (w * r)) % (h * r), (o / (w * r * h * r)) % c, o / (w * r * h * r * c));
        let k = ch * r * r + (oh % r) * r + ow % r;
        *out = x[((b * c * r * r + k) * h + oh / r) * w + ow / r];
    }
    y
}

/// The reference backward: `dx` (shape `dims`, the forward's input) from `dy`.
pub fn reference_backward(dy: &[f64], dims: &[usize], r: usize) -> Vec<f64> {
    // The forward is a permutation: scatter dy back through it.
    let index: Vec<f64> = (0..dy.len()).map(|i| i as f64).collect();
    let mut dx = vec![0.0; dy.len()];
    for (o, &src) in reference(&index, dims, r).iter().enumerate() {
        dx[src as usize] = dy[o];
    }
    dx
}
