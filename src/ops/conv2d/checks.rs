//! kernel-test's conv rows (every variant on odd shapes, the presets' shapes), the golden op
//! and the `mvrefine bench` cases.

use super::*;
use crate::dev::harness::{self, bench, golden, Check, CheckCx, Comparison, OpDev, Tolerance};
use crate::error::{mismatch, Error, Result};
use crate::tensor::DType;

/// Odd shapes: one channel, 7×13 images, one view and two, groups 2, depthwise (and a
/// channel multiplier of 2), stride 2, kernels 1/3/7, no padding, wide padding,
/// dilation, a kernel wider than the image but not than the padded image, channel
/// counts that are no multiple of the kernels' blocks; with and without bias.
pub(super) static SHAPES: &[&[usize]] = &[
    &[1, 1, 7, 13, 1, 3, 1, 1, 1, 1, 0],
    &[1, 1, 7, 13, 1, 7, 1, 3, 1, 1, 1],
    &[1, 3, 7, 13, 5, 1, 1, 0, 1, 1, 1],
    &[2, 4, 7, 13, 6, 3, 1, 1, 1, 2, 0],
    &[1, 6, 7, 13, 6, 3, 1, 1, 1, 6, 1],
    &[1, 4, 7, 13, 8, 3, 1, 1, 1, 4, 0],
    &[1, 3, 7, 13, 5, 3, 2, 1, 1, 1, 1],
    &[1, 6, 7, 13, 9, 1, 2, 0, 1, 3, 0],
    &[2, 5, 13, 7, 9, 7, 2, 3, 1, 1, 0],
    &[1, 4, 7, 13, 6, 3, 2, 1, 1, 2, 1],
    &[1, 2, 7, 13, 3, 3, 1, 0, 1, 1, 0],
    &[1, 2, 7, 13, 3, 3, 1, 4, 1, 1, 1],
    &[1, 2, 7, 13, 3, 3, 1, 2, 2, 1, 1],
    &[2, 5, 9, 11, 7, 3, 2, 2, 2, 1, 0],
    &[1, 2, 3, 5, 3, 7, 1, 3, 1, 1, 1],
    // The two-row forward reading rows of whole quads: paddings 1, 0, 2 and 4 (the
    // window's first column at float 3, 0, 2 and 0 of its quad), strides 1 and 2, a
    // partial tile of columns, groups.
    &[1, 3, 7, 20, 5, 3, 1, 1, 1, 1, 1],
    &[2, 4, 6, 12, 6, 3, 2, 1, 1, 2, 0],
    &[1, 3, 5, 8, 9, 3, 1, 0, 1, 1, 0],
    &[1, 2, 9, 24, 3, 3, 2, 2, 1, 1, 1],
    &[1, 2, 7, 12, 3, 3, 1, 4, 1, 1, 1],
    // Grad inputs through the two-row kernel over dy rows of whole quads: stride 2
    // (paddings 1, 0, 2: the real window's first float at 3, 3, 0 of its quad) and
    // stride 1 with padding 0 (at 2).
    &[1, 3, 8, 16, 5, 3, 2, 1, 1, 1, 1],
    &[1, 2, 9, 17, 4, 3, 2, 0, 1, 1, 0],
    &[1, 2, 8, 30, 3, 3, 2, 2, 1, 1, 1],
    &[1, 3, 5, 10, 4, 3, 1, 0, 1, 1, 0],
    // 1×1 kernel (conv2d_1x1.comp): a partial last tile of pixels and of channels; groups.
    &[2, 8, 5, 12, 36, 1, 1, 0, 1, 1, 1],
    &[1, 16, 3, 4, 24, 1, 1, 0, 1, 2, 0],
    // A 1×1 whose rows are no whole quads but whose images are: the grad weight's tiles
    // run across the rows of the flattened image, reading dy in quads.
    &[2, 8, 6, 10, 12, 1, 1, 0, 1, 1, 0],
    // To one channel (conv2d_to_one.comp): a 3×3 over rows of two quads, its height no
    // multiple of the rows an invocation takes; a 1×1 over images of three quads.
    &[2, 5, 6, 8, 1, 3, 1, 1, 1, 1, 1],
    &[2, 6, 3, 4, 1, 1, 1, 0, 1, 1, 0],
    // A strided 1×1 as a subsample and the 1×1 kernel: odd sides, 4×7 pixels picked.
    &[2, 8, 7, 13, 16, 1, 2, 0, 1, 1, 1],
    // Strided 1×1s the 1×1 kernel runs itself (every other pixel of rows of even length
    // into rows of whole quads): an odd height, a partial tile; groups.
    &[2, 8, 7, 16, 16, 1, 2, 0, 1, 1, 1],
    &[1, 8, 5, 8, 8, 1, 2, 0, 1, 2, 0],
    // One float of output: every tensor still has a four-float texel view (the grad
    // weight binds dy as one).
    &[1, 2, 1, 1, 1, 1, 1, 0, 1, 1, 1],
    // Winograd (3×3 stride 1, channels in fours, ≥ 16 out): odd sizes (partial tiles, a
    // tile count no multiple of 4), paddings 0 and 2, groups.
    &[2, 16, 7, 13, 16, 3, 1, 1, 1, 1, 1],
    &[1, 32, 5, 9, 32, 3, 1, 2, 1, 2, 0],
    &[1, 8, 6, 10, 20, 3, 1, 0, 1, 1, 1],
];

/// Winograd convs whose images' transformed tiles (F(2×2): 16 positions × 32 channels ×
/// 33·128 tiles × 4 bytes = 8.6 MB; F(4×4): 36 × 32 × 17·64 × 4 = 5.0 MB) leave room
/// for one image in a chunk's 8 MiB: three chunks.
static WINOGRAD_CHUNK_SHAPES: &[&[usize]] = &[&[3, 32, 66, 256, 32, 3, 1, 1, 1, 1, 1]];

