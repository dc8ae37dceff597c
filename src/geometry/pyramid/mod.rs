//! Pyramids of inverse depth and ids: level s sub-samples with stride 2^s (MODEL.md),
//! so that pixel (i, j) of level s is pixel (2^s·i, 2^s·j) of the full image and the
//! intrinsics scale by 2^-s. Sizes round up, as the network's stride-2 convs do.

use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::Tensor;
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for SUBSAMPLE {
        planes: u32,
        height: u32,
        width: u32,
        out_height: u32,
        out_width: u32,
        stride: u32,
    }
}

/// Size of level `scale` of an `h × w` image.
pub fn level_size(h: usize, w: usize, scale: u32) -> (usize, usize) {
    (h.div_ceil(1 << scale), w.div_ceil(1 << scale))
}

/// Level `scale` of `x` [N, C, H, W] (f32 or u32).
pub fn subsample(rec: &mut Recorder<'_>, x: &Tensor, scale: u32) -> Result<Tensor> {
    let d = x.dims();
    if d.len() != 4 || scale > 8 {
        return Err(mismatch("subsample", "input and scale", "[N, C, H, W] and scale ≤ 8", format!("{} and {scale}", x.shape())));
    }
    let (oh, ow) = level_size(d[2], d[3], scale);
    let out = rec.tensor(&[d[0], d[1], oh, ow], x.dtype())?;
    let planes = d[0] * d[1];
    let push = Push { planes: planes as u32, height: d[2] as u32, width: d[3] as u32, out_height: oh as u32, out_width: ow as u32, stride: 1 << scale };
    let max_y = rec.device_info().max_workgroup_count[1] as usize;
    let (y, z) = if planes <= max_y { (planes, 1) } else { (max_y, planes.div_ceil(max_y)) };
    rec.dispatch(ids::SUBSAMPLE, &[x, &out], bytemuck::bytes_of(&push), [(oh * ow).div_ceil(crate::ops::workgroup_width(ids::SUBSAMPLE) as usize) as u32, y as u32, z as u32])?;
    Ok(out)
}

/// Levels 0..=`top` of `x` (level 0 is `x` itself).
pub fn pyramid(rec: &mut Recorder<'_>, x: &Tensor, top: u32) -> Result<Vec<Tensor>> {
    let mut levels = vec![x.clone()];
    for s in 1..=top {
        levels.push(subsample(rec, x, s)?);
    }
    Ok(levels)
}

pub fn reference(x: &[f64], n: usize, h: usize, w: usize, scale: u32) -> Vec<f64> {
    let (oh, ow) = level_size(h, w, scale);
    let stride = 1 << scale;
    (0..n * oh * ow).map(|k| x[((k / (oh * ow)) * h + stride * ((k % (oh * ow)) / ow)) * w + stride * (k % ow)]).collect()
}
