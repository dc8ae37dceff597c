//! kernel-test's checks and benches of `ops::concat` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, Check, CheckCx, Comparison, OpDev, Tolerance};

/// Check shapes are `[N, C_1, …, C_k, H, W]`: the parts' channels between N and H, W.
/// One channel, odd sides, three parts, and the paper preset's U3 (256 + 128 channels
/// at 12×36) and U0 (32 + 16 at 96×288) for 4 views.
const SHAPES: &[&[usize]] = &[&[1, 1, 1, 1, 1], &[2, 3, 1, 7, 13], &[1, 1, 2, 3, 5, 3], &[4, 256, 128, 12, 36], &[4, 32, 16, 96, 288]];

/// Largest tensor whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;

fn check(cx: &mut CheckCx<'_>, shape: &[usize], backward_pass: bool) -> Result<Comparison> {
    let (n, channels, hw) = (shape[0], &shape[1..shape.len() - 2], shape[shape.len() - 2] * shape[shape.len() - 1]);
    let (h, w) = (shape[shape.len() - 2], shape[shape.len() - 1]);
    let total: usize = channels.iter().sum();
    if backward_pass {
        let grad_data = cx.uniform(n * total * hw);
        let grad64 = harness::to_f64(&grad_data);
        let want = reference_split(&grad64, channels, n, hw);
        if grad_data.len() <= FINITE_DIFFERENCE_MAX {
            // The loss Σ_k Σ dy_k·part_k of the stacked input x, with dy_k = want's parts.
            let flat_dy = harness::to_f64(&cx.uniform(want.len()));
            let want_dx = reference(&split_parts(&flat_dy, channels, n, hw), n, hw);
            let point = harness::to_f64(&cx.uniform(grad_data.len()));
            harness::finite_difference("split", &point, &want_dx, |x| {
                reference_split(x, channels, n, hw).iter().zip(&flat_dy).map(|(p, d)| p * d).sum()
            })?;
        }
        let grad = cx.ctx.tensor_from_f32(&[n, total, h, w], &grad_data)?;
        let mut rec = cx.ctx.recorder()?;
        let parts = split(&mut rec, &grad, channels)?;
        rec.submit()?;
        let mut got = Vec::new();
        for p in &parts {
            got.extend(p.download_f32()?);
        }
        return Ok(cx.compare(&got, &want, None, Tolerance::EXACT));
    }
    let datas: Vec<Vec<f32>> = channels.iter().map(|&c| cx.uniform(n * c * hw)).collect();
    let tensors = channels.iter().zip(&datas).map(|(&c, d)| cx.ctx.tensor_from_f32(&[n, c, h, w], d)).collect::<Result<Vec<_>>>()?;
    let refs: Vec<&Tensor> = tensors.iter().collect();
    let mut rec = cx.ctx.recorder()?;
    let out = concat(&mut rec, &refs)?;
    rec.submit()?;
    let datas64: Vec<Vec<f64>> = datas.iter().map(|d| harness::to_f64(d)).collect();
    let parts: Vec<(usize, &[f64])> = channels.iter().zip(&datas64).map(|(&c, d)| (c, &d[..])).collect();
    Ok(cx.compare(&out.download_f32()?, &reference(&parts, n, hw), None, Tolerance::EXACT))
}

/// `flat` (parts one after another) as (channels, slice) pairs.
fn split_parts<'a>(flat: &'a [f64], channels: &[usize], n: usize, hw: usize) -> Vec<(usize, &'a [f64])> {
    let mut start = 0;
    channels
        .iter()
        .map(|&c| {
            let part = (c, &flat[start..start + n * c * hw]);
            start += n * c * hw;
            part
        })
        .collect()
}

static CHECKS: &[Check] = &[
    Check { name: "concat", shapes: SHAPES, run: |cx, s| check(cx, s, false) },
    Check { name: "concat_split", shapes: SHAPES, run: |cx, s| check(cx, s, true) },
];

/// The paper preset's U0 (32 + 16 channels at 96×288, 4 views); GB/s counts the parts
/// and the output.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "concat/4x(32+16)x96x288", prepare: |ctx| bench_case(ctx, false) },
    bench::OpBench { name: "concat_split/4x(32+16)x96x288", prepare: |ctx| bench_case(ctx, true) },
];

fn bench_case(ctx: &crate::vk::Context, backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let (n, hw) = (4, 96 * 288);
    let a = ctx.tensor_from_f32(&[n, 32, 96, 288], &bench::inputs(n * 32 * hw))?;
    let b = ctx.tensor_from_f32(&[n, 16, 96, 288], &bench::inputs(n * 16 * hw))?;
    let out = ctx.tensor(&[n, 48, 96, 288], DType::F32)?;
    let run: bench::RecordRun =
        Box::new(move |rec| if backward_pass { split_into(rec, &out, &[&a, &b]) } else { concat_into(rec, &[&a, &b], &out) });
    Ok((bench::Work::Bytes(2.0 * 4.0 * (n * 48 * hw) as f64), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[] };
