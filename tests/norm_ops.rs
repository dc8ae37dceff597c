//! Impossible parameters and shapes of group norm (and its ELU tail), pixel shuffle,
//! concat, linear and the input normalisation are clear errors naming the op and the
//! field, not panics.

mod common;

/// The message of an expected error.
fn err<T>(r: mvrefine::Result<T>) -> String {
    match r {
        Ok(_) => panic!("must be an error"),
        Err(e) => e.to_string(),
    }
}

use mvrefine::ops::norm_elu::{self, Normed, Shuffled, Skip};
use mvrefine::ops::{concat, group_norm, linear, normalize, pixel_shuffle};
use mvrefine::error::Value;
use mvrefine::{DType, Error};

#[test]
fn impossible_params_and_shapes_are_clear_errors() {
    let ctx = common::context();
    let t = |dims: &[usize]| ctx.tensor(dims, DType::F32).unwrap();
    let (x, gamma, beta) = (t(&[2, 6, 4, 5]), t(&[6]), t(&[6]));
    let mut rec = ctx.recorder().unwrap();

    for groups in [4, 0] {
        let e = group_norm::forward(&mut rec, &x, &gamma, &beta, group_norm::GroupNormParams::new(groups)).err().expect("must be an error");
        let Error::Mismatch { op, what, got, .. } = &e else { panic!("expected a mismatch, got {e}") };
        assert_eq!((op.as_str(), what.as_str(), got), ("group_norm", "groups", &Value::Count(groups as u64)), "{e}");
        assert!(e.to_string().contains("6 channels"), "{e}");
    }
    let e = err(group_norm::forward(&mut rec, &x, &gamma, &beta, group_norm::GroupNormParams { groups: 3, eps: 0.0 }));
    assert!(e.contains("eps"), "{e}");
    let e = err(group_norm::forward(&mut rec, &x, &t(&[5]), &beta, group_norm::GroupNormParams::new(3)));
    assert!(e.contains("gamma") && e.contains("[6]"), "{e}");
    let e = err(group_norm::forward(&mut rec, &t(&[6, 20]), &gamma, &beta, group_norm::GroupNormParams::new(3)));
    assert!(e.contains("[N, C, H, W]"), "{e}");
    let stats = t(&[2, 2, 2]);
    let e = err(group_norm::backward(&mut rec, &x, &stats, &gamma, &x, group_norm::GroupNormParams::new(3)));
    assert!(e.contains("stats") && e.contains("[2, 3, 2]"), "{e}");

    // A norm_elu input given before its pixel shuffle: only `a` with no skip or `b` of a
    // normed skip, and only with channels the shuffle divides.
    let params = group_norm::GroupNormParams::new(3);
    let head = Normed { x: &x, gamma: &gamma, beta: &beta };
    let e = err(norm_elu::forward(&mut rec, head, Skip::Residual(&x), params, Shuffled::A));
    assert!(e.contains("norm_elu") && e.contains("Shuffled::A") && e.contains("residual"), "{e}");
    let e = err(norm_elu::forward(&mut rec, head, Skip::None, params, Shuffled::B));
    assert!(e.contains("Shuffled::B") && e.contains("no skip"), "{e}");
    let e = err(norm_elu::forward(&mut rec, head, Skip::None, params, Shuffled::A));
    assert!(e.contains("norm_elu") && e.contains("factor² = 4"), "{e}");

    let e = err(pixel_shuffle::forward(&mut rec, &x, 2));
    assert!(e.contains("pixel_shuffle") && e.contains("factor² = 4"), "{e}");
    let e = err(pixel_shuffle::forward(&mut rec, &t(&[1, 4, 3, 3]), 0));
    assert!(e.contains("factor"), "{e}");
    let e = err(pixel_shuffle::backward(&mut rec, &t(&[1, 1, 3, 4]), 2));
    assert!(e.contains("pixel_shuffle_backward"), "{e}");

    let e = err(concat::concat(&mut rec, &[&x, &t(&[2, 3, 4, 6])]));
    assert!(e.contains("concat") && e.contains("part 1"), "{e}");
    let e = err(concat::concat(&mut rec, &[]));
    assert!(e.contains("at least one part"), "{e}");
    let e = err(concat::split(&mut rec, &x, &[4, 3]));
    assert!(e.contains("split"), "{e}");

    let e = err(linear::forward(&mut rec, &t(&[4, 12]), &t(&[7, 13]), None));
    assert!(e.contains("linear") && e.contains("weight") && e.contains("[out, 12]"), "{e}");
    let e = err(linear::forward(&mut rec, &t(&[4, 12]), &t(&[7, 12]), Some(&t(&[6]))));
    assert!(e.contains("bias") && e.contains("[7]"), "{e}");
    let e = err(linear::matmul_batched(&mut rec, &t(&[2, 3, 4]), &t(&[3, 4, 5])));
    assert!(e.contains("matmul_batched") && e.contains("shape of B"), "{e}");

    let e = err(normalize::scale_back(&mut rec, &t(&[2, 1, 4, 5]), &t(&[3, 2])));
    assert!(e.contains("scale_back") && e.contains("stats") && e.contains("[2, 2]"), "{e}");
    let e = err(normalize::normalize_input(&mut rec, &t(&[2, 8, 4])));
    assert!(e.contains("normalize_input") && e.contains("[N, C, H, W]"), "{e}");
    drop(rec);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn concat_then_split_and_shuffle_then_unshuffle_round_trip_in_one_submission() {
    let ctx = common::context();
    let a_data: Vec<f32> = (0..2 * 8 * 3 * 5).map(|i| i as f32).collect();
    let b_data: Vec<f32> = (0..2 * 4 * 3 * 5).map(|i| -(i as f32)).collect();
    let a = ctx.tensor_from_f32(&[2, 8, 3, 5], &a_data).unwrap();
    let b = ctx.tensor_from_f32(&[2, 4, 3, 5], &b_data).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let stacked = concat::concat(&mut rec, &[&a, &b]).unwrap();
    let shuffled = pixel_shuffle::forward(&mut rec, &stacked, 2).unwrap();
    let back = pixel_shuffle::backward(&mut rec, &shuffled, 2).unwrap();
    let parts = concat::split(&mut rec, &back, &[8, 4]).unwrap();
    rec.submit().unwrap();
    assert_eq!(shuffled.dims(), &[2, 3, 6, 10]);
    assert_eq!(parts[0].download_f32().unwrap(), a_data);
    assert_eq!(parts[1].download_f32().unwrap(), b_data);
    common::assert_no_validation_messages(&ctx);
}
