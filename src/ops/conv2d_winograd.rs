//! Winograd F(2×2, 3×3): a stride-1 3×3 conv (and the grad input of one, itself such a
//! conv of dy with the flipped weight) as 16 matrix products over the channels, one per
//! position of a 4×4 input tile, which take 16 multiply-adds per 2×2 outputs and input
//! channel where the direct conv takes 36 (Lavin & Gray, "Fast Algorithms for
//! Convolutional Neural Networks", 2016). Three transform kernels
//! (conv2d_winograd_{weight,input,output}.comp, layouts in
//! kernels/include/conv2d_winograd.glsl) around the products, which are one grouped 1×1
//! conv (conv2d_1x1.comp, 16 groups per conv group).
//!
//! The products are sums of transformed terms, so the results differ from the direct
//! kernels' in the last bits; kernel-test checks them against the same f64 reference
//! and tolerance (`conv2d[winograd]`, `conv2d_grad_input[winograd]`, and the preset rows
//! where the shape takes it). Images go through in chunks whose transformed tiles fit
//! one storage-buffer binding and a few MB of scratch.

use super::conv2d::{forward_into_variant, Conv2dParams, Conv2dShape, ForwardVariant};
use crate::error::{Error, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::{DeviceInfo, Recorder};

/// Positions of a 4×4 input tile: the matrix products.
const POSITIONS: usize = 16;

/// Push constants of the three transform kernels (`Push` in
/// kernels/include/conv2d_winograd.glsl).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n0: u32,
    images: u32,
    c_in: u32,
    h: u32,
    w: u32,
    padding: u32,
    c_out: u32,
    ho: u32,
    wo: u32,
    tiles_w: u32,
    tiles: u32,
    tiles_padded: u32,
    cin_g: u32,
    cout_g: u32,
}

/// 2×2 output tiles of an image of `s`'s output: across, in all, and rounded up to a
/// whole number of quads (the 1×1 kernel reads four at a time).
fn tiles(s: &Conv2dShape) -> (usize, usize, usize) {
    let across = s.wo.div_ceil(2);
    let all = s.ho.div_ceil(2) * across;
    (across, all, all.div_ceil(4) * 4)
}

/// Bytes of one image's transformed tiles: of the input (V) or the products (M),
/// whichever has more channels.
fn image_bytes(s: &Conv2dShape) -> u64 {
    (POSITIONS * s.c_in.max(s.c_out) * tiles(s).2 * 4) as u64
}

/// The 1×1 conv of the products for `images` images of `s`.
fn product_shape(s: &Conv2dShape, images: usize) -> Result<Conv2dShape> {
    let tiles_padded = tiles(s).2;
    let params = Conv2dParams { stride: 1, padding: 0, dilation: 1, groups: POSITIONS * s.params.groups };
    Conv2dShape::new("conv2d winograd", &[images, POSITIONS * s.c_in, 1, tiles_padded], &[POSITIONS * s.c_out, s.cin_g(), 1, 1], params)
}

/// Whether conv `s` (a forward, or the transposed conv of a grad input) can run as
/// Winograd on this device: 3×3, stride 1, no dilation, padding ≤ 2 (so every tile
/// reads some of the image), products that the 1×1 kernel takes (channels a group in
/// fours), one image's transformed tiles and the output each within one storage-buffer
/// binding, and the input and weight within one texel-buffer binding.
pub(super) fn fits(info: &DeviceInfo, s: &Conv2dShape) -> bool {
    let p = &s.params;
    let conv = s.kh == 3 && s.kw == 3 && p.stride == 1 && p.dilation == 1 && p.padding <= 2;
    let elements = |dims: [usize; 4]| dims.iter().product::<usize>() as u64;
    conv && image_bytes(s) <= info.max_storage_buffer_range
        && 4 * elements(s.y_dims()) <= info.max_storage_buffer_range
        && elements(s.x_dims()).max(elements(s.weight_dims())) <= info.max_texel_buffer_elements
        && product_shape(s, 1).is_ok_and(|m| super::conv2d::pointwise_fits(info, &m))
}

/// Most bytes of transformed tiles (input or products) a chunk of images takes, unless
/// one image has more: bounds the scratch memory, and the kernel-test row
/// `conv2d[winograd chunks]` runs convs of several chunks at a small size.
const CHUNK_BYTES: u64 = 8 << 20;

