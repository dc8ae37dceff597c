//! Shapes past llvmpipe's loop limit: it silently ends every loop of a shader
//! invocation after 65535 iterations in all (kernels/include/common.glsl), so the hosts
//! split long loops into ranges or blocks. Each test runs a shape whose loops would
//! exceed the limit in one invocation and compares with the f64 reference. (The
//! rasteriser's test is in tests/render.rs.)

mod common;

use common::uniform as values;
use mvrefine::dev::harness::Tolerance;
use mvrefine::ops::linear::{self, Dims, Strides};

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// Every element within the normalised tolerance of the matmul (|got − want| ≤ rel · Σ|terms|).
fn assert_close(what: &str, got: &[f32], want: &[f64], scale: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: number of elements");
    for (e, ((&g, &w), &s)) in got.iter().zip(want).zip(scale).enumerate() {
        assert!((f64::from(g) - w).abs() <= Tolerance::DOT.rel * s, "{what}[{e}]: {g} vs {w} (Σ|terms| {s})");
    }
}

/// K = 100 000 (64-row tiles, bias) and 140 000 (32-row tiles): a K-tile of 16 costs a
/// matmul invocation 11 (9) loop iterations, so one dispatch would stop after ~95 000
/// (~116 000) of K.
#[test]
fn matmul_with_a_reduction_past_the_loop_limit() {
    let ctx = common::context();
    let (batch, inputs, outputs) = (40, 100_000, 3);
    let (x, w, b) = (values(batch * inputs, 1), values(outputs * inputs, 2), values(outputs, 3));
    let xt = ctx.tensor_from_f32(&[batch, inputs], &x).unwrap();
    let wt = ctx.tensor_from_f32(&[outputs, inputs], &w).unwrap();
    let bt = ctx.tensor_from_f32(&[outputs], &b).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let y = linear::forward(&mut rec, &xt, &wt, Some(&bt)).unwrap();
    rec.submit().unwrap();
    let indices: Vec<usize> = (0..batch * outputs).collect();
    let (want, scale) = linear::reference(&f64s(&x), &f64s(&w), Some(&f64s(&b)), batch, inputs, &indices);
    assert_close("linear y", &y.download_f32().unwrap(), &want, &scale);

    let k = 140_000;
    let (a, bm) = (values(k, 4), values(2 * k, 5));
    let at = ctx.tensor_from_f32(&[1, 1, k], &a).unwrap();
    let bmt = ctx.tensor_from_f32(&[1, k, 2], &bm).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let c = linear::matmul_batched(&mut rec, &at, &bmt).unwrap();
    rec.submit().unwrap();
    let d = Dims { batches: 1, m: 1, n: 2, k };
    let (want, scale) = linear::reference_matmul(d, &f64s(&a), Strides::row_major(1, k), &f64s(&bm), Strides::row_major(k, 2), None, &[0, 1]);
    assert_close("matmul_batched c", &c.download_f32().unwrap(), &want, &scale);
    common::assert_no_validation_messages(&ctx);
}

/// A batch of 70 000 rows: the bias gradient's column sum costs 18 iterations a block
/// of 16 rows (one dispatch would stop after ~58 000 rows), and the weight gradient is
/// a product with K = 70 000.
#[test]
fn linear_backward_with_a_batch_past_the_loop_limit() {
    let ctx = common::context();
    let (batch, inputs, outputs) = (70_000, 3, 2);
    let (x, w, dy) = (values(batch * inputs, 6), values(outputs * inputs, 7), values(batch * outputs, 8));
    let xt = ctx.tensor_from_f32(&[batch, inputs], &x).unwrap();
    let wt = ctx.tensor_from_f32(&[outputs, inputs], &w).unwrap();
    let dyt = ctx.tensor_from_f32(&[batch, outputs], &dy).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let g = linear::backward(&mut rec, &xt, &wt, &dyt, true).unwrap();
    rec.submit().unwrap();
    let mut got = g.dx.download_f32().unwrap();
    got.extend(g.dweight.download_f32().unwrap());
    got.extend(g.dbias.unwrap().download_f32().unwrap());
    let (want, scale) = linear::reference_backward(&f64s(&x), &f64s(&w), &f64s(&dy), batch, inputs, true);
    assert_close("linear backward [dx; dweight; dbias]", &got, &want, &scale);
    common::assert_no_validation_messages(&ctx);
}

