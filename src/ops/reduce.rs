//! Sum of all elements of a tensor, of any length: passes of `reduce_sum` until one
//! value is left, all in the same submission.

use crate::check::{bench, shapes, Check, CheckCx, Comparison, Tolerance};
use crate::error::Result;
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

/// Values each invocation of `reduce_sum` adds before the workgroup's tree (its
/// specialization constant ITEMS); a workgroup sums 256 × ITEMS elements.
pub const DEFAULT_ITEMS: u32 = 4;

/// Records the sum of `x` into a new one-element tensor.
pub fn sum(rec: &mut Recorder<'_>, x: &Tensor) -> Result<Tensor> {
    sum_with_items(rec, x, DEFAULT_ITEMS)
}

/// [`sum`] with another per-invocation item count (a pipeline variant).
pub fn sum_with_items(rec: &mut Recorder<'_>, x: &Tensor, items: u32) -> Result<Tensor> {
    x.expect_dtype("sum", DType::F32)?;
    let per_group = super::ELEMENTWISE_WORKGROUP as usize * items.max(1) as usize;
    let mut current = x.clone();
    loop {
        let n = current.numel();
        let groups = n.div_ceil(per_group);
        let partial = rec.tensor(&[groups], DType::F32)?;
        let grid = super::grid(rec, groups as u64)?;
        let push = (n as u32).to_le_bytes();
        rec.dispatch_specialized(ids::REDUCE_SUM, &[items.max(1)], &[&current, &partial], &push, grid)?;
        if groups == 1 {
            return Ok(partial);
        }
        current = partial;
    }
}

pub fn reference(x: &[f64]) -> f64 {
    x.iter().sum()
}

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

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "reduce_sum", shapes: shapes::REDUCTION, run: check },
    Check { name: "reduce_sum[items=16]", shapes: shapes::REDUCTION, run: check_items_16 },
];

pub(crate) static BENCHES: &[bench::OpBench] = &[bench::OpBench { name: "reduce_sum/4x16x96x288", prepare: bench_case }];

fn bench_case(ctx: &crate::vk::Context) -> Result<(bench::Work, bench::RecordRun)> {
    let n = 4 * 16 * 96 * 288;
    let x = ctx.tensor_from_f32(&[n], &bench::inputs(n))?;
    let run: bench::RecordRun = Box::new(move |rec| sum(rec, &x).map(|_| ()));
    Ok((bench::Work::Bytes(4.0 * n as f64), run))
}
