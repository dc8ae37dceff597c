//! Winograd F(m×m, 3×3), m = 2 or 4: a stride-1 3×3 conv (and the grad input of one,
//! itself such a conv of dy with the flipped weight) as (m + 2)² matrix products over
//! the channels, one per position of an (m + 2)² input tile, which take (m + 2)²
//! multiply-adds per m×m outputs and channel pair where the direct conv takes 9·m²
//! (Lavin & Gray, "Fast Algorithms for Convolutional Neural Networks", 2016). Three
//! transform kernels (conv2d_winograd_{weight,input,output}.comp, layouts in
//! kernels/include/conv2d_winograd.glsl) around the products, which are one grouped 1×1
//! conv (conv2d_1x1.comp, (m + 2)² groups per conv group). The grad weight runs the
//! products' grad weight (a 1×1 conv's, conv2d_grad_weight_sg.comp) between the input
//! transform and the adjoints of the other two (conv2d_winograd_{output,weight}_grad.comp).
//!
//! The products are sums of transformed terms, so the results differ from the direct
//! kernels' in the last bits; kernel-test checks them against the same f64 reference
//! and tolerance (`conv2d[winograd f2]`, `conv2d[winograd f4]`, their grad-input and
//! grad-weight rows, and the preset rows where the shape takes it). Images go through
//! in chunks whose transformed tiles fit one storage-buffer binding and a few MB of
//! scratch.