/// 70 000 views (the sum's loop) and 70 000 channels (the weights' gradient's loop),
/// each past the limit in one invocation.
#[test]
fn weighted_sum_of_views_past_the_loop_limit() {
    use mvrefine::ops::softmax_views::{self, WeightedSumDims};
    let ctx = common::context();
    let views = 70_000;
    let (a, g) = (values(views, 9), values(views, 10));
    let at = ctx.tensor_from_f32(&[views, 1, 1, 1], &a).unwrap();
    let gt = ctx.tensor_from_f32(&[views, 1, 1, 1], &g).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let out = softmax_views::weighted_sum(&mut rec, &at, &gt, views).unwrap();
    rec.submit().unwrap();
    let (want, scale) = softmax_views::weighted_sum_reference(&f64s(&a), &f64s(&g), WeightedSumDims { views, n: 1, c: 1, hw: 1 });
    assert_close("weighted sum out", &out.download_f32().unwrap(), &want, &scale);

    let channels = 70_000;
    let (a, g, dout) = (values(2, 11), values(2 * channels, 12), values(channels, 13));
    let at = ctx.tensor_from_f32(&[2, 1, 1, 1], &a).unwrap();
    let gt = ctx.tensor_from_f32(&[2, channels, 1, 1], &g).unwrap();
    let dt = ctx.tensor_from_f32(&[1, channels, 1, 1], &dout).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let grads = softmax_views::weighted_sum_backward(&mut rec, &at, &gt, &dt, 2).unwrap();
    rec.submit().unwrap();
    let (da, da_scale, dg) = softmax_views::weighted_sum_reference_backward(&f64s(&a), &f64s(&g), &f64s(&dout), WeightedSumDims { views: 2, n: 1, c: channels, hw: 1 });
    assert_close("weighted sum da", &grads.da.download_f32().unwrap(), &da, &da_scale);
    let got_dg = grads.dg.download_f32().unwrap();
    assert!(got_dg.iter().zip(&dg).all(|(&x, &y)| (f64::from(x) - y).abs() <= 1e-6 * y.abs()), "dg = a·dout");
    common::assert_no_validation_messages(&ctx);
}

/// The softmax over 70 000 views: three loops over the views forward, two backward, run
/// as phases over ranges of views. Two of the three positions keep about 70% of the
/// views, the third none (it gets 0).
#[test]
fn softmax_over_views_past_the_loop_limit() {
    use mvrefine::ops::softmax_views;
    let ctx = common::context();
    let (views, m) = (70_000, 3);
    let (x, dy, keep) = (values(views * m, 60), values(views * m, 61), values(views * m, 62));
    let mask: Vec<u32> = (0..views * m).map(|e| u32::from(e % m != 2 && keep[e] > -0.4)).collect();
    let xt = ctx.tensor_from_f32(&[views, 1, 1, m], &x).unwrap();
    let mt = ctx.tensor_from_u32(&[views, 1, 1, m], &mask).unwrap();
    let dyt = ctx.tensor_from_f32(&[views, 1, 1, m], &dy).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let y = softmax_views::forward(&mut rec, &xt, &mt, views).unwrap();
    let dx = softmax_views::backward(&mut rec, &y, &dyt, views).unwrap();
    rec.submit().unwrap();
    let (y, dx) = (y.download_f32().unwrap(), dx.download_f32().unwrap());
    let rel = Tolerance::LONG_SOFTMAX.rel;
    let want_y = softmax_views::reference(&f64s(&x), &mask, views);
    for (e, (&g, &w)) in y.iter().zip(&want_y).enumerate() {
        assert!((f64::from(g) - w).abs() <= rel * w.abs(), "y[{e}]: {g} vs {w}");
    }
    let (want_dx, scale) = softmax_views::reference_backward(&f64s(&y), &f64s(&dy), views);
    for (e, ((&g, &w), &s)) in dx.iter().zip(&want_dx).zip(&scale).enumerate() {
        assert!((f64::from(g) - w).abs() <= rel * s, "dx[{e}]: {g} vs {w} (scale {s})");
    }
    common::assert_no_validation_messages(&ctx);
}

