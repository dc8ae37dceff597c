//! Misuse of the dynamic filter, the softmax over views and the losses gives errors
//! that name the op and the field, never a panic.

mod common;

use mvrefine::ops::{dynamic_filter, losses, softmax_views};
use mvrefine::tensor::DType;
use mvrefine::Error;

#[test]
fn wrong_shapes_and_dtypes_are_errors_naming_the_op_and_field() {
    let ctx = common::context();
    let t = |dims: &[usize]| ctx.tensor(dims, DType::F32).unwrap();
    let ids = |dims: &[usize]| ctx.tensor(dims, DType::U32).unwrap();
    let mut rec = ctx.recorder().unwrap();

    let (f, x) = (t(&[2, 3, 5, 9]), t(&[2, 4, 5, 9]));
    let err = dynamic_filter::forward(&mut rec, &f, &x, &t(&[2, 3, 3]), None).unwrap_err();
    assert!(err.to_string().contains("dynamic_filter") && err.to_string().contains("shape of w"), "{err}");
    let err = dynamic_filter::forward(&mut rec, &f, &t(&[2, 3, 5, 9]), &t(&[2, 3, 7]), None).unwrap_err();
    assert!(err.to_string().contains("shape of x"), "{err}");
    let err = dynamic_filter::forward(&mut rec, &t(&[2, 3, 45]), &x, &t(&[2, 3, 7]), None).unwrap_err();
    assert!(err.to_string().contains("shape of f"), "{err}");
    let err = dynamic_filter::forward(&mut rec, &f, &x, &t(&[2, 3, 7]), Some(&t(&[2, 4]))).unwrap_err();
    assert!(err.to_string().contains("shape of b"), "{err}");

    let (scores, mask) = (t(&[6, 1, 5, 9]), ids(&[6, 1, 5, 9]));
    let err = softmax_views::forward(&mut rec, &scores, &mask, 4).unwrap_err();
    assert!(err.to_string().contains("softmax_views") && err.to_string().contains("V = 4"), "{err}");
    assert!(matches!(softmax_views::forward(&mut rec, &scores, &mask, 0), Err(Error::Argument { .. })));
    let err = softmax_views::forward(&mut rec, &scores, &t(&[6, 1, 5, 9]), 3).unwrap_err();
    assert!(err.to_string().contains("mask") && err.to_string().contains("dtype"), "{err}");
    let err = softmax_views::weighted_sum(&mut rec, &t(&[6, 2, 5, 9]), &t(&[6, 8, 5, 9]), 3).unwrap_err();
    assert!(err.to_string().contains("shape of a"), "{err}");

    let (pred, target, valid) = (t(&[2, 1, 5, 9]), t(&[2, 1, 5, 9]), ids(&[2, 1, 5, 9]));
    let inputs = losses::Masked { pred: &pred, target: &target, mask: &valid };
    let out = losses::berhu(&mut rec, inputs).unwrap();
    let err = losses::berhu_backward(&mut rec, inputs, &out, &t(&[2])).unwrap_err();
    assert!(err.to_string().contains("berhu_backward") && err.to_string().contains("dloss"), "{err}");
    let err = losses::gradient_loss(&mut rec, losses::Masked { mask: &ids(&[2, 1, 5, 8]), ..inputs }).unwrap_err();
    assert!(err.to_string().contains("gradient_loss") && err.to_string().contains("mask"), "{err}");
    let err = losses::gradient_loss(&mut rec, losses::Masked { pred: &t(&[90]), target: &t(&[90]), mask: &ids(&[90]) }).unwrap_err();
    assert!(err.to_string().contains("[N, C, H, W]"), "{err}");
    drop(rec);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_filter_too_large_for_one_binding_is_an_error_not_a_truncation() {
    let ctx = common::context();
    let limit = ctx.info().max_storage_buffer_range;
    // 48 pairs of D = 32 at 96×288 (S0 of a batch) are 170 MB per feature tensor.
    let (n, d, h, w) = (48, 32, 96, 288);
    if (n * d * h * w * 4) as u64 <= limit {
        return; // this device binds it whole
    }
    let f = ctx.tensor(&[n, d, h, w], DType::F32).unwrap();
    let x = ctx.tensor(&[n, 4, h, w], DType::F32).unwrap();
    let wt = ctx.tensor(&[n, d, d + 4], DType::F32).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let err = dynamic_filter::forward(&mut rec, &f, &x, &wt, None).unwrap_err();
    assert!(matches!(err, Error::TooLargeForBinding { .. }), "{err}");
}