/// Every distinct conv of the `paper`, `small` and `tiny` presets as the network runs
/// them (model::preset_convs: MODEL.md's tables, the aggregation's scorer with its first
/// conv in halves and the fused transform's grouped filters), one view (one image of
/// the groups), padding k/2; where several layers share a shape the comment names them
/// all (bias = 1 where any of them has a bias). `shapes_cover_the_presets` (in
/// model::preset_convs) re-derives this list (`MVREFINE_PRINT_SHAPES=1` prints it in this form).
pub static PRESET_SHAPES: &[&[usize]] = &[
    &[1, 8, 96, 288, 16, 7, 1, 3, 1, 1, 0], // paper: S0.proj.conv7x7/s1
    &[1, 16, 96, 288, 16, 3, 1, 1, 1, 1, 0], // paper: S0.proj.conv3x3 S0.res1.conv1 S0.res1.conv2
    &[1, 8, 96, 288, 16, 1, 1, 0, 1, 1, 0], // paper: S0.proj.shortcut1x1/s1
    &[1, 16, 96, 288, 32, 3, 2, 1, 1, 1, 0], // paper: S1.proj.conv3x3/s2
    &[1, 32, 48, 144, 32, 3, 1, 1, 1, 1, 1], // paper: S1.proj.conv3x3 S1.res1-2.conv1 S1.res1-2.conv2 agg.S1.scorer.conv3x3_target agg.S1.scorer.conv3x3_candidates
    &[1, 16, 96, 288, 32, 1, 2, 0, 1, 1, 0], // paper: S1.proj.shortcut1x1/s2
    &[1, 32, 48, 144, 64, 3, 2, 1, 1, 1, 0], // paper: S2.proj.conv3x3/s2
    &[1, 64, 24, 72, 64, 3, 1, 1, 1, 1, 0], // paper: S2.proj.conv3x3 S2.res1-2.conv1 S2.res1-2.conv2
    &[1, 32, 48, 144, 64, 1, 2, 0, 1, 1, 0], // paper: S2.proj.shortcut1x1/s2
    &[1, 64, 24, 72, 128, 3, 2, 1, 1, 1, 0], // paper: S3.proj.conv3x3/s2
    &[1, 128, 12, 36, 128, 3, 1, 1, 1, 1, 0], // paper: S3.proj.conv3x3 S3.res1-2.conv1 S3.res1-2.conv2
    &[1, 64, 24, 72, 128, 1, 2, 0, 1, 1, 0], // paper: S3.proj.shortcut1x1/s2
    &[1, 128, 12, 36, 256, 3, 2, 1, 1, 1, 0], // paper: E.proj.conv3x3/s2
    &[1, 256, 6, 18, 256, 3, 1, 1, 1, 1, 0], // paper: E.proj.conv3x3 E.res1-5.conv1 E.res1-5.conv2
    &[1, 128, 12, 36, 256, 1, 2, 0, 1, 1, 0], // paper: E.proj.shortcut1x1/s2
    &[1, 16, 96, 288, 32, 3, 1, 1, 1, 1, 1], // paper: agg.S0.scorer.conv3x3_target agg.S0.scorer.conv3x3_candidates
    &[1, 32, 96, 288, 32, 1, 1, 0, 1, 1, 1], // paper: agg.S0.scorer.conv1x1a
    &[1, 32, 96, 288, 1, 1, 1, 0, 1, 1, 1], // paper: agg.S0.scorer.conv1x1b
    &[1, 80, 96, 288, 64, 1, 1, 0, 1, 4, 1], // paper: agg.S0.ft.filter
    &[1, 32, 48, 144, 32, 1, 1, 0, 1, 1, 1], // paper: agg.S1.scorer.conv1x1a; small: agg.S0.scorer.conv1x1a; tiny: agg.S0.scorer.conv1x1a
    &[1, 32, 48, 144, 1, 1, 1, 0, 1, 1, 1], // paper: agg.S1.scorer.conv1x1b; small: agg.S0.scorer.conv1x1b; tiny: agg.S0.scorer.conv1x1b
    &[1, 144, 48, 144, 128, 1, 1, 0, 1, 4, 1], // paper: agg.S1.ft.filter
    &[1, 64, 24, 72, 32, 3, 1, 1, 1, 1, 1], // paper: agg.S2.scorer.conv3x3_target agg.S2.scorer.conv3x3_candidates
    &[1, 32, 24, 72, 32, 1, 1, 0, 1, 1, 1], // paper: agg.S2.scorer.conv1x1a; small: agg.S1.scorer.conv1x1a; tiny: agg.S1.scorer.conv1x1a
    &[1, 32, 24, 72, 1, 1, 1, 0, 1, 1, 1], // paper: agg.S2.scorer.conv1x1b; small: agg.S1.scorer.conv1x1b; tiny: agg.S1.scorer.conv1x1b
    &[1, 272, 24, 72, 256, 1, 1, 0, 1, 4, 1], // paper: agg.S2.ft.filter
    &[1, 128, 12, 36, 32, 3, 1, 1, 1, 1, 1], // paper: agg.S3.scorer.conv3x3_target agg.S3.scorer.conv3x3_candidates
    &[1, 32, 12, 36, 32, 1, 1, 0, 1, 1, 1], // paper: agg.S3.scorer.conv1x1a; small: agg.S2.scorer.conv1x1a; tiny: agg.S2.scorer.conv1x1a
    &[1, 32, 12, 36, 1, 1, 1, 0, 1, 1, 1], // paper: agg.S3.scorer.conv1x1b; small: agg.S2.scorer.conv1x1b; tiny: agg.S2.scorer.conv1x1b
    &[1, 128, 12, 36, 32, 1, 1, 0, 1, 1, 1], // paper: agg.S3.ft.P_in
    &[1, 144, 12, 36, 128, 1, 1, 0, 1, 4, 1], // paper: agg.S3.ft.filter; small: agg.S2.ft.filter
    &[1, 32, 12, 36, 128, 1, 1, 0, 1, 1, 1], // paper: agg.S3.ft.P_out
    &[1, 256, 6, 18, 32, 3, 1, 1, 1, 1, 1], // paper: agg.E.scorer.conv3x3_target agg.E.scorer.conv3x3_candidates
    &[1, 32, 6, 18, 32, 1, 1, 0, 1, 1, 1], // paper: agg.E.scorer.conv1x1a; small: agg.S3.scorer.conv1x1a; tiny: agg.S3.scorer.conv1x1a
    &[1, 32, 6, 18, 1, 1, 1, 0, 1, 1, 1], // paper: agg.E.scorer.conv1x1b; small: agg.S3.scorer.conv1x1b; tiny: agg.S3.scorer.conv1x1b
    &[1, 256, 6, 18, 32, 1, 1, 0, 1, 1, 1], // paper: agg.E.ft.P_in
    &[1, 144, 6, 18, 128, 1, 1, 0, 1, 4, 1], // paper: agg.E.ft.filter; tiny: agg.S3.ft.filter
    &[1, 32, 6, 18, 256, 1, 1, 0, 1, 1, 1], // paper: agg.E.ft.P_out
    &[1, 256, 6, 18, 1024, 3, 1, 1, 1, 1, 0], // paper: U3.up.conv3x3
    &[1, 256, 12, 36, 256, 3, 1, 1, 1, 1, 0], // paper: U3.up.conv3x3_post
    &[1, 256, 6, 18, 1024, 1, 1, 0, 1, 1, 0], // paper: U3.up.shortcut1x1
    &[1, 384, 12, 36, 512, 3, 1, 1, 1, 1, 0], // paper: U2.up.conv3x3
    &[1, 128, 24, 72, 128, 3, 1, 1, 1, 1, 0], // paper: U2.up.conv3x3_post
    &[1, 384, 12, 36, 512, 1, 1, 0, 1, 1, 0], // paper: U2.up.shortcut1x1
    &[1, 192, 24, 72, 256, 3, 1, 1, 1, 1, 0], // paper: U1.up.conv3x3
    &[1, 64, 48, 144, 64, 3, 1, 1, 1, 1, 0], // paper: U1.up.conv3x3_post
    &[1, 192, 24, 72, 256, 1, 1, 0, 1, 1, 0], // paper: U1.up.shortcut1x1
    &[1, 96, 48, 144, 128, 3, 1, 1, 1, 1, 0], // paper: U0.up.conv3x3
    &[1, 32, 96, 288, 32, 3, 1, 1, 1, 1, 0], // paper: U0.up.conv3x3_post
    &[1, 96, 48, 144, 128, 1, 1, 0, 1, 1, 0], // paper: U0.up.shortcut1x1
    &[1, 48, 96, 288, 48, 3, 1, 1, 1, 1, 0], // paper: out.res1-2.conv1 out.res1-2.conv2
    &[1, 48, 96, 288, 1, 3, 1, 1, 1, 1, 1], // paper: out.conv3x3
    &[1, 8, 48, 144, 8, 7, 1, 3, 1, 1, 0], // small: S0.proj.conv7x7/s1
    &[1, 8, 48, 144, 8, 3, 1, 1, 1, 1, 0], // small: S0.proj.conv3x3 S0.res1.conv1 S0.res1.conv2; tiny: U0.up.conv3x3_post
    &[1, 8, 48, 144, 8, 1, 1, 0, 1, 1, 0], // small: S0.proj.shortcut1x1/s1
    &[1, 8, 48, 144, 16, 3, 2, 1, 1, 1, 0], // small: S1.proj.conv3x3/s2
    &[1, 16, 24, 72, 16, 3, 1, 1, 1, 1, 0], // small: S1.proj.conv3x3 S1.res1-2.conv1 S1.res1-2.conv2; tiny: U1.up.conv3x3_post
    &[1, 8, 48, 144, 16, 1, 2, 0, 1, 1, 0], // small: S1.proj.shortcut1x1/s2
    &[1, 16, 24, 72, 32, 3, 2, 1, 1, 1, 0], // small: S2.proj.conv3x3/s2
    &[1, 32, 12, 36, 32, 3, 1, 1, 1, 1, 1], // small: S2.proj.conv3x3 S2.res1-2.conv1 S2.res1-2.conv2 agg.S2.scorer.conv3x3_target agg.S2.scorer.conv3x3_candidates; tiny: U2.up.conv3x3_post
    &[1, 16, 24, 72, 32, 1, 2, 0, 1, 1, 0], // small: S2.proj.shortcut1x1/s2
    &[1, 32, 12, 36, 64, 3, 2, 1, 1, 1, 0], // small: S3.proj.conv3x3/s2
    &[1, 64, 6, 18, 64, 3, 1, 1, 1, 1, 0], // small: S3.proj.conv3x3 S3.res1-2.conv1 S3.res1-2.conv2; tiny: U3.up.conv3x3_post
    &[1, 32, 12, 36, 64, 1, 2, 0, 1, 1, 0], // small: S3.proj.shortcut1x1/s2
    &[1, 64, 6, 18, 128, 3, 2, 1, 1, 1, 0], // small: E.proj.conv3x3/s2
    &[1, 128, 3, 9, 128, 3, 1, 1, 1, 1, 0], // small: E.proj.conv3x3 E.res1-5.conv1 E.res1-5.conv2
    &[1, 64, 6, 18, 128, 1, 2, 0, 1, 1, 0], // small: E.proj.shortcut1x1/s2
    &[1, 8, 48, 144, 32, 3, 1, 1, 1, 1, 1], // small: agg.S0.scorer.conv3x3_target agg.S0.scorer.conv3x3_candidates
    &[1, 48, 48, 144, 32, 1, 1, 0, 1, 4, 1], // small: agg.S0.ft.filter
    &[1, 16, 24, 72, 32, 3, 1, 1, 1, 1, 1], // small: agg.S1.scorer.conv3x3_target agg.S1.scorer.conv3x3_candidates
    &[1, 80, 24, 72, 64, 1, 1, 0, 1, 4, 1], // small: agg.S1.ft.filter
    &[1, 64, 6, 18, 32, 3, 1, 1, 1, 1, 1], // small: agg.S3.scorer.conv3x3_target agg.S3.scorer.conv3x3_candidates
    &[1, 272, 6, 18, 256, 1, 1, 0, 1, 4, 1], // small: agg.S3.ft.filter
    &[1, 128, 3, 9, 32, 3, 1, 1, 1, 1, 1], // small: agg.E.scorer.conv3x3_target agg.E.scorer.conv3x3_candidates
    &[1, 32, 3, 9, 32, 1, 1, 0, 1, 1, 1], // small: agg.E.scorer.conv1x1a; tiny: agg.E.scorer.conv1x1a
    &[1, 32, 3, 9, 1, 1, 1, 0, 1, 1, 1], // small: agg.E.scorer.conv1x1b; tiny: agg.E.scorer.conv1x1b
    &[1, 128, 3, 9, 32, 1, 1, 0, 1, 1, 1], // small: agg.E.ft.P_in
    &[1, 144, 3, 9, 128, 1, 1, 0, 1, 4, 0], // small: agg.E.ft.filter
    &[1, 32, 3, 9, 128, 1, 1, 0, 1, 1, 1], // small: agg.E.ft.P_out
    &[1, 128, 3, 9, 512, 3, 1, 1, 1, 1, 0], // small: U3.up.conv3x3
    &[1, 128, 6, 18, 128, 3, 1, 1, 1, 1, 0], // small: U3.up.conv3x3_post
    &[1, 128, 3, 9, 512, 1, 1, 0, 1, 1, 0], // small: U3.up.shortcut1x1
    &[1, 192, 6, 18, 256, 3, 1, 1, 1, 1, 0], // small: U2.up.conv3x3
    &[1, 64, 12, 36, 64, 3, 1, 1, 1, 1, 0], // small: U2.up.conv3x3_post
    &[1, 192, 6, 18, 256, 1, 1, 0, 1, 1, 0], // small: U2.up.shortcut1x1
    &[1, 96, 12, 36, 128, 3, 1, 1, 1, 1, 0], // small: U1.up.conv3x3
    &[1, 32, 24, 72, 32, 3, 1, 1, 1, 1, 0], // small: U1.up.conv3x3_post
    &[1, 96, 12, 36, 128, 1, 1, 0, 1, 1, 0], // small: U1.up.shortcut1x1
    &[1, 48, 24, 72, 64, 3, 1, 1, 1, 1, 0], // small: U0.up.conv3x3
    &[1, 16, 48, 144, 16, 3, 1, 1, 1, 1, 0], // small: U0.up.conv3x3_post
    &[1, 48, 24, 72, 64, 1, 1, 0, 1, 1, 0], // small: U0.up.shortcut1x1
    &[1, 24, 48, 144, 24, 3, 1, 1, 1, 1, 0], // small: out.res1-2.conv1 out.res1-2.conv2
    &[1, 24, 48, 144, 1, 3, 1, 1, 1, 1, 1], // small: out.conv3x3
    &[1, 8, 48, 144, 4, 7, 1, 3, 1, 1, 0], // tiny: S0.proj.conv7x7/s1
    &[1, 4, 48, 144, 4, 3, 1, 1, 1, 1, 0], // tiny: S0.proj.conv3x3 S0.res1.conv1 S0.res1.conv2
    &[1, 8, 48, 144, 4, 1, 1, 0, 1, 1, 0], // tiny: S0.proj.shortcut1x1/s1
    &[1, 4, 48, 144, 8, 3, 2, 1, 1, 1, 0], // tiny: S1.proj.conv3x3/s2
    &[1, 8, 24, 72, 8, 3, 1, 1, 1, 1, 0], // tiny: S1.proj.conv3x3 S1.res1-2.conv1 S1.res1-2.conv2
    &[1, 4, 48, 144, 8, 1, 2, 0, 1, 1, 0], // tiny: S1.proj.shortcut1x1/s2
    &[1, 8, 24, 72, 16, 3, 2, 1, 1, 1, 0], // tiny: S2.proj.conv3x3/s2
    &[1, 16, 12, 36, 16, 3, 1, 1, 1, 1, 0], // tiny: S2.proj.conv3x3 S2.res1-2.conv1 S2.res1-2.conv2
    &[1, 8, 24, 72, 16, 1, 2, 0, 1, 1, 0], // tiny: S2.proj.shortcut1x1/s2
    &[1, 16, 12, 36, 32, 3, 2, 1, 1, 1, 0], // tiny: S3.proj.conv3x3/s2
    &[1, 32, 6, 18, 32, 3, 1, 1, 1, 1, 1], // tiny: S3.proj.conv3x3 S3.res1-2.conv1 S3.res1-2.conv2 agg.S3.scorer.conv3x3_target agg.S3.scorer.conv3x3_candidates
    &[1, 16, 12, 36, 32, 1, 2, 0, 1, 1, 0], // tiny: S3.proj.shortcut1x1/s2
    &[1, 32, 6, 18, 64, 3, 2, 1, 1, 1, 0], // tiny: E.proj.conv3x3/s2
    &[1, 64, 3, 9, 64, 3, 1, 1, 1, 1, 0], // tiny: E.proj.conv3x3 E.res1-5.conv1 E.res1-5.conv2
    &[1, 32, 6, 18, 64, 1, 2, 0, 1, 1, 0], // tiny: E.proj.shortcut1x1/s2
    &[1, 4, 48, 144, 32, 3, 1, 1, 1, 1, 1], // tiny: agg.S0.scorer.conv3x3_target agg.S0.scorer.conv3x3_candidates
    &[1, 32, 48, 144, 16, 1, 1, 0, 1, 4, 1], // tiny: agg.S0.ft.filter
    &[1, 8, 24, 72, 32, 3, 1, 1, 1, 1, 1], // tiny: agg.S1.scorer.conv3x3_target agg.S1.scorer.conv3x3_candidates
    &[1, 48, 24, 72, 32, 1, 1, 0, 1, 4, 1], // tiny: agg.S1.ft.filter
    &[1, 16, 12, 36, 32, 3, 1, 1, 1, 1, 1], // tiny: agg.S2.scorer.conv3x3_target agg.S2.scorer.conv3x3_candidates
    &[1, 80, 12, 36, 64, 1, 1, 0, 1, 4, 1], // tiny: agg.S2.ft.filter
    &[1, 64, 3, 9, 32, 3, 1, 1, 1, 1, 1], // tiny: agg.E.scorer.conv3x3_target agg.E.scorer.conv3x3_candidates
    &[1, 272, 3, 9, 256, 1, 1, 0, 1, 4, 1], // tiny: agg.E.ft.filter
    &[1, 64, 3, 9, 256, 3, 1, 1, 1, 1, 0], // tiny: U3.up.conv3x3
    &[1, 64, 3, 9, 256, 1, 1, 0, 1, 1, 0], // tiny: U3.up.shortcut1x1
    &[1, 96, 6, 18, 128, 3, 1, 1, 1, 1, 0], // tiny: U2.up.conv3x3
    &[1, 96, 6, 18, 128, 1, 1, 0, 1, 1, 0], // tiny: U2.up.shortcut1x1
    &[1, 48, 12, 36, 64, 3, 1, 1, 1, 1, 0], // tiny: U1.up.conv3x3
    &[1, 48, 12, 36, 64, 1, 1, 0, 1, 1, 0], // tiny: U1.up.shortcut1x1
    &[1, 24, 24, 72, 32, 3, 1, 1, 1, 1, 0], // tiny: U0.up.conv3x3
    &[1, 24, 24, 72, 32, 1, 1, 0, 1, 1, 0], // tiny: U0.up.shortcut1x1
    &[1, 12, 48, 144, 12, 3, 1, 1, 1, 1, 0], // tiny: out.res1-2.conv1 out.res1-2.conv2
    &[1, 12, 48, 144, 1, 3, 1, 1, 1, 1, 1], // tiny: out.conv3x3
];

