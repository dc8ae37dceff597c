//! One bias per plane, `y[n, c, p] = x[n, c, p] + b[n, c]` for `x [N, C, H, W]` and
//! `b [N, C]`: the fused feature transform's per-pair bias (a conv's bias is one per
//! channel, shared by the N maps; this one differs per map). Backward: `dx = dy` (no
//! kernel) and `db[n, c] = Σ_p dy[n, c, p]`, which is conv2d's bias gradient of `dy`
//! seen as one map of N·C channels (`[1, N·C, H, W]`, the same memory): one workgroup
//! a plane, a fixed-order tree, deterministic.

use crate::autograd::{Backward, Tape, Var};
use crate::check::{self, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    hw: u32,
}

/// `[N, C, H, W]` of `x`, checking `b [N, C]` and both dtypes.
fn dims(op: &str, x: &Tensor, b: &Tensor) -> Result<[usize; 4]> {
    x.expect_dtype(&format!("{op} (x)"), DType::F32)?;
    b.expect_dtype(&format!("{op} (b)"), DType::F32)?;
    let &[n, c, h, w] = x.dims() else {
        return Err(mismatch(op, "shape of x", "[N, C, H, W]", x.shape()));
    };
    if b.dims() != [n, c] {
        return Err(mismatch(op, "shape of b", format!("[{n}, {c}] (N, C of x)"), b.shape()));
    }
    Ok([n, c, h, w])
}

/// Records `y = x + b` per plane into `y` (shaped like `x`).
pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, b: &Tensor, y: &Tensor) -> Result<()> {
    let [_, _, h, w] = dims("plane_bias", x, b)?;
    x.expect_same("plane_bias (y)", y)?;
    let push = Push { n: super::count(x), hw: (h * w) as u32 };
    super::elementwise(rec, ids::PLANE_BIAS, &[x, b, y], bytemuck::bytes_of(&push), push.n)
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, b: &Tensor) -> Result<Tensor> {
    let y = rec.tensor(x.dims(), DType::F32)?;
    forward_into(rec, x, b, &y)?;
    Ok(y)
}

/// `db [N, C]` from the upstream `dy [N, C, H, W]`.
pub fn grad_bias(rec: &mut Recorder<'_>, dy: &Tensor) -> Result<Tensor> {
    let op = "plane_bias_backward";
    dy.expect_dtype(op, DType::F32)?;
    let &[n, c, h, w] = dy.dims() else {
        return Err(mismatch(op, "shape of dy", "[N, C, H, W]", dy.shape()));
    };
    let db = super::conv2d::grad_bias(rec, &dy.reshape(&[1, n * c, h, w])?)?;
    db.reshape(&[n, c])
}

/// Backward: `dx = dy` itself, `db` by [`grad_bias`].
struct PlaneBiasBackward;

impl Backward for PlaneBiasBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let db = if needs[1] { Some(grad_bias(rec, dy)?) } else { None };
        Ok(vec![needs[0].then(|| dy.clone()), db])
    }
}

/// `x + b` per plane on the tape (x `[N, C, H, W]`, b `[N, C]`).
pub fn plane_bias_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, b: &Var) -> Result<Var> {
    let y = forward(rec, x.value(), b.value())?;
    Ok(tape.record(&[x, b], y, || PlaneBiasBackward))
}

// ---------------------------------------------------------------- f64 reference

/// `y` for `x` of planes of `hw` pixels and one bias a plane.
pub fn reference(x: &[f64], b: &[f64], hw: usize) -> Vec<f64> {
    x.iter().enumerate().map(|(i, v)| v + b[i / hw]).collect()
}

/// `(db, Σ|terms| of each)`: the sums of `dy` over each plane.
pub fn reference_grad_bias(dy: &[f64], hw: usize) -> (Vec<f64>, Vec<f64>) {
    dy.chunks(hw).map(|plane| plane.iter().fold((0.0, 0.0), |(s, m), &v| (s + v, m + v.abs()))).unzip()
}

// ---------------------------------------------------------------- checks

/// `[N, C, H, W]`: one element, odd sides, one pixel a plane, and the fused feature
/// transform's 12 view pairs × 32 channels at 48×144.
const SHAPES: &[&[usize]] = &[&[1, 1, 1, 1], &[2, 3, 7, 13], &[3, 5, 1, 1], &[1, 2, 33, 65], &[12, 32, 48, 144]];

/// Largest x whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;

fn check_forward(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let (planes, hw) = (shape[0] * shape[1], shape[2] * shape[3]);
    let (x_data, b_data) = (cx.uniform(planes * hw), cx.uniform(planes));
    let x = cx.ctx.tensor_from_f32(shape, &x_data)?;
    let b = cx.ctx.tensor_from_f32(&shape[..2], &b_data)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &x, &b)?;
    rec.submit()?;
    let want = reference(&check::to_f64(&x_data), &check::to_f64(&b_data), hw);
    // One correctly rounded add.
    Ok(cx.compare(&y.download_f32()?, &want, None, Tolerance::ONE_ROUNDING))
}

fn check_backward(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let (planes, hw) = (shape[0] * shape[1], shape[2] * shape[3]);
    let dy_data = cx.uniform(planes * hw);
    let dy64 = check::to_f64(&dy_data);
    let (want, scale) = reference_grad_bias(&dy64, hw);
    if dy64.len() <= FINITE_DIFFERENCE_MAX {
        // The loss Σ dy·y as a function of [x; b]: its gradient is [dy; db].
        let point = check::to_f64(&cx.uniform(dy64.len() + planes));
        let grad: Vec<f64> = dy64.iter().chain(&want).copied().collect();
        let n = dy64.len();
        check::finite_difference("plane_bias_backward", &point, &grad, |p| {
            reference(&p[..n], &p[n..], hw).iter().zip(&dy64).map(|(y, d)| y * d).sum()
        })?;
    }
    let dy = cx.ctx.tensor_from_f32(shape, &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let db = grad_bias(&mut rec, &dy)?;
    rec.submit()?;
    // A sum over a plane: the normalised measure (Σ|dy| of the plane).
    Ok(cx.compare(&db.download_f32()?, &want, Some(&scale), Tolerance::DOT))
}

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "plane_bias", shapes: SHAPES, run: check_forward },
    Check { name: "plane_bias_backward", shapes: SHAPES, run: check_backward },
];
