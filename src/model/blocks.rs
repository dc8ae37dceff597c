//! The three blocks of MODEL.md on the device: `Residual`, `Projection` and
//! `UpProjection`. Convs inside blocks have no bias; padding is k/2 everywhere.

use super::arch::{Block, BlockKind};
use super::step::{BlockSkip, Step};
use crate::autograd::Var;
use crate::error::Result;
use crate::ops::conv2d::Conv2dParams;

/// The block's output for `x` (`[N, cin, H, W]`). Each GN is followed by its ELU (and
/// the residual or shortcut sum) in one pass ([`Step::norm_elu`]).
pub fn forward(step: &mut Step<'_>, block: &Block, x: &Var) -> Result<Var> {
    let (p, g) = (&block.name, block.groups);
    let (kernel, stride, shuffle) = match block.kind {
        BlockKind::Residual => (3, 1, false),
        BlockKind::Projection { kernel, stride } => (kernel, stride, false),
        BlockKind::UpProjection => (3, 1, true),
    };
    let h = conv_shuffled(step, x, &format!("{p}.conv1"), Conv2dParams::same(kernel, stride), shuffle)?;
    let h = step.norm_elu(&h, &format!("{p}.gn1"), g, BlockSkip::None)?;
    let main = step.conv(&h, &format!("{p}.conv2"), Conv2dParams::same(3, 1), false)?;
    if block.kind == BlockKind::Residual {
        return step.norm_elu(&main, &format!("{p}.gn2"), g, BlockSkip::Residual(x));
    }
    let shortcut = conv_shuffled(step, x, &format!("{p}.shortcut.conv"), Conv2dParams::same(1, stride), shuffle)?;
    step.norm_elu(&main, &format!("{p}.gn2"), g, BlockSkip::Normed(&shortcut, &format!("{p}.shortcut.gn")))
}

/// `conv(x)`, with a pixel shuffle by 2 after it where `shuffle`.
fn conv_shuffled(step: &mut Step<'_>, x: &Var, conv: &str, params: Conv2dParams, shuffle: bool) -> Result<Var> {
    let y = step.conv(x, conv, params, false)?;
    if shuffle { step.pixel_shuffle(&y) } else { Ok(y) }
}