pub(super) fn decode(spec: &[usize]) -> Result<(Conv2dShape, bool)> {
    let &[n, c_in, h, w, c_out, k, stride, padding, dilation, groups, bias] = spec else {
        return Err(mismatch("conv2d check", "shape", "[N, C_in, H, W, C_out, k, stride, padding, dilation, groups, bias]", spec));
    };
    let params = Conv2dParams { stride, padding, dilation, groups };
    Ok((Conv2dShape::new("conv2d check", &[n, c_in, h, w], &[c_out, c_in / groups.max(1), k, k], params)?, bias != 0))
}

/// A check's random inputs (all of them, in a fixed order, for every direction).
struct Inputs {
    x: Vec<f32>,
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
    dy: Vec<f32>,
}

impl Inputs {
    fn new(cx: &mut CheckCx<'_>, s: &Conv2dShape, bias: bool) -> Inputs {
        let count = |d: [usize; 4]| d.iter().product::<usize>();
        let x = cx.uniform(count(s.x_dims()));
        let weight = cx.uniform(count(s.weight_dims()));
        let bias = bias.then(|| cx.uniform(s.c_out));
        let dy = cx.uniform(count(s.y_dims()));
        Inputs { x, weight, bias, dy }
    }
}

/// The reference computes a whole result where that costs at most
/// [`REFERENCE_BUDGET`] multiply-adds; otherwise a fixed random sample of the elements,
/// as many as the budget allows but from [`MIN_SAMPLE`] to [`MAX_SAMPLE`], to keep the
/// registry fast.
const REFERENCE_BUDGET: f64 = 4e6;
const MIN_SAMPLE: usize = 200;
const MAX_SAMPLE: usize = 2000;
/// Finite differences of the references run where they cost at most this many
/// multiply-adds (2 forwards per perturbed element): the small shapes.
const FINITE_DIFFERENCE_BUDGET: f64 = 2e7;

