//! kernel-test's checks and golden runner of `geometry::occlusion` (the `dev` feature only).

use super::*;
use crate::geometry::warp::checks::{golden_geometry, scene};
use crate::vk::Context;
use crate::dev::harness::{golden, Check, CheckCx, Comparison, OpDev, Tolerance};

/// Random ids from a small alphabet (so that many pairs match), background 0 where
/// the inverse depth is 0; the targets' ids are the full ones sub-sampled.
fn check(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let s = scene(cx, dims);
    let (fh, fw) = (dims[2], dims[3]);
    let ids_full: Vec<u32> = cx.uniform(s.views * fh * fw).iter().map(|&v| ((v + 1.0) * 1.5) as u32).collect();
    let full64: Vec<f64> = ids_full.iter().map(|&v| f64::from(v)).collect();
    let ids_t: Vec<u32> = pyramid::reference(&full64, s.views, fh, fw, s.scale).iter().map(|&v| v as u32).collect();
    let ctx = cx.ctx;
    let pairs = Pairs::new(ctx, s.table.clone(), s.geometry.clone())?;
    let idepth = ctx.tensor_from_f32(&[s.views, 1, s.h, s.w], &s.idepth)?;
    let full = ctx.tensor_from_u32(&[s.views, 1, fh, fw], &ids_full)?;
    let mut rec = ctx.recorder()?;
    // The targets' ids at scale s come from the device pyramid, as in the model.
    let ids_s = pyramid::subsample(&mut rec, &full, s.scale)?;
    let m = mask(&mut rec, &pairs, &idepth, &ids_s, &full, s.scale)?;
    rec.submit()?;
    let got = m.download_f32()?;
    let (want, ambiguous) = reference(&s.table, &s.geometry, &crate::dev::harness::to_f64(&s.idepth), &ids_t, &ids_full, s.h, s.w, (fh, fw), s.scale, 1e-4);
    let keep: Vec<usize> = (0..got.len()).filter(|&i| !ambiguous[i]).collect();
    let seen = keep.iter().filter(|&&i| want[i] == 1.0).count();
    let mut c = cx.compare(&keep.iter().map(|&i| got[i]).collect::<Vec<_>>(), &keep.iter().map(|&i| want[i]).collect::<Vec<_>>(), None, Tolerance::EXACT);
    // A test that sees nothing would prove nothing.
    c.passed &= seen > 0 && seen < keep.len();
    Ok(c)
}

static CHECKS: &[Check] =
    &[Check { name: "occlusion", shapes: &[&[2, 1, 7, 13, 0], &[3, 1, 24, 40, 1], &[4, 1, 96, 288, 2], &[4, 1, 96, 288, 4]], run: check }];

/// Golden op `occlusion_mask` (scale; id_t [1,1,H,W] u32 at scale s, id_n [1,1,H0,W0]
/// u32 at full resolution, idepth_t [1,1,H,W], K [3,3], T_nt [4,4] → mask).
fn golden(ctx: &Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let scale = case.param_usize("scale", Some(0))? as u32;
    let (t_dims, id_t) = case.input_u32("id_t")?;
    let (n_dims, id_n) = case.input_u32("id_n")?;
    let (d_dims, d) = case.input_f32("idepth_t")?;
    case.expect_dims("idepth_t", d_dims, t_dims)?;
    let pairs = Pairs::new(ctx, vec![(0, 0)], vec![golden_geometry(case)?])?;
    let (idepth, ids_t, ids_full) = (ctx.tensor_from_f32(d_dims, d)?, ctx.tensor_from_u32(t_dims, id_t)?, ctx.tensor_from_u32(n_dims, id_n)?);
    let mut rec = ctx.recorder()?;
    let m = mask(&mut rec, &pairs, &idepth, &ids_t, &ids_full, scale)?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("mask".into(), golden::Array::f32(m.dims(), m.download_f32()?));
    Ok(result)
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[("occlusion_mask", golden)] };
