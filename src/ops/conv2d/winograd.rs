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

use super::plan::{self, ConvPlan};
use super::policy::DeviceClass;
use super::{launch, Conv2dParams, Conv2dShape, ForwardVariant};
use crate::error::{Error, Result};
use crate::kernels::{ids, KernelId, Specialization};
use crate::ops::scale::axpy;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

/// The output tiles the kernels take (`TILE` in kernels/include/conv2d_winograd.glsl):
/// F(2×2, 3×3) and F(4×4, 3×3).
pub(super) const TILES: [usize; 2] = [2, 4];

/// Positions of a (tile + 2)² input tile: the matrix products.
fn positions(tile: usize) -> usize {
    (tile + 2) * (tile + 2)
}

/// The tile for conv `s`: the one whose products do the least work, counted in the 1×1
/// kernel's blocks of 32 tiles an image ([`super::choose::POINTWISE_PX`]). F(4×4) does 36 multiply-adds per 16 outputs
/// and channel pair where F(2×2) does 64, but a small image leaves most of a block
/// empty: measured on lavapipe side by side (`mvrefine bench convs --pass
/// forward,grad-input`, alternating, corrected by the unchanged convs), F(4×4) against
/// F(2×2) 1.1–1.8× at 24×72 and 48×144, 1.0–1.6× at 12×36 (one 0.7×), 0.4× at 6×18.
pub(super) fn best_tile(s: &Conv2dShape) -> usize {
    let work = |tile: usize| positions(tile) * tiles(s, tile).1.div_ceil(super::choose::POINTWISE_PX);
    TILES.into_iter().min_by_key(|&tile| work(tile)).unwrap_or(2)
}

crate::push_constants! {
    /// Push constants of the three transform kernels (`Push` in
    /// kernels/include/conv2d_winograd.glsl).
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for
        CONV2D_WINOGRAD_INPUT_F2, CONV2D_WINOGRAD_INPUT_F4, CONV2D_WINOGRAD_OUTPUT_BIAS_F2,
        CONV2D_WINOGRAD_OUTPUT_BIAS_F4, CONV2D_WINOGRAD_OUTPUT_NOBIAS_F2,
        CONV2D_WINOGRAD_OUTPUT_NOBIAS_F4, CONV2D_WINOGRAD_OUTPUT_GRAD_F2, CONV2D_WINOGRAD_OUTPUT_GRAD_F4,
        CONV2D_WINOGRAD_WEIGHT_FORWARD_F2, CONV2D_WINOGRAD_WEIGHT_FORWARD_F4,
        CONV2D_WINOGRAD_WEIGHT_T_F2, CONV2D_WINOGRAD_WEIGHT_T_F4, CONV2D_WINOGRAD_WEIGHT_GRAD_F2,
        CONV2D_WINOGRAD_WEIGHT_GRAD_F4
    {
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
pub(super) fn fits(class: &DeviceClass, s: &Conv2dShape, tile: usize) -> bool {
    let p = &s.params;
    let conv = s.kh == 3 && s.kw == 3 && p.stride == 1 && p.dilation == 1 && p.padding <= 2;
    let elements = |dims: [usize; 4]| dims.iter().product::<usize>() as u64;
    conv && TILES.contains(&tile)
        && image_bytes(s, tile) <= class.max_storage_buffer_range
        && 4 * elements(s.y_dims()) <= class.max_storage_buffer_range
        && elements(s.x_dims()).max(elements(s.weight_dims())) <= class.max_texel_buffer_elements
        && product_shape(s, 1, tile).is_ok_and(|m| super::choose::pointwise_fits(class, &m))
}

/// [`fits`], as an error naming `op` where it does not.
fn expect_fits(op: &str, class: &DeviceClass, s: &Conv2dShape, tile: usize) -> Result<()> {
    if fits(class, s, tile) {
        return Ok(());
    }
    Err(Error::InvalidArgument(format!("{op} winograd: the shape {:?} → {:?} does not fit the Winograd kernels with {tile}×{tile} tiles", s.x_dims(), s.y_dims())))
}

/// Most bytes of transformed tiles (input or products) a chunk of images takes, unless
/// one image has more: bounds the scratch memory, and the kernel-test rows
/// `conv2d[winograd f2 chunks]` and `… f4 chunks` run convs of several chunks at a small size.
const CHUNK_BYTES: u64 = 8 << 20;

/// Images a chunk takes: the most that divide N and whose tiles fit [`CHUNK_BYTES`] and
/// one binding (the scratch tensors are reused by every chunk).
fn images_per_chunk(class: &DeviceClass, s: &Conv2dShape, tile: usize) -> usize {
    let most = (class.max_storage_buffer_range.min(CHUNK_BYTES) / image_bytes(s, tile)).max(1) as usize;
    (1..=s.n.min(most)).rev().find(|&k| s.n.is_multiple_of(k)).unwrap_or(1)
}

/// How a conv runs as Winograd: chunks of `images` images, each through the transforms
/// around the products (one grouped 1×1 conv over the transformed tiles).
#[derive(Clone, Debug, PartialEq)]
pub struct WinogradPlan {
    pub tile: usize,
    /// The conv whose tiles are transformed: the forward's, or the transposed conv of a
    /// grad input.
    conv: Conv2dShape,
    pub images: usize,
    /// `conv`'s output tiles (across, all, padded: [`tiles`]).
    tiles: (usize, usize, usize),
    /// The 1×1 conv of the products, for a chunk.
    product: Conv2dShape,
    pub steps: WinogradSteps,
    /// The products' plan: that 1×1 conv's forward, or for a grad weight its grad weight.
    pub products: Box<ConvPlan>,
}

/// The transform kernels, in recording order around the products.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WinogradSteps {
    /// Forward and grad input: the weight transform once (the push of `weights`, the
    /// forward conv's shape), then per chunk the input transform, the products and the
    /// output transform.
    Conv { weight: KernelId, weights: Conv2dShape, input: KernelId, output: KernelId },
    /// Grad weight: per chunk the input transform, the output transform's adjoint and the
    /// products' grad weight (added over chunks), then the weight transform's adjoint.
    GradWeight { input: KernelId, output_grad: KernelId, weight_grad: KernelId },
}

impl WinogradPlan {
    fn new(class: &DeviceClass, s: &Conv2dShape, tile: usize, steps: WinogradSteps, products: impl FnOnce(&Conv2dShape) -> Result<ConvPlan>) -> Result<WinogradPlan> {
        let images = images_per_chunk(class, s, tile);
        let product = product_shape(s, images, tile)?;
        let products = Box::new(products(&product)?);
        Ok(WinogradPlan { tile, conv: *s, images, tiles: tiles(s, tile), product, steps, products })
    }

    /// The kernels it records (each loop over chunks once) with their specialization
    /// constants (the transforms have none).
    pub(super) fn kernels(&self) -> Vec<(KernelId, Specialization)> {
        let plain = |kernel: KernelId| (kernel, Specialization::default());
        match self.steps {
            WinogradSteps::Conv { weight, input, output, .. } => [vec![plain(weight), plain(input)], self.products.kernels(), vec![plain(output)]].concat(),
            WinogradSteps::GradWeight { input, output_grad, weight_grad } => {
                let added = if self.conv.n > self.images { vec![plain(ids::AXPY_ACCUMULATE)] } else { Vec::new() };
                [vec![plain(input), plain(output_grad)], self.products.kernels(), added, vec![plain(weight_grad)]].concat()
            }
        }
    }
}

impl std::fmt::Display for WinogradPlan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = |kernel: KernelId| kernel.info().name;
        let chunks = self.conv.n / self.images;
        match self.steps {
            WinogradSteps::Conv { weight, input, output, .. } => {
                write!(f, "{}, {chunks} × ({}, products ({}), {})", name(weight), name(input), self.products, name(output))
            }
            WinogradSteps::GradWeight { input, output_grad, weight_grad } => {
                write!(f, "{chunks} × ({}, {}, products ({})), {}", name(input), name(output_grad), self.products, name(weight_grad))
            }
        }
    }
}

