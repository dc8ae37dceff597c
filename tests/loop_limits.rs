//! Shapes past llvmpipe's loop limit: it silently ends every loop of a shader
//! invocation after 65535 iterations in all (kernels/include/common.glsl), so the hosts
//! split long loops into ranges or blocks. Each test runs a shape whose loops would
//! exceed the limit in one invocation and compares with the f64 reference. (The
//! rasteriser's test is in tests/render.rs.)

mod common;

use mvrefine::check::Tolerance;
use mvrefine::ops::linear::{self, Dims, Strides};

/// Reproducible values in [-1, 1].
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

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
