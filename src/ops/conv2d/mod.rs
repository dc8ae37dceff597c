//! 2-D convolution, NCHW f32, with PyTorch's semantics: weight `[C_out, C_in/groups,
//! kh, kw]`, optional bias `[C_out]`, stride, zero padding, dilation and groups
//! (grouped and depthwise included),
//! `y[b, o, oy, ox] = bias[o] + Σ_{ci, ky, kx} weight[o, ci, ky, kx] ·
//! x[b, g·C_in/groups + ci, oy·stride − padding + ky·dilation, ox·stride − padding + kx·dilation]`
//! with `g = o / (C_out/groups)`, and its backward as three gathers (input, weight,
//! bias), deterministic and without atomics.

use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Error, Result};
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

mod checks;
mod reference;
mod winograd;

pub use checks::PRESET_SHAPES;
pub(crate) use checks::{golden, BENCHES, CHECKS};
pub use reference::*;

/// Output (or input) channels × pixels of a row that one invocation of the forward and
/// grad-input kernels computes (`CH_BLOCK`, `PX_BLOCK` in kernels/include/conv2d.glsl),
/// and output channels of a grad-weight block (`OC_BLOCK` in conv2d_grad_weight.comp).
const CH_BLOCK: usize = 8;
const PX_BLOCK: usize = 8;
const GRAD_WEIGHT_OC_BLOCK: usize = 4;
/// Most weights that one grad-weight invocation accumulates (OC_BLOCK × input channels
/// × rows × kw): it takes all kernel rows (kh) where they fit, one row otherwise, and
/// as many input channels (1, 2, 4 or 8) as fit then.
const GRAD_WEIGHT_MAX_BLOCK: usize = 36;

/// Stride, zero padding (the same on all four sides), dilation and groups.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Conv2dParams {
    pub stride: usize,
    pub padding: usize,
    pub dilation: usize,
    pub groups: usize,
}

impl Default for Conv2dParams {
    fn default() -> Self {
        Conv2dParams { stride: 1, padding: 0, dilation: 1, groups: 1 }
    }
}

impl Conv2dParams {
    /// The network's convention: padding = k/2 (same size at stride 1, exact halving at
    /// stride 2 for odd k and even sides), no dilation, no groups.
    pub fn same(kernel: usize, stride: usize) -> Conv2dParams {
        Conv2dParams { stride, padding: kernel / 2, ..Conv2dParams::default() }
    }
}

/// The validated geometry of a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub kh: usize,
    pub kw: usize,
    pub ho: usize,
    pub wo: usize,
    pub params: Conv2dParams,
}

/// Largest padded extent or dilated kernel the kernels' i32 index arithmetic allows.
const MAX_EXTENT: usize = 1 << 30;

fn dims4(op: &str, what: &str, dims: &[usize]) -> Result<[usize; 4]> {
    dims.try_into().map_err(|_| mismatch(op, &format!("rank of {what}"), 4, format!("{} (shape {dims:?})", dims.len())))
}

impl Conv2dShape {
    /// Validates the input shape `[N, C_in, H, W]`, the weight shape `[C_out,
    /// C_in/groups, kh, kw]` and the params, and derives the output size.
    pub fn new(op: &str, x: &[usize], weight: &[usize], params: Conv2dParams) -> Result<Conv2dShape> {
        let [n, c_in, h, w] = dims4(op, "input x [N, C_in, H, W]", x)?;
        let [c_out, cin_g, kh, kw] = dims4(op, "weight [C_out, C_in/groups, kh, kw]", weight)?;
        let Conv2dParams { stride, padding, dilation, groups } = params;
        for (name, v) in [("stride", stride), ("dilation", dilation), ("groups", groups)] {
            if v == 0 || v >= MAX_EXTENT {
                return Err(mismatch(op, name, format!("1..{MAX_EXTENT}"), v));
            }
        }
        if c_in % groups != 0 {
            return Err(mismatch(op, "groups", format!("a divisor of the input channels C_in = {c_in}"), groups));
        }
        if c_out % groups != 0 {
            return Err(mismatch(op, "groups", format!("a divisor of the output channels C_out = {c_out} (weight dim 0)"), groups));
        }
        if cin_g != c_in / groups {
            return Err(mismatch(
                op,
                "weight dim 1 (C_in/groups)",
                format!("{} (C_in {c_in} / groups {groups})", c_in / groups),
                format!("{cin_g} (weight shape {weight:?})"),
            ));
        }
        if padding >= MAX_EXTENT || h + 2 * padding >= MAX_EXTENT || w + 2 * padding >= MAX_EXTENT {
            return Err(mismatch(op, "padding", format!("padded sides below {MAX_EXTENT}"), padding));
        }
        let span = |k: usize| (k - 1).checked_mul(dilation).filter(|&s| s < MAX_EXTENT).map(|s| s + 1);
        let (Some(span_h), Some(span_w)) = (span(kh), span(kw)) else {
            return Err(mismatch(op, "dilated kernel size", format!("below {MAX_EXTENT}"), format!("{kh}x{kw} dilated by {dilation}")));
        };
        if span_h > h + 2 * padding || span_w > w + 2 * padding {
            return Err(Error::Invalid(format!(
                "{op}: the kernel {kh}x{kw} (dilation {dilation}, spanning {span_h}x{span_w}) is larger than the padded input \
                 {}x{} (input {h}x{w}, padding {padding}): the output would be empty",
                h + 2 * padding,
                w + 2 * padding
            )));
        }
        let ho = (h + 2 * padding - span_h) / stride + 1;
        let wo = (w + 2 * padding - span_w) / stride + 1;
        Ok(Conv2dShape { n, c_in, h, w, c_out, kh, kw, ho, wo, params })
    }

    pub fn x_dims(&self) -> [usize; 4] {
        [self.n, self.c_in, self.h, self.w]
    }

    pub fn weight_dims(&self) -> [usize; 4] {
        [self.c_out, self.cin_g(), self.kh, self.kw]
    }

    pub fn y_dims(&self) -> [usize; 4] {
        [self.n, self.c_out, self.ho, self.wo]
    }

    pub fn cin_g(&self) -> usize {
        self.c_in / self.params.groups
    }

    pub fn cout_g(&self) -> usize {
        self.c_out / self.params.groups
    }

    /// Multiply-adds of the forward (also of each of grad-input and grad-weight).
    pub fn macs(&self) -> f64 {
        (self.n * self.c_out * self.ho * self.wo) as f64 * (self.cin_g() * self.kh * self.kw) as f64
    }

    fn push(&self) -> ConvPush {
        let u = |v: usize| v as u32;
        ConvPush {
            n: u(self.n),
            c_in: u(self.c_in),
            h: u(self.h),
            w: u(self.w),
            c_out: u(self.c_out),
            ho: u(self.ho),
            wo: u(self.wo),
            kh: u(self.kh),
            kw: u(self.kw),
            stride: u(self.params.stride),
            padding: u(self.params.padding),
            dilation: u(self.params.dilation),
            cin_g: u(self.cin_g()),
            cout_g: u(self.cout_g()),
            groups: u(self.params.groups),
            chunks: 1,
        }
    }
}

/// Push constants of every conv2d kernel (`Push` in kernels/include/conv2d.glsl).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ConvPush {
    n: u32,
    c_in: u32,
    h: u32,
    w: u32,
    c_out: u32,
    ho: u32,
    wo: u32,
    kh: u32,
    kw: u32,
    stride: u32,
    padding: u32,
    dilation: u32,
    cin_g: u32,
    cout_g: u32,
    groups: u32,
    /// Chunks of output rows of the subgroup grad-weight kernel (a push constant, not a
    /// specialization constant, so that it makes no new pipelines); 1 elsewhere.
    chunks: u32,
}

fn expect_dims(op: &str, what: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    t.expect_dtype(op, DType::F32)?;
    if t.dims() != want {
        return Err(mismatch(op, &format!("shape of {what}"), format!("{want:?}"), format!("{:?}", t.dims())));
    }
    Ok(())
}

/// Records `kernel` with specialization constants `spec` over `workgroups` workgroups
/// on a 2-D grid.
fn launch(rec: &mut Recorder<'_>, kernel: KernelId, spec: &[u32], bindings: &[&Tensor], push: &ConvPush, workgroups: usize) -> Result<()> {
    let grid = super::grid(rec, workgroups as u64)?;
    rec.dispatch_specialized(kernel, spec, bindings, bytemuck::bytes_of(push), grid)
}

fn workgroups_for(kernel: KernelId, invocations: usize) -> usize {
    invocations.div_ceil(kernel.info().workgroup_size[0] as usize)
}

/// How the forward runs: the plain kernel (conv2d.comp, any device) or the subgroup
/// kernel (conv2d_sg.comp: output channels on subgroup lanes, inputs broadcast by
/// `subgroupShuffle`) with a tile of `px` pixels × 8·`cpl` output channels.
/// Or, for kernels up to 3×3 without dilation, the two-row kernel (conv2d_sg_rows.comp:
/// two output rows a tile, a lane's weights of an input channel held in registers).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ForwardVariant {
    Plain,
    Subgroup { px: usize, cpl: usize },
    Rows { px: usize, cpl: usize },
    /// 1×1 convs: conv2d_1x1.comp (tiles of 32 pixels × 32 channels, four floats a fetch).
    Pointwise,
    /// Stride-1 3×3 convs as Winograd F(tile×tile, 3×3), tile 2 or 4
    /// (src/ops/conv2d/winograd.rs).
    Winograd { tile: usize },
    /// Convs to one output channel ([`to_one_fits`]): conv2d_to_one.comp (pixels on
    /// lanes, four a lane, read four floats a fetch). Forward only: the same layout for
    /// the grad input (a dy window read once, every channel's quad stored from it) ran
    /// 0.7–1.1× the two-row kernel at 96×288 (both store-bound, about 1.5 GB/s on
    /// lavapipe), so it was dropped.
    ToOne,
}

impl std::fmt::Display for ForwardVariant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ForwardVariant::Plain => write!(f, "plain"),
            ForwardVariant::Subgroup { px, cpl } => write!(f, "subgroup px{px} c{}", 8 * cpl),
            ForwardVariant::Rows { px, cpl } => write!(f, "rows px{px} c{}", 8 * cpl),
            ForwardVariant::Pointwise => write!(f, "pointwise"),
            ForwardVariant::Winograd { tile } => write!(f, "winograd f{tile}"),
            ForwardVariant::ToOne => write!(f, "to one"),
        }
    }
}

/// Lanes of a cluster, window slices and the widest kernel that the subgroup kernel
/// allows (`LANES`, `XR_MAX`, `KW_MAX` in kernels/conv2d_sg.comp).
const SG_LANES: usize = 8;
const SG_XR_MAX: usize = 9;
const SG_KW_MAX: usize = 7;

