//! End to end: two views of a rendered mesh, warped into each other. Where the
//! triangle-id occlusion test says a target pixel is seen by the source, the source's
//! rendered inverse depth sampled at p_n must equal the reprojected inverse depth d̃:
//! the conventions of the renderer and of the warp (poses, T_{n,t} = P_n⁻¹·P_t, pixel
//! centres, K) agree.

mod common;

use mvrefine::geometry::{occlusion, pyramid, warp};
use mvrefine::render::raster::{self, GpuMesh, RasterCamera, FEATURES};
use mvrefine::{Context, DType};

fn surface() -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let (mut positions, mut colors, mut triangles) = (Vec::new(), Vec::new(), Vec::new());
    let n = 16u32;
    for i in 0..=n {
        for j in 0..=n {
            let (x, y) = (-8.0 + 16.0 * j as f32 / n as f32, -5.0 + 10.0 * i as f32 / n as f32);
            // A smooth wave with a box in front of it, so that some pixels are occluded.
            positions.push([x, y, 7.0 + 0.6 * (0.9 * x).sin() * (0.6 * y).cos()]);
            colors.push([0.5; 3]);
        }
    }
    for i in 0..n {
        for j in 0..n {
            let a = i * (n + 1) + j;
            triangles.extend([[a, a + 1, a + n + 1], [a + 1, a + n + 2, a + n + 1]]);
        }
    }
    let k = positions.len() as u32;
    positions.extend([[-0.6, -0.6, 4.0], [0.6, -0.6, 4.0], [0.6, 0.6, 4.0], [-0.6, 0.6, 4.0]]);
    colors.extend([[1.0, 0.0, 0.0]; 4]);
    triangles.extend([[k, k + 1, k + 2], [k, k + 2, k + 3]]);
    (positions, colors, triangles)
}

fn pose(yaw: f64, tx: f64) -> [[f64; 4]; 4] {
    let (c, s) = (yaw.cos(), yaw.sin());
    [[c, 0.0, s, tx], [0.0, 1.0, 0.0, 0.05 * tx], [-s, 0.0, c, 0.0], [0.0, 0.0, 0.0, 1.0]]
}

#[test]
fn warped_rendered_depth_matches_the_reprojected_depth_where_unoccluded() {
    let ctx = common::context();
    let (positions, colors, triangles) = surface();
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    let (h, w) = (48usize, 64usize);
    let k = [32.0, 32.0, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    let poses = [pose(0.0, 0.0), pose(0.06, 0.5)];
    let features = ctx.tensor(&[2, FEATURES, h, w], DType::F32).unwrap();
    let ids = ctx.tensor(&[2, 1, h, w], DType::U32).unwrap();
    let pairs = warp::Pairs::all_ordered(&ctx, 1, 2, |_, t, n| warp::PairGeometry { target: k, source: k, t_nt: warp::relative(&poses[n], &poses[t]) }).unwrap();

    let mut rec = ctx.recorder().unwrap();
    for (view, p) in poses.iter().enumerate() {
        let intrinsics = mvrefine::geometry::Intrinsics { fx: k[0], fy: k[1], cx: k[2], cy: k[3], width: w as u32, height: h as u32 };
        let cam = RasterCamera::from_pose(intrinsics, *p, 0.1, 100.0);
        raster::render(&mut rec, &mesh, &cam, &features, &ids, view).unwrap();
    }
    rec.submit().unwrap();
    // The inverse-depth channel of both views.
    let all = features.download_f32().unwrap();
    let hw = h * w;
    let idepth_data: Vec<f32> = (0..2).flat_map(|v| all[v * FEATURES * hw..v * FEATURES * hw + hw].to_vec()).collect();
    let idepth = ctx.tensor_from_f32(&[2, 1, h, w], &idepth_data).unwrap();

    for scale in [0u32, 1] {
        let mut rec = ctx.recorder().unwrap();
        let depth_s = pyramid::subsample(&mut rec, &idepth, scale).unwrap();
        let ids_s = pyramid::subsample(&mut rec, &ids, scale).unwrap();
        let out = warp::warp(&mut rec, &pairs, &depth_s, &depth_s, scale).unwrap();
        let mask = occlusion::mask(&mut rec, &pairs, &depth_s, &ids_s, &ids, scale).unwrap();
        rec.submit().unwrap();
        let (warped, reproj, mask) = (out.warped.download_f32().unwrap(), out.reproj.download_f32().unwrap(), mask.download_f32().unwrap());
        let seen: Vec<usize> = (0..mask.len()).filter(|&i| mask[i] == 1.0).collect();
        let surface = idepth_data.iter().filter(|&&d| d > 0.0).count() >> (2 * scale);
        assert!(seen.len() * 2 > surface, "scale {scale}: only {} of ~{surface} surface pixels are co-visible", seen.len());
        assert!(seen.len() < mask.len(), "the box occludes some of the wave");
        let mut errors: Vec<f64> = seen.iter().map(|&i| (f64::from(warped[i]) - f64::from(reproj[i])).abs() / f64::from(reproj[i])).collect();
        errors.sort_by(f64::total_cmp);
        let (median, p95) = (errors[errors.len() / 2], errors[errors.len() * 95 / 100]);
        println!("scale {scale}: {} co-visible pixels, relative |warped - reprojected| median {median:.2e}, 95th percentile {p95:.2e}", seen.len());
        // Bilinear interpolation of a smooth surface's inverse depth: small errors,
        // except near a few silhouette pixels the ids let through.
        assert!(median < 2e-3 && p95 < 2e-2, "scale {scale}: relative |warped - reprojected|: median {median:.2e}, 95th percentile {p95:.2e}");
    }
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn warp_errors_name_what_was_expected() {
    let ctx = common::context();
    let g = warp::PairGeometry { target: [10.0, 10.0, 3.0, 3.0], source: [10.0, 10.0, 3.0, 3.0], t_nt: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]] };
    let pairs = warp::Pairs::new(&ctx, vec![(0, 1)], vec![g]).unwrap();
    let src = ctx.tensor(&[1, 3, 7, 7], DType::F32).unwrap();
    let d = ctx.tensor(&[1, 1, 7, 7], DType::F32).unwrap();
    let bad = ctx.tensor(&[1, 1, 6, 7], DType::F32).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let err = warp::warp(&mut rec, &pairs, &src, &bad, 0).err().expect("shape mismatch").to_string();
    assert!(err.contains("[N, C, H, W] and [N, 1, H, W]"), "{err}");
    let err = warp::warp(&mut rec, &pairs, &src, &d, 0).err().expect("view 1 of a batch of 1").to_string();
    assert!(err.contains("view indices"), "{err}");
    let mut nan = g;
    nan.t_nt[0][3] = f64::NAN;
    drop(rec);
    assert!(warp::Pairs::new(&ctx, vec![(0, 0)], vec![nan]).is_err());
    let _ = Context::with_options(common::options()).unwrap();
}
