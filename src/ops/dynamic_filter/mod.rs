//! Dynamic 1×1 filter of the feature transform (MODEL.md, "Feature transform"): for each
//! view pair n and pixel p, `y[n,·,p] = W_n · [f[n,·,p]; x[n,·,p]] + b_n`, with `f` the
//! D-channel projected features `[N, D, H, W]`, `x` the homogeneous point of the warp
//! `[N, 4, H, W]`, one matrix per pair `W [N, D, D+4]` (row-major: column j < D
//! multiplies f, j ≥ D multiplies x) and optionally a bias per pair `b [N, D]` (the
//! fused transform's β). Output `y [N, D, H, W]`.
//!
//! It runs as a grouped 1×1 convolution: `[f; x]` (one channel concatenation) is one
//! image of N groups of D+4 channels, W the groups' 1×1 weights `[N·D, D+4, 1, 1]`, so
//! the filter gets the tuned conv kernels (their planned tiles, the texel reads) instead
//! of a kernel of its own, and its backward is the conv's grad input (split back into
//! df and dx) and grad weight, both deterministic.

use super::{concat, conv2d};
use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Result};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;
use conv2d::Conv2dParams;

#[cfg(feature = "dev")]
pub(crate) mod checks;

/// Channels of the point `x`.
pub const POINT_CHANNELS: usize = 4;

/// The sizes of one call: N pairs, D feature channels, H×W pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FilterDims {
    pub n: usize,
    pub d: usize,
    pub h: usize,
    pub w: usize,
}

impl FilterDims {
    /// Columns of W: D + 4.
    pub fn k(&self) -> usize {
        self.d + POINT_CHANNELS
    }

    pub fn hw(&self) -> usize {
        self.h * self.w
    }

    /// The sizes of `f [N, D, H, W]`, checking `x [N, 4, H, W]`, `w [N, D, D+4]`, the
    /// bias `[N, D]` where there is one, and dtypes.
    pub fn of(op: &str, f: &Tensor, x: &Tensor, w: &Tensor, bias: Option<&Tensor>) -> Result<FilterDims> {
        for (name, t) in [("f", f), ("x", x), ("w", w)] {
            t.expect_dtype(&format!("{op} ({name})"), DType::F32)?;
        }
        let &[n, d, h, wd] = f.dims() else {
            return Err(mismatch(op, "shape of f", "[N, D, H, W]", f.shape()));
        };
        let dims = FilterDims { n, d, h, w: wd };
        if x.dims() != [n, POINT_CHANNELS, h, wd] {
            return Err(mismatch(op, "shape of x", format!("[{n}, {POINT_CHANNELS}, {h}, {wd}] (N, 4, H, W of f)"), x.shape()));
        }
        if w.dims() != [n, d, dims.k()] {
            return Err(mismatch(op, "shape of w", format!("[{n}, {d}, {}] (N, D, D+4 of f)", dims.k()), w.shape()));
        }
        if let Some(b) = bias {
            b.expect_dtype(&format!("{op} (b)"), DType::F32)?;
            if b.dims() != [n, d] {
                return Err(mismatch(op, "shape of b", format!("[{n}, {d}] (N, D of f)"), b.shape()));
            }
        }
        Ok(dims)
    }

    /// The grouped conv's parameters (one group a pair).
    fn conv(&self) -> Conv2dParams {
        Conv2dParams { groups: self.n, ..Conv2dParams::default() }
    }
}

/// The filter's tensors as the grouped conv sees them: the input `[f; x]`, the weight and
/// an output (or its gradient) `[N, D, H, W]`, each as one image of N groups.
fn as_conv(dims: &FilterDims, input: &Tensor, w: &Tensor, out: &Tensor) -> Result<[Tensor; 3]> {
    let FilterDims { n, d, h, w: wd } = *dims;
    Ok([input.reshape(&[1, n * dims.k(), h, wd])?, w.reshape(&[n * d, dims.k(), 1, 1])?, out.reshape(&[1, n * d, h, wd])?])
}

/// Records `y = W·[f; x] + b` into `y [N, D, H, W]`.
pub fn forward_into(rec: &mut Recorder<'_>, f: &Tensor, x: &Tensor, w: &Tensor, bias: Option<&Tensor>, y: &Tensor) -> Result<()> {
    let dims = FilterDims::of("dynamic_filter", f, x, w, bias)?;
    f.expect_same("dynamic_filter (y)", y)?;
    let input = concat::concat(rec, &[f, x])?;
    let [input, weight, out] = as_conv(&dims, &input, w, y)?;
    let bias = bias.map(|b| b.reshape(&[dims.n * dims.d])).transpose()?;
    conv2d::forward_into(rec, &input, &weight, bias.as_ref(), dims.conv(), &out)
}

