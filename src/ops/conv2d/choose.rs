//! Which variant runs a conv on a device class: what each kernel can run (the fits) and,
//! among those, what pays (the class's [`Policy`]). Pure functions of the class and the
//! shape; [`super::plan`] turns the choice into kernels and workgroups.

use super::policy::{DeviceClass, Policy, SG_LANES};
use super::winograd;
use super::{Conv2dParams, Conv2dShape};
use crate::error::{Error, Result};
use crate::kernels::{ids, KernelId};


/// How the forward runs: the plain kernel (conv2d.comp, any device) or the subgroup
/// kernel (conv2d_sg.comp: output channels on subgroup lanes, inputs broadcast by
/// `subgroupShuffle`) with a tile of `px` pixels × 8·`cpl` output channels.
/// Or, for kernels up to 3×3 without dilation, the two-row kernel (conv2d_sg_rows.comp:
/// two output rows a tile, a lane's weights of an input channel held in registers).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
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
const SG_XR_MAX: usize = 9;
const SG_KW_MAX: usize = 7;

/// The subgroup tiles (pixels, channels per lane), each a pair of kernels (with and
/// without bias); kernel-test checks each (`conv2d[subgroup …]` rows).
pub const SUBGROUP_TILES: [(usize, usize); 5] = [(8, 2), (8, 4), (32, 1), (32, 2), (32, 4)];

