//! The warp's numeric checks (forward, both backwards, finite differences), golden
//! cases and benches.

use super::*;
use crate::dev::harness::{self, bench, golden, Check, CheckCx, Comparison, OpDev, Tolerance};

/// A check scene: V views of one location, their maps and inverse depths (a few
/// background zeros), at scale `s` of a full-resolution `full_h × full_w` rig.
pub(crate) struct Scene {
    pub views: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub scale: u32,
    pub src: Vec<f32>,
    pub idepth: Vec<f32>,
    pub table: Vec<(usize, usize)>,
    pub geometry: Vec<PairGeometry>,
}

pub(crate) fn scene(cx: &mut CheckCx<'_>, dims: &[usize]) -> Scene {
    let (views, c, full_h, full_w, scale) = (dims[0], dims[1], dims[2], dims[3], dims[4] as u32);
    let (h, w) = (full_h.div_ceil(1 << scale), full_w.div_ceil(1 << scale));
    let poses = random_poses(cx, views);
    let f = full_w as f64 / 2.0;
    let k = [f, f, (full_w as f64 - 1.0) / 2.0, (full_h as f64 - 1.0) / 2.0];
    let (mut table, mut geometry) = (Vec::new(), Vec::new());
    for t in 0..views {
        for n in (0..views).filter(|&n| n != t) {
            table.push((t, n));
            geometry.push(PairGeometry { target: k, source: k, t_nt: relative(&poses[n], &poses[t]) });
        }
    }
    let src = cx.uniform(views * c * h * w);
    let idepth = cx.uniform(views * h * w).iter().map(|&v| if v > 0.9 { 0.0 } else { 0.3 + 0.25 * v }).collect();
    Scene { views, c, h, w, scale, src, idepth, table, geometry }
}

impl Scene {
    fn tensors(&self, ctx: &Context) -> Result<(Pairs, Tensor, Tensor)> {
        Ok((
            Pairs::new(ctx, self.table.clone(), self.geometry.clone())?,
            ctx.tensor_from_f32(&[self.views, self.c, self.h, self.w], &self.src)?,
            ctx.tensor_from_f32(&[self.views, 1, self.h, self.w], &self.idepth)?,
        ))
    }

    fn factor(&self) -> f64 {
        1.0 / f64::from(1u32 << self.scale)
    }
}

fn check_forward(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let s = scene(cx, dims);
    let (pairs, src, idepth) = s.tensors(cx.ctx)?;
    let mut rec = cx.ctx.recorder()?;
    let out = warp(&mut rec, &pairs, &src, &idepth, s.scale)?;
    rec.submit()?;
    let (src64, d64) = (harness::to_f64(&s.src), harness::to_f64(&s.idepth));
    let batch = Batch { src: &src64, idepth: &d64, c: s.c, h: s.h, w: s.w };
    let want = reference(&batch, &s.table, &s.geometry, s.factor());
    // The mask flips where p_n lies on the border in f32 but not in f64: those
    // pixels are compared for everything but the mask.
    let (mut got, mut wanted) = (Vec::new(), Vec::new());
    for (t, w) in [&out.warped, &out.reproj, &out.xn].into_iter().zip(&want) {
        got.extend(t.download_f32()?);
        wanted.extend(w.iter().copied());
    }
    let sensitivity = sampling_sensitivity(&batch, &s.table, &s.geometry, s.factor());
    let scale: Vec<f64> = wanted.iter().enumerate().map(|(i, w)| w.abs() + sensitivity.get(i).copied().unwrap_or(0.0)).collect();
    let valid = out.valid.download_f32()?;
    let mut comparison = cx.compare(&got, &wanted, Some(&scale), Tolerance::WARP);
    let flips = valid.iter().zip(&want[3]).filter(|(&g, &w)| f64::from(g) != w).count();
    if flips > valid.len() / 1000 {
        comparison.passed = false;
    }
    Ok(comparison)
}