/// Conv `s` as Winograd: a forward, or with `forward` the transposed conv of that
/// forward's grad input (which reads the forward's weight flipped, channels swapped).
pub(super) fn plan_conv(class: &DeviceClass, s: &Conv2dShape, forward: Option<&Conv2dShape>, bias: bool, tile: usize) -> Result<WinogradPlan> {
    expect_fits("conv2d", class, s, tile)?;
    let f4 = tile == 4;
    let weight = match (forward.is_some(), f4) {
        (true, false) => ids::CONV2D_WINOGRAD_WEIGHT_T_F2,
        (true, true) => ids::CONV2D_WINOGRAD_WEIGHT_T_F4,
        (false, false) => ids::CONV2D_WINOGRAD_WEIGHT_FORWARD_F2,
        (false, true) => ids::CONV2D_WINOGRAD_WEIGHT_FORWARD_F4,
    };
    let output = match (bias, f4) {
        (true, false) => ids::CONV2D_WINOGRAD_OUTPUT_BIAS_F2,
        (false, false) => ids::CONV2D_WINOGRAD_OUTPUT_NOBIAS_F2,
        (true, true) => ids::CONV2D_WINOGRAD_OUTPUT_BIAS_F4,
        (false, true) => ids::CONV2D_WINOGRAD_OUTPUT_NOBIAS_F4,
    };
    let input = if f4 { ids::CONV2D_WINOGRAD_INPUT_F4 } else { ids::CONV2D_WINOGRAD_INPUT_F2 };
    let steps = WinogradSteps::Conv { weight, weights: *forward.unwrap_or(s), input, output };
    WinogradPlan::new(class, s, tile, steps, |m| plan::forward(class, m, false, Some(ForwardVariant::Pointwise)))
}

/// The weight gradient of conv `s` as Winograd: the gradient of the products' 1×1
/// weight, dU[ξ] = Σ over images and tiles of dM[ξ]·V[ξ]ᵀ (that 1×1 conv's grad weight),
/// with V the forward's transformed input and dM = A dy Aᵀ per tile (the output
/// transform's adjoint); then dw = Gᵀ dU G (the weight transform's adjoint). Chunks of
/// images add their dU into one.
pub(super) fn plan_grad_weight(class: &DeviceClass, s: &Conv2dShape, tile: usize) -> Result<WinogradPlan> {
    expect_fits("conv2d_grad_weight", class, s, tile)?;
    let f4 = tile == 4;
    let steps = WinogradSteps::GradWeight {
        input: if f4 { ids::CONV2D_WINOGRAD_INPUT_F4 } else { ids::CONV2D_WINOGRAD_INPUT_F2 },
        output_grad: if f4 { ids::CONV2D_WINOGRAD_OUTPUT_GRAD_F4 } else { ids::CONV2D_WINOGRAD_OUTPUT_GRAD_F2 },
        weight_grad: if f4 { ids::CONV2D_WINOGRAD_WEIGHT_GRAD_F4 } else { ids::CONV2D_WINOGRAD_WEIGHT_GRAD_F2 },
    };
    WinogradPlan::new(class, s, tile, steps, |m| plan::grad_weight(class, m, None))
}

/// Records a forward or grad-input plan: conv `plan.conv` of `x` into `y`, `weight`
/// the forward conv's.
pub(super) fn launch_conv(rec: &mut Recorder<'_>, plan: &WinogradPlan, [x, weight, y]: [&Tensor; 3], bias: Option<&Tensor>) -> Result<()> {
    let WinogradSteps::Conv { weight: weight_transform, weights, input, output } = plan.steps else {
        return Err(Error::Internal("conv2d winograd: a grad-weight plan recorded as a conv".into()));
    };
    let (s, m_shape, images) = (&plan.conv, &plan.product, plan.images);
    let push = |n0: usize, shape: &Conv2dShape| transform_push(shape, n0, images, plan.tiles);
    let u = rec.tensor(&m_shape.weight_dims(), DType::F32)?;
    dispatch(rec, weight_transform, &[weight, &u], &push(0, &weights), weights.c_out * weights.cin_g() / 4)?;
    let v = rec.tensor(&m_shape.x_dims(), DType::F32)?;
    let m = rec.tensor(&m_shape.y_dims(), DType::F32)?;
    for n0 in (0..s.n).step_by(images) {
        let push = push(n0, s);
        dispatch(rec, input, &[x, &v], &push, images * s.c_in * plan.tiles.2 / 4)?;
        launch::forward(rec, &plan.products, &v, &u, None, &m)?;
        let mut bindings = vec![&m, y];
        bindings.extend(bias);
        dispatch(rec, output, &bindings, &push, images * s.c_out * plan.tiles.2 / 4)?;
    }
    Ok(())
}

/// Records a grad-weight plan: `dweight` from the forward's input `x` and `dy`.
pub(super) fn launch_grad_weight(rec: &mut Recorder<'_>, plan: &WinogradPlan, x: &Tensor, dy: &Tensor, dweight: &Tensor) -> Result<()> {
    let WinogradSteps::GradWeight { input, output_grad, weight_grad } = plan.steps else {
        return Err(Error::Internal("conv2d_grad_weight winograd: a conv plan recorded as a grad weight".into()));
    };
    let (s, m_shape, images) = (&plan.conv, &plan.product, plan.images);
    let push = |n0: usize| transform_push(s, n0, images, plan.tiles);
    let v = rec.tensor(&m_shape.x_dims(), DType::F32)?;
    let dm = rec.tensor(&m_shape.y_dims(), DType::F32)?;
    let du = rec.tensor(&m_shape.weight_dims(), DType::F32)?;
    let chunk_du = if s.n > images { Some(rec.tensor(&m_shape.weight_dims(), DType::F32)?) } else { None };
    for n0 in (0..s.n).step_by(images) {
        dispatch(rec, input, &[x, &v], &push(n0), images * s.c_in * plan.tiles.2 / 4)?;
        dispatch(rec, output_grad, &[dy, &dm], &push(n0), images * s.c_out * plan.tiles.2 / 4)?;
        match (&chunk_du, n0) {
            (Some(part), 1..) => {
                launch::grad_weight(rec, &plan.products, &v, &dm, part)?;
                axpy(rec, 1.0, part, &du)?;
            }
            _ => launch::grad_weight(rec, &plan.products, &v, &dm, &du)?,
        }
    }
    dispatch(rec, weight_grad, &[&du, dweight], &push(0), s.c_out * s.cin_g() / 4)
}

fn dispatch(rec: &mut Recorder<'_>, kernel: KernelId, bindings: &[&Tensor], push: &Push, invocations: usize) -> Result<()> {
    let groups = crate::ops::grid(rec, invocations.div_ceil(crate::ops::workgroup_width(kernel) as usize) as u64)?;
    rec.dispatch(kernel, bindings, bytemuck::bytes_of(push), groups)
}