/// `cost`: multiply-adds of the reference per element.
fn sample(len: usize, cost: f64) -> Vec<usize> {
    use rand::SeedableRng;
    if len as f64 * cost <= REFERENCE_BUDGET {
        return (0..len).collect();
    }
    let count = ((REFERENCE_BUDGET / cost.max(1.0)) as usize).clamp(MIN_SAMPLE, MAX_SAMPLE).min(len);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(harness::SEED ^ len as u64);
    let mut indices = rand::seq::index::sample(&mut rng, len, count).into_vec();
    indices.sort_unstable();
    indices
}

/// Device result against the reference at [`sample`]d elements, on the normalised
/// measure (scale = Σ|terms| of each element); `cost` as for [`sample`].
fn compare_sampled(cx: &CheckCx<'_>, got: &[f32], cost: usize, reference: impl Fn(usize) -> (f64, f64)) -> Comparison {
    let indices = sample(got.len(), cost as f64);
    let (want, scale): (Vec<f64>, Vec<f64>) = indices.iter().map(|&i| reference(i)).unzip();
    let got: Vec<f32> = indices.iter().map(|&i| got[i]).collect();
    cx.compare(&got, &want, Some(&scale), Tolerance::DOT)
}

/// Checks an analytic reference gradient against central differences of
/// `loss = Σ dy·y` as a function of `param` (where affordable).
fn finite_difference(
    op: &str,
    s: &Conv2dShape,
    dy: &[f64],
    param: &[f64],
    want: impl FnOnce() -> Vec<f64>,
    forward: impl Fn(&[f64]) -> Vec<f64>,
) -> Result<()> {
    if 2.0 * param.len() as f64 * s.macs() > FINITE_DIFFERENCE_BUDGET {
        return Ok(());
    }
    harness::finite_difference(op, param, &want(), |p| forward(p).iter().zip(dy).map(|(y, d)| y * d).sum())
}

fn check_forward(cx: &mut CheckCx<'_>, spec: &[usize]) -> Result<Comparison> {
    check_forward_variant(cx, spec, None)
}

/// The forward with the variant forced (`None`: the one the device and shape get).
fn check_forward_variant(cx: &mut CheckCx<'_>, spec: &[usize], variant: Option<ForwardVariant>) -> Result<Comparison> {
    let (s, has_bias) = decode(spec)?;
    let inp = Inputs::new(cx, &s, has_bias);
    let x = cx.ctx.tensor_from_f32(&s.x_dims(), &inp.x)?;
    let weight = cx.ctx.tensor_from_f32(&s.weight_dims(), &inp.weight)?;
    let bias = inp.bias.as_ref().map(|b| cx.ctx.tensor_from_f32(&[s.c_out], b)).transpose()?;
    let mut rec = cx.ctx.recorder()?;
    let y = rec.tensor(&s.y_dims(), DType::F32)?;
    forward_into_variant(&mut rec, &x, &weight, bias.as_ref(), s.params, &y, variant)?;
    rec.submit()?;
    let (x64, w64, b64) = (harness::to_f64(&inp.x), harness::to_f64(&inp.weight), inp.bias.as_deref().map(harness::to_f64));
    Ok(compare_sampled(cx, &y.download_f32()?, s.cin_g() * s.kh * s.kw, |i| reference_forward_at(&s, &x64, &w64, b64.as_deref(), i)))
}

fn check_forward_tile(cx: &mut CheckCx<'_>, spec: &[usize], tile: usize) -> Result<Comparison> {
    let (px, cpl) = SUBGROUP_TILES[tile];
    check_forward_variant(cx, spec, Some(ForwardVariant::Subgroup { px, cpl }))
}

fn check_forward_rows(cx: &mut CheckCx<'_>, spec: &[usize], (px, cpl): (usize, usize)) -> Result<Comparison> {
    check_forward_variant(cx, spec, Some(ForwardVariant::Rows { px, cpl }))
}

fn check_grad_input_rows(cx: &mut CheckCx<'_>, spec: &[usize], (px, cpl): (usize, usize)) -> Result<Comparison> {
    check_grad_input_variant(cx, spec, Some(ForwardVariant::Rows { px, cpl }))
}

fn check_grad_input(cx: &mut CheckCx<'_>, spec: &[usize]) -> Result<Comparison> {
    check_grad_input_variant(cx, spec, None)
}

fn check_grad_input_tile(cx: &mut CheckCx<'_>, spec: &[usize], tile: usize) -> Result<Comparison> {
    let (px, cpl) = SUBGROUP_TILES[tile];
    check_grad_input_variant(cx, spec, Some(ForwardVariant::Subgroup { px, cpl }))
}

fn check_grad_input_variant(cx: &mut CheckCx<'_>, spec: &[usize], variant: Option<ForwardVariant>) -> Result<Comparison> {
    let (s, has_bias) = decode(spec)?;
    let inp = Inputs::new(cx, &s, has_bias);
    let (x64, w64, dy64) = (harness::to_f64(&inp.x), harness::to_f64(&inp.weight), harness::to_f64(&inp.dy));
    let want = || reference_grad_input(&s, &dy64, &w64);
    finite_difference("conv2d_grad_input", &s, &dy64, &x64, want, |x| reference_forward(&s, x, &w64, None))?;
    let dy = cx.ctx.tensor_from_f32(&s.y_dims(), &inp.dy)?;
    let weight = cx.ctx.tensor_from_f32(&s.weight_dims(), &inp.weight)?;
    let mut rec = cx.ctx.recorder()?;
    let dx = rec.tensor(&s.x_dims(), DType::F32)?;
    grad_input_into_variant(&mut rec, &dy, &weight, s.params, &dx, variant)?;
    rec.submit()?;
    Ok(compare_sampled(cx, &dx.download_f32()?, s.cout_g() * s.kh * s.kw, |i| reference_grad_input_at(&s, &dy64, &w64, i)))
}

fn check_grad_weight(cx: &mut CheckCx<'_>, spec: &[usize]) -> Result<Comparison> {
    check_grad_weight_variant(cx, spec, None)
}

