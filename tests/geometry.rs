//! End to end: two views of a rendered mesh, warped into each other. Where the
//! triangle-id occlusion test says a target pixel is seen by the source, the source's
//! rendered inverse depth sampled at p_n must equal the reprojected inverse depth d̃:
//! the conventions of the renderer and of the warp (poses, T_{n,t} = P_n⁻¹·P_t, pixel
//! centres, K) agree.

mod common;

use mvrefine::geometry::{occlusion, pyramid, warp, Intrinsics};
use mvrefine::render::raster::{self, GpuMesh, RasterCamera, FEATURES};
use mvrefine::DType;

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
        let intrinsics = Intrinsics { fx: k[0], fy: k[1], cx: k[2], cy: k[3], width: w as u32, height: h as u32 };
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
}

fn identity() -> [[f64; 4]; 4] {
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
}

fn ramp(n: usize, seed: f32) -> Vec<f32> {
    (0..n).map(|i| ((i as f32 * 0.37 + seed).sin() + 1.0) * 0.4 + 0.1).collect()
}

#[test]
fn the_identity_pose_returns_the_input_exactly_and_a_pure_rotation_ignores_depth() {
    let ctx = common::context();
    let (c, h, w) = (3usize, 9usize, 13usize);
    // fx a power of two and cx, cy halves: K⁻¹ then K are exact in f32.
    let k = [16.0, 16.0, 6.5, 4.5];
    let src_data = ramp(2 * c * h * w, 0.3);
    let src = ctx.tensor_from_f32(&[2, c, h, w], &src_data).unwrap();
    let depth_a = ctx.tensor_from_f32(&[2, 1, h, w], &ramp(2 * h * w, 1.0)).unwrap();
    let depth_b = ctx.tensor_from_f32(&[2, 1, h, w], &ramp(2 * h * w, 2.0)).unwrap();
    let (yaw, pitch) = (0.05f64, -0.03f64);
    let rotation = [[yaw.cos(), 0.0, yaw.sin(), 0.0], [pitch.sin() * yaw.sin(), pitch.cos(), -pitch.sin() * yaw.cos(), 0.0], [-pitch.cos() * yaw.sin(), pitch.sin(), pitch.cos() * yaw.cos(), 0.0], [0.0, 0.0, 0.0, 1.0]];
    let pairs = |t: [[f64; 4]; 4]| warp::Pairs::new(&ctx, vec![(0, 1)], vec![warp::PairGeometry { target: k, source: k, t_nt: t }]).unwrap();
    let (same, rotated) = (pairs(identity()), pairs(rotation));
    let mut rec = ctx.recorder().unwrap();
    let out = warp::warp(&mut rec, &same, &src, &depth_a, 0).unwrap();
    let rot_a = warp::warp(&mut rec, &rotated, &src, &depth_a, 0).unwrap();
    let rot_b = warp::warp(&mut rec, &rotated, &src, &depth_b, 0).unwrap();
    rec.submit().unwrap();
    assert_eq!(out.warped.download_f32().unwrap(), src_data[c * h * w..], "view 1 comes back unchanged");
    assert!(out.valid.download_f32().unwrap().iter().all(|&v| v == 1.0));
    let depth: Vec<f32> = ramp(2 * h * w, 1.0)[..h * w].to_vec();
    assert_eq!(out.reproj.download_f32().unwrap(), depth, "d̃ = d under the identity");
    assert_eq!(rot_a.warped.download_f32().unwrap(), rot_b.warped.download_f32().unwrap(), "a pure rotation samples the same places whatever the depth");
    assert_eq!(rot_a.valid.download_f32().unwrap(), rot_b.valid.download_f32().unwrap());
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn coarse_scales_give_exactly_the_sub_sampled_full_resolution_correspondences() {
    let ctx = common::context();
    let (h, w) = (96usize, 288usize);
    let k = [144.0, 144.0, 143.5, 47.5];
    let poses = [pose(0.0, 0.0), pose(0.04, 0.3)];
    let pairs = warp::Pairs::all_ordered(&ctx, 1, 2, |_, t, n| warp::PairGeometry { target: k, source: k, t_nt: warp::relative(&poses[n], &poses[t]) }).unwrap();
    let depth = ctx.tensor_from_f32(&[2, 1, h, w], &ramp(2 * h * w, 0.7)).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let full = warp::warp(&mut rec, &pairs, &depth, &depth, 0).unwrap();
    let levels: Vec<_> = (1..=4).map(|s| {
        let d = pyramid::subsample(&mut rec, &depth, s).unwrap();
        warp::warp(&mut rec, &pairs, &d, &d, s).unwrap()
    }).collect();
    rec.submit().unwrap();
    let xn0 = full.xn.download_f32().unwrap();
    for (s, level) in (1..=4u32).zip(&levels) {
        let (hs, ws) = pyramid::level_size(h, w, s);
        let xn = level.xn.download_f32().unwrap();
        for q in 0..2 {
            for k4 in 0..4 {
                for i in 0..hs {
                    for j in 0..ws {
                        let coarse = xn[((q * 4 + k4) * hs + i) * ws + j];
                        let fine = xn0[((q * 4 + k4) * h + (i << s)) * w + (j << s)];
                        assert_eq!(coarse.to_bits(), fine.to_bits(), "scale {s}, pair {q}, x_n[{k4}] at ({i}, {j})");
                    }
                }
            }
        }
    }
}

/// Renders `poses` with the intrinsics `intr` scaled by `factor` (K·factor, an image
/// `factor` times as wide and high). Pixel centres are at integer coordinates
/// (DESIGN.md), so the view at factor 1 is exactly this one sub-sampled with stride
/// `factor`. The large image is rendered as factor × factor tiles of the size of
/// `intr` (the principal point moves by the tile's offset), one row of tiles a
/// submission: the 8 feature channels of the whole image (226 MB at 16 × 288×96) would
/// not fit one 128 MiB storage binding. Returns every view's inverse depth and ids,
/// [N, H, W] flat, and the scaled intrinsics.
fn render_scaled(ctx: &mvrefine::Context, mesh: &GpuMesh, intr: Intrinsics, factor: u32, poses: &[[[f64; 4]; 4]]) -> (Vec<f32>, Vec<u32>, Intrinsics) {
    let f = f64::from(factor);
    let full = Intrinsics { fx: f * intr.fx, fy: f * intr.fy, cx: f * intr.cx, cy: f * intr.cy, width: factor * intr.width, height: factor * intr.height };
    let (th, tw, tiles) = (intr.height as usize, intr.width as usize, factor as usize);
    let (fh, fw) = (th * tiles, tw * tiles);
    let (mut depth, mut ids) = (vec![0.0; poses.len() * fh * fw], vec![0; poses.len() * fh * fw]);
    let features = ctx.tensor(&[tiles, FEATURES, th, tw], DType::F32).unwrap();
    let tile_ids = ctx.tensor(&[tiles, 1, th, tw], DType::U32).unwrap();
    for (v, pose) in poses.iter().enumerate() {
        for ty in 0..tiles {
            let mut rec = ctx.recorder().unwrap();
            for tx in 0..tiles {
                let tile = Intrinsics { cx: full.cx - (tx * tw) as f64, cy: full.cy - (ty * th) as f64, width: intr.width, height: intr.height, ..full };
                raster::render(&mut rec, mesh, &RasterCamera::from_pose(tile, *pose, 0.1, 200.0), &features, &tile_ids, tx).unwrap();
            }
            rec.submit().unwrap();
            let (all, all_ids) = (features.download_f32().unwrap(), tile_ids.download_u32().unwrap());
            for tx in 0..tiles {
                for i in 0..th {
                    let (from, to) = ((tx * th + i) * tw, (v * fh + ty * th + i) * fw + tx * tw);
                    depth[to..to + tw].copy_from_slice(&all[tx * FEATURES * th * tw + i * tw..][..tw]);
                    ids[to..to + tw].copy_from_slice(&all_ids[from..from + tw]);
                }
            }
        }
    }
    (depth, ids, full)
}

/// The end-to-end criterion, with the occlusion test as the model runs it at a
/// coarse scale s (MODEL.md): the views at the rig's resolution are level s of the
/// same cameras rendered 2^s times larger, and the source id is looked up in that
/// larger id image at 2^s·p_n.
#[test]
fn views_of_the_synthetic_street_warp_into_each_other() {
    use mvrefine::data::synth;
    use mvrefine::geometry::{sample_views, Rig, Sampling};
    let ctx = common::context();
    let dir = std::env::temp_dir().join(format!("mvrefine-street-warp-{}", std::process::id()));
    let written = synth::write(&synth::SynthConfig { length: 12.0, ..synth::SynthConfig::default() }, &dir).unwrap();
    // The low-quality mesh, whose ids the occlusion test uses in the model (MODEL.md).
    let mesh = mvrefine::render::Mesh::load(&written.lq).unwrap();
    let gpu = GpuMesh::upload(&ctx, &mesh.positions, &mesh.colors, &mesh.triangles).unwrap();
    let trajectory = mvrefine::geometry::Trajectory::load(&written.trajectory, None).unwrap();
    let rig = Rig::default();
    let samples = sample_views(&trajectory, &rig, &Sampling { perturbations: 1, ..Sampling::default() }).unwrap();
    // The left view of location 3, unperturbed and perturbed: two overlapping views.
    let pick = |p: usize| samples.iter().find(|s| s.location == 3 && s.view == 0 && s.perturbation == p).unwrap().world_from_camera;
    let poses: Vec<[[f64; 4]; 4]> = [pick(0), pick(1)].iter().map(|m| {
        let r = mvrefine::geometry::camera::mat4_to_rows(m);
        std::array::from_fn(|i| std::array::from_fn(|j| r[4 * i + j]))
    }).collect();
    let intr = rig.views[0].intrinsics;
    let scale = 4u32;
    let (d, id, _) = render_scaled(&ctx, &gpu, intr, 1, &poses);
    let (d_full, id_full, full) = render_scaled(&ctx, &gpu, intr, 1 << scale, &poses);
    let (h, w, fh, fw) = (intr.height as usize, intr.width as usize, full.height as usize, full.width as usize);
    let (hw, fhw) = (h * w, fh * fw);
    // The premise: the rig-resolution views are the large ones sub-sampled, bit for bit.
    let f = 1usize << scale;
    let sub = |k: usize| (k / hw) * fhw + (k % hw / w) * f * fw + (k % w) * f;
    assert!((0..2 * hw).all(|k| id[k] == id_full[sub(k)] && d[k].to_bits() == d_full[sub(k)].to_bits()), "the rig's views are level {scale} of the large ones");
    let pairs_with = |i: Intrinsics| {
        let k = [i.fx, i.fy, i.cx, i.cy];
        warp::Pairs::all_ordered(&ctx, 1, 2, |_, t, n| warp::PairGeometry { target: k, source: k, t_nt: warp::relative(&poses[n], &poses[t]) }).unwrap()
    };
    let (pairs, pairs_full) = (pairs_with(intr), pairs_with(full));
    let depth = ctx.tensor_from_f32(&[2, 1, h, w], &d).unwrap();
    let ids = ctx.tensor_from_u32(&[2, 1, h, w], &id).unwrap();
    let ids_full = ctx.tensor_from_u32(&[2, 1, fh, fw], &id_full).unwrap();
    let mut rec = ctx.recorder().unwrap();
    // The rig-resolution maps as level `scale` of the large cameras.
    let out = warp::warp(&mut rec, &pairs_full, &depth, &depth, scale).unwrap();
    let mask = occlusion::mask(&mut rec, &pairs_full, &depth, &ids, &ids_full, scale).unwrap();
    // The same test with the source ids at the rig's resolution, for comparison.
    let mask_equal = occlusion::mask(&mut rec, &pairs, &depth, &ids, &ids, 0).unwrap();
    rec.submit().unwrap();
    let (warped, reproj, valid, xn) = (out.warped.download_f32().unwrap(), out.reproj.download_f32().unwrap(), out.valid.download_f32().unwrap(), out.xn.download_f32().unwrap());
    let (mask, mask_equal) = (mask.download_f32().unwrap(), mask_equal.download_f32().unwrap());
    let relative = |a: f32, b: f32| (f64::from(a) - f64::from(b)).abs() / f64::from(b);
    // Co-visible by geometry alone: the warp is valid, the target has a surface, and the
    // source's inverse depth at the large pixel nearest to 2^s·p_n is d̃ within 1%.
    let covisible: Vec<usize> = (0..valid.len())
        .filter(|&i| {
            let ((t, n), px) = (pairs.table[i / hw], i % hw);
            if valid[i] != 1.0 || d[t * hw + px] <= 0.0 || id[t * hw + px] == 0 || reproj[i] <= 0.0 {
                return false;
            }
            let x: [f64; 3] = std::array::from_fn(|c| f64::from(xn[((i / hw) * 4 + c) * hw + px]));
            let (u, v) = (full.fx * x[0] / x[2] + full.cx, full.fy * x[1] / x[2] + full.cy);
            let (c, r) = (((u + 0.5).floor() as usize).min(fw - 1), ((v + 0.5).floor() as usize).min(fh - 1));
            relative(d_full[n * fhw + r * fw + c], reproj[i]) < 0.01
        })
        .collect();
    let mut errors: Vec<f64> = covisible.iter().map(|&i| relative(warped[i], reproj[i])).collect();
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let share = |m: &[f32]| 100.0 * covisible.iter().filter(|&&i| m[i] == 1.0).count() as f64 / covisible.len() as f64;
    let (same, same_equal) = (share(&mask), share(&mask_equal));
    println!(
        "street: {} geometrically co-visible pixels, median |warped − d̃|/d̃ {median:.2e}; the source id at 2^{scale}·p_n in the {fw}×{fh} render is the target's on {same:.2}%, the nearest pixel's at the rig's {w}×{h} on {same_equal:.2}%",
        covisible.len()
    );
    assert!(covisible.len() > hw / 2, "most of the view is co-visible: {} of {hw}", covisible.len());
    assert!(median <= 1e-3, "median relative error {median}");
    assert!(same >= 99.0, "ids equal on {same:.2}% of the co-visible pixels");
    // At equal resolution the nearest source pixel centre is up to 0.7 px from p_n, and
    // the triangles here are a few pixels wide: that pixel often lies across an edge of
    // the triangle the point is on. At 2^s times the resolution it is 2^s times closer,
    // and the misses shrink with it (here ~89% at equal resolution, 98.7% at s = 3,
    // 99.3% at s = 4; every miss at s = 4 has the target's id one large pixel away).
    assert!(same_equal >= 85.0 && same_equal < same, "ids equal at equal resolution on {same_equal:.2}%");
    common::assert_no_validation_messages(&ctx);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_warp_on_the_tape_gives_the_gradients_of_its_backward_kernels() {
    use mvrefine::autograd::Tape;
    use mvrefine::ops::{binary, reduce};
    let ctx = common::context();
    let (views, c, h, w) = (2usize, 2usize, 12usize, 20usize);
    let k = [12.0, 12.0, 9.5, 5.5];
    let poses = [pose(0.0, 0.0), pose(0.05, 0.2)];
    let pairs = std::sync::Arc::new(
        warp::Pairs::all_ordered(&ctx, 1, views, |_, t, n| warp::PairGeometry { target: k, source: k, t_nt: warp::relative(&poses[n], &poses[t]) }).unwrap(),
    );
    let src_data = ramp(views * c * h * w, 0.2);
    let depth_data = ramp(views * h * w, 0.9);
    let (wa, wb) = (ramp(2 * c * h * w, 1.7), ramp(2 * h * w, 2.3));
    let (a, b) = (ctx.tensor_from_f32(&[2, c, h, w], &wa).unwrap(), ctx.tensor_from_f32(&[2, 1, h, w], &wb).unwrap());
    let src_t = ctx.tensor_from_f32(&[views, c, h, w], &src_data).unwrap();
    let depth_t = ctx.tensor_from_f32(&[views, 1, h, w], &depth_data).unwrap();
    let mut tape = Tape::new();
    let src = tape.leaf(src_t.clone(), true);
    let depth = tape.leaf(depth_t.clone(), true);
    let (av, bv) = (tape.leaf(a.clone(), false), tape.leaf(b.clone(), false));
    let mut rec = ctx.recorder().unwrap();
    // loss = Σ a·warped + Σ b·reproj: its gradients are the backward kernels fed a and b.
    let (warped, reproj, _) = warp::warp_var(&mut tape, &mut rec, &pairs, &src, &depth, 0).unwrap();
    let wa_term = binary::mul_var(&mut tape, &mut rec, &warped, &av).unwrap();
    let wb_term = binary::mul_var(&mut tape, &mut rec, &reproj, &bv).unwrap();
    let sa = reduce::sum_var(&mut tape, &mut rec, &wa_term).unwrap();
    let sb = reduce::sum_var(&mut tape, &mut rec, &wb_term).unwrap();
    let loss = binary::add_var(&mut tape, &mut rec, &sa, &sb).unwrap();
    let grads = tape.backward(&mut rec, &loss).unwrap();
    let dsrc = warp::backward_src(&mut rec, &pairs, &[views, c, h, w], &depth_t, &a, 0, warp::Scatter::CompareAndSwap).unwrap();
    let ddepth = warp::backward_depth(&mut rec, &pairs, &src_t, &depth_t, Some(&a), Some(&b), 0).unwrap();
    rec.submit().unwrap();
    let close = |got: Vec<f32>, want: Vec<f32>, what: &str| {
        let top = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(top > 0.0, "{what}: a gradient to compare");
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            // The tape adds the two depth paths separately; the kernel sums them in one go.
            assert!((g - w).abs() <= 1e-5 * (1.0 + top), "{what}[{i}]: tape {g} vs kernel {w}");
        }
    };
    close(grads.get(&src).unwrap().download_f32().unwrap(), dsrc.download_f32().unwrap(), "dsrc");
    close(grads.get(&depth).unwrap().download_f32().unwrap(), ddepth.download_f32().unwrap(), "ddepth");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn the_shipped_96x288_rig_is_the_default_rig() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-96x288.toml")).unwrap();
    let default = mvrefine::Rig::default().to_toml().unwrap();
    assert!(text.ends_with(&default), "rigs/default-96x288.toml must end with Rig::default().to_toml():\n{default}");
    let loaded = mvrefine::Rig::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-96x288.toml"))).unwrap();
    assert_eq!(loaded.to_toml().unwrap(), default);
}
