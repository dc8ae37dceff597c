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
use crate::check::{self, bench, golden, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Result};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;
use conv2d::Conv2dParams;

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

/// Outputs compared element by element below this many; beyond, a fixed sample.
const CHECKED_OUTPUTS: usize = 20_000;
/// Filter-gradient elements compared (each one is a sum over all pixels).
const CHECKED_FILTER_GRADS: usize = 2_000;
/// Central differences only where (cost of a loss) × (number of inputs) stays below this.
const FINITE_DIFFERENCE_WORK: usize = 50_000_000;

struct CheckData {
    dims: FilterDims,
    f: Vec<f32>,
    x: Vec<f32>,
    w: Vec<f32>,
    b: Option<Vec<f32>>,
}

impl CheckData {
    fn new(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<CheckData> {
        let &[n, d, h, w] = shape else { return Err(mismatch("dynamic_filter check", "shape", "[N, D, H, W]", format!("{shape:?}"))) };
        let dims = FilterDims { n, d, h, w };
        let (f, x, w) = (cx.uniform(n * d * dims.hw()), cx.uniform(n * POINT_CHANNELS * dims.hw()), cx.uniform(n * d * dims.k()));
        Ok(CheckData { dims, f, x, w, b: with_bias.then(|| cx.uniform(n * d)) })
    }

    fn tensors(&self, ctx: &crate::vk::Context) -> Result<([Tensor; 3], Option<Tensor>)> {
        let FilterDims { n, d, h, w } = self.dims;
        let tensors = [
            ctx.tensor_from_f32(&[n, d, h, w], &self.f)?,
            ctx.tensor_from_f32(&[n, POINT_CHANNELS, h, w], &self.x)?,
            ctx.tensor_from_f32(&[n, d, self.dims.k()], &self.w)?,
        ];
        Ok((tensors, self.b.as_ref().map(|b| ctx.tensor_from_f32(&[n, d], b)).transpose()?))
    }

    /// The inputs in f64: f, x, w, b (empty without a bias).
    fn f64s(&self) -> [Vec<f64>; 4] {
        [check::to_f64(&self.f), check::to_f64(&self.x), check::to_f64(&self.w), self.b.as_deref().map_or_else(Vec::new, check::to_f64)]
    }
}

fn pick(values: &[f32], indices: &[usize]) -> Vec<f32> {
    indices.iter().map(|&i| values[i]).collect()
}

pub(crate) fn check_forward(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<Comparison> {
    let data = CheckData::new(cx, shape, with_bias)?;
    let ([f, x, w], bias) = data.tensors(cx.ctx)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &f, &x, &w, bias.as_ref())?;
    rec.submit()?;
    let got = y.download_f32()?;
    let [f64s, x64, w64, b64] = data.f64s();
    let reference = Reference { dims: data.dims, f: &f64s, x: &x64, w: &w64, b: with_bias.then_some(&b64[..]) };
    let (d, hw) = (data.dims.d, data.dims.hw());
    let indices = check::sample(got.len(), CHECKED_OUTPUTS);
    let (want, scale): (Vec<f64>, Vec<f64>) = indices.iter().map(|&e| reference.output(e / (d * hw), e / hw % d, e % hw)).unzip();
    Ok(cx.compare(&pick(&got, &indices), &want, Some(&scale), Tolerance::DOT))
}

pub(crate) fn check_backward(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<Comparison> {
    let data = CheckData::new(cx, shape, with_bias)?;
    let dy_data = cx.uniform(data.f.len());
    let [f64s, x64, w64, b64] = data.f64s();
    let dy64 = check::to_f64(&dy_data);
    let dims = data.dims;
    let reference = Reference { dims, f: &f64s, x: &x64, w: &w64, b: with_bias.then_some(&b64[..]) };

    // (a) The analytic reference against central differences of loss = Σ dy·y.
    let loss_cost = dims.n * dims.d * dims.k() * dims.hw();
    if loss_cost * (f64s.len() + x64.len() + w64.len() + b64.len()) <= FINITE_DIFFERENCE_WORK {
        let loss = |r: Reference<'_>| r.forward().iter().zip(&dy64).map(|(y, dy)| y * dy).sum::<f64>();
        let [df, dx, dw, db] = reference.backward(&dy64);
        check::finite_difference("dynamic_filter_backward (df)", &f64s, &df, |p| loss(Reference { f: p, ..reference }))?;
        check::finite_difference("dynamic_filter_backward (dx)", &x64, &dx, |p| loss(Reference { x: p, ..reference }))?;
        check::finite_difference("dynamic_filter_backward (dw)", &w64, &dw, |p| loss(Reference { w: p, ..reference }))?;
        if with_bias {
            check::finite_difference("dynamic_filter_backward (db)", &b64, &db, |p| loss(Reference { b: Some(p), ..reference }))?;
        }
    }

    // (b) The device against the analytic reference: df and dx, then dw and db, concatenated.
    let ([f, x, w], _) = data.tensors(cx.ctx)?;
    let dy = cx.ctx.tensor_from_f32(f.dims(), &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let grads = backward(&mut rec, &f, &x, &w, &dy, with_bias)?;
    rec.submit()?;
    let mut din = grads.df.download_f32()?;
    din.extend(grads.dx.download_f32()?);
    let dw = grads.dw.download_f32()?;
    let din_indices = check::sample(din.len(), CHECKED_OUTPUTS);
    let dw_indices = check::sample(dw.len(), CHECKED_FILTER_GRADS);
    let mut got = pick(&din, &din_indices);
    got.extend(pick(&dw, &dw_indices));
    let (mut want, mut scale): (Vec<f64>, Vec<f64>) = din_indices.iter().map(|&e| reference.grad_input_at(&dy64, e)).unzip();
    for &e in &dw_indices {
        let (v, s) = reference.grad_weight_at(&dy64, e);
        want.push(v);
        scale.push(s);
    }
    if let Some(db) = &grads.db {
        got.extend(db.download_f32()?);
        for e in 0..dims.n * dims.d {
            let (v, s) = reference.grad_bias(&dy64, e / dims.d, e % dims.d);
            want.push(v);
            scale.push(s);
        }
    }
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::DOT))
}

/// The filter gradient is a reduction over pixels: two runs must agree bit for bit.
pub(crate) fn check_backward_repeatable(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let data = CheckData::new(cx, shape, true)?;
    let dy_data = cx.uniform(data.f.len());
    let ([f, x, w], _) = data.tensors(cx.ctx)?;
    let dy = cx.ctx.tensor_from_f32(f.dims(), &dy_data)?;
    let mut runs = Vec::new();
    for _ in 0..2 {
        let mut rec = cx.ctx.recorder()?;
        let grads = backward(&mut rec, &f, &x, &w, &dy, true)?;
        rec.submit()?;
        let mut both = grads.dw.download_f32()?;
        both.extend(grads.db.as_ref().map(Tensor::download_f32).transpose()?.unwrap_or_default());
        runs.push(both);
    }
    Ok(cx.compare(&runs[1], &check::to_f64(&runs[0]), None, Tolerance::EXACT))
}

/// Golden op `dynamic_filter` (f [N,D,H,W], x [N,4,H,W], w [N,D,D+4], optionally
/// b [N,D] → y; dy → df, dx, dw, and db with a bias).
pub(crate) fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let upload = |name: &str| -> Result<Tensor> {
        let (dims, data) = case.input_f32(name)?;
        ctx.tensor_from_f32(dims, data)
    };
    let (f, x, w) = (upload("f")?, upload("x")?, upload("w")?);
    let bias = if case.inputs.contains_key("b") { Some(upload("b")?) } else { None };
    let dy = match case.upstream_f32("dy")? {
        Some((dims, data)) => {
            case.expect_dims("dy", dims, f.dims())?;
            Some(ctx.tensor_from_f32(dims, data)?)
        }
        None => None,
    };
    let mut rec = ctx.recorder()?;
    let y = forward(&mut rec, &f, &x, &w, bias.as_ref())?;
    let grads = dy.map(|dy| backward(&mut rec, &f, &x, &w, &dy, bias.is_some())).transpose()?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(y.dims(), y.download_f32()?));
    if let Some(g) = grads {
        for (name, t) in [("df", Some(&g.df)), ("dx", Some(&g.dx)), ("dw", Some(&g.dw)), ("db", g.db.as_ref())] {
            if let Some(t) = t {
                result.grads.insert(name.into(), golden::Array::f32(t.dims(), t.download_f32()?));
            }
        }
    }
    Ok(result)
}