fn check_grad_weight_tile(cx: &mut CheckCx<'_>, spec: &[usize], tile: usize) -> Result<Comparison> {
    let (px, cpl) = GRAD_WEIGHT_TILES[tile];
    check_grad_weight_variant(cx, spec, Some(GradWeightVariant::Subgroup { px, cpl }))
}

fn check_grad_weight_variant(cx: &mut CheckCx<'_>, spec: &[usize], variant: Option<GradWeightVariant>) -> Result<Comparison> {
    let (s, has_bias) = decode(spec)?;
    let inp = Inputs::new(cx, &s, has_bias);
    let (x64, w64, dy64) = (harness::to_f64(&inp.x), harness::to_f64(&inp.weight), harness::to_f64(&inp.dy));
    let want = || reference_grad_weight(&s, &x64, &dy64);
    finite_difference("conv2d_grad_weight", &s, &dy64, &w64, want, |w| reference_forward(&s, &x64, w, None))?;
    let x = cx.ctx.tensor_from_f32(&s.x_dims(), &inp.x)?;
    let dy = cx.ctx.tensor_from_f32(&s.y_dims(), &inp.dy)?;
    let mut rec = cx.ctx.recorder()?;
    let dweight = rec.tensor(&s.weight_dims(), DType::F32)?;
    grad_weight_into_variant(&mut rec, &x, &dy, s.params, &dweight, variant)?;
    rec.submit()?;
    Ok(compare_sampled(cx, &dweight.download_f32()?, s.n * s.ho * s.wo, |i| reference_grad_weight_at(&s, &x64, &dy64, i)))
}

/// The bias gradient depends on dy alone, so it is checked at every shape, with or
/// without a bias in the forward.
fn check_grad_bias(cx: &mut CheckCx<'_>, spec: &[usize]) -> Result<Comparison> {
    let (s, has_bias) = decode(spec)?;
    let inp = Inputs::new(cx, &s, has_bias);
    let (x64, w64, dy64) = (harness::to_f64(&inp.x), harness::to_f64(&inp.weight), harness::to_f64(&inp.dy));
    let b64 = inp.bias.as_deref().map_or_else(|| vec![0.0; s.c_out], harness::to_f64);
    let want = || reference_grad_bias(&s, &dy64);
    finite_difference("conv2d_grad_bias", &s, &dy64, &b64, want, |b| reference_forward(&s, &x64, &w64, Some(b)))?;
    let dy = cx.ctx.tensor_from_f32(&s.y_dims(), &inp.dy)?;
    let mut rec = cx.ctx.recorder()?;
    let dbias = grad_bias(&mut rec, &dy)?;
    rec.submit()?;
    Ok(compare_sampled(cx, &dbias.download_f32()?, s.n * s.ho * s.wo, |o| reference_grad_bias_at(&s, &dy64, o)))
}