/// A reduction's per-invocation item count is a pipeline constant: one past the limit is
/// refused with an error naming the op and the field.
#[test]
fn a_sum_with_more_items_an_invocation_than_the_loop_limit_is_refused() {
    use mvrefine::ops::reduce;
    let ctx = common::context();
    let t = ctx.tensor_from_f32(&[1], &[1.0]).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let err = reduce::sum_with_items(&mut rec, &t, 70_000).expect_err("refused").to_string();
    assert!(err.contains("sum") && err.contains("items = 70000") && err.contains("65535"), "{err}");
}

/// The warps loop over channels: 70 000 of them. With the identity pose, unit focal
/// lengths and the principal point at 0, every pixel samples itself exactly (one tap of
/// weight 1), so the warp is a copy of the other view and the source gradient the
/// other pair's upstream gradient. The depth gradient adds up one pair's channels in
/// one invocation, so it refuses this many.
#[test]
fn warps_with_channels_past_the_loop_limit() {
    use mvrefine::geometry::warp::{self, PairGeometry, Pairs, Scatter};
    let ctx = common::context();
    let identity = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let geometry = |_, _, _| PairGeometry { target: [1.0, 1.0, 0.0, 0.0], source: [1.0, 1.0, 0.0, 0.0], t_nt: identity };
    let pairs = Pairs::all_ordered(&ctx, 1, 2, geometry).unwrap(); // (0 ← 1), (1 ← 0)
    let (c, hw) = (70_000, 4);
    let (src, dwarped) = (values(2 * c * hw, 40), values(2 * c * hw, 41));
    let srct = ctx.tensor_from_f32(&[2, c, 2, 2], &src).unwrap();
    let idepth = ctx.tensor_from_f32(&[2, 1, 2, 2], &[0.5; 8]).unwrap();
    let dwt = ctx.tensor_from_f32(&[2, c, 2, 2], &dwarped).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let out = warp::warp(&mut rec, &pairs, &srct, &idepth, 0).unwrap();
    let dsrc = warp::backward_src(&mut rec, &pairs, &[2, c, 2, 2], &idepth, &dwt, 0, Scatter::best(ctx.info())).unwrap();
    let err = warp::backward_depth(&mut rec, &pairs, &srct, &idepth, Some(&dwt), None, 0).expect_err("refused").to_string();
    assert!(err.contains("warp_backward_depth") && err.contains("channels = 70000") && err.contains("65535"), "{err}");
    rec.submit().unwrap();
    let (plane, half) = (c * hw, c * hw);
    let swap = |v: &[f32]| [&v[half..], &v[..half]].concat();
    assert!(out.warped.download_f32().unwrap() == swap(&src), "warped = the other view, every channel");
    assert!(out.valid.download_f32().unwrap().iter().all(|&v| v == 1.0));
    assert!(dsrc.download_f32().unwrap() == swap(&dwarped), "dsrc = the other pair's dwarped, every channel ({plane} a view)");
    common::assert_no_validation_messages(&ctx);
}

/// Group norm backward with 70 000 views (the finish pass's sums of dgamma and dbeta
/// over the views) and with 70 000 channels in one group (its sums A, B over them).
#[test]
fn group_norm_backward_past_the_loop_limit() {
    use mvrefine::ops::group_norm::{self, GroupNormParams, Layout};
    let ctx = common::context();
    for (dims, seed) in [([70_000usize, 1, 1, 2], 20u64), ([1, 70_000, 1, 1], 30)] {
        let len = dims.iter().product();
        let c = dims[1];
        let (x, gamma, beta, dy) = (values(len, seed), values(c, seed + 1), values(c, seed + 2), values(len, seed + 3));
        let params = GroupNormParams::new(1);
        let xt = ctx.tensor_from_f32(&dims, &x).unwrap();
        let gt = ctx.tensor_from_f32(&[c], &gamma).unwrap();
        let bt = ctx.tensor_from_f32(&[c], &beta).unwrap();
        let dyt = ctx.tensor_from_f32(&dims, &dy).unwrap();
        let mut rec = ctx.recorder().unwrap();
        let (_, stats) = group_norm::forward(&mut rec, &xt, &gt, &bt, params).unwrap();
        let grads = group_norm::backward(&mut rec, &xt, &stats, &gt, &dyt, params).unwrap();
        rec.submit().unwrap();
        let got = [grads.dx.download_f32().unwrap(), grads.dgamma.download_f32().unwrap(), grads.dbeta.download_f32().unwrap()].concat();
        let (l, eps) = (Layout::new(&dims, 1), f64::from(params.eps));
        let (dx, dgamma, dbeta) = group_norm::reference_backward(&f64s(&x), l, &f64s(&gamma), &f64s(&dy), eps);
        let scale = group_norm::backward_scale(&f64s(&x), l, &f64s(&gamma), &f64s(&dy), eps);
        // Sums of 70 000 terms in f32: the normalised tolerance of long sums.
        assert_close(&format!("group norm backward {dims:?} [dx; dgamma; dbeta]"), &got, &[dx, dgamma, dbeta].concat(), &scale);
    }
    common::assert_no_validation_messages(&ctx);
}