/// Images a chunk takes: the most that divide N and whose tiles fit [`CHUNK_BYTES`] and
/// one binding (the scratch tensors are reused by every chunk).
fn images_per_chunk(info: &DeviceInfo, s: &Conv2dShape) -> usize {
    let most = (info.max_storage_buffer_range.min(CHUNK_BYTES) / image_bytes(s)).max(1) as usize;
    (1..=s.n.min(most)).rev().find(|&k| s.n.is_multiple_of(k)).unwrap_or(1)
}

/// `y = conv2d(x, weight) + bias` of shape `s` as Winograd.
pub(super) fn forward(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, s: &Conv2dShape, y: &Tensor) -> Result<()> {
    record(rec, [x, weight, y], bias, s, s, false)
}

/// The grad input `dx` of conv `forward` from `dy` as Winograd: its transposed conv `t`,
/// which reads the weight flipped with its channels swapped.
pub(super) fn grad_input(rec: &mut Recorder<'_>, dy: &Tensor, weight: &Tensor, forward: &Conv2dShape, t: &Conv2dShape, dx: &Tensor) -> Result<()> {
    record(rec, [dy, weight, dx], None, forward, t, true)
}

/// Records conv `s` of `x` into `y`; `weight` is the forward conv's (shape `forward`),
/// read transposed and flipped with `transposed`.
fn record(rec: &mut Recorder<'_>, [x, weight, y]: [&Tensor; 3], bias: Option<&Tensor>, forward: &Conv2dShape, s: &Conv2dShape, transposed: bool) -> Result<()> {
    if !fits(rec.device_info(), s) {
        return Err(Error::Invalid(format!("conv2d winograd: the shape {:?} → {:?} does not fit the Winograd kernels", s.x_dims(), s.y_dims())));
    }
    let u32_of = |v: usize| v as u32;
    let (tiles_w, tiles, tiles_padded) = tiles(s);
    let images = images_per_chunk(rec.device_info(), s);
    let push = |n0: usize, shape: &Conv2dShape| Push {
        n0: u32_of(n0),
        images: u32_of(images),
        c_in: u32_of(shape.c_in),
        h: u32_of(shape.h),
        w: u32_of(shape.w),
        padding: u32_of(shape.params.padding),
        c_out: u32_of(shape.c_out),
        ho: u32_of(shape.ho),
        wo: u32_of(shape.wo),
        tiles_w: u32_of(tiles_w),
        tiles: u32_of(tiles),
        tiles_padded: u32_of(tiles_padded),
        cin_g: u32_of(shape.cin_g()),
        cout_g: u32_of(shape.cout_g()),
    };
    let m_shape = product_shape(s, images)?;
    let u = rec.tensor(&m_shape.weight_dims(), DType::F32)?;
    let (kernel, weights) = if transposed { (ids::CONV2D_WINOGRAD_WEIGHT_T, forward) } else { (ids::CONV2D_WINOGRAD_WEIGHT_FORWARD, s) };
    dispatch(rec, kernel, &[weight, &u], &push(0, weights), weights.c_out * weights.cin_g() / 4)?;

    let v = rec.tensor(&m_shape.x_dims(), DType::F32)?;
    let m = rec.tensor(&m_shape.y_dims(), DType::F32)?;
    let output = if bias.is_some() { ids::CONV2D_WINOGRAD_OUTPUT_BIAS } else { ids::CONV2D_WINOGRAD_OUTPUT_NOBIAS };
    for n0 in (0..s.n).step_by(images) {
        let push = push(n0, s);
        dispatch(rec, ids::CONV2D_WINOGRAD_INPUT, &[x, &v], &push, images * s.c_in * tiles_padded / 4)?;
        forward_into_variant(rec, &v, &u, None, m_shape.params, &m, Some(ForwardVariant::Pointwise))?;
        let mut bindings = vec![&m, y];
        bindings.extend(bias);
        dispatch(rec, output, &bindings, &push, images * s.c_out * tiles_padded / 4)?;
    }
    Ok(())
}

fn dispatch(rec: &mut Recorder<'_>, kernel: crate::kernels::KernelId, bindings: &[&Tensor], push: &Push, invocations: usize) -> Result<()> {
    let groups = super::grid(rec, invocations.div_ceil(super::ELEMENTWISE_WORKGROUP as usize) as u64)?;
    rec.dispatch(kernel, bindings, bytemuck::bytes_of(push), groups)
}