/// [N, D, H, W]: one channel, D = 3, one pixel, D = 32 on 2×3 (small enough for
/// central differences), D = 5 on 37×41 (no multiple of 4: the conv's general kernels),
/// D = 32 at 7×13, and the network's: 4 locations × 12 ordered pairs = 48 pairs of
/// D = 32 at the scales S1..E. At S0 (96×288) 48 pairs are 170 MB per tensor, over
/// lavapipe's 128 MiB storage-buffer range (the op returns `TooLargeForBinding`), so
/// the network filters S0 one location (12 pairs) at a time, and so does this check.
const SHAPES: &[&[usize]] = &[
    &[1, 1, 7, 13],
    &[2, 3, 5, 9],
    &[1, 3, 1, 1],
    &[1, 32, 2, 3],
    &[2, 5, 37, 41],
    &[3, 32, 7, 13],
    &[12, 32, 96, 288],
    &[48, 32, 48, 144],
    &[48, 32, 24, 72],
    &[48, 32, 12, 36],
    &[48, 32, 6, 18],
];

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "dynamic_filter", shapes: SHAPES, run: |cx, shape| check_forward(cx, shape, false) },
    Check { name: "dynamic_filter[bias]", shapes: SHAPES, run: |cx, shape| check_forward(cx, shape, true) },
    Check { name: "dynamic_filter_backward", shapes: SHAPES, run: |cx, shape| check_backward(cx, shape, false) },
    Check { name: "dynamic_filter_backward[bias]", shapes: SHAPES, run: |cx, shape| check_backward(cx, shape, true) },
    Check { name: "dynamic_filter_backward[repeat]", shapes: &[&[2, 5, 37, 41], &[48, 32, 24, 72]], run: check_backward_repeatable },
];