static CHECKS: &[Check] = &[
    Check { name: "conv2d", shapes: SHAPES, run: check_forward },
    // Every forward variant on the odd shapes (a subgroup tile that cannot run a shape
    // on the device runs the plain kernel); the rows above and the preset rows run the
    // variant that each shape gets.
    Check { name: "conv2d[plain]", shapes: SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::Plain)) },
    Check { name: "conv2d[subgroup px8 c16]", shapes: SHAPES, run: |cx, spec| check_forward_tile(cx, spec, 0) },
    Check { name: "conv2d[subgroup px8 c32]", shapes: SHAPES, run: |cx, spec| check_forward_tile(cx, spec, 1) },
    Check { name: "conv2d[subgroup px32 c8]", shapes: SHAPES, run: |cx, spec| check_forward_tile(cx, spec, 2) },
    Check { name: "conv2d[subgroup px32 c16]", shapes: SHAPES, run: |cx, spec| check_forward_tile(cx, spec, 3) },
    Check { name: "conv2d[subgroup px32 c32]", shapes: SHAPES, run: |cx, spec| check_forward_tile(cx, spec, 4) },
    Check { name: "conv2d[rows px16 c16]", shapes: SHAPES, run: |cx, spec| check_forward_rows(cx, spec, ROWS_TILES[0]) },
    Check { name: "conv2d[rows px16 c24]", shapes: SHAPES, run: |cx, spec| check_forward_rows(cx, spec, ROWS_TILES[1]) },
    Check { name: "conv2d[rows px16 c32]", shapes: SHAPES, run: |cx, spec| check_forward_rows(cx, spec, ROWS_TILES[2]) },
    Check { name: "conv2d[pointwise]", shapes: SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::Pointwise)) },
    Check { name: "conv2d[to one]", shapes: SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::ToOne)) },
    Check { name: "conv2d[winograd f2]", shapes: SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 2 })) },
    Check { name: "conv2d[winograd f4]", shapes: SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 4 })) },
    Check { name: "conv2d_grad_input", shapes: SHAPES, run: check_grad_input },
    Check { name: "conv2d_grad_input[rows px16 c16]", shapes: SHAPES, run: |cx, spec| check_grad_input_rows(cx, spec, ROWS_TILES[0]) },
    Check { name: "conv2d_grad_input[rows px16 c24]", shapes: SHAPES, run: |cx, spec| check_grad_input_rows(cx, spec, ROWS_TILES[1]) },
    Check { name: "conv2d_grad_input[rows px16 c32]", shapes: SHAPES, run: |cx, spec| check_grad_input_rows(cx, spec, ROWS_TILES[2]) },
    Check { name: "conv2d_grad_input[rows px32 c16]", shapes: SHAPES, run: |cx, spec| check_grad_input_rows(cx, spec, ROWS_WIDE_TILES[0]) },
    Check { name: "conv2d_grad_input[rows px32 c24]", shapes: SHAPES, run: |cx, spec| check_grad_input_rows(cx, spec, ROWS_WIDE_TILES[1]) },
    Check { name: "conv2d_grad_input[rows px32 c32]", shapes: SHAPES, run: |cx, spec| check_grad_input_rows(cx, spec, ROWS_WIDE_TILES[2]) },
    Check { name: "conv2d_grad_input[pointwise]", shapes: SHAPES, run: |cx, spec| check_grad_input_variant(cx, spec, Some(ForwardVariant::Pointwise)) },
    Check { name: "conv2d_grad_input[winograd f2]", shapes: SHAPES, run: |cx, spec| check_grad_input_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 2 })) },
    Check { name: "conv2d_grad_input[winograd f4]", shapes: SHAPES, run: |cx, spec| check_grad_input_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 4 })) },
    Check { name: "conv2d[winograd f2 chunks]", shapes: WINOGRAD_CHUNK_SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 2 })) },
    Check { name: "conv2d_grad_input[winograd f2 chunks]", shapes: WINOGRAD_CHUNK_SHAPES, run: |cx, spec| check_grad_input_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 2 })) },
    Check { name: "conv2d[winograd f4 chunks]", shapes: WINOGRAD_CHUNK_SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 4 })) },
    Check { name: "conv2d_grad_input[winograd f4 chunks]", shapes: WINOGRAD_CHUNK_SHAPES, run: |cx, spec| check_grad_input_variant(cx, spec, Some(ForwardVariant::Winograd { tile: 4 })) },
    Check { name: "conv2d_grad_input[plain]", shapes: SHAPES, run: |cx, spec| check_grad_input_variant(cx, spec, Some(ForwardVariant::Plain)) },
    Check { name: "conv2d_grad_input[subgroup px8 c16]", shapes: SHAPES, run: |cx, spec| check_grad_input_tile(cx, spec, 0) },
    Check { name: "conv2d_grad_input[subgroup px8 c32]", shapes: SHAPES, run: |cx, spec| check_grad_input_tile(cx, spec, 1) },
    Check { name: "conv2d_grad_input[subgroup px32 c8]", shapes: SHAPES, run: |cx, spec| check_grad_input_tile(cx, spec, 2) },
    Check { name: "conv2d_grad_input[subgroup px32 c16]", shapes: SHAPES, run: |cx, spec| check_grad_input_tile(cx, spec, 3) },
    Check { name: "conv2d_grad_input[subgroup px32 c32]", shapes: SHAPES, run: |cx, spec| check_grad_input_tile(cx, spec, 4) },
    Check { name: "conv2d_grad_weight", shapes: SHAPES, run: check_grad_weight },
    Check { name: "conv2d_grad_weight[plain]", shapes: SHAPES, run: |cx, spec| check_grad_weight_variant(cx, spec, Some(GradWeightVariant::Plain)) },
    Check { name: "conv2d_grad_weight[to one]", shapes: SHAPES, run: |cx, spec| check_grad_weight_variant(cx, spec, Some(GradWeightVariant::ToOne)) },
    Check { name: "conv2d_grad_weight[subgroup px8 c8]", shapes: SHAPES, run: |cx, spec| check_grad_weight_tile(cx, spec, 0) },
    Check { name: "conv2d_grad_weight[subgroup px8 c16]", shapes: SHAPES, run: |cx, spec| check_grad_weight_tile(cx, spec, 1) },
    Check { name: "conv2d_grad_weight[subgroup px8 c32]", shapes: SHAPES, run: |cx, spec| check_grad_weight_tile(cx, spec, 2) },
    Check { name: "conv2d_grad_weight[subgroup px32 c8]", shapes: SHAPES, run: |cx, spec| check_grad_weight_tile(cx, spec, 3) },
    Check { name: "conv2d_grad_weight[subgroup px32 c16]", shapes: SHAPES, run: |cx, spec| check_grad_weight_tile(cx, spec, 4) },
    Check { name: "conv2d_grad_weight[subgroup px32 c32]", shapes: SHAPES, run: |cx, spec| check_grad_weight_tile(cx, spec, 5) },
    Check { name: "conv2d_grad_weight[winograd f2]", shapes: SHAPES, run: |cx, spec| check_grad_weight_variant(cx, spec, Some(GradWeightVariant::Winograd { tile: 2 })) },
    Check { name: "conv2d_grad_weight[winograd f4]", shapes: SHAPES, run: |cx, spec| check_grad_weight_variant(cx, spec, Some(GradWeightVariant::Winograd { tile: 4 })) },
    Check { name: "conv2d_grad_weight[winograd f2 chunks]", shapes: WINOGRAD_CHUNK_SHAPES, run: |cx, spec| check_grad_weight_variant(cx, spec, Some(GradWeightVariant::Winograd { tile: 2 })) },
    Check { name: "conv2d_grad_weight[winograd f4 chunks]", shapes: WINOGRAD_CHUNK_SHAPES, run: |cx, spec| check_grad_weight_variant(cx, spec, Some(GradWeightVariant::Winograd { tile: 4 })) },
    Check { name: "conv2d_grad_bias", shapes: SHAPES, run: check_grad_bias },
    Check { name: "conv2d[presets]", shapes: PRESET_SHAPES, run: check_forward },
    Check { name: "conv2d[plain,presets]", shapes: PRESET_SHAPES, run: |cx, spec| check_forward_variant(cx, spec, Some(ForwardVariant::Plain)) },
    Check { name: "conv2d_grad_input[presets]", shapes: PRESET_SHAPES, run: check_grad_input },
    Check { name: "conv2d_grad_input[plain,presets]", shapes: PRESET_SHAPES, run: |cx, spec| check_grad_input_variant(cx, spec, Some(ForwardVariant::Plain)) },
    Check { name: "conv2d_grad_weight[presets]", shapes: PRESET_SHAPES, run: check_grad_weight },
    Check { name: "conv2d_grad_bias[presets]", shapes: PRESET_SHAPES, run: check_grad_bias },
];

/// Golden op `conv2d` (params stride, padding, dilation, groups; inputs x, weight and
/// optionally bias → y; dy → dx, dweight and, with a bias, dbias).
fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    const PARAMS: [&str; 4] = ["stride", "padding", "dilation", "groups"];
    if let Some(unknown) = case.params.keys().find(|k| !PARAMS.contains(&k.as_str())) {
        return Err(Error::InvalidArgument(format!("golden case {}: unknown param `{unknown}` of conv2d (known: {})", case.name, PARAMS.join(", "))));
    }
    let params = Conv2dParams {
        stride: case.param_usize("stride", Some(1))?,
        padding: case.param_usize("padding", Some(0))?,
        dilation: case.param_usize("dilation", Some(1))?,
        groups: case.param_usize("groups", Some(1))?,
    };
    let (x_dims, x_data) = case.input_f32("x")?;
    let (w_dims, w_data) = case.input_f32("weight")?;
    let s = Conv2dShape::new("conv2d", x_dims, w_dims, params)?;
    let x = ctx.tensor_from_f32(x_dims, x_data)?;
    let weight = ctx.tensor_from_f32(w_dims, w_data)?;
    let bias = match case.inputs.contains_key("bias") {
        true => {
            let (b_dims, b_data) = case.input_f32("bias")?;
            case.expect_dims("bias", b_dims, &[s.c_out])?;
            Some(ctx.tensor_from_f32(b_dims, b_data)?)
        }
        false => None,
    };
    let dy = match case.upstream_f32("dy")? {
        Some((dy_dims, dy_data)) => {
            case.expect_dims("dy", dy_dims, &s.y_dims())?;
            Some(ctx.tensor_from_f32(dy_dims, dy_data)?)
        }
        None => None,
    };
    let mut rec = ctx.recorder()?;
    let y = forward(&mut rec, &x, &weight, bias.as_ref(), params)?;
    let grads = match &dy {
        Some(dy) => Some((
            grad_input(&mut rec, dy, &weight, params, x_dims)?,
            grad_weight(&mut rec, &x, dy, params, w_dims)?,
            bias.as_ref().map(|_| grad_bias(&mut rec, dy)).transpose()?,
        )),
        None => None,
    };
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(&s.y_dims(), y.download_f32()?));
    if let Some((dx, dweight, dbias)) = grads {
        result.grads.insert("dx".into(), golden::Array::f32(x_dims, dx.download_f32()?));
        result.grads.insert("dweight".into(), golden::Array::f32(w_dims, dweight.download_f32()?));
        if let Some(dbias) = dbias {
            result.grads.insert("dbias".into(), golden::Array::f32(&[s.c_out], dbias.download_f32()?));
        }
    }
    Ok(result)
}