fn check_backward_src(cx: &mut CheckCx<'_>, dims: &[usize], scatter: Scatter) -> Result<Comparison> {
    let s = scene(cx, dims);
    let dwarped = cx.uniform(s.table.len() * s.c * s.h * s.w);
    let (src64, d64, dw64) = (harness::to_f64(&s.src), harness::to_f64(&s.idepth), harness::to_f64(&dwarped));
    let batch = Batch { src: &src64, idepth: &d64, c: s.c, h: s.h, w: s.w };
    let (want, magnitude) = reference_backward_src(&batch, &s.table, &s.geometry, &dw64, s.factor(), s.views);
    if s.h * s.w <= 128 {
        // The warp is linear in src: finite differences of Σ dwarped·warped.
        harness::finite_difference("warp_backward_src", &src64, &want, |src| {
            let b = Batch { src, idepth: &d64, c: s.c, h: s.h, w: s.w };
            reference(&b, &s.table, &s.geometry, s.factor())[0].iter().zip(&dw64).map(|(a, b)| a * b).sum()
        })?;
    }
    if scatter == Scatter::FloatAtomics && !cx.ctx.info().float32_atomic_add {
        return Err(Error::MissingFeature { kernel: "warp_backward_src_atomic_float".into(), feature: "shaderBufferFloat32AtomicAdd".into(), device: cx.ctx.info().name.clone() });
    }
    let (pairs, _, idepth) = s.tensors(cx.ctx)?;
    let dw = cx.ctx.tensor_from_f32(&[s.table.len(), s.c, s.h, s.w], &dwarped)?;
    let mut rec = cx.ctx.recorder()?;
    let dsrc = backward_src(&mut rec, &pairs, &[s.views, s.c, s.h, s.w], &idepth, &dw, s.scale, scatter)?;
    rec.submit()?;
    Ok(cx.compare(&dsrc.download_f32()?, &want, Some(&magnitude), Tolerance::WARP))
}

fn check_backward_depth(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let s = scene(cx, dims);
    let p = s.table.len();
    let (dwarped, dreproj) = (cx.uniform(p * s.c * s.h * s.w), cx.uniform(p * s.h * s.w));
    let (src64, d64, dw64, dr64) = (harness::to_f64(&s.src), harness::to_f64(&s.idepth), harness::to_f64(&dwarped), harness::to_f64(&dreproj));
    let batch = Batch { src: &src64, idepth: &d64, c: s.c, h: s.h, w: s.w };
    let (want, magnitude, kinks) = reference_backward_depth(&batch, &s.table, &s.geometry, &dw64, &dr64, s.factor(), s.views, 1e-3);
    // Central differences of each pixel's local loss, away from the kinks.
    let hw = s.h * s.w;
    let h = Tolerance::FINITE_DIFFERENCE_STEP;
    for t in 0..s.views {
        for px in (0..hw).filter(|&px| !kinks[t * hw + px]) {
            let d = d64[t * hw + px];
            let loss = |d| pixel_loss(&batch, &s.table, &s.geometry, &dw64, &dr64, t, px, d, s.factor());
            let numeric = (loss(d + h) - loss(d - h)) / (2.0 * h);
            let analytic = want[t * hw + px];
            if (numeric - analytic).abs() > 1e-4 * (1.0 + analytic.abs()) {
                return Err(Error::Internal(format!("warp_backward_depth: reference {analytic} vs finite differences {numeric} at view {t} pixel {px}")));
            }
        }
    }
    let (pairs, src, idepth) = s.tensors(cx.ctx)?;
    let dw = cx.ctx.tensor_from_f32(&[p, s.c, s.h, s.w], &dwarped)?;
    let dr = cx.ctx.tensor_from_f32(&[p, 1, s.h, s.w], &dreproj)?;
    let mut rec = cx.ctx.recorder()?;
    let didepth = backward_depth(&mut rec, &pairs, &src, &idepth, Some(&dw), Some(&dr), s.scale)?;
    rec.submit()?;
    let got = didepth.download_f32()?;
    // Away from kinks, where f32 and f64 may pick other taps, the gradients agree.
    let keep: Vec<usize> = (0..got.len()).filter(|&i| !kinks[i]).collect();
    let got: Vec<f32> = keep.iter().map(|&i| got[i]).collect();
    let want: Vec<f64> = keep.iter().map(|&i| want[i]).collect();
    let magnitude: Vec<f64> = keep.iter().map(|&i| magnitude[i]).collect();
    Ok(cx.compare(&got, &want, Some(&magnitude), Tolerance::WARP_GRADIENT))
}

