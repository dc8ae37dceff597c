//! Sum of all elements of a tensor, of any length, and the sum of squares of many
//! tensors: passes of `reduce_sum` until one value is left, all in the same submission.

use crate::autograd::{Backward, Tape, Var};
use crate::error::Result;
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

/// Values each invocation of `reduce_sum` adds before the workgroup's tree (its
/// specialization constant ITEMS); a workgroup sums its width × ITEMS elements.
pub const DEFAULT_ITEMS: u32 = 4;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for REDUCE_SUM_PLAIN, REDUCE_SUM_SQUARES {
        n: u32,
        dst_offset: u32,
    }
}

/// Workgroups one pass of `kernel` over `n` elements needs.
fn groups_for(kernel: KernelId, n: usize, items: u32) -> usize {
    n.div_ceil(super::workgroup_width(kernel) as usize * items as usize)
}

/// One pass: the per-workgroup sums (or sums of squares) of `src` into
/// `dst[dst_offset..dst_offset + groups_for(kernel, n, items)]`.
fn pass(rec: &mut Recorder<'_>, kernel: KernelId, src: &Tensor, dst: &Tensor, dst_offset: usize, items: u32) -> Result<()> {
    let n = src.numel();
    let grid = super::grid(rec, groups_for(kernel, n, items) as u64)?;
    let push = Push { n: n as u32, dst_offset: dst_offset as u32 };
    rec.dispatch_specialized(kernel, &kernel.specialize(&[("ITEMS", items)])?, &[src, dst], bytemuck::bytes_of(&push), grid)
}

/// Records the sum of `x` into a new one-element tensor.
pub fn sum(rec: &mut Recorder<'_>, x: &Tensor) -> Result<Tensor> {
    sum_with_items(rec, x, DEFAULT_ITEMS)
}

/// [`sum`] with another per-invocation item count (a pipeline variant).
pub fn sum_with_items(rec: &mut Recorder<'_>, x: &Tensor, items: u32) -> Result<Tensor> {
    x.expect_dtype("sum", DType::F32)?;
    // The ITEMS loop is constant per pipeline; counted as if it were not unrolled.
    super::loop_budget("sum", || format!("items = {items}"), items as usize + 1)?;
    sum_passes(rec, x.clone(), items.max(1))
}

/// Sums (at least one pass, so the result is a new tensor) until one value is left.
fn sum_passes(rec: &mut Recorder<'_>, mut current: Tensor, items: u32) -> Result<Tensor> {
    loop {
        let groups = groups_for(ids::REDUCE_SUM_PLAIN, current.numel(), items);
        let partial = rec.tensor(&[groups], DType::F32)?;
        pass(rec, ids::REDUCE_SUM_PLAIN, &current, &partial, 0, items)?;
        if groups == 1 {
            return Ok(partial);
        }
        current = partial;
    }
}

/// Records Σ over all `tensors` of Σ x² into a new one-element tensor (the squared
/// global gradient norm): one squares pass per tensor into a shared buffer of
/// partial sums, then sum passes.
pub fn sum_of_squares(rec: &mut Recorder<'_>, tensors: &[&Tensor]) -> Result<Tensor> {
    if tensors.is_empty() {
        return Err(crate::Error::Internal("sum_of_squares: expected at least one tensor".into()));
    }
    let counts: Vec<usize> = tensors.iter().map(|t| groups_for(ids::REDUCE_SUM_SQUARES, t.numel(), DEFAULT_ITEMS)).collect();
    let partials = rec.tensor(&[counts.iter().sum()], DType::F32)?;
    let mut offset = 0;
    for (t, count) in tensors.iter().zip(&counts) {
        t.expect_dtype("sum_of_squares", DType::F32)?;
        pass(rec, ids::REDUCE_SUM_SQUARES, t, &partials, offset, DEFAULT_ITEMS)?;
        offset += count;
    }
    if offset == 1 {
        return Ok(partials);
    }
    sum_passes(rec, partials, DEFAULT_ITEMS)
}

/// Backward of a sum: the output gradient, broadcast to the input's shape.
struct SumBackward {
    dims: Vec<usize>,
}

impl Backward for SumBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(super::optim::broadcast_factor(rec, &self.dims, dy, 0, 1.0)?)])
    }
}

/// The sum of all elements on the tape (a `[1]` tensor).
pub fn sum_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var) -> Result<Var> {
    let y = sum(rec, x.value())?;
    Ok(tape.record(&[x], y, || SumBackward { dims: x.value().dims().to_vec() }))
}

/// Backward of Σ x²: `dx = 2·dy·x` for each input.
struct SumOfSquaresBackward {
    inputs: Vec<Tensor>,
}

impl Backward for SumOfSquaresBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        self.inputs
            .iter()
            .zip(needs)
            .map(|(x, &need)| if need { super::optim::scaled_by_factor(rec, x, dy, 0, 2.0).map(Some) } else { Ok(None) })
            .collect()
    }
}

/// Σ over `xs` of Σ x² on the tape: the L2 regulariser of MODEL.md.
pub fn sum_of_squares_var(tape: &mut Tape, rec: &mut Recorder<'_>, xs: &[&Var]) -> Result<Var> {
    let tensors: Vec<&Tensor> = xs.iter().map(|v| v.value()).collect();
    let y = sum_of_squares(rec, &tensors)?;
    Ok(tape.record(xs, y, || SumOfSquaresBackward { inputs: xs.iter().map(|v| v.value().clone()).collect() }))
}

pub fn reference(x: &[f64]) -> f64 {
    x.iter().sum()
}
