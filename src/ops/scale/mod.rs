//! Scaling and axpy: `y = α·x` and `y += α·x` (gradient accumulation, optimiser steps).

use crate::autograd::{Backward, Tape, Var};
use crate::error::Result;
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::CountAndScalar;

#[cfg(feature = "dev")]
pub(crate) mod checks;

/// `y = alpha · x`.
pub fn scale_into(rec: &mut Recorder<'_>, x: &Tensor, alpha: f32, y: &Tensor) -> Result<()> {
    x.expect_dtype("scale", DType::F32)?;
    x.expect_same("scale", y)?;
    let n = super::count(x);
    super::elementwise(rec, ids::AXPY_SCALE, &[x, y], bytemuck::bytes_of(&CountAndScalar { n, alpha }), n)
}

/// `y += alpha · x`.
pub fn axpy(rec: &mut Recorder<'_>, alpha: f32, x: &Tensor, y: &Tensor) -> Result<()> {
    x.expect_dtype("axpy", DType::F32)?;
    x.expect_same("axpy", y)?;
    let n = super::count(x);
    super::elementwise(rec, ids::AXPY_ACCUMULATE, &[x, y], bytemuck::bytes_of(&CountAndScalar { n, alpha }), n)
}

/// `alpha · x` into a new tensor.
pub fn scale(rec: &mut Recorder<'_>, x: &Tensor, alpha: f32) -> Result<Tensor> {
    let y = rec.tensor(x.dims(), DType::F32)?;
    scale_into(rec, x, alpha, &y)?;
    Ok(y)
}

struct ScaleBackward {
    alpha: f32,
}

impl Backward for ScaleBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(scale(rec, dy, self.alpha)?)])
    }
}

/// `alpha · x` on the tape.
pub fn scale_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, alpha: f32) -> Result<Var> {
    let y = scale(rec, x.value(), alpha)?;
    Ok(tape.record(&[x], y, || ScaleBackward { alpha }))
}