/// The depth gradient of 9 views (8 pairs a target) of 2500 channels: 8 · (4 · 2501 + 1)
/// loop iterations a pixel, split into ranges of pairs. With the identity geometry the
/// position path adds exact zeros and the reprojection path adds dreproj itself, so
/// each pixel's gradient is the f32 sum, in pair order, of its pairs' dreproj.
#[test]
fn warp_depth_gradient_over_pairs_and_channels_past_the_loop_limit() {
    use mvrefine::geometry::warp::{self, PairGeometry, Pairs};
    let ctx = common::context();
    let identity = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let geometry = |_, _, _| PairGeometry { target: [1.0, 1.0, 0.0, 0.0], source: [1.0, 1.0, 0.0, 0.0], t_nt: identity };
    let (views, c, hw) = (9, 2500, 4);
    let pairs = Pairs::all_ordered(&ctx, 1, views, geometry).unwrap();
    let p = pairs.len();
    let dreproj = values(p * hw, 50);
    let srct = ctx.tensor_from_f32(&[views, c, 2, 2], &values(views * c * hw, 51)).unwrap();
    let idepth = ctx.tensor_from_f32(&[views, 1, 2, 2], &vec![0.5; views * hw]).unwrap();
    let dwt = ctx.tensor_from_f32(&[p, c, 2, 2], &values(p * c * hw, 52)).unwrap();
    let drt = ctx.tensor_from_f32(&[p, 1, 2, 2], &dreproj).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let didepth = warp::backward_depth(&mut rec, &pairs, &srct, &idepth, Some(&dwt), Some(&drt), 0).unwrap();
    rec.submit().unwrap();
    let per_target = p / views;
    let want: Vec<f32> = (0..views * hw).map(|e| (0..per_target).fold(0.0f32, |acc, k| acc + dreproj[((e / hw) * per_target + k) * hw + e % hw])).collect();
    assert_eq!(didepth.download_f32().unwrap(), want);
    common::assert_no_validation_messages(&ctx);
}

/// Convs whose one invocation would loop past the limit are refused with the field
/// named, never run truncated: a 7×7 conv over 10 000 input channels (plain and
/// one-row kernels), and the bias gradient of a 2000×2000 plane.
#[test]
fn convs_past_the_loop_limit_are_refused() {
    use mvrefine::ops::conv2d::{self, Conv2dParams, ForwardVariant};
    let ctx = common::context();
    let params = Conv2dParams::same(7, 1);
    let x = ctx.tensor(&[1, 10_000, 8, 8], mvrefine::DType::F32).unwrap();
    let w = ctx.tensor(&[1, 10_000, 7, 7], mvrefine::DType::F32).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let y = rec.tensor(&[1, 1, 8, 8], mvrefine::DType::F32).unwrap();
    for variant in [None, Some(ForwardVariant::Plain)] {
        let e = conv2d::forward_into_variant(&mut rec, &x, &w, None, params, &y, variant).unwrap_err().to_string();
        assert!(e.contains("conv2d") && e.contains("C_in/groups = 10000") && e.contains("loop iterations"), "{e}");
    }
    let dy = ctx.tensor(&[1, 1, 2000, 2000], mvrefine::DType::F32).unwrap();
    let e = conv2d::grad_bias(&mut rec, &dy).unwrap_err().to_string();
    assert!(e.contains("conv2d_grad_bias") && e.contains("loop iterations"), "{e}");
    drop(rec);
    common::assert_no_validation_messages(&ctx);
}