pub fn forward(rec: &mut Recorder<'_>, f: &Tensor, x: &Tensor, w: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let y = rec.tensor(f.dims(), DType::F32)?;
    forward_into(rec, f, x, w, bias, &y)?;
    Ok(y)
}

/// Gradients of the inputs, shaped like them (the bias's where there is one).
#[derive(Debug)]
pub struct FilterGrads {
    pub df: Tensor,
    pub dx: Tensor,
    pub dw: Tensor,
    pub db: Option<Tensor>,
}

/// Records the gradients of `f`, `x`, `w` (and of the bias where `grads.db` is one) from
/// the upstream `dy [N, D, H, W]`.
pub fn backward_into(rec: &mut Recorder<'_>, f: &Tensor, x: &Tensor, w: &Tensor, dy: &Tensor, grads: &FilterGrads) -> Result<()> {
    let op = "dynamic_filter_backward";
    let dims = FilterDims::of(op, f, x, w, grads.db.as_ref())?;
    f.expect_same(&format!("{op} (dy)"), dy)?;
    f.expect_same(&format!("{op} (df)"), &grads.df)?;
    x.expect_same(&format!("{op} (dx)"), &grads.dx)?;
    w.expect_same(&format!("{op} (dw)"), &grads.dw)?;
    let input = concat::concat(rec, &[f, x])?;
    let d_input = rec.tensor(input.dims(), DType::F32)?;
    let [input_c, weight_c, dy_c] = as_conv(&dims, &input, w, dy)?;
    let [d_input_c, dw_c, _] = as_conv(&dims, &d_input, &grads.dw, dy)?;
    conv2d::grad_input_into(rec, &dy_c, &weight_c, dims.conv(), &d_input_c)?;
    concat::split_into(rec, &d_input, &[&grads.df, &grads.dx])?;
    conv2d::grad_weight_into(rec, &input_c, &dy_c, dims.conv(), &dw_c)?;
    match &grads.db {
        Some(db) => conv2d::grad_bias_into(rec, &dy_c, &db.reshape(&[dims.n * dims.d])?),
        None => Ok(()),
    }
}

/// The gradients of `f`, `x`, `w`, and of a bias `[N, D]` where `with_bias`.
pub fn backward(rec: &mut Recorder<'_>, f: &Tensor, x: &Tensor, w: &Tensor, dy: &Tensor, with_bias: bool) -> Result<FilterGrads> {
    let grads = FilterGrads {
        df: rec.tensor(f.dims(), DType::F32)?,
        dx: rec.tensor(x.dims(), DType::F32)?,
        dw: rec.tensor(w.dims(), DType::F32)?,
        db: with_bias.then(|| rec.tensor(&w.dims()[..2], DType::F32)).transpose()?,
    };
    backward_into(rec, f, x, w, dy, &grads)?;
    Ok(grads)
}

/// Backward of the filter: every gradient is computed and the ones not needed dropped
/// (the network needs f's, W's and b's).
struct FilterBackward {
    f: Tensor,
    x: Tensor,
    w: Tensor,
    with_bias: bool,
}

impl Backward for FilterBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let g = backward(rec, &self.f, &self.x, &self.w, dy, self.with_bias)?;
        Ok([Some(g.df), Some(g.dx), Some(g.dw), g.db].into_iter().zip(needs).map(|(t, &need)| t.filter(|_| need)).collect())
    }
}

/// `y = W·[f; x] + b` on the tape (f `[N, D, H, W]`, x `[N, 4, H, W]`, w `[N, D, D+4]`,
/// b `[N, D]` or none).
pub fn dynamic_filter_var(tape: &mut Tape, rec: &mut Recorder<'_>, f: &Var, x: &Var, w: &Var, bias: Option<&Var>) -> Result<Var> {
    let y = forward(rec, f.value(), x.value(), w.value(), bias.map(Var::value))?;
    let inputs: Vec<&Var> = [f, x, w].into_iter().chain(bias).collect();
    Ok(tape.record(&inputs, y, || FilterBackward { f: f.value().clone(), x: x.value().clone(), w: w.value().clone(), with_bias: bias.is_some() }))
}