/// The subgroup tiles (pixels, channels per lane), each a pair of kernels (with and
/// without bias); kernel-test checks each (`conv2d[subgroup …]` rows).
pub const SUBGROUP_TILES: [(usize, usize); 5] = [(8, 2), (8, 4), (32, 1), (32, 2), (32, 4)];

fn subgroup_kernels(px: usize, cpl: usize) -> Option<(KernelId, KernelId)> {
    match (px, cpl) {
        (8, 2) => Some((ids::CONV2D_SG_P8C2_BIAS, ids::CONV2D_SG_P8C2_NOBIAS)),
        (8, 4) => Some((ids::CONV2D_SG_P8C4_BIAS, ids::CONV2D_SG_P8C4_NOBIAS)),
        (32, 1) => Some((ids::CONV2D_SG_P32C1_BIAS, ids::CONV2D_SG_P32C1_NOBIAS)),
        (32, 2) => Some((ids::CONV2D_SG_P32C2_BIAS, ids::CONV2D_SG_P32C2_NOBIAS)),
        (32, 4) => Some((ids::CONV2D_SG_P32C4_BIAS, ids::CONV2D_SG_P32C4_NOBIAS)),
        _ => None,
    }
}

/// The two-row tiles (pixels, channels per lane), each a bias, a no-bias and a
/// transposed (grad-input) kernel; kernel-test checks each (`conv2d[rows …]` rows).
/// Forward tiles of 16 pixels only: as fast as 32 on the paper preset's convs (the
/// forward set 39–41 against 37–38 GFLOP/s, `mvrefine bench convs --pass forward`).
pub const ROWS_TILES: [(usize, usize); 3] = [(16, 2), (16, 3), (16, 4)];

/// Two-row tiles of 32 pixels, transposed only: for the grad input of stride-2 convs
/// (`wide_tiles_pay`); kernel-test checks each (`conv2d_grad_input[rows px32 …]`).
pub const ROWS_WIDE_TILES: [(usize, usize); 3] = [(32, 2), (32, 3), (32, 4)];

/// A two-row tile's kernels: the forward's with and without bias (16-pixel tiles
/// only), and the transposed one.
type RowsKernels = (Option<[KernelId; 2]>, KernelId);

/// A two-row tile's kernels; with `quads`, those that read the input four floats a
/// fetch (`QUADS` in kernels/conv2d_sg_rows.comp). A table of build.rs's generated ids:
/// the two halves differ in every name, so they stay spelled out.
fn rows_kernels(px: usize, cpl: usize, quads: bool) -> Option<RowsKernels> {
    use ids::*;
    Some(match (px, cpl, quads) {
        (16, 2, false) => (Some([CONV2D_SG_ROWS_P16C2_BIAS, CONV2D_SG_ROWS_P16C2_NOBIAS]), CONV2D_SG_ROWS_T16C2),
        (16, 3, false) => (Some([CONV2D_SG_ROWS_P16C3_BIAS, CONV2D_SG_ROWS_P16C3_NOBIAS]), CONV2D_SG_ROWS_T16C3),
        (16, 4, false) => (Some([CONV2D_SG_ROWS_P16C4_BIAS, CONV2D_SG_ROWS_P16C4_NOBIAS]), CONV2D_SG_ROWS_T16C4),
        (32, 2, false) => (None, CONV2D_SG_ROWS_T32C2),
        (32, 3, false) => (None, CONV2D_SG_ROWS_T32C3),
        (32, 4, false) => (None, CONV2D_SG_ROWS_T32C4),
        (16, 2, true) => (Some([CONV2D_SG_ROWS_Q16C2_BIAS, CONV2D_SG_ROWS_Q16C2_NOBIAS]), CONV2D_SG_ROWS_TQ16C2),
        (16, 3, true) => (Some([CONV2D_SG_ROWS_Q16C3_BIAS, CONV2D_SG_ROWS_Q16C3_NOBIAS]), CONV2D_SG_ROWS_TQ16C3),
        (16, 4, true) => (Some([CONV2D_SG_ROWS_Q16C4_BIAS, CONV2D_SG_ROWS_Q16C4_NOBIAS]), CONV2D_SG_ROWS_TQ16C4),
        (32, 2, true) => (None, CONV2D_SG_ROWS_TQ32C2),
        (32, 3, true) => (None, CONV2D_SG_ROWS_TQ32C3),
        (32, 4, true) => (None, CONV2D_SG_ROWS_TQ32C4),
        _ => return None,
    })
}

/// The two-row kernel's specialization constants for conv `s` (the transposed conv of
/// a grad input, its input upsampled by `upsample`): the kernel, stride, cluster and
/// upsampling with the padding's parity, and where its input rows are whole quads
/// ([`rows_kernels_for`]) `X_SHIFT`, the first float a window reads within its quad
/// (tiles start at multiples of 16 columns; with `upsample` 2 the window's real floats
/// start at column (16·i − padding − parity)/2).
fn rows_spec(info: &crate::vk::DeviceInfo, s: &Conv2dShape, upsample: usize, quads: bool) -> Vec<u32> {
    let p = &s.params;
    let parity = if upsample == 2 { p.padding % 2 } else { 0 };
    let mut spec = vec![s.kh, s.kw, p.stride, cluster_is_subgroup(info), upsample, parity];
    if quads {
        let skipped = if upsample == 2 { (p.padding + parity) / 2 } else { p.padding };
        spec.push((4 - skipped % 4) % 4);
    }
    spec.into_iter().map(|v| v as u32).collect()
}

/// The two-row tile's kernels for conv `s` (forward or transposed) and whether they read
/// the input four floats a fetch: where its rows are whole quads. Measured on lavapipe
/// (three alternating pairs of `mvrefine bench convs --pass forward` against the
/// float-a-fetch kernel; the other convs, unchanged, 0.96× as the control): the
/// paper's 3×3 stride-2 forwards 1.10–1.20×, its stride-1 ones 1.03–1.10×; grad inputs
/// (four alternating pairs of `mvrefine bench conv2d_grad_input/3x3 --runs 10`) 1.06×
/// at stride 2 (16→32 @96×288), 1.01× at stride 1 (32→32 @48×144).
fn rows_kernels_for(s: &Conv2dShape, px: usize, cpl: usize) -> Option<(RowsKernels, bool)> {
    let quads = s.w.is_multiple_of(4);
    rows_kernels(px, cpl, quads).map(|k| (k, quads))
}

/// Whether the grad input of conv `s` (transposed shape `t`) takes 32-pixel two-row
/// tiles instead of 16: a stride-2 conv's upsampled input leaves a quarter of a 3×3
/// tile's multiply-adds per weight loaded. Measured on lavapipe side by side (medians
/// of alternating runs, `mvrefine bench convs --pass grad-input` and `mvrefine bench
/// conv2d_grad_input/3x3s2`): 1.11–1.27× for 16→32 @96×288, 1.03–1.04× (noise) at
/// rows of 144 and 72 pixels, which 32-pixel tiles pad more, 0.86× at 36. So only
/// where they pad the row no more than 16-pixel tiles do.
fn wide_tiles_pay(s: &Conv2dShape, t: &Conv2dShape) -> bool {
    let padded = |px: usize| t.wo.div_ceil(px) * px;
    s.params.stride == 2 && s.kh >= 2 && s.kw >= 2 && padded(32) <= padded(16)
}

/// Output rows of a two-row tile and the largest kernel the two-row kernel takes
/// (`OUT_ROWS`, `K_MAX` in kernels/conv2d_sg_rows.comp).
const ROWS_OUT: usize = 2;
const ROWS_K_MAX: usize = 3;

/// The subgroup kernels' `SUBGROUP_IS_CLUSTER` specialization constant: the cluster
/// size where the device's subgroups are exactly one cluster (the shuffles then read
/// constant lanes), 0 otherwise.
fn cluster_is_subgroup(info: &crate::vk::DeviceInfo) -> usize {
    if info.subgroup_size as usize == SG_LANES { SG_LANES } else { 0 }
}

/// Whether the device runs the subgroup kernel correctly: shuffles, and a subgroup size
/// that is a multiple of the cluster (8) and divides the workgroup (64).
fn subgroup_usable(info: &crate::vk::DeviceInfo) -> bool {
    use ash::vk::SubgroupFeatureFlags as F;
    let size = info.subgroup_size as usize;
    let wg = ids::CONV2D_SG_P8C2_NOBIAS.info().workgroup_size[0] as usize;
    info.subgroup_operations.contains(F::BASIC | F::SHUFFLE) && size >= SG_LANES && size.is_multiple_of(SG_LANES) && wg.is_multiple_of(size)
}

/// `variant` if it can run this shape on this device, else the plain kernel; with
/// `transposed`, `s` is the transposed conv of a grad input.
fn usable_variant(info: &crate::vk::DeviceInfo, s: &Conv2dShape, variant: ForwardVariant, transposed: bool) -> ForwardVariant {
    match variant {
        ForwardVariant::Subgroup { px, cpl } => {
            let window = (px - 1) * s.params.stride + (s.kw - 1) * s.params.dilation + 1;
            let fits = subgroup_kernels(px, cpl).is_some() && s.kw <= SG_KW_MAX && s.kh <= SG_KW_MAX && window <= SG_LANES * SG_XR_MAX;
            if fits && subgroup_usable(info) { variant } else { ForwardVariant::Plain }
        }
        ForwardVariant::Rows { px, cpl } => {
            let p = &s.params;
            let window = (px - 1) * p.stride + s.kw;
            // (The quad kernels come in the same tiles.)
            let fits = rows_kernels(px, cpl, false).is_some_and(|(forward, _)| transposed || forward.is_some())
                && s.kh <= ROWS_K_MAX
                && s.kw <= ROWS_K_MAX
                && p.dilation == 1
                && p.stride <= 2
                && window <= SG_LANES * SG_XR_MAX;
            if fits && subgroup_usable(info) { variant } else { ForwardVariant::Plain }
        }
        ForwardVariant::Pointwise => {
            let strided = !transposed && (strided_pointwise_fits(info, s) || subsampled_pointwise(info, s).is_some());
            if pointwise_fits(info, s) || strided { variant } else { ForwardVariant::Plain }
        }
        ForwardVariant::Winograd { tile } => {
            if winograd::fits(info, s, tile) { variant } else { ForwardVariant::Plain }
        }
        ForwardVariant::ToOne => {
            if !transposed && to_one_fits(s) { variant } else { ForwardVariant::Plain }
        }
        ForwardVariant::Plain => ForwardVariant::Plain,
    }
}

/// Whether conv2d_to_one.comp runs conv `s`: one output channel, stride 1, no dilation
/// or groups; a 1×1 kernel without padding over images of whole quads, or a 3×3 one
/// padded by 1 over rows of whole quads; weights that fit its uniform buffer.
pub(super) fn to_one_fits(s: &Conv2dShape) -> bool {
    let p = &s.params;
    let pointwise = s.kh == 1 && s.kw == 1 && p.padding == 0 && (s.h * s.w).is_multiple_of(4);
    let three = s.kh == 3 && s.kw == 3 && p.padding == 1 && s.w.is_multiple_of(4);
    let weights_fit = s.c_in * s.kh * s.kw <= TO_ONE_WEIGHTS_MAX;
    s.c_out == 1 && p.groups == 1 && p.stride == 1 && p.dilation == 1 && (pointwise || three) && weights_fit
}

