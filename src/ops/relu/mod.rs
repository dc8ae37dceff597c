//! ReLU, `y = max(x, 0)`, and its backward from the saved input, `dx = dy·[x > 0]`
//! (the network's `d* = max(d_lq + Δ*, 0)`: a corrected inverse depth is never
//! negative). Both are a select: bit-exact.

use crate::autograd::{Backward, Tape, Var};
use crate::error::Result;
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, y: &Tensor) -> Result<()> {
    x.expect_dtype("relu", DType::F32)?;
    x.expect_same("relu", y)?;
    let n = super::count(x);
    super::elementwise(rec, ids::RELU, &[x, y], bytemuck::bytes_of(&super::Count { n }), n)
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor) -> Result<Tensor> {
    let y = rec.tensor(x.dims(), DType::F32)?;
    forward_into(rec, x, &y)?;
    Ok(y)
}

/// `dx` from the forward's input `x` and the upstream gradient `dy`.
pub fn backward_into(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, dx: &Tensor) -> Result<()> {
    x.expect_dtype("relu_backward", DType::F32)?;
    x.expect_same("relu_backward", dy)?;
    x.expect_same("relu_backward", dx)?;
    let n = super::count(x);
    super::elementwise(rec, ids::RELU_BACKWARD, &[x, dy, dx], bytemuck::bytes_of(&super::Count { n }), n)
}

pub fn backward(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor) -> Result<Tensor> {
    let dx = rec.tensor(x.dims(), DType::F32)?;
    backward_into(rec, x, dy, &dx)?;
    Ok(dx)
}

struct ReluBackward {
    x: Tensor,
}

impl Backward for ReluBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(backward(rec, &self.x, dy)?)])
    }
}

/// ReLU on the tape.
pub fn relu_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var) -> Result<Var> {
    let y = forward(rec, x.value())?;
    Ok(tape.record(&[x], y, || ReluBackward { x: x.value().clone() }))
}

pub fn reference(x: f64) -> f64 {
    if x > 0.0 { x } else { 0.0 }
}

pub fn reference_backward(x: f64, dy: f64) -> f64 {
    if x > 0.0 { dy } else { 0.0 }
}