/// (views, channels, full height, full width, scale)
const SCENES: &[&[usize]] = &[&[2, 1, 7, 13, 0], &[3, 3, 16, 24, 0], &[3, 2, 24, 40, 1], &[4, 16, 96, 288, 2], &[4, 32, 96, 288, 0]];
const SMALL_SCENES: &[&[usize]] = &[&[2, 1, 7, 13, 0], &[3, 3, 16, 24, 0], &[3, 2, 24, 40, 1], &[4, 8, 96, 288, 1]];

static CHECKS: &[Check] = &[
    Check { name: "warp", shapes: SCENES, run: check_forward },
    Check { name: "warp_backward_src_atomic_float", shapes: SMALL_SCENES, run: |cx, d| check_backward_src(cx, d, Scatter::FloatAtomics) },
    Check { name: "warp_backward_src_cas", shapes: SMALL_SCENES, run: |cx, d| check_backward_src(cx, d, Scatter::CompareAndSwap) },
    Check { name: "warp_backward_depth", shapes: SMALL_SCENES, run: check_backward_depth },
];

/// Golden op `inverse_depth_warp` (scale; src [1,C,H,W], idepth_t [1,1,H,W], K [3,3],
/// T_nt [4,4] → warped, reproj, valid).
fn golden(ctx: &Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let scale = case.param_usize("scale", Some(0))? as u32;
    let (src_dims, src) = case.input_f32("src")?;
    let (d_dims, d) = case.input_f32("idepth_t")?;
    let geometry = golden_geometry(case)?;
    let pairs = Pairs::new(ctx, vec![(0, 0)], vec![geometry])?;
    // One target and one source: both are view 0 of their own batch.
    let (src_t, d_t) = (ctx.tensor_from_f32(src_dims, src)?, ctx.tensor_from_f32(d_dims, d)?);
    if src_dims.len() != 4 || src_dims[0] != 1 {
        return Err(mismatch(&format!("golden case {}", case.name), "shape of `src`", "[1, C, H, W]", src_dims));
    }
    case.expect_dims("idepth_t", d_dims, &[1, 1, src_dims[2], src_dims[3]])?;
    let mut rec = ctx.recorder()?;
    let out = warp(&mut rec, &pairs, &src_t, &d_t, scale)?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    for (name, t) in [("warped", &out.warped), ("reproj", &out.reproj), ("valid", &out.valid)] {
        result.outputs.insert(name.into(), golden::Array::f32(t.dims(), t.download_f32()?));
    }
    Ok(result)
}

/// The pair geometry of a golden case: `K` [3,3] (full resolution, both views) and `T_nt` [4,4].
pub(crate) fn golden_geometry(case: &golden::GoldenCase) -> Result<PairGeometry> {
    let (k_dims, k) = case.input_f32("K")?;
    case.expect_dims("K", k_dims, &[3, 3])?;
    let (t_dims, t) = case.input_f32("T_nt")?;
    case.expect_dims("T_nt", t_dims, &[4, 4])?;
    let intrinsics = [k[0], k[4], k[2], k[5]].map(f64::from);
    Ok(PairGeometry { target: intrinsics, source: intrinsics, t_nt: std::array::from_fn(|i| std::array::from_fn(|j| f64::from(t[4 * i + j]))) })
}

/// MODEL.md's aggregation: all 12 ordered pairs of a 4-view location, a 64-channel map
/// at each of the 5 scales of a 96×288 view (forward warps, and with `backward`, the
/// backward to the source and to the depth).
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "warp/12pairs_64ch_5scales", prepare: |ctx| bench_case(ctx, false) },
    bench::OpBench { name: "warp_backward/12pairs_64ch_5scales", prepare: |ctx| bench_case(ctx, true) },
];