use super::{forward_into_variant, grad_weight_into, Conv2dParams, Conv2dShape, ForwardVariant};
use crate::ops::scale::axpy;
use crate::error::{Error, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::{DeviceInfo, Recorder};

/// The output tiles the kernels take (`TILE` in kernels/include/conv2d_winograd.glsl):
/// F(2×2, 3×3) and F(4×4, 3×3).
pub(super) const TILES: [usize; 2] = [2, 4];

/// Positions of a (tile + 2)² input tile: the matrix products.
fn positions(tile: usize) -> usize {
    (tile + 2) * (tile + 2)
}

/// The tile for conv `s`: the one whose products do the least work, counted in the 1×1
/// kernel's blocks of 32 tiles an image ([`super::POINTWISE_PX`]). F(4×4) does 36 multiply-adds per 16 outputs
/// and channel pair where F(2×2) does 64, but a small image leaves most of a block
/// empty: measured on lavapipe side by side (`mvrefine bench convs --pass
/// forward,grad-input`, alternating, corrected by the unchanged convs), F(4×4) against
/// F(2×2) 1.1–1.8× at 24×72 and 48×144, 1.0–1.6× at 12×36 (one 0.7×), 0.4× at 6×18.
pub(super) fn best_tile(s: &Conv2dShape) -> usize {
    let work = |tile: usize| positions(tile) * tiles(s, tile).1.div_ceil(super::POINTWISE_PX);
    TILES.into_iter().min_by_key(|&tile| work(tile)).unwrap_or(2)
}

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

/// The transform kernels' push constants for conv `shape`, a chunk of `images` images
/// from `n0`, and its tiles (across, all, padded: [`tiles`]).
fn transform_push(shape: &Conv2dShape, n0: usize, images: usize, (tiles_w, tiles, tiles_padded): (usize, usize, usize)) -> Push {
    let u32_of = |v: usize| v as u32;
    Push {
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
    }
}

/// `tile`×`tile` output tiles of an image of `s`'s output: across, in all, and rounded up
/// to a whole number of quads (the 1×1 kernel reads four at a time).
fn tiles(s: &Conv2dShape, tile: usize) -> (usize, usize, usize) {
    let across = s.wo.div_ceil(tile);
    let all = s.ho.div_ceil(tile) * across;
    (across, all, all.div_ceil(4) * 4)
}

/// Bytes of one image's transformed tiles: of the input (V) or the products (M),
/// whichever has more channels.
fn image_bytes(s: &Conv2dShape, tile: usize) -> u64 {
    (positions(tile) * s.c_in.max(s.c_out) * tiles(s, tile).2 * 4) as u64
}

/// The 1×1 conv of the products for `images` images of `s`.
fn product_shape(s: &Conv2dShape, images: usize, tile: usize) -> Result<Conv2dShape> {
    let tiles_padded = tiles(s, tile).2;
    let params = Conv2dParams { stride: 1, padding: 0, dilation: 1, groups: positions(tile) * s.params.groups };
    Conv2dShape::new("conv2d winograd", &[images, positions(tile) * s.c_in, 1, tiles_padded], &[positions(tile) * s.c_out, s.cin_g(), 1, 1], params)
}

/// Whether conv `s` (a forward, or the transposed conv of a grad input) can run as
/// Winograd on this device: 3×3, stride 1, no dilation, padding ≤ 2 (so every tile
/// reads some of the image), products that the 1×1 kernel takes (channels a group in
/// fours), one image's transformed tiles and the output each within one storage-buffer
/// binding, and the input and weight within one texel-buffer binding.
pub(super) fn fits(info: &DeviceInfo, s: &Conv2dShape, tile: usize) -> bool {
    let p = &s.params;
    let conv = s.kh == 3 && s.kw == 3 && p.stride == 1 && p.dilation == 1 && p.padding <= 2;
    let elements = |dims: [usize; 4]| dims.iter().product::<usize>() as u64;
    conv && TILES.contains(&tile)
        && image_bytes(s, tile) <= info.max_storage_buffer_range
        && 4 * elements(s.y_dims()) <= info.max_storage_buffer_range
        && elements(s.x_dims()).max(elements(s.weight_dims())) <= info.max_texel_buffer_elements
        && product_shape(s, 1, tile).is_ok_and(|m| super::pointwise_fits(info, &m))
}

/// [`fits`], as an error naming `op` where it does not.
fn expect_fits(op: &str, info: &DeviceInfo, s: &Conv2dShape, tile: usize) -> Result<()> {
    if fits(info, s, tile) {
        return Ok(());
    }
    Err(Error::Invalid(format!("{op} winograd: the shape {:?} → {:?} does not fit the Winograd kernels with {tile}×{tile} tiles", s.x_dims(), s.y_dims())))
}

/// Most bytes of transformed tiles (input or products) a chunk of images takes, unless
/// one image has more: bounds the scratch memory, and the kernel-test rows
/// `conv2d[winograd f2 chunks]` and `… f4 chunks` run convs of several chunks at a small size.
const CHUNK_BYTES: u64 = 8 << 20;

/// Images a chunk takes: the most that divide N and whose tiles fit [`CHUNK_BYTES`] and
/// one binding (the scratch tensors are reused by every chunk).
fn images_per_chunk(info: &DeviceInfo, s: &Conv2dShape, tile: usize) -> usize {
    let most = (info.max_storage_buffer_range.min(CHUNK_BYTES) / image_bytes(s, tile)).max(1) as usize;
    (1..=s.n.min(most)).rev().find(|&k| s.n.is_multiple_of(k)).unwrap_or(1)
}

/// `y = conv2d(x, weight) + bias` of shape `s` as Winograd.
pub(super) fn forward(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, s: &Conv2dShape, tile: usize, y: &Tensor) -> Result<()> {
    record(rec, [x, weight, y], bias, (s, s, false), tile)
}

/// The grad input `dx` of conv `forward` from `dy` as Winograd: its transposed conv `t`,
/// which reads the weight flipped with its channels swapped.
pub(super) fn grad_input(rec: &mut Recorder<'_>, dy: &Tensor, weight: &Tensor, forward: &Conv2dShape, t: &Conv2dShape, tile: usize, dx: &Tensor) -> Result<()> {
    record(rec, [dy, weight, dx], None, (forward, t, true), tile)
}

/// Records conv `s` of `x` into `y`; `weight` is the forward conv's (shape `forward`),
/// read transposed and flipped with `transposed`.
fn record(
    rec: &mut Recorder<'_>,
    [x, weight, y]: [&Tensor; 3],
    bias: Option<&Tensor>,
    (forward, s, transposed): (&Conv2dShape, &Conv2dShape, bool),
    tile: usize,
) -> Result<()> {
    expect_fits("conv2d", rec.device_info(), s, tile)?;
    let tile_counts = tiles(s, tile);
    let images = images_per_chunk(rec.device_info(), s, tile);
    let tiles_padded = tile_counts.2;
    let push = |n0: usize, shape: &Conv2dShape| transform_push(shape, n0, images, tile_counts);
    let m_shape = product_shape(s, images, tile)?;
    let u = rec.tensor(&m_shape.weight_dims(), DType::F32)?;
    let f4 = tile == 4;
    let (kernel, weights) = match (transposed, f4) {
        (true, false) => (ids::CONV2D_WINOGRAD_WEIGHT_T_F2, forward),
        (true, true) => (ids::CONV2D_WINOGRAD_WEIGHT_T_F4, forward),
        (false, false) => (ids::CONV2D_WINOGRAD_WEIGHT_FORWARD_F2, s),
        (false, true) => (ids::CONV2D_WINOGRAD_WEIGHT_FORWARD_F4, s),
    };
    dispatch(rec, kernel, &[weight, &u], &push(0, weights), weights.c_out * weights.cin_g() / 4)?;

    let v = rec.tensor(&m_shape.x_dims(), DType::F32)?;
    let m = rec.tensor(&m_shape.y_dims(), DType::F32)?;
    let output = match (bias.is_some(), f4) {
        (true, false) => ids::CONV2D_WINOGRAD_OUTPUT_BIAS_F2,
        (false, false) => ids::CONV2D_WINOGRAD_OUTPUT_NOBIAS_F2,
        (true, true) => ids::CONV2D_WINOGRAD_OUTPUT_BIAS_F4,
        (false, true) => ids::CONV2D_WINOGRAD_OUTPUT_NOBIAS_F4,
    };
    let input = if f4 { ids::CONV2D_WINOGRAD_INPUT_F4 } else { ids::CONV2D_WINOGRAD_INPUT_F2 };
    for n0 in (0..s.n).step_by(images) {
        let push = push(n0, s);
        dispatch(rec, input, &[x, &v], &push, images * s.c_in * tiles_padded / 4)?;
        forward_into_variant(rec, &v, &u, None, m_shape.params, &m, Some(ForwardVariant::Pointwise))?;
        let mut bindings = vec![&m, y];
        bindings.extend(bias);
        dispatch(rec, output, &bindings, &push, images * s.c_out * tiles_padded / 4)?;
    }
    Ok(())
}

/// The weight gradient `dweight` of conv `s` as Winograd: the gradient of the products'
/// 1×1 weight, dU[ξ] = Σ over images and tiles of dM[ξ]·V[ξ]ᵀ (that 1×1 conv's grad
/// weight), with V the forward's transformed input and dM = A dy Aᵀ per tile (the
/// output transform's adjoint); then dw = Gᵀ dU G (the weight transform's adjoint).
/// Chunks of images add their dU into one.
pub(super) fn grad_weight(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, s: &Conv2dShape, tile: usize, dweight: &Tensor) -> Result<()> {
    expect_fits("conv2d_grad_weight", rec.device_info(), s, tile)?;
    let tile_counts = tiles(s, tile);
    let images = images_per_chunk(rec.device_info(), s, tile);
    let tiles_padded = tile_counts.2;
    let push = |n0: usize| transform_push(s, n0, images, tile_counts);
    let m_shape = product_shape(s, images, tile)?;
    let v = rec.tensor(&m_shape.x_dims(), DType::F32)?;
    let dm = rec.tensor(&m_shape.y_dims(), DType::F32)?;
    let du = rec.tensor(&m_shape.weight_dims(), DType::F32)?;
    let chunk_du = if s.n > images { Some(rec.tensor(&m_shape.weight_dims(), DType::F32)?) } else { None };
    let f4 = tile == 4;
    let input = if f4 { ids::CONV2D_WINOGRAD_INPUT_F4 } else { ids::CONV2D_WINOGRAD_INPUT_F2 };
    let output_grad = if f4 { ids::CONV2D_WINOGRAD_OUTPUT_GRAD_F4 } else { ids::CONV2D_WINOGRAD_OUTPUT_GRAD_F2 };
    for n0 in (0..s.n).step_by(images) {
        dispatch(rec, input, &[x, &v], &push(n0), images * s.c_in * tiles_padded / 4)?;
        dispatch(rec, output_grad, &[dy, &dm], &push(n0), images * s.c_out * tiles_padded / 4)?;
        match (&chunk_du, n0) {
            (Some(part), 1..) => {
                grad_weight_into(rec, &v, &dm, m_shape.params, part)?;
                axpy(rec, 1.0, part, &du)?;
            }
            _ => grad_weight_into(rec, &v, &dm, m_shape.params, &du)?,
        }
    }
    let weight_grad = if f4 { ids::CONV2D_WINOGRAD_WEIGHT_GRAD_F4 } else { ids::CONV2D_WINOGRAD_WEIGHT_GRAD_F2 };
    dispatch(rec, weight_grad, &[&du, dweight], &push(0), s.c_out * s.cin_g() / 4)
}

fn dispatch(rec: &mut Recorder<'_>, kernel: crate::kernels::KernelId, bindings: &[&Tensor], push: &Push, invocations: usize) -> Result<()> {
    let groups = crate::ops::grid(rec, invocations.div_ceil(crate::ops::ELEMENTWISE_WORKGROUP as usize) as u64)?;
    rec.dispatch(kernel, bindings, bytemuck::bytes_of(push), groups)
}