// ---------------------------------------------------------------------------------
// Benches: representative convs of the paper preset, batch of 4 views.

/// `[N, C_in, H, W, C_out, k, stride]` (padding k/2).
const BENCH_SHAPES: [[usize; 7]; 5] = [
    [4, 8, 96, 288, 16, 7, 1],    // S0 Projection conv7x7
    [4, 32, 48, 144, 32, 3, 1],   // S1 Residual conv3x3
    [4, 256, 6, 18, 256, 3, 1],   // E Residual conv3x3
    [4, 16, 96, 288, 32, 3, 2],   // S1 Projection conv3x3/s2
    [4, 96, 48, 144, 128, 1, 1],  // U0 UpProjection shortcut conv1x1
];

static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "conv2d/7x7_8to16_4x96x288", prepare: |ctx| bench_case(ctx, 0, Pass::Forward) },
    bench::OpBench { name: "conv2d/3x3_32to32_4x48x144", prepare: |ctx| bench_case(ctx, 1, Pass::Forward) },
    bench::OpBench { name: "conv2d/3x3_256to256_4x6x18", prepare: |ctx| bench_case(ctx, 2, Pass::Forward) },
    bench::OpBench { name: "conv2d/3x3s2_16to32_4x96x288", prepare: |ctx| bench_case(ctx, 3, Pass::Forward) },
    bench::OpBench { name: "conv2d/1x1_96to128_4x48x144", prepare: |ctx| bench_case(ctx, 4, Pass::Forward) },
    bench::OpBench { name: "conv2d_grad_input/7x7_8to16_4x96x288", prepare: |ctx| bench_case(ctx, 0, Pass::GradInput) },
    bench::OpBench { name: "conv2d_grad_input/3x3_32to32_4x48x144", prepare: |ctx| bench_case(ctx, 1, Pass::GradInput) },
    bench::OpBench { name: "conv2d_grad_input/3x3_256to256_4x6x18", prepare: |ctx| bench_case(ctx, 2, Pass::GradInput) },
    bench::OpBench { name: "conv2d_grad_input/3x3s2_16to32_4x96x288", prepare: |ctx| bench_case(ctx, 3, Pass::GradInput) },
    bench::OpBench { name: "conv2d_grad_input/1x1_96to128_4x48x144", prepare: |ctx| bench_case(ctx, 4, Pass::GradInput) },
    bench::OpBench { name: "conv2d_grad_weight/7x7_8to16_4x96x288", prepare: |ctx| bench_case(ctx, 0, Pass::GradWeight) },
    bench::OpBench { name: "conv2d_grad_weight/3x3_32to32_4x48x144", prepare: |ctx| bench_case(ctx, 1, Pass::GradWeight) },
    bench::OpBench { name: "conv2d_grad_weight/3x3_256to256_4x6x18", prepare: |ctx| bench_case(ctx, 2, Pass::GradWeight) },
    bench::OpBench { name: "conv2d_grad_weight/3x3s2_16to32_4x96x288", prepare: |ctx| bench_case(ctx, 3, Pass::GradWeight) },
    bench::OpBench { name: "conv2d_grad_weight/1x1_96to128_4x48x144", prepare: |ctx| bench_case(ctx, 4, Pass::GradWeight) },
    bench::OpBench { name: "conv2d_grad_bias/4x128x48x144", prepare: |ctx| bench_grad_bias(ctx, 4) },
];

/// One pass of `BENCH_SHAPES[shape]`, prepared as `mvrefine bench convs` prepares its
/// cases ([`prepare`]).
fn bench_case(ctx: &crate::vk::Context, shape: usize, pass: Pass) -> Result<(bench::Work, bench::RecordRun)> {
    let s = bench_shape(shape)?;
    prepare(ctx, s, false, pass)
}

/// Records one run of `pass` of `conv` (with its bias in the forward), on tensors
/// prepared here.
pub fn prepare(ctx: &crate::vk::Context, s: Conv2dShape, bias: bool, pass: Pass) -> Result<(bench::Work, bench::RecordRun)> {
    let params = s.params;
    let weight = bench::input_tensor(ctx, &s.weight_dims())?;
    let run: bench::RecordRun = match pass {
        Pass::Forward => {
            let x = bench::input_tensor(ctx, &s.x_dims())?;
            let bias = if bias { Some(bench::input_tensor(ctx, &[s.c_out])?) } else { None };
            let y = ctx.tensor(&s.y_dims(), DType::F32)?;
            Box::new(move |rec| forward_into(rec, &x, &weight, bias.as_ref(), params, &y))
        }
        Pass::GradInput => {
            let dy = bench::input_tensor(ctx, &s.y_dims())?;
            let dx = ctx.tensor(&s.x_dims(), DType::F32)?;
            Box::new(move |rec| grad_input_into(rec, &dy, &weight, params, &dx))
        }
        Pass::GradWeight => {
            let (x, dy) = (bench::input_tensor(ctx, &s.x_dims())?, bench::input_tensor(ctx, &s.y_dims())?);
            Box::new(move |rec| grad_weight_into(rec, &x, &dy, params, &weight))
        }
    };
    Ok((bench::Work::Flops(2.0 * s.macs()), run))
}

fn bench_shape(shape: usize) -> Result<Conv2dShape> {
    let [n, c_in, h, w, c_out, k, stride] = BENCH_SHAPES[shape];
    Conv2dShape::new("conv2d bench", &[n, c_in, h, w], &[c_out, c_in, k, k], Conv2dParams::same(k, stride))
}

/// The bias gradient of `BENCH_SHAPES[shape]`'s output, in GB/s of dy read.
fn bench_grad_bias(ctx: &crate::vk::Context, shape: usize) -> Result<(bench::Work, bench::RecordRun)> {
    let s = bench_shape(shape)?;
    let dy = bench::input_tensor(ctx, &s.y_dims())?;
    let dbias = ctx.tensor(&[s.c_out], DType::F32)?;
    Ok((bench::Work::Bytes(4.0 * dy.numel() as f64), Box::new(move |rec| grad_bias_into(rec, &dy, &dbias))))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("conv2d", golden)] };
