//! Sum of all elements of a tensor, of any length: passes of `reduce_sum` until one
//! value is left, all in the same submission.

use crate::check::{CheckCx, Comparison, Tolerance};
use crate::error::Result;
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

/// Elements one workgroup of `reduce_sum` sums (WG_SIZE × ITEMS in the kernel).
pub const ELEMENTS_PER_GROUP: usize = 256 * 4;

/// Records the sum of `x` into a new one-element tensor.
pub fn sum(rec: &mut Recorder<'_>, x: &Tensor) -> Result<Tensor> {
    x.expect_dtype("sum", DType::F32)?;
    let mut current = x.clone();
    loop {
        let n = current.numel();
        let groups = n.div_ceil(ELEMENTS_PER_GROUP);
        let partial = rec.tensor(&[groups], DType::F32)?;
        let grid = super::grid(rec, groups as u64)?;
        rec.dispatch(ids::REDUCE_SUM, &[&current, &partial], bytemuck::bytes_of(&(n as u32)), grid)?;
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
    let n = dims.iter().product::<usize>();
    let data = cx.uniform(n);
    let x = cx.ctx.tensor_from_f32(dims, &data)?;
    let mut rec = cx.ctx.recorder()?;
    let s = sum(&mut rec, &x)?;
    rec.submit()?;
    let x64: Vec<f64> = data.iter().map(|&v| v.into()).collect();
    // Rounding error of a sum is bounded relative to the sum of magnitudes.
    let magnitude = x64.iter().map(|v| v.abs()).sum::<f64>();
    Ok(cx.compare(&s.download_f32()?, &[reference(&x64)], Some(&[magnitude]), Tolerance::SUM))
}
