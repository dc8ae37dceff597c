//! The three blocks of MODEL.md on the device: `Residual`, `Projection` and
//! `UpProjection`. Convs inside blocks have no bias; padding is k/2 everywhere.

use super::arch::{Block, BlockKind};
use super::step::Step;
use crate::autograd::Var;
use crate::error::Result;
use crate::ops::conv2d::Conv2dParams;

/// The block's output for `x` (`[N, cin, H, W]`).
pub fn forward(step: &mut Step<'_>, block: &Block, x: &Var) -> Result<Var> {
    let (p, g) = (&block.name, block.groups);
    match block.kind {
        BlockKind::Residual => {
            let h = conv_norm(step, x, &format!("{p}.conv1"), &format!("{p}.gn1"), Conv2dParams::same(3, 1), g, false)?;
            let h = step.elu(&h)?;
            let h = conv_norm(step, &h, &format!("{p}.conv2"), &format!("{p}.gn2"), Conv2dParams::same(3, 1), g, false)?;
            let sum = step.add(x, &h)?;
            step.elu(&sum)
        }
        BlockKind::Projection { kernel, stride } => {
            let h = conv_norm(step, x, &format!("{p}.conv1"), &format!("{p}.gn1"), Conv2dParams::same(kernel, stride), g, false)?;
            let h = step.elu(&h)?;
            let main = conv_norm(step, &h, &format!("{p}.conv2"), &format!("{p}.gn2"), Conv2dParams::same(3, 1), g, false)?;
            let shortcut = conv_norm(step, x, &format!("{p}.shortcut.conv"), &format!("{p}.shortcut.gn"), Conv2dParams::same(1, stride), g, false)?;
            let sum = step.add(&main, &shortcut)?;
            step.elu(&sum)
        }
        BlockKind::UpProjection => {
            let h = conv_norm(step, x, &format!("{p}.conv1"), &format!("{p}.gn1"), Conv2dParams::same(3, 1), g, true)?;
            let h = step.elu(&h)?;
            let main = conv_norm(step, &h, &format!("{p}.conv2"), &format!("{p}.gn2"), Conv2dParams::same(3, 1), g, false)?;
            let shortcut = conv_norm(step, x, &format!("{p}.shortcut.conv"), &format!("{p}.shortcut.gn"), Conv2dParams::same(1, 1), g, true)?;
            let sum = step.add(&main, &shortcut)?;
            step.elu(&sum)
        }
    }
}

/// `GN(conv(x))`, with a pixel shuffle by 2 between them where `shuffle`.
fn conv_norm(step: &mut Step<'_>, x: &Var, conv: &str, norm: &str, params: Conv2dParams, groups: usize, shuffle: bool) -> Result<Var> {
    let y = step.conv(x, conv, params, false)?;
    let y = if shuffle { step.pixel_shuffle(&y)? } else { y };
    step.group_norm(&y, norm, groups)
}