/// S0 of the paper preset for one location (12 ordered pairs, D = 32, 96×288: the
/// 48 pairs of a batch do not fit one binding there) and S1 for the batch's 48 pairs,
/// with the fused transform's bias.
pub(crate) static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "dynamic_filter/12x32x96x288", prepare: |ctx| bench_case(ctx, FilterDims { n: 12, d: 32, h: 96, w: 288 }, false) },
    bench::OpBench {
        name: "dynamic_filter_backward/12x32x96x288",
        prepare: |ctx| bench_case(ctx, FilterDims { n: 12, d: 32, h: 96, w: 288 }, true),
    },
    bench::OpBench { name: "dynamic_filter/48x32x48x144", prepare: |ctx| bench_case(ctx, FilterDims { n: 48, d: 32, h: 48, w: 144 }, false) },
    bench::OpBench {
        name: "dynamic_filter_backward/48x32x48x144",
        prepare: |ctx| bench_case(ctx, FilterDims { n: 48, d: 32, h: 48, w: 144 }, true),
    },
];

fn bench_case(ctx: &crate::vk::Context, dims: FilterDims, backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let f = ctx.tensor_from_f32(&[dims.n, dims.d, dims.h, dims.w], &bench::inputs(dims.n * dims.d * dims.hw()))?;
    let x = ctx.tensor_from_f32(&[dims.n, POINT_CHANNELS, dims.h, dims.w], &bench::inputs(dims.n * POINT_CHANNELS * dims.hw()))?;
    let w = ctx.tensor_from_f32(&[dims.n, dims.d, dims.k()], &bench::inputs(dims.n * dims.d * dims.k()))?;
    let b = ctx.tensor_from_f32(&[dims.n, dims.d], &bench::inputs(dims.n * dims.d))?;
    let dy = ctx.tensor_from_f32(f.dims(), &bench::inputs(f.numel()))?;
    let y = ctx.tensor(f.dims(), DType::F32)?;
    let grads = FilterGrads {
        df: ctx.tensor(f.dims(), DType::F32)?,
        dx: ctx.tensor(x.dims(), DType::F32)?,
        dw: ctx.tensor(w.dims(), DType::F32)?,
        db: Some(ctx.tensor(b.dims(), DType::F32)?),
    };
    let flops = 2.0 * (dims.n * dims.d * dims.k() * dims.hw()) as f64;
    let work = bench::Work::Flops(if backward_pass { 2.0 * flops } else { flops });
    let run: bench::RecordRun = Box::new(move |rec| {
        if backward_pass { backward_into(rec, &f, &x, &w, &dy, &grads) } else { forward_into(rec, &f, &x, &w, Some(&b), &y) }
    });
    Ok((work, run))
}
