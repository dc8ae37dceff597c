//! ELU, `y = x` for x > 0 and `α(eˣ − 1)` otherwise, and its backward from the saved
//! input, `dx = dy` for x > 0 and `dy·α·eˣ` otherwise.
//!
//! Also fused with the add before it where one operand repeats along the other,
//! `y = ELU(a + b)` with `b` repeated along `a` (the attention scorer's candidate half
//! plus its target half, ops::binary::add_repeated): one pass instead of two, and the
//! backward sums `a + b` again instead of keeping it.

use crate::autograd::{Backward, Tape, Var};
use crate::error::Result;
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

use super::CountAndScalar;

#[cfg(feature = "dev")]
pub(crate) mod checks;

pub const DEFAULT_ALPHA: f32 = 1.0;

pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, alpha: f32, y: &Tensor) -> Result<()> {
    x.expect_dtype("elu", DType::F32)?;
    x.expect_same("elu", y)?;
    let n = super::count(x);
    super::elementwise(rec, ids::ELU_PLAIN, &[x, y], bytemuck::bytes_of(&CountAndScalar { n, alpha }), n)
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, alpha: f32) -> Result<Tensor> {
    let y = rec.tensor(x.dims(), DType::F32)?;
    forward_into(rec, x, alpha, &y)?;
    Ok(y)
}

/// `dx` from the forward's input `x` and the upstream gradient `dy`.
pub fn backward_into(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, alpha: f32, dx: &Tensor) -> Result<()> {
    x.expect_dtype("elu_backward", DType::F32)?;
    x.expect_same("elu_backward", dy)?;
    x.expect_same("elu_backward", dx)?;
    let n = super::count(x);
    super::elementwise(rec, ids::ELU_BACKWARD_PLAIN, &[x, dy, dx], bytemuck::bytes_of(&CountAndScalar { n, alpha }), n)
}

pub fn backward(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, alpha: f32) -> Result<Tensor> {
    let dx = rec.tensor(x.dims(), DType::F32)?;
    backward_into(rec, x, dy, alpha, &dx)?;
    Ok(dx)
}

struct EluBackward {
    x: Tensor,
    alpha: f32,
}

impl Backward for EluBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(backward(rec, &self.x, dy, self.alpha)?)])
    }
}

/// ELU on the tape.
pub fn elu_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, alpha: f32) -> Result<Var> {
    let y = forward(rec, x.value(), alpha)?;
    Ok(tape.record(&[x], y, || EluBackward { x: x.value().clone(), alpha }))
}

/// The repeats of `b` along `a` (an error naming the op unless `a` holds whole ones).
fn repeats(op: &str, a: &Tensor, b: &Tensor) -> Result<u64> {
    a.expect_dtype(op, DType::F32)?;
    b.expect_dtype(op, DType::F32)?;
    let m = b.numel();
    if m == 0 || !a.numel().is_multiple_of(m) {
        return Err(crate::error::mismatch(op, "elements of a", format!("a multiple of b's {m}"), a.numel()));
    }
    Ok((a.numel() / m) as u64)
}

/// `y = ELU(a + b)` with `b` repeated along `a`.
pub fn add_repeated_into(rec: &mut Recorder<'_>, a: &Tensor, b: &Tensor, alpha: f32, y: &Tensor) -> Result<()> {
    let repeats = repeats("elu_add_repeated", a, b)?;
    a.expect_same("elu_add_repeated", y)?;
    let n = super::count(b);
    super::planewise(rec, ids::ELU_ADD_REPEATED, &[a, b, y], bytemuck::bytes_of(&CountAndScalar { n, alpha }), repeats, n)
}

/// `d(a + b)` (= `da`) of `y = ELU(a + b)` from the inputs and `dy`.
pub fn add_repeated_backward_into(rec: &mut Recorder<'_>, a: &Tensor, b: &Tensor, dy: &Tensor, alpha: f32, dx: &Tensor) -> Result<()> {
    let repeats = repeats("elu_add_repeated_backward", a, b)?;
    a.expect_same("elu_add_repeated_backward", dy)?;
    a.expect_same("elu_add_repeated_backward", dx)?;
    let n = super::count(b);
    super::planewise(rec, ids::ELU_BACKWARD_ADD_REPEATED, &[a, b, dy, dx], bytemuck::bytes_of(&CountAndScalar { n, alpha }), repeats, n)
}

/// Backward of the fused add: `da = ELU'(a + b)·dy`, `db` its sum over the repeats (in order).
struct AddRepeatedBackward {
    a: Tensor,
    b: Tensor,
    alpha: f32,
}

impl Backward for AddRepeatedBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let da = rec.tensor(self.a.dims(), DType::F32)?;
        add_repeated_backward_into(rec, &self.a, &self.b, dy, self.alpha, &da)?;
        let db = if needs[1] {
            let db = rec.tensor(self.b.dims(), DType::F32)?;
            super::sum_chunks(rec, &da, &db, db.numel(), self.a.numel() / self.b.numel())?;
            Some(db)
        } else {
            None
        };
        Ok(vec![needs[0].then_some(da), db])
    }
}

/// `ELU(a + b)` with `b` repeated along `a`, on the tape.
pub fn add_repeated_var(tape: &mut Tape, rec: &mut Recorder<'_>, a: &Var, b: &Var, alpha: f32) -> Result<Var> {
    let y = rec.tensor(a.value().dims(), DType::F32)?;
    add_repeated_into(rec, a.value(), b.value(), alpha, &y)?;
    Ok(tape.record(&[a, b], y, || AddRepeatedBackward { a: a.value().clone(), b: b.value().clone(), alpha }))
}

pub fn reference(x: f64, alpha: f64) -> f64 {
    if x > 0.0 { x } else { alpha * x.exp_m1() }
}

pub fn reference_backward(x: f64, dy: f64, alpha: f64) -> f64 {
    if x > 0.0 { dy } else { dy * alpha * x.exp() }
}