/// Weights conv2d_to_one.comp's uniform buffer holds: 16 KiB, the least
/// `maxUniformBufferRange` a device may have. A uniform buffer because lavapipe
/// (Mesa 22.3) reads a storage buffer a lane at a time, in a loop over the lanes, and a
/// uniform one with one gather: through a storage buffer the paper's 32→1 1×1s ran
/// 1.7–2.8× and its 48→1 3×3 2.8× slower (`mvrefine bench convs --pass forward`, three
/// alternating pairs).
const TO_ONE_WEIGHTS_MAX: usize = 4096;

/// Output rows an invocation of conv2d_to_one.comp computes for a 3×3 conv (`ROWS`):
/// each input row then serves three of them (`ROWS_MAX` in the kernel).
const TO_ONE_ROWS: usize = 4;

/// Whether the 1×1 kernel runs conv `s` on this device as it is (stride 1).
pub(super) fn pointwise_fits(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> bool {
    let p = &s.params;
    let fits = s.kh == 1 && s.kw == 1 && p.stride == 1 && p.padding == 0 && s.cin_g().is_multiple_of(4) && s.cout_g().is_multiple_of(4) && (s.h * s.w).is_multiple_of(4);
    fits && subgroup_usable(info)
}

/// Whether the 1×1 kernel runs stride-2 conv `s` forward, reading every other input
/// pixel itself (`STRIDE` 2): output rows of whole quads, input rows of even length.
/// Measured on lavapipe on the paper's stride-2 shortcuts (`mvrefine bench convs --pass
/// forward,grad-input`, three alternating pairs): forward 16→32 2.8× and 32→64 2.0× the
/// two-row kernel, 64→128 1.2× the subsample and 1×1 kernel; the grad input
/// ([`strided_pointwise_grad_input_fits`]) 3.0×, 2.7× and 4.2× the two-row kernel.
pub(super) fn strided_pointwise_fits(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> bool {
    let p = &s.params;
    let fits = s.kh == 1 && s.kw == 1 && p.stride == 2 && p.padding == 0 && s.cin_g().is_multiple_of(4) && s.cout_g().is_multiple_of(4);
    fits && s.wo.is_multiple_of(4) && s.w.is_multiple_of(2) && subgroup_usable(info)
}

/// Whether the transposed 1×1 kernel runs the grad input of stride-2 conv `s`, writing
/// dx whole (`STRIDE` 2: the values at even rows and columns, zeros between): dy's rows
/// of whole quads, x's rows twice as long.
fn strided_pointwise_grad_input_fits(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> bool {
    strided_pointwise_fits(info, s) && s.w == 2 * s.wo
}

/// Where strided 1×1 conv `s` (no padding) runs as a subsample of its input
/// (src/ops/subsample.rs) and a stride-1 1×1 conv through the 1×1 kernel: that conv's
/// shape, if the kernel takes it. The two-row kernel reads one pixel of every `stride`
/// there; the subsample reads them once, then the 1×1 kernel reads four a fetch. The
/// grad weight too, from [`SUBSAMPLE_COUT_MIN_GRAD_WEIGHT`] outputs a group (its kernel
/// then reads the picked pixels over flattened images, [`flattened_pointwise`]).
pub(super) fn subsampled_pointwise(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> Option<Conv2dShape> {
    let p = s.params;
    if s.kh != 1 || s.kw != 1 || p.stride == 1 || p.padding != 0 {
        return None;
    }
    let sub = Conv2dShape { h: s.ho, w: s.wo, params: Conv2dParams { stride: 1, dilation: 1, ..p }, ..*s };
    pointwise_fits(info, &sub).then_some(sub)
}

/// Output channels a group needs for a strided 1×1 conv that the 1×1 kernel cannot read
/// (or write) strided itself to run as a subsample and the 1×1 kernel (forward) and for
/// its grad input to run as the 1×1 kernel and a scatter:
/// the copy costs per input element, the conv per element and output channel. Measured
/// on the paper's stride-2 shortcuts (`mvrefine bench convs --pass forward,grad-input`,
/// four alternating pairs against the two-row kernel): forward 16→32 0.65×, 32→64
/// 0.85×, 64→128 1.79×, 128→256 2.17×; grad input 0.47×, 0.43×, 0.63×, 1.23×.
const SUBSAMPLE_COUT_MIN_FORWARD: usize = 128;
/// The same for the grad input (the 1×1 kernel's grad input, then a scatter).
const SUBSAMPLE_COUT_MIN_GRAD_INPUT: usize = 256;
/// The same for the grad weight over the subsampled input (measured at
/// [`grad_weight_subsampled`]).
const SUBSAMPLE_COUT_MIN_GRAD_WEIGHT: usize = 256;

/// The stride-1 1×1 conv over the subsampled input whose grad weight is that of strided
/// 1×1 conv `s`, where it runs that way: measured against the subgroup grad-weight
/// kernel reading x strided (`mvrefine bench convs --pass grad-weight`, two sets of three
/// alternating pairs): 16→32 @96×288 0.35×, 32→64 @48×144 0.55×, 64→128 @24×72 1.25× and
/// 0.63× (noise), 128→256 @12×36 2.3× and 1.4× (the subsample's stores cost per input
/// pixel, the product per pixel and output channel).
fn grad_weight_subsampled(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> Option<Conv2dShape> {
    subsampled_pointwise(info, s).filter(|sub| sub.cout_g() >= SUBSAMPLE_COUT_MIN_GRAD_WEIGHT)
}

/// Flattened pixels and channels a lane of a 1×1 tile (`PX`, `CPL` in
/// kernels/conv2d_1x1.comp).
pub(super) const POINTWISE_PX: usize = 32;
const POINTWISE_CPL: usize = 4;

/// Tiles (clusters) of the 1×1 kernel: 32 of a plane's `pixels` (flattened) × 32
/// channels each.
fn pointwise_tiles(s: &Conv2dShape, pixels: usize) -> usize {
    s.n * s.params.groups * s.cout_g().div_ceil(SG_LANES * POINTWISE_CPL) * pixels.div_ceil(POINTWISE_PX)
}

/// Loop iterations of one forward (or transposed grad-input) invocation reducing over
/// `channels` input channels (llvmpipe's limit, [`super::LOOP_ITERATIONS_MAX`]): the
/// channel loop, and in the plain and one-row kernels the kernel rows (and columns) in it.
fn reduction_loops(s: &Conv2dShape, channels: usize, variant: ForwardVariant) -> usize {
    match variant {
        ForwardVariant::Plain => channels * (s.kh * (s.kw + 1) + 1) + 1,
        ForwardVariant::Subgroup { .. } => channels * (s.kh + 1) + 1,
        ForwardVariant::Rows { .. } => channels + 1,
        ForwardVariant::Pointwise | ForwardVariant::Winograd { .. } => channels / 4 + 1,
        ForwardVariant::ToOne => channels * 10 + 1,
    }
}

/// The forward variant for a shape on a device: the two-row kernel where it can run
/// and the group has at least 16 output channels (it halves the loads per multiply-add;
/// measured on lavapipe, `mvrefine bench conv2d`), with the channels a tile (32, 24 or
/// 16) that pad the group's least, the most on a tie; otherwise [`shuffle_variant`].
pub fn forward_variant(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> ForwardVariant {
    if to_one_fits(s) {
        return ForwardVariant::ToOne;
    }
    let strided_pays = s.params.stride == 1 || strided_pointwise_fits(info, s) || s.cout_g() >= SUBSAMPLE_COUT_MIN_FORWARD;
    if s.cout_g() >= 2 * SG_LANES && strided_pays && usable_variant(info, s, ForwardVariant::Pointwise, false) == ForwardVariant::Pointwise {
        return ForwardVariant::Pointwise;
    }
    let winograd = ForwardVariant::Winograd { tile: winograd::best_tile(s) };
    if winograd_pays(s) && usable_variant(info, s, winograd, false) == winograd {
        return winograd;
    }
    tiled_variant(info, s)
}

/// Whether Winograd beats the two-row kernel on conv `s`: it saves most of the
/// multiply-adds per pair of input and output channels, and costs its transforms per
/// tile and channel (in or out), so it pays where the pairs per channel,
/// C_in·C_out / (C_in + C_out) per group, are many. Measured on lavapipe (`mvrefine bench
/// convs --pass forward,grad-input`, alternated with the two-row kernel): with F(2×2)
/// alone 1.07–3.5× at 28 or more, 0.4–1.05× below; with F(4×4) on the larger images
/// (`best_tile`), lowering the bound from 28 to 12 gained 1.15–1.20× on 48→48 @96×288
/// (24 pairs a channel), 1.19–1.25× on 64→32 (21.3), 1.43–1.52× on 128→32 (25.6), and
/// 0.94–1.26× on 32→32 (16): so 20.
fn winograd_pays(s: &Conv2dShape) -> bool {
    let (ci, co) = (s.cin_g(), s.cout_g());
    ci * co >= WINOGRAD_PAIRS_PER_CHANNEL * (ci + co)
}

const WINOGRAD_PAIRS_PER_CHANNEL: usize = 20;

/// [`forward_variant`] without the 1×1 kernel: the two-row kernel where it can run and
/// the group has at least 16 output channels, else [`shuffle_variant`].
fn tiled_variant(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> ForwardVariant {
    let c = s.cout_g();
    if c >= 2 * SG_LANES {
        let padded = |cpl: usize| c.div_ceil(SG_LANES * cpl) * SG_LANES * cpl;
        let cpl = [4, 3, 2].into_iter().min_by_key(|&cpl| padded(cpl)).unwrap_or(2);
        let rows = ForwardVariant::Rows { px: 16, cpl };
        if usable_variant(info, s, rows, false) == rows {
            return rows;
        }
    }
    shuffle_variant(info, s)
}

/// The one-row subgroup kernel's variant for a shape on a device (the plain kernel
/// where it cannot run). Larger tiles amortise the per-lane (gathered) loads better on lavapipe: rows of 32
/// pixels where the input window fits (strides 1 and 2 at k ≤ 7), with 32 or 16
/// channels a tile where the group has that many; 8 pixels × 16 or 32 channels
/// otherwise (wide dilations). Measured on lavapipe (subgroup size 8), `mvrefine bench conv2d`.
pub fn shuffle_variant(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> ForwardVariant {
    let c = s.cout_g();
    let cpl = [4, 2].into_iter().find(|&cpl| c >= cpl * SG_LANES).unwrap_or(1);
    let wide = ForwardVariant::Subgroup { px: 32, cpl };
    if usable_variant(info, s, wide, false) == wide {
        return wide;
    }
    usable_variant(info, s, ForwardVariant::Subgroup { px: 8, cpl: if c >= 4 * SG_LANES { 4 } else { 2 } }, false)
}

/// `y = conv2d(x, weight) + bias` into `y` of shape `[N, C_out, ho, wo]`.
pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, params: Conv2dParams, y: &Tensor) -> Result<()> {
    forward_into_variant(rec, x, weight, bias, params, y, None)
}

/// As [`forward_into`] with the variant forced (`None`: [`forward_variant`]'s); a
/// subgroup variant that cannot run the shape on the device runs as the plain one.
pub fn forward_into_variant(
    rec: &mut Recorder<'_>,
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    params: Conv2dParams,
    y: &Tensor,
    variant: Option<ForwardVariant>,
) -> Result<()> {
    let op = "conv2d";
    let s = Conv2dShape::new(op, x.dims(), weight.dims(), params)?;
    x.expect_dtype(op, DType::F32)?;
    weight.expect_dtype(op, DType::F32)?;
    expect_dims(op, "output y", y, &s.y_dims())?;
    if let Some(b) = bias {
        expect_dims(op, "bias [C_out]", b, &[s.c_out])?;
    }
    let info = rec.device_info();
    let variant = match variant {
        Some(v) => usable_variant(info, &s, v, false),
        None => forward_variant(info, &s),
    };
    super::loop_budget(op, || format!("C_in/groups = {} with a {}x{} kernel ({variant})", s.cin_g(), s.kh, s.kw), reduction_loops(&s, s.cin_g(), variant))?;
    if let ForwardVariant::Winograd { tile } = variant {
        return winograd::forward(rec, x, weight, bias, &s, tile, y);
    }
    let direct = strided_pointwise_fits(info, &s);
    if let Some(sub) = subsampled_pointwise(info, &s).filter(|_| variant == ForwardVariant::Pointwise && !direct) {
        let picked = rec.tensor(&sub.x_dims(), DType::F32)?;
        super::subsample::forward_into(rec, x, s.params.stride, &picked)?;
        return forward_into_variant(rec, &picked, weight, bias, sub.params, y, Some(ForwardVariant::Pointwise));
    }
    let (kernel, spec, invocations) = match variant {
        ForwardVariant::Plain => {
            let kernel = if bias.is_some() { ids::CONV2D_BIAS } else { ids::CONV2D_NOBIAS };
            (kernel, Vec::new(), s.n * s.params.groups * s.cout_g().div_ceil(CH_BLOCK) * s.ho * s.wo.div_ceil(PX_BLOCK))
        }
        ForwardVariant::Rows { px, cpl } => {
            let Some(((Some([with_bias, without]), _), quads)) = rows_kernels_for(&s, px, cpl) else {
                return Err(Error::Invalid(format!("{op}: no two-row forward tile {px}x{cpl}")));
            };
            let kernel = if bias.is_some() { with_bias } else { without };
            let spec = rows_spec(info, &s, 1, quads);
            let tiles = s.n * s.params.groups * s.cout_g().div_ceil(SG_LANES * cpl) * s.ho.div_ceil(ROWS_OUT) * s.wo.div_ceil(px);
            (kernel, spec, tiles * SG_LANES)
        }
        ForwardVariant::Subgroup { px, cpl } => {
            let (with_bias, without) = subgroup_kernels(px, cpl).ok_or_else(|| Error::Invalid(format!("{op}: no subgroup tile {px}x{cpl}")))?;
            let kernel = if bias.is_some() { with_bias } else { without };

            let p = &s.params;
            let whole = cluster_is_subgroup(info);
            let spec = [s.kh, s.kw, p.stride, p.dilation, whole, 1, 0].map(|v| v as u32).to_vec();
            let tiles = s.n * p.groups * s.cout_g().div_ceil(SG_LANES * cpl) * s.ho * s.wo.div_ceil(px);
            (kernel, spec, tiles * SG_LANES)
        }
        ForwardVariant::Pointwise => {
            let kernel = if bias.is_some() { ids::CONV2D_1X1_BIAS } else { ids::CONV2D_1X1_NOBIAS };
            (kernel, vec![cluster_is_subgroup(info) as u32, s.params.stride as u32], pointwise_tiles(&s, s.ho * s.wo) * SG_LANES)
        }
        ForwardVariant::ToOne => {
            let kernel = if bias.is_some() { ids::CONV2D_TO_ONE_BIAS } else { ids::CONV2D_TO_ONE_NOBIAS };
            let rows = if s.kh == 1 { 1 } else { TO_ONE_ROWS };
            let quads = if s.kh == 1 { s.h * s.w / 4 } else { s.h.div_ceil(rows) * s.w / 4 };
            (kernel, vec![s.kh as u32, rows as u32], s.n * quads)
        }
        ForwardVariant::Winograd { .. } => unreachable!("recorded above"),
    };
    let mut bindings = vec![x, weight, y];
    bindings.extend(bias);
    launch(rec, kernel, &spec, &bindings, &s.push(), workgroups_for(kernel, invocations))
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, params: Conv2dParams) -> Result<Tensor> {
    let s = Conv2dShape::new("conv2d", x.dims(), weight.dims(), params)?;
    let y = rec.tensor(&s.y_dims(), DType::F32)?;
    forward_into(rec, x, weight, bias, params, &y)?;
    Ok(y)
}

/// `dx` (shape of the forward's input) from the upstream gradient `dy` and the weight.
pub fn grad_input_into(rec: &mut Recorder<'_>, dy: &Tensor, weight: &Tensor, params: Conv2dParams, dx: &Tensor) -> Result<()> {
    grad_input_into_variant(rec, dy, weight, params, dx, None)
}

/// The grad-input as a stride-1 forward conv of dy upsampled by the stride (the
/// subgroup kernel's TRANSPOSED variants): channels swapped, padding dilation·(k − 1) −
/// padding, output the input size (`h`, `w` here are dy's real size; the kernel reads
/// the upsampled positions); `None` where that is no conv of this form (non-square
/// kernel, padding wider than the dilated kernel).
fn transposed(s: &Conv2dShape) -> Option<Conv2dShape> {
    let p = s.params;
    let span = p.dilation * (s.kh - 1);
    if s.kh != s.kw || p.padding > span {
        return None;
    }
    let params = Conv2dParams { stride: 1, padding: span - p.padding, ..p };
    Some(Conv2dShape { n: s.n, c_in: s.c_out, h: s.ho, w: s.wo, c_out: s.c_in, kh: s.kh, kw: s.kw, ho: s.h, wo: s.w, params })
}

/// The stride-1 1×1 conv whose grad input, scattered back, is the grad input of strided
/// 1×1 conv `s` ([`subsampled_pointwise`]), where it runs that way: forced to the 1×1
/// kernel, or by default from [`SUBSAMPLE_COUT_MIN_GRAD_INPUT`] outputs a group.
fn grad_input_subsampled(info: &crate::vk::DeviceInfo, s: &Conv2dShape, forced: Option<ForwardVariant>) -> Option<Conv2dShape> {
    let chosen = |sub: &Conv2dShape| forced == Some(ForwardVariant::Pointwise) || forced.is_none() && sub.cout_g() >= SUBSAMPLE_COUT_MIN_GRAD_INPUT;
    subsampled_pointwise(info, s).filter(chosen)
}

/// The variant that runs the grad input of conv `s` as the transposed conv `t`:
/// `forced` where it can run, else [`forward_variant`]'s for `t`; then what the kernels
/// read decides: the 1×1 and Winograd kernels read no upsampled input (strided convs
/// take [`tiled_variant`]'s), the two-row kernel inputs upsampled by 1 or 2 only (its
/// tiles start at even rows, so it cannot skip the zeros of other factors). Unless
/// forced, 32-pixel two-row tiles where [`wide_tiles_pay`].
fn grad_input_variant(info: &crate::vk::DeviceInfo, s: &Conv2dShape, t: &Conv2dShape, forced: Option<ForwardVariant>) -> ForwardVariant {
    let variant = match forced {
        Some(v) => usable_variant(info, t, v, true),
        None => forward_variant(info, t),
    };
    let variant = match variant {
        ForwardVariant::Pointwise | ForwardVariant::Winograd { .. } if s.params.stride != 1 => tiled_variant(info, t),
        // A transposed conv to one channel (a conv from one): no transposed to-one kernel.
        ForwardVariant::ToOne => tiled_variant(info, t),
        v => v,
    };
    let variant = match variant {
        ForwardVariant::Rows { px: 16, cpl } if forced.is_none() && wide_tiles_pay(s, t) => usable_variant(info, t, ForwardVariant::Rows { px: 32, cpl }, true),
        v => v,
    };
    if matches!(variant, ForwardVariant::Rows { .. }) && s.params.stride > 2 { shuffle_variant(info, t) } else { variant }
}

/// As [`grad_input_into`] with the variant forced (`None`: the one the transposed
/// shape gets from [`forward_variant`]); shapes without a transposed form, or whose
/// variant cannot run, run the plain gather kernel.
pub fn grad_input_into_variant(
    rec: &mut Recorder<'_>,
    dy: &Tensor,
    weight: &Tensor,
    params: Conv2dParams,
    dx: &Tensor,
    variant: Option<ForwardVariant>,
) -> Result<()> {
    let op = "conv2d_grad_input";
    let s = Conv2dShape::new(op, dx.dims(), weight.dims(), params)?;
    dx.expect_dtype(op, DType::F32)?;
    weight.expect_dtype(op, DType::F32)?;
    expect_dims(op, "upstream gradient dy", dy, &s.y_dims())?;
    let info = rec.device_info();
    // A stride-2 1×1 conv whose dx the transposed 1×1 kernel writes whole runs through it
    // (below); other strided 1×1 convs as a subsample and a 1×1 conv: the 1×1 conv's
    // grad input, scattered back with zeros between.
    let strided_pointwise = matches!(variant, None | Some(ForwardVariant::Pointwise)) && strided_pointwise_grad_input_fits(info, &s);
    if let Some(sub) = grad_input_subsampled(info, &s, variant).filter(|_| !strided_pointwise) {
        let picked = rec.tensor(&sub.x_dims(), DType::F32)?;
        grad_input_into_variant(rec, dy, weight, sub.params, &picked, Some(ForwardVariant::Pointwise))?;
        return super::subsample::backward_into(rec, &picked, s.params.stride, dx);
    }
    if let Some(t) = transposed(&s) {
        let variant = if strided_pointwise { ForwardVariant::Pointwise } else { grad_input_variant(info, &s, &t, variant) };
        if variant != ForwardVariant::Plain {
            let what = || format!("C_out/groups = {} with a {}x{} kernel ({variant})", s.cout_g(), s.kh, s.kw);
            super::loop_budget(op, what, reduction_loops(&t, t.cin_g(), variant))?;
        }
        if let ForwardVariant::Winograd { tile } = variant {
            return winograd::grad_input(rec, dy, weight, &s, &t, tile, dx);
        }
        if variant == ForwardVariant::Pointwise {
            // Tiles over dy's pixels (at stride 1 also dx's); at stride 2 (`STRIDE`) the
            // kernel writes them to dx's even rows and columns, zeros between.
            let spec = [cluster_is_subgroup(info) as u32, s.params.stride as u32];
            let invocations = pointwise_tiles(&t, t.h * t.w) * SG_LANES;
            return launch(rec, ids::CONV2D_1X1_T, &spec, &[dy, weight, dx], &t.push(), workgroups_for(ids::CONV2D_1X1_T, invocations));
        }
        if let ForwardVariant::Rows { px, cpl } = variant {
            let Some(((_, kernel), quads)) = rows_kernels_for(&t, px, cpl) else {
                return Err(Error::Invalid(format!("{op}: no two-row tile {px}x{cpl}")));
            };
            let spec = rows_spec(info, &t, s.params.stride, quads);
            let tiles = t.n * t.params.groups * t.cout_g().div_ceil(SG_LANES * cpl) * t.ho.div_ceil(ROWS_OUT) * t.wo.div_ceil(px);
            return launch(rec, kernel, &spec, &[dy, weight, dx], &t.push(), workgroups_for(kernel, tiles * SG_LANES));
        }
        if let ForwardVariant::Subgroup { px, cpl } = variant {
            let kernel = match (px, cpl) {
                (8, 2) => ids::CONV2D_SG_T8C2,
                (8, 4) => ids::CONV2D_SG_T8C4,
                (32, 1) => ids::CONV2D_SG_T32C1,
                (32, 2) => ids::CONV2D_SG_T32C2,
                _ => ids::CONV2D_SG_T32C4,
            };
            let whole = cluster_is_subgroup(info);
            let spec = [t.kh, t.kw, 1, t.params.dilation, whole, s.params.stride, t.params.padding % 2].map(|v| v as u32);
            let tiles = t.n * t.params.groups * t.cout_g().div_ceil(SG_LANES * cpl) * t.ho * t.wo.div_ceil(px);
            return launch(rec, kernel, &spec, &[dy, weight, dx], &t.push(), workgroups_for(kernel, tiles * SG_LANES));
        }
    }
    let what = || format!("C_out/groups = {} with a {}x{} kernel", s.cout_g(), s.kh, s.kw);
    super::loop_budget(op, what, reduction_loops(&s, s.cout_g(), ForwardVariant::Plain))?;
    let blocks = s.n * s.params.groups * s.cin_g().div_ceil(CH_BLOCK) * s.h * s.w.div_ceil(PX_BLOCK);
    // The stride is a specialization constant of the kernel.
    let spec = [s.params.stride as u32];
    launch(rec, ids::CONV2D_GRAD_INPUT, &spec, &[dy, weight, dx], &s.push(), workgroups_for(ids::CONV2D_GRAD_INPUT, blocks))
}

/// As [`grad_input_into`]; `x_dims` is the forward's input shape (with stride 2 several
/// input sizes give the same output size).
pub fn grad_input(rec: &mut Recorder<'_>, dy: &Tensor, weight: &Tensor, params: Conv2dParams, x_dims: &[usize]) -> Result<Tensor> {
    Conv2dShape::new("conv2d_grad_input", x_dims, weight.dims(), params)?;
    let dx = rec.tensor(x_dims, DType::F32)?;
    grad_input_into(rec, dy, weight, params, &dx)?;
    Ok(dx)
}

/// How the weight gradient runs: the plain kernel (conv2d_grad_weight.comp, any
/// device) or the subgroup kernel (conv2d_grad_weight_sg.comp: output channels on
/// lanes, `cpl` per lane, inputs broadcast by `subgroupShuffle`, tiles of `px` pixels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GradWeightVariant {
    Plain,
    Subgroup { px: usize, cpl: usize },
    /// Winograd with `tile`×`tile` output tiles (src/ops/conv2d/winograd.rs): the
    /// products' gradient is a 1×1 conv's grad weight, itself a subgroup variant.
    Winograd { tile: usize },
    /// 1×1 convs to one output channel: conv2d_to_one_grad_weight.comp (pixels on
    /// lanes, a workgroup's sums added in shared memory).
    ToOne,
}

impl std::fmt::Display for GradWeightVariant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GradWeightVariant::Plain => write!(f, "plain"),
            GradWeightVariant::Subgroup { px, cpl } => write!(f, "subgroup px{px} c{}", SG_LANES * cpl),
            GradWeightVariant::Winograd { tile } => write!(f, "winograd f{tile}"),
            GradWeightVariant::ToOne => write!(f, "to one"),
        }
    }
}

/// The subgroup grad-weight tiles (pixels, channels per lane); kernel-test checks each.
pub const GRAD_WEIGHT_TILES: [(usize, usize); 6] = [(8, 1), (8, 2), (8, 4), (32, 1), (32, 2), (32, 4)];

fn grad_weight_kernel(px: usize, cpl: usize) -> Option<KernelId> {
    match (px, cpl) {
        (8, 1) => Some(ids::CONV2D_GRAD_WEIGHT_SG_P8C1),
        (8, 2) => Some(ids::CONV2D_GRAD_WEIGHT_SG_P8C2),
        (8, 4) => Some(ids::CONV2D_GRAD_WEIGHT_SG_P8C4),
        (32, 1) => Some(ids::CONV2D_GRAD_WEIGHT_SG_P32C1),
        (32, 2) => Some(ids::CONV2D_GRAD_WEIGHT_SG_P32C2),
        (32, 4) => Some(ids::CONV2D_GRAD_WEIGHT_SG_P32C4),
        _ => None,
    }
}

/// Most rows (ci, ky) a grad-weight block takes (`ROWS_MAX` in
/// conv2d_grad_weight_sg.comp) and most accumulators a lane holds: larger blocks load
/// less per multiply-add, and the spills cost less than the loads they save on lavapipe
/// (`mvrefine bench conv2d_grad_weight`: at 40, 21–36 GFLOP/s on the 3×3 cases; at 96, 30–49).
const GW_ROWS_MAX: usize = 8;
const GW_ACCUMULATORS: usize = 96;
/// Clusters (of 8 lanes) a grad-weight launch aims for, splitting the output rows into
/// chunks where the blocks alone are fewer: both lavapipe threads stay busy to the end,
/// while chunks stay long enough to amortise storing their partial sums (256 made the
/// stride-2 case 33 → 23 GFLOP/s at 96 accumulators).
const GW_CLUSTERS: usize = 128;

/// Most tiles one cluster loops over: llvmpipe silently ends every loop of an invocation
/// after 65535 iterations in all (`LP_MAX_TGSI_LOOP_ITERATIONS`), so large images are
/// split into more chunks.
const GW_TILES_MAX: usize = 16384;

/// The block and chunking of a subgroup grad-weight launch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct GradWeightPlan {
    px: usize,
    cpl: usize,
    rows: usize,
    chunks: usize,
}

impl GradWeightPlan {
    fn new(s: &Conv2dShape, px: usize, cpl: usize) -> GradWeightPlan {
        let kt = s.cin_g() * s.kh;
        let rows = (GW_ACCUMULATORS / (cpl * s.kw)).clamp(1, GW_ROWS_MAX).min(kt);
        let blocks = s.params.groups * s.cout_g().div_ceil(SG_LANES * cpl) * kt.div_ceil(rows);
        let tiles = s.n * s.ho * s.wo.div_ceil(px);
        let chunks = GW_CLUSTERS.div_ceil(blocks).max(tiles.div_ceil(GW_TILES_MAX)).clamp(1, tiles);
        GradWeightPlan { px, cpl, rows, chunks }
    }

    fn clusters(&self, s: &Conv2dShape) -> usize {
        self.chunks * s.params.groups * s.cout_g().div_ceil(SG_LANES * self.cpl) * (s.cin_g() * s.kh).div_ceil(self.rows)
    }

    /// Estimated cost per useful multiply-add on lavapipe (in FMA times): the FMA, its
    /// share of a shuffle, and of the texel gathers (about 20 FMAs each: the dy values
    /// of a tile and the input windows), times the work wasted on padding lanes, rows
    /// and pixels.
    fn cost(&self, s: &Conv2dShape) -> f64 {
        let (px, cpl, rows) = (self.px as f64, self.cpl as f64, self.rows as f64);
        let window = (self.px - 1) * s.params.stride + (s.kw - 1) * s.params.dilation + 1;
        let gathers = cpl * px + rows * window.div_ceil(SG_LANES) as f64;
        let fmas = cpl * rows * s.kw as f64 * px;
        let waste = |n: usize, tile: usize| (n.div_ceil(tile) * tile) as f64 / n as f64;
        let wasted = waste(s.cout_g(), SG_LANES * self.cpl) * waste(s.cin_g() * s.kh, self.rows) * waste(s.wo, self.px);
        (1.0 + 1.0 / cpl + 20.0 * gathers / fmas) * wasted
    }
}

/// `variant` if it can run this shape on this device, else the plain kernel.
fn usable_grad_weight(info: &crate::vk::DeviceInfo, s: &Conv2dShape, variant: GradWeightVariant) -> GradWeightVariant {
    match variant {
        GradWeightVariant::Subgroup { px, cpl } => {
            let window = (px - 1) * s.params.stride + (s.kw - 1) * s.params.dilation + 1;
            let fits = grad_weight_kernel(px, cpl).is_some() && s.kw <= SG_KW_MAX && window <= SG_LANES * SG_XR_MAX;
            if fits && subgroup_usable(info) { variant } else { GradWeightVariant::Plain }
        }
        GradWeightVariant::Winograd { tile } => {
            if winograd::fits(info, s, tile) { variant } else { GradWeightVariant::Plain }
        }
        GradWeightVariant::ToOne => {
            if s.kh == 1 && to_one_fits(s) { variant } else { GradWeightVariant::Plain }
        }
        GradWeightVariant::Plain => GradWeightVariant::Plain,
    }
}

/// Workgroups a to-one grad weight aims for (input-channel blocks × chunks of the
/// pixels), so that both lavapipe threads stay busy to the end; input channels a
/// workgroup takes (`CB` in conv2d_to_one_grad_weight.comp).
const TO_ONE_GW_WORKGROUPS: usize = 64;
const TO_ONE_GW_CHANNELS: usize = 8;
/// Quads an invocation adds at least before a chunk is split off: each workgroup ends
/// in a tree of barriers (lavapipe switches its invocations at each), which cost more
/// than the small images' work (at 64 workgroups regardless, 6×18 took 1.6 ms, not 0.2).
const TO_ONE_GW_QUADS_MIN: usize = 16;

/// Output channels a group needs for the grad weight to run as Winograd (besides
/// [`winograd_pays`]). Measured on lavapipe (`mvrefine bench convs --pass grad-weight`,
/// four alternating pairs with the subgroup kernel, each corrected by the convs neither
/// changes; medians): 1.05–1.59× on every paper conv with 48 or more (64→64 @24×72 1.31,
/// 256→256 @6×18 1.18, 256→256 @12×36 1.59, 48→48 @96×288 1.13), but 0.55–0.85× on the
/// attention scorer's 64, 128 and 256 → 32 (16 images; 512→32 1.19), whose direct kernel
/// fills its 32-channel tiles exactly.
const WINOGRAD_GRAD_WEIGHT_COUT_MIN: usize = 48;

/// A 1×1 conv of stride 1 without padding as one of a single row of h·w pixels (the
/// same memory): its grad weight is a product over the flattened pixels, so the
/// grad-weight tiles then run on past the ends of image rows, and dy is read in quads
/// wherever h·w is a multiple of 4 (at 6×18, rows of 18 wasted a quarter of every
/// third tile and read dy a float a fetch). Chunks split the tiles, not the rows, so
/// one row of a whole image loses no parallelism.
pub(super) fn flattened_pointwise(s: &Conv2dShape) -> Option<Conv2dShape> {
    let p = &s.params;
    let pointwise = s.kh == 1 && s.kw == 1 && p.stride == 1 && p.padding == 0 && s.h > 1;
    pointwise.then_some(Conv2dShape { h: 1, w: s.h * s.w, ho: 1, wo: s.h * s.w, ..*s })
}

/// Refuses `units` (tiles, quads) in `chunks` chunks where the kernels' 32-bit bounds
/// of a chunk (chunk · units / chunks) would overflow: only on devices whose storage
/// buffers pass 128 MiB.
fn chunk_bounds_fit(op: &str, units: usize, chunks: usize) -> Result<()> {
    if (units as u64) * (chunks as u64 + 1) > u64::from(u32::MAX) {
        return Err(Error::Invalid(format!("{op}: {units} tiles of the output in {chunks} chunks overflow the kernel's 32-bit indices; split the batch")));
    }
    Ok(())
}

/// The grad-weight variant for a shape on a device: Winograd where it pays (the
/// forward's bound and [`WINOGRAD_GRAD_WEIGHT_COUT_MIN`]) and fits, else the subgroup
/// tile of least estimated cost ([`GradWeightPlan::cost`]) where the subgroup kernel
/// can run.
pub fn grad_weight_variant(info: &crate::vk::DeviceInfo, s: &Conv2dShape) -> GradWeightVariant {
    // What runs: a strided 1×1 over its subsampled input, a 1×1 over flattened images.
    let s = &grad_weight_subsampled(info, s).unwrap_or(*s);
    let s = &flattened_pointwise(s).unwrap_or(*s);
    if usable_grad_weight(info, s, GradWeightVariant::ToOne) == GradWeightVariant::ToOne {
        return GradWeightVariant::ToOne;
    }
    let winograd = GradWeightVariant::Winograd { tile: winograd::best_tile(s) };
    if winograd_pays(s) && s.cout_g() >= WINOGRAD_GRAD_WEIGHT_COUT_MIN && usable_grad_weight(info, s, winograd) == winograd {
        return winograd;
    }
    GRAD_WEIGHT_TILES
        .iter()
        .map(|&(px, cpl)| GradWeightVariant::Subgroup { px, cpl })
        .filter(|&v| usable_grad_weight(info, s, v) == v)
        .min_by(|a, b| {
            let cost = |v: &GradWeightVariant| match *v {
                GradWeightVariant::Subgroup { px, cpl } => GradWeightPlan::new(s, px, cpl).cost(s),
                GradWeightVariant::Plain | GradWeightVariant::Winograd { .. } | GradWeightVariant::ToOne => f64::INFINITY,
            };
            cost(a).total_cmp(&cost(b))
        })
        .unwrap_or(GradWeightVariant::Plain)
}

/// `dweight` (shape of the weight) from the forward's input `x` and `dy`.
pub fn grad_weight_into(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, params: Conv2dParams, dweight: &Tensor) -> Result<()> {
    grad_weight_into_variant(rec, x, dy, params, dweight, None)
}

/// As [`grad_weight_into`] with the variant forced (`None`: [`grad_weight_variant`]'s);
/// a subgroup variant that cannot run the shape on the device runs as the plain one.
pub fn grad_weight_into_variant(
    rec: &mut Recorder<'_>,
    x: &Tensor,
    dy: &Tensor,
    params: Conv2dParams,
    dweight: &Tensor,
    variant: Option<GradWeightVariant>,
) -> Result<()> {
    let op = "conv2d_grad_weight";
    let s = Conv2dShape::new(op, x.dims(), dweight.dims(), params)?;
    x.expect_dtype(op, DType::F32)?;
    dweight.expect_dtype(op, DType::F32)?;
    expect_dims(op, "upstream gradient dy", dy, &s.y_dims())?;
    // A strided 1×1 conv: the grad weight of a stride-1 1×1 conv over the subsampled x.
    if let Some(sub) = grad_weight_subsampled(rec.device_info(), &s).filter(|_| variant.is_none()) {
        let picked = rec.tensor(&sub.x_dims(), DType::F32)?;
        super::subsample::forward_into(rec, x, s.params.stride, &picked)?;
        return grad_weight_into_variant(rec, &picked, dy, sub.params, dweight, None);
    }
    let flat = flattened_pointwise(&s);
    let (x, dy, s) = match flat {
        Some(f) => (&x.reshape(&f.x_dims())?, &dy.reshape(&f.y_dims())?, f),
        None => (x, dy, s),
    };
    let info = rec.device_info();
    let variant = match variant {
        Some(v) => usable_grad_weight(info, &s, v),
        None => grad_weight_variant(info, &s),
    };
    if let GradWeightVariant::Winograd { tile } = variant {
        return winograd::grad_weight(rec, x, dy, &s, tile, dweight);
    }
    if variant == GradWeightVariant::ToOne {
        let kernel = ids::CONV2D_TO_ONE_GRAD_WEIGHT;
        let wg = kernel.info().workgroup_size[0] as usize;
        let (cblocks, quads) = (s.c_in.div_ceil(TO_ONE_GW_CHANNELS), s.n * s.h * s.w / 4);
        let chunks = TO_ONE_GW_WORKGROUPS.div_ceil(cblocks).min(quads / (wg * TO_ONE_GW_QUADS_MIN)).max(quads.div_ceil(wg * super::LOOP_ITERATIONS_MAX / 2)).max(1);
        super::loop_budget(op, || format!("N·h·w = {} pixels ({variant})", 4 * quads), quads.div_ceil(chunks * wg) + 10)?;
        chunk_bounds_fit(op, quads, chunks)?;
        let push = ConvPush { chunks: chunks as u32, ..s.push() };
        let workgroups = workgroups_for(kernel, cblocks * chunks * wg);
        if chunks == 1 {
            return launch(rec, kernel, &[], &[x, dy, dweight], &push, workgroups);
        }
        let partial = rec.tensor(&[chunks, s.c_in], DType::F32)?;
        launch(rec, kernel, &[], &[x, dy, &partial], &push, workgroups)?;
        return super::sum_chunks(rec, &partial, dweight, s.c_in, chunks);
    }
    if let GradWeightVariant::Subgroup { px, cpl } = variant {
        let plan = GradWeightPlan::new(&s, px, cpl);
        chunk_bounds_fit(op, s.n * s.ho * s.wo.div_ceil(px), plan.chunks)?;
        let kernel = grad_weight_kernel(px, cpl).ok_or_else(|| Error::Invalid(format!("{op}: no subgroup tile {px}x{cpl}")))?;
        let whole = cluster_is_subgroup(info);
        let p = &s.params;
        // dy read four pixels a fetch where its rows are whole quads.
        let dy_quads = s.wo.is_multiple_of(4);
        let spec = [s.kw, p.stride, p.dilation, whole, plan.rows, usize::from(dy_quads)].map(|v| v as u32);
        let workgroups = workgroups_for(kernel, plan.clusters(&s) * SG_LANES);
        let push = ConvPush { chunks: plan.chunks as u32, ..s.push() };
        if plan.chunks == 1 {
            return launch(rec, kernel, &spec, &[x, dy, dweight, dy], &push, workgroups);
        }
        let per_chunk = dweight.numel();
        let partial = rec.tensor(&[plan.chunks, per_chunk], DType::F32)?;
        launch(rec, kernel, &spec, &[x, dy, &partial, dy], &push, workgroups)?;
        return super::sum_chunks(rec, &partial, dweight, per_chunk, plan.chunks);
    }
    // A block per (block of output channels, `cis` input channels of the group, `rows`
    // kernel rows), `split` invocations per block; stride, kernel width, rows, split and
    // cis are specialization constants.
    let rows = if GRAD_WEIGHT_OC_BLOCK * s.kh * s.kw <= GRAD_WEIGHT_MAX_BLOCK { s.kh } else { 1 };
    let fit = GRAD_WEIGHT_MAX_BLOCK / (GRAD_WEIGHT_OC_BLOCK * rows * s.kw);
    let cis = [8, 4, 2].into_iter().find(|&c| c <= fit && c <= s.cin_g()).unwrap_or(1);
    let blocks = s.params.groups * s.cout_g().div_ceil(GRAD_WEIGHT_OC_BLOCK) * s.cin_g().div_ceil(cis) * (s.kh / rows);
    let split = grad_weight_split(s.n * s.ho * s.wo);
    let wg = ids::CONV2D_GRAD_WEIGHT.info().workgroup_size[0] as usize;
    let shared_bytes = GRAD_WEIGHT_OC_BLOCK * cis * rows * s.kw * wg * 4;
    let limit = rec.device_info().max_shared_memory_bytes as usize;
    if shared_bytes > limit {
        return Err(Error::Invalid(format!(
            "{op}: a kernel {} wide needs {shared_bytes} bytes of workgroup memory, more than the device's {limit}",
            s.kw
        )));
    }
    let positions = (s.n * s.ho * s.wo).div_ceil(split);
    super::loop_budget(op, || format!("N·ho·wo = {} output positions", s.n * s.ho * s.wo), positions * (cis * (rows * (s.kw + 1) + 1) + 2) + 1)?;
    let per_workgroup = wg / split;
    let spec = [s.params.stride as u32, s.kw as u32, rows as u32, split as u32, cis as u32];
    launch(rec, ids::CONV2D_GRAD_WEIGHT, &spec, &[x, dy, dweight], &s.push(), blocks.div_ceil(per_workgroup))
}

/// Invocations that share a block of the weight gradient, for `positions` = N·ho·wo
/// terms per weight: a power of two, so that each adds at least
/// [`GRAD_WEIGHT_POSITIONS`] positions, at most the workgroup size.
fn grad_weight_split(positions: usize) -> usize {
    let wg = ids::CONV2D_GRAD_WEIGHT.info().workgroup_size[0] as usize;
    let mut split = 1;
    while split < wg && positions / (2 * split) >= GRAD_WEIGHT_POSITIONS {
        split *= 2;
    }
    split
}

/// Output positions that one invocation of the grad-weight kernel adds, at least.
const GRAD_WEIGHT_POSITIONS: usize = 64;

pub fn grad_weight(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, params: Conv2dParams, weight_dims: &[usize]) -> Result<Tensor> {
    Conv2dShape::new("conv2d_grad_weight", x.dims(), weight_dims, params)?;
    let dweight = rec.tensor(weight_dims, DType::F32)?;
    grad_weight_into(rec, x, dy, params, &dweight)?;
    Ok(dweight)
}

/// `dbias[o] = Σ_{b, y, x} dy[b, o, y, x]` into `dbias` of shape `[C_out]`.
pub fn grad_bias_into(rec: &mut Recorder<'_>, dy: &Tensor, dbias: &Tensor) -> Result<()> {
    let op = "conv2d_grad_bias";
    let [n, c_out, ho, wo] = dims4(op, "upstream gradient dy [N, C_out, ho, wo]", dy.dims())?;
    dy.expect_dtype(op, DType::F32)?;
    expect_dims(op, "dbias [C_out]", dbias, &[c_out])?;
    // One workgroup per output channel, each invocation adding every 64th value of each
    // of the N planes.
    let wg = ids::CONV2D_GRAD_BIAS.info().workgroup_size[0] as usize;
    super::loop_budget(op, || format!("N = {n} planes of ho·wo = {}", ho * wo), n * ((ho * wo).div_ceil(wg) + 1) + 1)?;
    // The kernel reads n, c_out, ho and wo only.
    let (n, c_out, ho, wo) = (n as u32, c_out as u32, ho as u32, wo as u32);
    let push = ConvPush { n, c_out, ho, wo, ..bytemuck::Zeroable::zeroed() };
    launch(rec, ids::CONV2D_GRAD_BIAS, &[], &[dy, dbias], &push, c_out as usize)
}

pub fn grad_bias(rec: &mut Recorder<'_>, dy: &Tensor) -> Result<Tensor> {
    let [_, c_out, _, _] = dims4("conv2d_grad_bias", "upstream gradient dy [N, C_out, ho, wo]", dy.dims())?;
    let dbias = rec.tensor(&[c_out], DType::F32)?;
    grad_bias_into(rec, dy, &dbias)?;
    Ok(dbias)
}


struct Conv2dBackward {
    x: Tensor,
    weight: Tensor,
    params: Conv2dParams,
}

impl Backward for Conv2dBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let dx = if needs[0] { Some(grad_input(rec, dy, &self.weight, self.params, self.x.dims())?) } else { None };
        let dw = if needs[1] { Some(grad_weight(rec, &self.x, dy, self.params, self.weight.dims())?) } else { None };
        let mut grads = vec![dx, dw];
        if needs.len() == 3 {
            grads.push(if needs[2] { Some(grad_bias(rec, dy)?) } else { None });
        }
        Ok(grads)
    }
}