pub(super) fn subgroup_kernels(px: usize, cpl: usize) -> Option<(KernelId, KernelId)> {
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
pub(super) fn rows_spec(class: &DeviceClass, s: &Conv2dShape, upsample: usize, quads: bool) -> Vec<(&'static str, usize)> {
    let p = &s.params;
    let parity = if upsample == 2 { p.padding % 2 } else { 0 };
    let mut spec = vec![
        ("KH", s.kh),
        ("KW", s.kw),
        ("STRIDE", p.stride),
        ("SUBGROUP_IS_CLUSTER", class.cluster_is_subgroup()),
        ("UPSAMPLE", upsample),
        ("PARITY", parity),
    ];
    if quads {
        let skipped = if upsample == 2 { (p.padding + parity) / 2 } else { p.padding };
        spec.push(("X_SHIFT", (4 - skipped % 4) % 4));
    }
    spec
}

/// The two-row tile's kernels for conv `s` (forward or transposed) and whether they read
/// the input four floats a fetch: where its rows are whole quads. Measured on lavapipe
/// (three alternating pairs of `mvrefine bench convs --pass forward` against the
/// float-a-fetch kernel; the other convs, unchanged, 0.96× as the control): the
/// paper's 3×3 stride-2 forwards 1.10–1.20×, its stride-1 ones 1.03–1.10×; grad inputs
/// (four alternating pairs of `mvrefine bench conv2d_grad_input/3x3 --runs 10`) 1.06×
/// at stride 2 (16→32 @96×288), 1.01× at stride 1 (32→32 @48×144).
pub(super) fn rows_kernels_for(s: &Conv2dShape, px: usize, cpl: usize) -> Option<(RowsKernels, bool)> {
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
pub(super) fn wide_tiles_pay(s: &Conv2dShape, t: &Conv2dShape) -> bool {
    let padded = |px: usize| t.wo.div_ceil(px) * px;
    s.params.stride == 2 && s.kh >= 2 && s.kw >= 2 && padded(32) <= padded(16)
}

/// Output rows of a two-row tile and the largest kernel the two-row kernel takes
/// (`OUT_ROWS`, `K_MAX` in kernels/conv2d_sg_rows.comp).
pub(super) const ROWS_OUT: usize = 2;
const ROWS_K_MAX: usize = 3;

/// `variant` if it can run this shape on this device, else the plain kernel; with
/// `transposed`, `s` is the transposed conv of a grad input.
pub(super) fn usable_variant(class: &DeviceClass, s: &Conv2dShape, variant: ForwardVariant, transposed: bool) -> ForwardVariant {
    match variant {
        ForwardVariant::Subgroup { px, cpl } => {
            let window = (px - 1) * s.params.stride + (s.kw - 1) * s.params.dilation + 1;
            let fits = subgroup_kernels(px, cpl).is_some() && s.kw <= SG_KW_MAX && s.kh <= SG_KW_MAX && window <= SG_LANES * SG_XR_MAX;
            if fits && class.subgroup_usable() { variant } else { ForwardVariant::Plain }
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
            if fits && class.subgroup_usable() { variant } else { ForwardVariant::Plain }
        }
        ForwardVariant::Pointwise => {
            let strided = !transposed && (strided_pointwise_fits(class, s) || subsampled_pointwise(class, s).is_some());
            if pointwise_fits(class, s) || strided { variant } else { ForwardVariant::Plain }
        }
        ForwardVariant::Winograd { tile } => {
            if winograd::fits(class, s, tile) { variant } else { ForwardVariant::Plain }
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
pub(super) const TO_ONE_ROWS: usize = 4;

/// Whether the 1×1 kernel runs conv `s` on this device as it is (stride 1).
pub(super) fn pointwise_fits(class: &DeviceClass, s: &Conv2dShape) -> bool {
    let p = &s.params;
    let fits = s.kh == 1 && s.kw == 1 && p.stride == 1 && p.padding == 0 && s.cin_g().is_multiple_of(4) && s.cout_g().is_multiple_of(4) && (s.h * s.w).is_multiple_of(4);
    fits && class.subgroup_usable()
}

/// Whether the 1×1 kernel runs stride-2 conv `s` forward, reading every other input
/// pixel itself (`STRIDE` 2): output rows of whole quads, input rows of even length.
/// Measured on lavapipe on the paper's stride-2 shortcuts (`mvrefine bench convs --pass
/// forward,grad-input`, three alternating pairs): forward 16→32 2.8× and 32→64 2.0× the
/// two-row kernel, 64→128 1.2× the subsample and 1×1 kernel; the grad input
/// ([`strided_pointwise_grad_input_fits`]) 3.0×, 2.7× and 4.2× the two-row kernel.
pub(super) fn strided_pointwise_fits(class: &DeviceClass, s: &Conv2dShape) -> bool {
    let p = &s.params;
    let fits = s.kh == 1 && s.kw == 1 && p.stride == 2 && p.padding == 0 && s.cin_g().is_multiple_of(4) && s.cout_g().is_multiple_of(4);
    fits && s.wo.is_multiple_of(4) && s.w.is_multiple_of(2) && class.subgroup_usable()
}

/// Whether the transposed 1×1 kernel runs the grad input of stride-2 conv `s`, writing
/// dx whole (`STRIDE` 2: the values at even rows and columns, zeros between): dy's rows
/// of whole quads, x's rows twice as long.
pub(super) fn strided_pointwise_grad_input_fits(class: &DeviceClass, s: &Conv2dShape) -> bool {
    strided_pointwise_fits(class, s) && s.w == 2 * s.wo
}

/// Where strided 1×1 conv `s` (no padding) runs as a subsample of its input
/// (src/ops/subsample.rs) and a stride-1 1×1 conv through the 1×1 kernel: that conv's
/// shape, if the kernel takes it. The two-row kernel reads one pixel of every `stride`
/// there; the subsample reads them once, then the 1×1 kernel reads four a fetch. The
/// grad weight too, from [`Policy::subsample_cout_min_grad_weight`] outputs a group (its kernel
/// then reads the picked pixels over flattened images, [`flattened_pointwise`]).
pub(super) fn subsampled_pointwise(class: &DeviceClass, s: &Conv2dShape) -> Option<Conv2dShape> {
    let p = s.params;
    if s.kh != 1 || s.kw != 1 || p.stride == 1 || p.padding != 0 {
        return None;
    }
    let sub = Conv2dShape { h: s.ho, w: s.wo, params: Conv2dParams { stride: 1, dilation: 1, ..p }, ..*s };
    pointwise_fits(class, &sub).then_some(sub)
}

/// The stride-1 1×1 conv over the subsampled input whose grad weight is that of strided
/// 1×1 conv `s`, where it runs that way: measured against the subgroup grad-weight
/// kernel reading x strided (`mvrefine bench convs --pass grad-weight`, two sets of three
/// alternating pairs): 16→32 @96×288 0.35×, 32→64 @48×144 0.55×, 64→128 @24×72 1.25× and
/// 0.63× (noise), 128→256 @12×36 2.3× and 1.4× (the subsample's stores cost per input
/// pixel, the product per pixel and output channel).
pub(super) fn grad_weight_subsampled(class: &DeviceClass, s: &Conv2dShape) -> Option<Conv2dShape> {
    subsampled_pointwise(class, s).filter(|sub| sub.cout_g() >= class.policy.subsample_cout_min_grad_weight)
}

/// Flattened pixels and channels a lane of a 1×1 tile (`PX`, `CPL` in
/// kernels/conv2d_1x1.comp).
pub(super) const POINTWISE_PX: usize = 32;
pub(super) const POINTWISE_CPL: usize = 4;

/// Tiles (clusters) of the 1×1 kernel: 32 of a plane's `pixels` (flattened) × 32
/// channels each.
pub(super) fn pointwise_tiles(s: &Conv2dShape, pixels: usize) -> usize {
    s.n * s.params.groups * s.cout_g().div_ceil(SG_LANES * POINTWISE_CPL) * pixels.div_ceil(POINTWISE_PX)
}

/// Loop iterations of one forward (or transposed grad-input) invocation reducing over
/// `channels` input channels (llvmpipe's limit, [`super::LOOP_ITERATIONS_MAX`]): the
/// channel loop, and in the plain and one-row kernels the kernel rows (and columns) in it.
pub(super) fn reduction_loops(s: &Conv2dShape, channels: usize, variant: ForwardVariant) -> usize {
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
pub fn forward_variant(class: &DeviceClass, s: &Conv2dShape) -> ForwardVariant {
    if to_one_fits(s) {
        return ForwardVariant::ToOne;
    }
    let strided_pays = s.params.stride == 1 || strided_pointwise_fits(class, s) || s.cout_g() >= class.policy.subsample_cout_min_forward;
    if s.cout_g() >= class.policy.tiled_cout_min && strided_pays && usable_variant(class, s, ForwardVariant::Pointwise, false) == ForwardVariant::Pointwise {
        return ForwardVariant::Pointwise;
    }
    let winograd = ForwardVariant::Winograd { tile: winograd::best_tile(s) };
    if winograd_pays(&class.policy, s) && usable_variant(class, s, winograd, false) == winograd {
        return winograd;
    }
    tiled_variant(class, s)
}

/// Whether Winograd beats the two-row kernel on conv `s`: where a group's channel pairs
/// per channel are many ([`Policy::winograd_pairs_per_channel`]).
pub(super) fn winograd_pays(policy: &Policy, s: &Conv2dShape) -> bool {
    let (ci, co) = (s.cin_g(), s.cout_g());
    ci * co >= policy.winograd_pairs_per_channel * (ci + co)
}

/// [`forward_variant`] without the 1×1 kernel: the two-row kernel where it can run and
/// the group has at least 16 output channels, else [`shuffle_variant`].
pub(super) fn tiled_variant(class: &DeviceClass, s: &Conv2dShape) -> ForwardVariant {
    let c = s.cout_g();
    if c >= class.policy.tiled_cout_min {
        let padded = |cpl: usize| c.div_ceil(SG_LANES * cpl) * SG_LANES * cpl;
        let cpl = [4, 3, 2].into_iter().min_by_key(|&cpl| padded(cpl)).unwrap_or(2);
        let rows = ForwardVariant::Rows { px: 16, cpl };
        if usable_variant(class, s, rows, false) == rows {
            return rows;
        }
    }
    shuffle_variant(class, s)
}

/// The one-row subgroup kernel's variant for a shape on a device (the plain kernel
/// where it cannot run). Larger tiles amortise the per-lane (gathered) loads better on lavapipe: rows of 32
/// pixels where the input window fits (strides 1 and 2 at k ≤ 7), with 32 or 16
/// channels a tile where the group has that many; 8 pixels × 16 or 32 channels
/// otherwise (wide dilations). Measured on lavapipe (subgroup size 8), `mvrefine bench conv2d`.
pub fn shuffle_variant(class: &DeviceClass, s: &Conv2dShape) -> ForwardVariant {
    let c = s.cout_g();
    let cpl = [4, 2].into_iter().find(|&cpl| c >= cpl * SG_LANES).unwrap_or(1);
    let wide = ForwardVariant::Subgroup { px: 32, cpl };
    if usable_variant(class, s, wide, false) == wide {
        return wide;
    }
    usable_variant(class, s, ForwardVariant::Subgroup { px: 8, cpl: if c >= 4 * SG_LANES { 4 } else { 2 } }, false)
}


/// The grad-input as a stride-1 forward conv of dy upsampled by the stride (the
/// subgroup kernel's TRANSPOSED variants): channels swapped, padding dilation·(k − 1) −
/// padding, output the input size (`h`, `w` here are dy's real size; the kernel reads
/// the upsampled positions); `None` where that is no conv of this form (non-square
/// kernel, padding wider than the dilated kernel).
pub(super) fn transposed(s: &Conv2dShape) -> Option<Conv2dShape> {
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
/// kernel, or by default from [`Policy::subsample_cout_min_grad_input`] outputs a group.
pub(super) fn grad_input_subsampled(class: &DeviceClass, s: &Conv2dShape, forced: Option<ForwardVariant>) -> Option<Conv2dShape> {
    let chosen = |sub: &Conv2dShape| forced == Some(ForwardVariant::Pointwise) || forced.is_none() && sub.cout_g() >= class.policy.subsample_cout_min_grad_input;
    subsampled_pointwise(class, s).filter(chosen)
}

/// The variant that runs the grad input of conv `s` as the transposed conv `t`:
/// `forced` where it can run, else [`forward_variant`]'s for `t`; then what the kernels
/// read decides: the 1×1 and Winograd kernels read no upsampled input (strided convs
/// take [`tiled_variant`]'s), the two-row kernel inputs upsampled by 1 or 2 only (its
/// tiles start at even rows, so it cannot skip the zeros of other factors). Unless
/// forced, 32-pixel two-row tiles where [`wide_tiles_pay`].
pub(super) fn grad_input_variant(class: &DeviceClass, s: &Conv2dShape, t: &Conv2dShape, forced: Option<ForwardVariant>) -> ForwardVariant {
    let variant = match forced {
        Some(v) => usable_variant(class, t, v, true),
        None => forward_variant(class, t),
    };
    let variant = match variant {
        ForwardVariant::Pointwise | ForwardVariant::Winograd { .. } if s.params.stride != 1 => tiled_variant(class, t),
        // A transposed conv to one channel (a conv from one): no transposed to-one kernel.
        ForwardVariant::ToOne => tiled_variant(class, t),
        v => v,
    };
    let variant = match variant {
        ForwardVariant::Rows { px: 16, cpl } if forced.is_none() && wide_tiles_pay(s, t) => usable_variant(class, t, ForwardVariant::Rows { px: 32, cpl }, true),
        v => v,
    };
    if matches!(variant, ForwardVariant::Rows { .. }) && s.params.stride > 2 { shuffle_variant(class, t) } else { variant }
}

/// How the weight gradient runs: the plain kernel (conv2d_grad_weight.comp, any
/// device) or the subgroup kernel (conv2d_grad_weight_sg.comp: output channels on
/// lanes, `cpl` per lane, inputs broadcast by `subgroupShuffle`, tiles of `px` pixels).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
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

pub(super) fn grad_weight_kernel(px: usize, cpl: usize) -> Option<KernelId> {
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
/// Most tiles one cluster loops over: llvmpipe silently ends every loop of an invocation
/// after 65535 iterations in all (`LP_MAX_TGSI_LOOP_ITERATIONS`), so large images are
/// split into more chunks.
pub(super) const GW_TILES_MAX: usize = 16384;

/// The block and chunking of a subgroup grad-weight launch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct GradWeightTiling {
    pub(super) px: usize,
    pub(super) cpl: usize,
    pub(super) rows: usize,
    pub(super) chunks: usize,
}

impl GradWeightTiling {
    pub(super) fn new(policy: &Policy, s: &Conv2dShape, px: usize, cpl: usize) -> GradWeightTiling {
        let kt = s.cin_g() * s.kh;
        let rows = (GW_ACCUMULATORS / (cpl * s.kw)).clamp(1, GW_ROWS_MAX).min(kt);
        let blocks = s.params.groups * s.cout_g().div_ceil(SG_LANES * cpl) * kt.div_ceil(rows);
        let tiles = s.n * s.ho * s.wo.div_ceil(px);
        let chunks = policy.grad_weight_clusters.div_ceil(blocks).max(tiles.div_ceil(GW_TILES_MAX)).clamp(1, tiles);
        GradWeightTiling { px, cpl, rows, chunks }
    }

    pub(super) fn clusters(&self, s: &Conv2dShape) -> usize {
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
pub(super) fn usable_grad_weight(class: &DeviceClass, s: &Conv2dShape, variant: GradWeightVariant) -> GradWeightVariant {
    match variant {
        GradWeightVariant::Subgroup { px, cpl } => {
            let window = (px - 1) * s.params.stride + (s.kw - 1) * s.params.dilation + 1;
            let fits = grad_weight_kernel(px, cpl).is_some() && s.kw <= SG_KW_MAX && window <= SG_LANES * SG_XR_MAX;
            if fits && class.subgroup_usable() { variant } else { GradWeightVariant::Plain }
        }
        GradWeightVariant::Winograd { tile } => {
            if winograd::fits(class, s, tile) { variant } else { GradWeightVariant::Plain }
        }
        GradWeightVariant::ToOne => {
            if s.kh == 1 && to_one_fits(s) { variant } else { GradWeightVariant::Plain }
        }
        GradWeightVariant::Plain => GradWeightVariant::Plain,
    }
}

/// Input channels a to-one grad-weight workgroup takes (`CB` in
/// conv2d_to_one_grad_weight.comp).
pub(super) const TO_ONE_GW_CHANNELS: usize = 8;
/// Quads an invocation adds at least before a chunk is split off: each workgroup ends
/// in a tree of barriers (lavapipe switches its invocations at each), which cost more
/// than the small images' work (at 64 workgroups regardless, 6×18 took 1.6 ms, not 0.2).
pub(super) const TO_ONE_GW_QUADS_MIN: usize = 16;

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
pub(super) fn chunk_bounds_fit(op: &str, units: usize, chunks: usize) -> Result<()> {
    if (units as u64) * (chunks as u64 + 1) > u64::from(u32::MAX) {
        return Err(Error::InvalidArgument(format!("{op}: {units} tiles of the output in {chunks} chunks overflow the kernel's 32-bit indices; split the batch")));
    }
    Ok(())
}

/// The grad-weight variant for a shape on a device: Winograd where it pays (the
/// forward's bound and [`Policy::winograd_grad_weight_cout_min`]) and fits, else the subgroup
/// tile of least estimated cost (`GradWeightTiling::cost`) where the subgroup kernel
/// can run.
pub fn grad_weight_variant(class: &DeviceClass, s: &Conv2dShape) -> GradWeightVariant {
    // What runs: a strided 1×1 over its subsampled input, a 1×1 over flattened images.
    let s = &grad_weight_subsampled(class, s).unwrap_or(*s);
    let s = &flattened_pointwise(s).unwrap_or(*s);
    if usable_grad_weight(class, s, GradWeightVariant::ToOne) == GradWeightVariant::ToOne {
        return GradWeightVariant::ToOne;
    }
    let winograd = GradWeightVariant::Winograd { tile: winograd::best_tile(s) };
    if winograd_pays(&class.policy, s) && s.cout_g() >= class.policy.winograd_grad_weight_cout_min && usable_grad_weight(class, s, winograd) == winograd {
        return winograd;
    }
    GRAD_WEIGHT_TILES
        .iter()
        .map(|&(px, cpl)| GradWeightVariant::Subgroup { px, cpl })
        .filter(|&v| usable_grad_weight(class, s, v) == v)
        .min_by(|a, b| {
            let cost = |v: &GradWeightVariant| match *v {
                GradWeightVariant::Subgroup { px, cpl } => GradWeightTiling::new(&class.policy, s, px, cpl).cost(s),
                GradWeightVariant::Plain | GradWeightVariant::Winograd { .. } | GradWeightVariant::ToOne => f64::INFINITY,
            };
            cost(a).total_cmp(&cost(b))
        })
        .unwrap_or(GradWeightVariant::Plain)
}


/// Invocations that share a block of the weight gradient, for `positions` = N·ho·wo
/// terms per weight: a power of two, so that each adds at least
/// [`GRAD_WEIGHT_POSITIONS`] positions, at most the workgroup size.
pub(super) fn grad_weight_split(positions: usize) -> usize {
    let wg = ids::CONV2D_GRAD_WEIGHT.info().workgroup_size[0] as usize;
    let mut split = 1;
    while split < wg && positions / (2 * split) >= GRAD_WEIGHT_POSITIONS {
        split *= 2;
    }
    split
}

/// Output positions that one invocation of the grad-weight kernel adds, at least.
const GRAD_WEIGHT_POSITIONS: usize = 64;
