//! The triangle-id occlusion test: a target pixel is seen, unoccluded, by a source
//! view iff the warp is valid, the pixel has a surface (id ≠ 0), and the source's id at
//! the pixel nearest to where the point lands — looked up in the source's
//! full-resolution id image at 2^s·p_n — is the same triangle (MODEL.md).

use super::pyramid;
use super::warp::{PairGeometry, Pairs};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for OCCLUSION {
        height: u32,
        width: u32,
        full_height: u32,
        full_width: u32,
        scale: f32,
    }
}

/// The mask [P, 1, H, W] (1.0 = seen) at scale `scale`, from the targets' inverse
/// depth and ids at that scale ([N, 1, H, W]) and every view's full-resolution ids
/// ([N, 1, H0, W0]).
pub fn mask(rec: &mut Recorder<'_>, pairs: &Pairs, idepth: &Tensor, ids_t: &Tensor, ids_full: &Tensor, scale: u32) -> Result<Tensor> {
    idepth.expect_dtype("occlusion_mask", DType::F32)?;
    ids_t.expect_dtype("occlusion_mask", DType::U32)?;
    ids_full.expect_dtype("occlusion_mask", DType::U32)?;
    let (d, f) = (idepth.dims(), ids_full.dims());
    if d.len() != 4 || ids_t.dims() != d || f.len() != 4 || f[0] != d[0] || pyramid::level_size(f[2], f[3], scale) != (d[2], d[3]) {
        return Err(mismatch(
            "occlusion_mask",
            "shapes",
            format!("idepth and ids_t [N, 1, H, W] at scale {scale} of ids_full [N, 1, H0, W0]"),
            format!("{}, {}, {}", idepth.shape(), ids_t.shape(), ids_full.shape()),
        ));
    }
    let out = rec.tensor(&[pairs.len(), 1, d[2], d[3]], DType::F32)?;
    let push = Push { height: d[2] as u32, width: d[3] as u32, full_height: f[2] as u32, full_width: f[3] as u32, scale: 1.0 / (1u32 << scale) as f32 };
    rec.dispatch(ids::OCCLUSION, &[pairs.geometry_tensor(), pairs.table_tensor(), idepth, ids_t, ids_full, &out], bytemuck::bytes_of(&push), [(d[2] * d[3]).div_ceil(crate::ops::workgroup_width(ids::OCCLUSION) as usize) as u32, pairs.len() as u32, 1])?;
    Ok(out)
}

/// The f64 reference: the mask, and where it is ambiguous (the point lands within
/// `margin` of the border or of a rounding boundary between two full-resolution pixels).
pub fn reference(table: &[(usize, usize)], geometry: &[PairGeometry], idepth: &[f64], ids_t: &[u32], ids_full: &[u32], h: usize, w: usize, full: (usize, usize), scale: u32, margin: f64) -> (Vec<f64>, Vec<bool>) {
    let (hw, factor) = (h * w, 1.0 / f64::from(1u32 << scale));
    let (fh, fw) = full;
    let (mut mask, mut ambiguous) = (vec![0.0; table.len() * hw], vec![false; table.len() * hw]);
    for (q, (&(t, n), g)) in table.iter().zip(geometry).enumerate() {
        for px in 0..hw {
            let id = ids_t[t * hw + px];
            let (_, p, front) = g.project(px / w, px % w, idepth[t * hw + px], factor);
            let inside = p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (w - 1) as f64 && p[1] <= (h - 1) as f64;
            let border = [p[0], p[1], (w - 1) as f64 - p[0], (h - 1) as f64 - p[1]].iter().any(|v| v.abs() < margin);
            if id == 0 || !front || !inside {
                ambiguous[q * hw + px] = id != 0 && front && border;
                continue;
            }
            let full_p = [p[0] / factor, p[1] / factor];
            let half = |v: f64| ((v - v.floor()) - 0.5).abs() < margin;
            ambiguous[q * hw + px] = border || half(full_p[0]) || half(full_p[1]);
            let (x, y) = (((full_p[0] + 0.5).floor() as usize).min(fw - 1), ((full_p[1] + 0.5).floor() as usize).min(fh - 1));
            mask[q * hw + px] = f64::from(u8::from(ids_full[(n * fh + y) * fw + x] == id));
        }
    }
    (mask, ambiguous)
}
