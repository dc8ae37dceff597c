//! kernel-test's checks of `render::raster` (the `dev` feature only).

use super::*;
use crate::dev::harness::{Check, CheckCx, Comparison, OpDev, Tolerance};

/// A random test scene: `n` unit-sized triangles in front of (and some behind, some
/// crossing the near plane of) a camera at the origin looking along +z, and a camera
/// of the given size with ~90° field of view.
fn random_scene(cx: &mut CheckCx<'_>, n: usize, w: u32, h: u32) -> (RasterCamera, Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut positions = Vec::new();
    for _ in 0..n {
        let c = cx.uniform(3);
        let centre = [2.0 * c[0], 1.2 * c[1], 3.0 + 3.5 * c[2]];
        for _ in 0..3 {
            let o = cx.uniform(3);
            positions.push([centre[0] + o[0], centre[1] + o[1], centre[2] + o[2]]);
        }
    }
    let colors: Vec<[f32; 3]> = (0..3 * n)
        .map(|_| {
            let c = cx.uniform(3);
            [0.5 + 0.5 * c[0], 0.5 + 0.5 * c[1], 0.5 + 0.5 * c[2]]
        })
        .collect();
    let triangles = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    let f = f64::from(w) / 2.0;
    let pose = [[1.0, 0.0, 0.0, 0.05], [0.0, 1.0, 0.0, -0.02], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let k = Intrinsics { fx: f, fy: f, cx: f64::from(w - 1) / 2.0, cy: f64::from(h - 1) / 2.0, width: w, height: h };
    let camera = RasterCamera::from_pose(k, pose, 0.1, 8.0);
    (camera, positions, colors, triangles)
}

/// Device against the reference on a random scene, rendered into view 1 of 2, with
/// the mesh in chunks of 7 triangles. Ids must agree except at ambiguous pixels; the
/// features of every pixel where the ids agree are compared.
fn check(cx: &mut CheckCx<'_>, dims: &[usize], visibility: Visibility) -> Result<Comparison> {
    let (h, w, n) = (dims[0] as u32, dims[1] as u32, dims[2]);
    let (camera, positions, colors, triangles) = random_scene(cx, n, w, h);
    if visibility == Visibility::Atomic64 && Visibility::best(cx.ctx.info()) != Visibility::Atomic64 {
        return Err(Error::MissingFeature { kernel: "raster_atomic64".into(), feature: "shaderBufferInt64Atomics".into(), device: cx.ctx.info().name.clone() });
    }
    let mesh = GpuMesh::upload_in_chunks(cx.ctx, &positions, &colors, &triangles, 7)?;
    let (hu, wu) = (h as usize, w as usize);
    let features = cx.ctx.tensor(&[2, FEATURES, hu, wu], DType::F32)?;
    let ids_out = cx.ctx.tensor(&[2, 1, hu, wu], DType::U32)?;
    let mut rec = cx.ctx.recorder()?;
    render_with(&mut rec, &mesh, &camera, &features, &ids_out, 1, visibility)?;
    rec.submit()?;
    let hw = hu * wu;
    let got = features.download_f32()?;
    let got_ids = ids_out.download_u32()?;
    let (want, want_ids, ambiguous) = reference(&camera, &positions, &colors, &triangles, 1e-4);
    let (mut g, mut wv) = (Vec::new(), Vec::new());
    let mut unexplained = 0;
    for p in 0..hw {
        if got_ids[hw + p] != want_ids[p] {
            unexplained += usize::from(!ambiguous[p]);
            continue;
        }
        for c in 0..FEATURES {
            g.push(got[(FEATURES + c) * hw + p]);
            wv.push(want[c * hw + p]);
        }
    }
    let mut comparison = cx.compare(&g, &wv, None, Tolerance::RASTER);
    if unexplained > 0 {
        comparison.passed = false;
        log::error!("raster: {unexplained} pixels have another triangle than the reference, away from edges and ties");
    }
    Ok(comparison)
}

/// (height, width, triangles)
const SCENES: &[&[usize]] = &[&[7, 13, 5], &[24, 40, 30], &[48, 144, 60]];

static CHECKS: &[Check] = &[
    Check { name: "raster_atomic64+resolve", shapes: SCENES, run: |cx, d| check(cx, d, Visibility::Atomic64) },
    Check { name: "raster_two_pass32+resolve", shapes: SCENES, run: |cx, d| check(cx, d, Visibility::TwoPass32) },
];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };
