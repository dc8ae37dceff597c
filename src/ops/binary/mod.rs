//! Element-wise add and multiply of two tensors of the same shape. Backward of add is
//! the identity on both inputs, of mul `da = dy·b, db = dy·a` (two mul launches).

use crate::autograd::{Backward, Tape, Var};
use crate::error::Result;
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryOp {
    Add,
    Mul,
}

impl BinaryOp {
    fn kernel(self) -> KernelId {
        match self {
            BinaryOp::Add => ids::BINARY_ADD,
            BinaryOp::Mul => ids::BINARY_MUL,
        }
    }

    fn name(self) -> &'static str {
        match self {
            BinaryOp::Add => "add",
            BinaryOp::Mul => "mul",
        }
    }

    pub fn reference(self, a: f64, b: f64) -> f64 {
        match self {
            BinaryOp::Add => a + b,
            BinaryOp::Mul => a * b,
        }
    }
}

/// `out = a op b`; all three f32 with the same shape (`out` may be `a` or `b`).
pub fn binary_into(rec: &mut Recorder<'_>, op: BinaryOp, a: &Tensor, b: &Tensor, out: &Tensor) -> Result<()> {
    a.expect_dtype(op.name(), DType::F32)?;
    a.expect_same(op.name(), b)?;
    a.expect_same(op.name(), out)?;
    let n = super::count(a);
    super::elementwise(rec, op.kernel(), &[a, b, out], bytemuck::bytes_of(&super::Count { n }), n)
}

pub fn add(rec: &mut Recorder<'_>, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let out = rec.tensor(a.dims(), DType::F32)?;
    binary_into(rec, BinaryOp::Add, a, b, &out)?;
    Ok(out)
}

pub fn mul(rec: &mut Recorder<'_>, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let out = rec.tensor(a.dims(), DType::F32)?;
    binary_into(rec, BinaryOp::Mul, a, b, &out)?;
    Ok(out)
}

/// Backward of add: the output gradient, to both inputs.
struct AddBackward;

impl Backward for AddBackward {
    fn backward(&self, _rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(needs.iter().map(|&n| n.then(|| dy.clone())).collect())
    }
}

/// Backward of mul: `da = dy·b`, `db = dy·a`.
struct MulBackward {
    a: Tensor,
    b: Tensor,
}

impl Backward for MulBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let da = if needs[0] { Some(mul(rec, dy, &self.b)?) } else { None };
        let db = if needs[1] { Some(mul(rec, dy, &self.a)?) } else { None };
        Ok(vec![da, db])
    }
}

/// `a + b` on the tape.
pub fn add_var(tape: &mut Tape, rec: &mut Recorder<'_>, a: &Var, b: &Var) -> Result<Var> {
    let y = add(rec, a.value(), b.value())?;
    Ok(tape.record(&[a, b], y, || AddBackward))
}

/// `a · b` (element-wise) on the tape.
pub fn mul_var(tape: &mut Tape, rec: &mut Recorder<'_>, a: &Var, b: &Var) -> Result<Var> {
    let y = mul(rec, a.value(), b.value())?;
    Ok(tape.record(&[a, b], y, || MulBackward { a: a.value().clone(), b: b.value().clone() }))
}