fn bench_case(ctx: &Context, backward: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let (views, c, h, w) = (4usize, 64usize, 96usize, 288usize);
    let k = [144.0, 144.0, 143.5, 47.5];
    let poses: Vec<[[f64; 4]; 4]> = (0..views)
        .map(|v| {
            let a = 0.02 * v as f64;
            [[a.cos(), 0.0, a.sin(), 0.2 * v as f64], [0.0, 1.0, 0.0, 0.0], [-a.sin(), 0.0, a.cos(), 0.0], [0.0, 0.0, 0.0, 1.0]]
        })
        .collect();
    let pairs = Pairs::all_ordered(ctx, 1, views, |_, t, n| PairGeometry { target: k, source: k, t_nt: relative(&poses[n], &poses[t]) })?;
    let mut levels = Vec::new();
    let mut bytes = 0.0;
    for s in 0..5u32 {
        let (hs, ws) = crate::geometry::pyramid::level_size(h, w, s);
        let src = ctx.tensor_from_f32(&[views, c, hs, ws], &bench::inputs(views * c * hs * ws))?;
        let depth: Vec<f32> = bench::inputs(views * hs * ws).iter().map(|v| 0.3 + 0.1 * v).collect();
        let depth = ctx.tensor_from_f32(&[views, 1, hs, ws], &depth)?;
        let dwarped = ctx.tensor_from_f32(&[pairs.len(), c, hs, ws], &bench::inputs(pairs.len() * c * hs * ws))?;
        // Per pair and pixel: C values gathered (4 taps) and written.
        bytes += (pairs.len() * hs * ws * c * 4 * (4 + 1)) as f64 * if backward { 2.0 } else { 1.0 };
        levels.push((s, src, depth, dwarped));
    }
    let run: bench::RecordRun = Box::new(move |rec| {
        for (s, src, depth, dwarped) in &levels {
            if backward {
                backward_src(rec, &pairs, src.dims(), depth, dwarped, *s, Scatter::best(rec.device_info()))?;
                backward_depth(rec, &pairs, src, depth, Some(dwarped), None, *s)?;
            } else {
                warp(rec, &pairs, src, depth, *s)?;
            }
        }
        Ok(())
    });
    Ok((bench::Work::Bytes(bytes), run))
}

/// Random poses of `views` cameras looking roughly the same way, a few decimetres apart.
fn random_poses(cx: &mut CheckCx<'_>, views: usize) -> Vec<[[f64; 4]; 4]> {
    (0..views)
        .map(|_| {
            let a = cx.uniform(6);
            let (rx, ry, rz) = (0.06 * f64::from(a[0]), 0.06 * f64::from(a[1]), 0.06 * f64::from(a[2]));
            let (cx_, sx, cy_, sy, cz, sz) = (rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin());
            // R = Rz · Ry · Rx
            let r = [
                [cz * cy_, cz * sy * sx - sz * cx_, cz * sy * cx_ + sz * sx],
                [sz * cy_, sz * sy * sx + cz * cx_, sz * sy * cx_ - cz * sx],
                [-sy, cy_ * sx, cy_ * cx_],
            ];
            let t = [0.3 * f64::from(a[3]), 0.2 * f64::from(a[4]), 0.3 * f64::from(a[5])];
            [[r[0][0], r[0][1], r[0][2], t[0]], [r[1][0], r[1][1], r[1][2], t[1]], [r[2][0], r[2][1], r[2][2], t[2]], [0.0, 0.0, 0.0, 1.0]]
        })
        .collect()
}

/// The local loss of target pixel `px` of view `t`: Σ over its pairs of
/// dwarped·warped + dreproj·reproj, as a function of its inverse depth.
fn pixel_loss(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], dwarped: &[f64], dreproj: &[f64], t: usize, px: usize, d: f64, scale: f64) -> f64 {
    let (c, hw) = (batch.c, batch.h * batch.w);
    table
        .iter()
        .zip(geometry)
        .enumerate()
        .filter(|(_, (&(tt, _), _))| tt == t)
        .map(|(q, (&(_, n), g))| {
            let (warped, reproj, _, _) = batch.pixel(g, n, px / batch.w, px % batch.w, d, scale);
            warped.iter().enumerate().map(|(ch, v)| v * dwarped[(q * c + ch) * hw + px]).sum::<f64>() + reproj * dreproj[q * hw + px]
        })
        .sum()
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("inverse_depth_warp", golden)] };
