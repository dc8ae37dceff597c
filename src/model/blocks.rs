//! The three blocks of MODEL.md on the device: `Residual`, `Projection` and
//! `UpProjection`. Convs inside blocks have no bias; padding is k/2 everywhere.

use super::arch::{Block, BlockKind};
use crate::nn::{BlockSkip, Step};
use crate::autograd::Var;
use crate::error::Result;
use crate::ops::conv2d::Conv2dParams;
use crate::ops::norm_elu::Shuffled;

/// The block's output for `x` (`[N, cin, H, W]`). Each GN is followed by its ELU (and
/// the residual or shortcut sum) in one pass ([`Step::norm_elu`]); the UpProjection's
/// pixel shuffles are read by those passes, not passes of their own.
pub fn forward(step: &mut Step<'_>, block: &Block, x: &Var) -> Result<Var> {
    let (p, g) = (block.params(), block.groups);
    let (kernel, stride, shuffle) = match block.kind {
        BlockKind::Residual => (3, 1, false),
        BlockKind::Projection { kernel, stride } => (kernel, stride, false),
        BlockKind::UpProjection => (3, 1, true),
    };
    let h = step.conv(x, &p.conv1, Conv2dParams::same(kernel, stride), false)?;
    let h = step.norm_elu(&h, &p.gn1, g, BlockSkip::None, if shuffle { Shuffled::A } else { Shuffled::Neither })?;
    let main = step.conv(&h, &p.conv2, Conv2dParams::same(3, 1), false)?;
    if block.kind == BlockKind::Residual {
        return step.norm_elu(&main, &p.gn2, g, BlockSkip::Residual(x), Shuffled::Neither);
    }
    let shortcut = step.conv(x, &p.shortcut_conv, Conv2dParams::same(1, stride), false)?;
    let shuffled = if shuffle { Shuffled::B } else { Shuffled::Neither };
    step.norm_elu(&main, &p.gn2, g, BlockSkip::Normed(&shortcut, &p.shortcut_gn), shuffled)
}