/// conv2d on the tape (inputs x, weight and, if given, bias).
pub fn conv2d_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, weight: &Var, bias: Option<&Var>, params: Conv2dParams) -> Result<Var> {
    let y = forward(rec, x.value(), weight.value(), bias.map(Var::value), params)?;
    let mut inputs = vec![x, weight];
    inputs.extend(bias);
    Ok(tape.record(&inputs, y, || Conv2dBackward { x: x.value().clone(), weight: weight.value().clone(), params }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error(x: &[usize], weight: &[usize], params: Conv2dParams) -> String {
        match Conv2dShape::new("conv2d", x, weight, params) {
            Ok(s) => panic!("expected an error for x {x:?}, weight {weight:?}, {params:?}; got {s:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn impossible_shapes_and_params_are_clear_errors() {
        let p = Conv2dParams::default();
        let e = error(&[1, 6, 8, 8], &[4, 1, 3, 3], Conv2dParams { groups: 4, ..p });
        assert!(e.contains("groups") && e.contains("C_in = 6"), "{e}");
        let e = error(&[1, 4, 8, 8], &[6, 1, 3, 3], Conv2dParams { groups: 4, ..p });
        assert!(e.contains("groups") && e.contains("C_out = 6"), "{e}");
        let e = error(&[1, 4, 8, 8], &[6, 4, 3, 3], Conv2dParams { groups: 2, ..p });
        assert!(e.contains("weight dim 1") && e.contains("expected 2"), "{e}");
        let e = error(&[1, 4, 5, 8], &[6, 4, 7, 7], Conv2dParams { padding: 0, ..p });
        assert!(e.contains("larger than the padded input"), "{e}");
        let e = error(&[1, 4, 5, 8], &[6, 4, 3, 3], Conv2dParams { dilation: 3, ..p });
        assert!(e.contains("larger than the padded input"), "{e}");
        for (name, bad) in [("stride", Conv2dParams { stride: 0, ..p }), ("groups", Conv2dParams { groups: 0, ..p })] {
            assert!(error(&[1, 4, 8, 8], &[6, 4, 3, 3], bad).contains(name));
        }
        assert!(error(&[4, 8, 8], &[6, 4, 3, 3], p).contains("rank of input"));
        assert!(error(&[1, 4, 8, 8], &[6, 4, 3], p).contains("rank of weight"));
    }

    #[test]
    fn output_sizes_follow_pytorch() {
        let s = |x: [usize; 4], k: usize, params| Conv2dShape::new("conv2d", &x, &[2, x[1], k, k], params).map(|s| (s.ho, s.wo));
        assert_eq!(s([1, 2, 96, 288], 3, Conv2dParams::same(3, 2)).ok(), Some((48, 144)));
        assert_eq!(s([1, 2, 7, 13], 3, Conv2dParams::same(3, 2)).ok(), Some((4, 7)));
        assert_eq!(s([1, 2, 7, 13], 7, Conv2dParams::same(7, 1)).ok(), Some((7, 13)));
        assert_eq!(s([1, 2, 7, 13], 3, Conv2dParams { padding: 2, dilation: 2, ..Conv2dParams::default() }).ok(), Some((7, 13)));
        assert_eq!(s([1, 2, 3, 5], 7, Conv2dParams::same(7, 1)).ok(), Some((3, 5)));
    }

    #[test]
    fn forward_variants_are_usable_at_every_subgroup_size() {
        use ash::vk::SubgroupFeatureFlags as F;
        let presets = crate::model::Preset::ALL.map(|p| crate::model::preset_convs::forward_convs(p, 4).unwrap());
        let mut shapes: Vec<Conv2dShape> = presets.iter().flatten().map(|c| c.shape).collect();
        shapes.extend(checks::SHAPES.iter().map(|s| checks::decode(s).unwrap().0));
        for (size, ops) in [(8, F::BASIC | F::SHUFFLE), (32, F::BASIC | F::SHUFFLE), (64, F::BASIC | F::SHUFFLE), (8, F::BASIC), (32, F::BASIC)] {
            let mut info = crate::vk::device_info::tests::device(0, "test", ash::vk::PhysicalDeviceType::CPU);
            (info.subgroup_size, info.subgroup_operations) = (size, ops);
            for s in &shapes {
                let v = forward_variant(&info, s);
                assert_eq!(usable_variant(&info, s, v, false), v, "subgroup size {size}, {ops:?}: {s:?}");
                // (The to-one kernel uses no subgroup operations.)
                let needs_shuffle = !matches!(v, ForwardVariant::Plain | ForwardVariant::ToOne);
                assert!(ops.contains(F::SHUFFLE) || !needs_shuffle, "no shuffle, yet {v} for {s:?}");
            }
            let subgroup = shapes.iter().filter(|s| forward_variant(&info, s) != ForwardVariant::Plain).count();
            assert!(size != 8 || !ops.contains(F::SHUFFLE) || subgroup > 0, "lavapipe-like devices get the subgroup kernel");
        }
    }

    /// A device like lavapipe (subgroups of 8 with shuffles) and the paper preset's
    /// convs of one 4-view forward.
    fn lavapipe_like_and_paper_convs() -> (crate::vk::DeviceInfo, Vec<crate::model::preset_convs::PresetConv>) {
        use ash::vk::SubgroupFeatureFlags as F;
        let mut info = crate::vk::device_info::tests::device(0, "test", ash::vk::PhysicalDeviceType::CPU);
        (info.subgroup_size, info.subgroup_operations) = (8, F::BASIC | F::SHUFFLE);
        (info, crate::model::preset_convs::forward_convs(crate::model::Preset::Paper, 4).unwrap())
    }

    #[test]
    fn paper_convs_to_one_channel_take_the_to_one_kernel_forward() {
        let (info, convs) = lavapipe_like_and_paper_convs();
        let mut to_one = 0;
        for s in convs.iter().map(|c| c.shape).filter(|s| s.c_out == 1) {
            assert_eq!(forward_variant(&info, &s), ForwardVariant::ToOne, "{s:?}");
            let t = transposed(&s).unwrap();
            assert_ne!(grad_input_variant(&info, &s, &t, None), ForwardVariant::ToOne, "{s:?}");
            assert_eq!(grad_weight_variant(&info, &s) == GradWeightVariant::ToOne, s.kh == 1, "the 1x1s' grad weights: {s:?}");
            to_one += 1;
        }
        assert!(to_one >= 6, "the scorers' 32 -> 1 and the output's 48 -> 1 ({to_one})");
        // A conv from one channel, transposed, is one to one channel: never this kernel.
        let from_one = Conv2dShape::new("test", &[2, 1, 8, 16], &[8, 1, 3, 3], Conv2dParams::same(3, 1)).unwrap();
        let t = transposed(&from_one).unwrap();
        assert!(to_one_fits(&t));
        assert_ne!(grad_input_variant(&info, &from_one, &t, None), ForwardVariant::ToOne);
        // Weights past its uniform buffer's 16 KiB take another kernel.
        let x = |c: usize| [1, c, 8, 16];
        let fits = Conv2dShape::new("test", &x(455), &[1, 455, 3, 3], Conv2dParams::same(3, 1)).unwrap();
        let too_many = Conv2dShape::new("test", &x(456), &[1, 456, 3, 3], Conv2dParams::same(3, 1)).unwrap();
        assert_eq!(forward_variant(&info, &fits), ForwardVariant::ToOne);
        assert!(!to_one_fits(&too_many) && forward_variant(&info, &too_many) != ForwardVariant::ToOne);
    }

    #[test]
    fn chunk_bounds_that_overflow_32_bits_are_refused() {
        assert!(chunk_bounds_fit("test", 55_296, 128).is_ok(), "the paper's largest");
        let err = chunk_bounds_fit("test", 1 << 26, 128).unwrap_err().to_string();
        assert!(err.contains("32-bit") && err.contains("split the batch"), "{err}");
    }

    #[test]
    fn stride_1_pointwise_grad_weights_run_over_flattened_images() {
        let (info, convs) = lavapipe_like_and_paper_convs();
        let mut flattened = 0;
        for s in convs.iter().map(|c| c.shape) {
            let p = s.params;
            let expected = s.kh == 1 && s.kw == 1 && p.stride == 1 && p.padding == 0;
            let flat = flattened_pointwise(&s);
            assert_eq!(flat.is_some(), expected, "{s:?}");
            if let Some(f) = flat {
                // The same memory: one row of the image's pixels, the same output.
                assert_eq!((f.h, f.w, f.ho, f.wo), (1, s.h * s.w, 1, s.h * s.w), "{s:?}");
                assert_eq!(f.x_dims().iter().product::<usize>(), s.x_dims().iter().product::<usize>());
                assert_eq!(flattened_pointwise(&f), None, "flattened once");
                // The variant is chosen for what runs: the flattened shape.
                assert_eq!(grad_weight_variant(&info, &s), grad_weight_variant(&info, &f), "{s:?}");
                flattened += 1;
            }
        }
        assert!(flattened >= 19, "the paper's stride-1 1x1 convs ({flattened})");
        // A chunk may end inside a row: one row of a whole image keeps its chunks.
        let shortcut = Conv2dShape::new("test", &[4, 8, 96, 288], &[16, 8, 1, 1], Conv2dParams::default()).unwrap();
        let f = flattened_pointwise(&shortcut).unwrap();
        assert!(GradWeightPlan::new(&f, 8, 2).chunks > f.n, "{:?}", GradWeightPlan::new(&f, 8, 2));
    }

    #[test]
    fn paper_pointwise_convs_take_the_1x1_kernel_where_it_reads_them() {
        let (info, convs) = lavapipe_like_and_paper_convs();
        let mut pointwise = 0;
        for s in convs.iter().map(|c| c.shape).filter(|s| s.kh == 1) {
            let pixels = if s.params.stride == 1 { s.h * s.w } else { s.ho * s.wo };
            let direct = s.params.stride == 2 && s.wo.is_multiple_of(4) && s.w.is_multiple_of(2);
            let strided_pays = s.params.stride == 1 || direct || s.cout_g() >= 128;
            let fits = s.params.padding == 0 && s.cout_g() >= 16 && strided_pays && s.cout_g().is_multiple_of(4) && s.cin_g().is_multiple_of(4) && pixels.is_multiple_of(4);
            assert_eq!(forward_variant(&info, &s) == ForwardVariant::Pointwise, fits, "{s:?}");
            pointwise += usize::from(fits);
        }
        assert!(pointwise >= 10, "most of the paper's 1x1 convs take the 1x1 kernel ({pointwise})");
        // The grad input of a stride-1 1x1 takes it; a strided one's transposed conv
        // reads dy upsampled, so never as the transposed conv, chosen or forced, though
        // its transposed shape alone would fit (a stride-2 1x1 runs as the 1x1 kernel
        // writing dx strided, or as a subsample and a 1x1 conv: below).
        let shape = |stride| Conv2dShape::new("test", &[4, 16, 96, 288], &[32, 16, 1, 1], Conv2dParams { stride, ..Conv2dParams::default() }).unwrap();
        let (plain, strided) = (shape(1), shape(2));
        assert_eq!(grad_input_variant(&info, &plain, &transposed(&plain).unwrap(), None), ForwardVariant::Pointwise);
        let t = transposed(&strided).unwrap();
        assert_eq!(forward_variant(&info, &t), ForwardVariant::Pointwise);
        for forced in [None, Some(ForwardVariant::Pointwise)] {
            assert_ne!(grad_input_variant(&info, &strided, &t, forced), ForwardVariant::Pointwise, "{forced:?}");
        }
        // The paper's stride-2 shortcuts (16 → 32 @96×288 … 128 → 256 @12×36) run as the
        // 1x1 kernel reading (forward) or writing (grad input) every other pixel where
        // the output's rows are whole quads (all but 128 → 256, into rows of 18); they
        // could all run as a subsample of x and a stride-1 1x1 conv, which that last one's
        // forward does (128 outputs a group or more) and its grad input (256 or more).
        let sub = subsampled_pointwise(&info, &strided).expect("the S1 shortcut subsamples");
        assert_eq!((sub.h, sub.w, sub.params.stride), (48, 144, 1));
        let mut direct = 0;
        for s in convs.iter().map(|c| c.shape).filter(|s| s.kh == 1 && s.params.stride == 2) {
            let rows_of_quads = s.wo.is_multiple_of(4);
            assert_eq!(strided_pointwise_fits(&info, &s), rows_of_quads, "{s:?}");
            assert_eq!(strided_pointwise_grad_input_fits(&info, &s), rows_of_quads, "{s:?}");
            direct += usize::from(rows_of_quads);
            assert!(subsampled_pointwise(&info, &s).is_some(), "{s:?}");
            assert_eq!(forward_variant(&info, &s) == ForwardVariant::Pointwise, rows_of_quads || s.c_out >= 128, "{s:?}");
            assert_eq!(grad_input_subsampled(&info, &s, None).is_some(), s.c_out >= 256, "{s:?}");
            assert_eq!(grad_weight_subsampled(&info, &s).is_some(), s.c_out >= 256, "{s:?}");
            assert!(grad_input_subsampled(&info, &s, Some(ForwardVariant::Pointwise)).is_some(), "{s:?}");
        }
        assert_eq!(direct, 3, "the shortcuts of S1, S2 and S3");
        // Odd input rows: every other pixel is no whole quad of them.
        let odd = Conv2dShape::new("test", &[4, 16, 96, 287], &[32, 16, 1, 1], Conv2dParams { stride: 2, ..Conv2dParams::default() }).unwrap();
        assert_eq!(odd.wo, 144);
        assert!(!strided_pointwise_fits(&info, &odd) && !strided_pointwise_grad_input_fits(&info, &odd));
        // At stride 3 neither the 1x1 kernel nor the two-row one (which skips the
        // zeros of an upsampling by 2 only) may run it, even forced to the 1x1 kernel.
        let s3 = shape(3);
        let t3 = transposed(&s3).unwrap();
        for forced in [None, Some(ForwardVariant::Pointwise)] {
            let v = grad_input_variant(&info, &s3, &t3, forced);
            assert!(!matches!(v, ForwardVariant::Pointwise | ForwardVariant::Rows { .. }), "{forced:?}: {v}");
        }
    }

    /// The paper's stride-1 3×3 convs with many channel pairs per channel run as
    /// Winograd, forward and grad input; strided ones never (their grad input reads dy
    /// upsampled); the tile is F(4×4) but on small images, and a conv whose image's
    /// transformed tiles overflow one binding runs the two-row kernel.
    #[test]
    fn paper_3x3_convs_take_winograd_where_it_pays_and_fits() {
        let (mut info, convs) = lavapipe_like_and_paper_convs();
        let mut winograd = 0;
        for s in convs.iter().map(|c| c.shape).filter(|s| s.kh == 3) {
            let t = transposed(&s).unwrap();
            let stride1 = s.params.stride == 1;
            let fours = |s: &Conv2dShape| s.cout_g().is_multiple_of(4) && s.cin_g().is_multiple_of(4);
            let pays = |s: &Conv2dShape| s.cin_g() * s.cout_g() >= 20 * (s.cin_g() + s.cout_g()) && fours(s);
            let is_winograd = |v: ForwardVariant| matches!(v, ForwardVariant::Winograd { .. });
            assert_eq!(is_winograd(forward_variant(&info, &s)), stride1 && pays(&s), "{s:?}");
            assert_eq!(is_winograd(grad_input_variant(&info, &s, &t, None)), stride1 && pays(&t), "{s:?}");
            for tile in [2, 4] {
                let forced = grad_input_variant(&info, &s, &t, Some(ForwardVariant::Winograd { tile }));
                assert_eq!(is_winograd(forced), stride1 && fours(&t), "{s:?}");
            }
            winograd += usize::from(stride1 && pays(&s));
        }
        assert!(winograd >= 30, "most of the paper's 3x3 convs run as Winograd ({winograd})");
        // The stride-2 16→32 grad input still gets the 32-pixel two-row tiles.
        let s = Conv2dShape::new("test", &[4, 16, 96, 288], &[32, 16, 3, 3], Conv2dParams::same(3, 2)).unwrap();
        assert_eq!(grad_input_variant(&info, &s, &transposed(&s).unwrap(), None), ForwardVariant::Rows { px: 32, cpl: 2 });
        // An image's tiles: F(4×4) 36 positions × 256 channels × 12·36 tiles × 4 bytes
        // = 15.9 MB (F(2×2): 16 × 256 × 24·72 × 4 = 28 MB).
        let big = Conv2dShape::new("test", &[4, 256, 48, 144], &[256, 256, 3, 3], Conv2dParams::same(3, 1)).unwrap();
        assert_eq!(forward_variant(&info, &big), ForwardVariant::Winograd { tile: 4 });
        // Small images take F(2×2): 6×18 is 27 tiles of 2×2 (one block of the 1×1
        // kernel), 10 of 4×4 (a block too, of 36 positions instead of 16).
        let e = Conv2dShape::new("test", &[4, 256, 6, 18], &[256, 256, 3, 3], Conv2dParams::same(3, 1)).unwrap();
        assert_eq!(forward_variant(&info, &e), ForwardVariant::Winograd { tile: 2 });
        info.max_storage_buffer_range = 15 << 20;
        assert!(matches!(forward_variant(&info, &big), ForwardVariant::Rows { .. }));
    }

    /// The grad weight runs as Winograd where the forward's bound holds and a group has
    /// 48 or more output channels: the attention scorer's → 32 convs, the strided convs
    /// and the few-channel ones keep the subgroup kernel; the tile is the forward's.
    #[test]
    fn paper_grad_weights_take_winograd_where_it_pays() {
        let (info, convs) = lavapipe_like_and_paper_convs();
        let mut winograd = 0;
        for s in convs.iter().map(|c| c.shape) {
            let pays = s.kh == 3 && s.params.stride == 1 && s.cin_g() * s.cout_g() >= 20 * (s.cin_g() + s.cout_g()) && s.cout_g() >= 48;
            let got = grad_weight_variant(&info, &s);
            if pays {
                assert_eq!(got, GradWeightVariant::Winograd { tile: super::winograd::best_tile(&s) }, "{s:?}");
            } else {
                assert!(!matches!(got, GradWeightVariant::Winograd { .. }), "{s:?}: {got}");
            }
            winograd += usize::from(pays);
        }
        assert!(winograd >= 20, "most of the paper's 3x3 grad weights run as Winograd ({winograd})");
        let scorer = Conv2dShape::new("test", &[16, 64, 48, 144], &[32, 64, 3, 3], Conv2dParams::same(3, 1)).unwrap();
        assert!(matches!(grad_weight_variant(&info, &scorer), GradWeightVariant::Subgroup { .. }));
        let e = Conv2dShape::new("test", &[4, 256, 6, 18], &[256, 256, 3, 3], Conv2dParams::same(3, 1)).unwrap();
        assert_eq!(grad_weight_variant(&info, &e), GradWeightVariant::Winograd { tile: 2 });
    }
}