/// The f64 reference: inputs in the tensors' layouts. Each method returns one element
/// of an output with the sum of the magnitudes of its terms (the check's scale).
#[derive(Clone, Copy)]
pub struct Reference<'a> {
    pub dims: FilterDims,
    pub f: &'a [f64],
    pub x: &'a [f64],
    pub w: &'a [f64],
    /// `[N, D]`, or none.
    pub b: Option<&'a [f64]>,
}

impl Reference<'_> {
    /// `[f; x][n, j, p]`.
    fn input(&self, n: usize, j: usize, p: usize) -> f64 {
        let FilterDims { d, .. } = self.dims;
        let hw = self.dims.hw();
        if j < d { self.f[(n * d + j) * hw + p] } else { self.x[(n * POINT_CHANNELS + j - d) * hw + p] }
    }

    fn weight(&self, n: usize, i: usize, j: usize) -> f64 {
        self.w[(n * self.dims.d + i) * self.dims.k() + j]
    }

    /// `y[n, i, p]`.
    pub fn output(&self, n: usize, i: usize, p: usize) -> (f64, f64) {
        let b = self.b.map_or(0.0, |b| b[n * self.dims.d + i]);
        (0..self.dims.k()).map(|j| self.weight(n, i, j) * self.input(n, j, p)).fold((b, b.abs()), |(s, m), t| (s + t, m + t.abs()))
    }

    /// `db[n, i]` from `dy`.
    pub fn grad_bias(&self, dy: &[f64], n: usize, i: usize) -> (f64, f64) {
        let hw = self.dims.hw();
        dy[(n * self.dims.d + i) * hw..][..hw].iter().fold((0.0, 0.0), |(s, m), t| (s + t, m + t.abs()))
    }

    /// `d[f; x][n, j, p]` from `dy`.
    pub fn grad_input(&self, dy: &[f64], n: usize, j: usize, p: usize) -> (f64, f64) {
        let hw = self.dims.hw();
        (0..self.dims.d)
            .map(|i| self.weight(n, i, j) * dy[(n * self.dims.d + i) * hw + p])
            .fold((0.0, 0.0), |(s, m), t| (s + t, m + t.abs()))
    }

    /// `dW[n, i, j]` from `dy`.
    pub fn grad_weight(&self, dy: &[f64], n: usize, i: usize, j: usize) -> (f64, f64) {
        let hw = self.dims.hw();
        (0..hw).map(|p| dy[(n * self.dims.d + i) * hw + p] * self.input(n, j, p)).fold((0.0, 0.0), |(s, m), t| (s + t, m + t.abs()))
    }

    /// The whole output `y`.
    pub fn forward(&self) -> Vec<f64> {
        let (d, hw) = (self.dims.d, self.dims.hw());
        (0..self.dims.n * d * hw).map(|e| self.output(e / (d * hw), e / hw % d, e % hw).0).collect()
    }

    /// Element `e` of df (e < N·D·H·W) or of dx (the rest), in that order.
    fn grad_input_at(&self, dy: &[f64], e: usize) -> (f64, f64) {
        let (d, hw) = (self.dims.d, self.dims.hw());
        let nf = self.dims.n * d * hw;
        if e < nf {
            self.grad_input(dy, e / (d * hw), e / hw % d, e % hw)
        } else {
            let e = e - nf;
            self.grad_input(dy, e / (POINT_CHANNELS * hw), d + e / hw % POINT_CHANNELS, e % hw)
        }
    }

    fn grad_weight_at(&self, dy: &[f64], e: usize) -> (f64, f64) {
        let (d, k) = (self.dims.d, self.dims.k());
        self.grad_weight(dy, e / (d * k), e / k % d, e % k)
    }

    /// The whole gradients (df, dx, dw, and db: empty without a bias).
    pub fn backward(&self, dy: &[f64]) -> [Vec<f64>; 4] {
        let nf = self.f.len();
        let din: Vec<f64> = (0..nf + self.x.len()).map(|e| self.grad_input_at(dy, e).0).collect();
        let dw = (0..self.w.len()).map(|e| self.grad_weight_at(dy, e).0).collect();
        let db = self.b.map_or_else(Vec::new, |b| (0..b.len()).map(|e| self.grad_bias(dy, e / self.dims.d, e % self.dims.d).0).collect());
        [din[..nf].to_vec(), din[nf..].to_vec(), dw, db]
    }
}
