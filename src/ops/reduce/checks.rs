//! kernel-test's checks and benches of `ops::reduce` (the `dev` feature only).

use super::*;
use crate::dev::harness::{bench, shapes, Check, CheckCx, Comparison, OpDev, Tolerance};

pub(crate) fn check(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    check_items(cx, dims, DEFAULT_ITEMS)
}

pub(crate) fn check_items_16(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    check_items(cx, dims, 16)
}

fn check_items(cx: &mut CheckCx<'_>, dims: &[usize], items: u32) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let data = cx.uniform(n);
    let x = cx.ctx.tensor_from_f32(dims, &data)?;
    let mut rec = cx.ctx.recorder()?;
    let s = sum_with_items(&mut rec, &x, items)?;
    rec.submit()?;
    let x64: Vec<f64> = data.iter().map(|&v| v.into()).collect();
    // Rounding error of a sum is bounded relative to the sum of magnitudes.
    let magnitude = x64.iter().map(|v| v.abs()).sum::<f64>();
    Ok(cx.compare(&s.download_f32()?, &[reference(&x64)], Some(&[magnitude]), Tolerance::SUM))
}

/// Sum of squares over three tensors of the check's shape and two odd-sized ones.
fn check_squares(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let data: Vec<Vec<f32>> = [n, n, n, 1, 1025].iter().map(|&len| cx.uniform(len)).collect();
    let tensors: Vec<Tensor> = data.iter().map(|d| cx.ctx.tensor_from_f32(&[d.len()], d)).collect::<Result<_>>()?;
    let mut rec = cx.ctx.recorder()?;
    let s = sum_of_squares(&mut rec, &tensors.iter().collect::<Vec<_>>())?;
    rec.submit()?;
    let want: f64 = data.iter().flatten().map(|&v| f64::from(v) * f64::from(v)).sum();
    // All terms are positive: the sum of magnitudes is the result itself.
    Ok(cx.compare(&s.download_f32()?, &[want], None, Tolerance::SUM))
}

static CHECKS: &[Check] = &[
    Check { name: "reduce_sum_squares", shapes: shapes::REDUCTION, run: check_squares },
    Check { name: "reduce_sum_plain", shapes: shapes::REDUCTION, run: check },
    Check { name: "reduce_sum_plain[items=16]", shapes: shapes::REDUCTION, run: check_items_16 },
];

static BENCHES: &[bench::OpBench] = &[bench::OpBench { name: "reduce_sum/4x16x96x288", prepare: bench_case }];

fn bench_case(ctx: &crate::vk::Context) -> Result<(bench::Work, bench::RecordRun)> {
    let n = 4 * 16 * 96 * 288;
    let x = ctx.tensor_from_f32(&[n], &bench::inputs(n))?;
    let run: bench::RecordRun = Box::new(move |rec| sum(rec, &x).map(|_| ()));
    Ok((bench::Work::Bytes(4.0 * n as f64), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[] };
