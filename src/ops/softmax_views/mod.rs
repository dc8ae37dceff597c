//! Attention over views (MODEL.md, "Aggregation"): the masked softmax of V candidate
//! scores per pixel, and the weighted sum of the V candidate maps.
//!
//! Tensors are NCHW with the V candidates stacked view-major in the batch dimension
//! (tensors have at most 4 dimensions, so `[V, N, C, H, W]` is stored as
//! `[V·N, C, H, W]`, the same memory): scores `x` and `mask` (u32, non-zero = keep)
//! `[V·N, 1, H, W]`, weights `a` `[V·N, 1, H, W]`, maps `g` `[V·N, C, H, W]`, the sum
//! `out` `[N, C, H, W]`. The launchers take V as `views`.
//!
//! - softmax: `y[v] = exp(x[v] − m) / Σ_{u kept} exp(x[u] − m)` over the kept entries
//!   (m = their largest score); masked entries get 0 (a score of −∞), and a pixel with
//!   every view masked gets 0 everywhere (and zero gradient). The softmax is taken per
//!   element of the trailing `[C, H, W]`, so any C works; the network uses C = 1.
//! - softmax backward from the output: `dx[v] = y[v]·(dy[v] − Σ_u y[u]·dy[u])`.
//! - weighted sum `out[n,c,p] = Σ_v a[v,n,p]·g[v,n,c,p]`, backward
//!   `da[v,n,p] = Σ_c dout[n,c,p]·g[v,n,c,p]` and `dg[v,n,c,p] = a[v,n,p]·dout[n,c,p]`.

use crate::autograd::{Backward, Tape, Var};
use crate::error::{bad_argument, mismatch, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct SoftmaxPush for SOFTMAX_VIEWS, SOFTMAX_VIEWS_BACKWARD {
        views: u32,
        m: u32,
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct WeightedSumPush for
        WEIGHTED_SUM_VIEWS, WEIGHTED_SUM_VIEWS_GRAD_MAPS, WEIGHTED_SUM_VIEWS_GRAD_WEIGHTS
    {
        views: u32,
        total: u32,
        chw: u32,
        hw: u32,
        nhw: u32,
        /// The range of views (the sum) or channels (the weights' gradient) a dispatch adds.
        begin: u32,
        end: u32,
        resume: u32,
    }
}

/// Most views (channels) one weighted-sum (weights' gradient) dispatch adds, and one
/// phase of the many-view softmax: longer loops are split into ranges, each resuming
/// from the previous one's partial result, so an invocation stays within llvmpipe's
/// loop limit ([`super::LOOP_ITERATIONS_MAX`]).
const SUM_RANGE: usize = 32768;

/// Records `kernel` once per range of `SUM_RANGE` of `0..len`, in order.
fn in_ranges(rec: &mut Recorder<'_>, kernel: crate::kernels::KernelId, bindings: &[&Tensor], mut push: WeightedSumPush, len: usize, n: u32) -> Result<()> {
    for begin in (0..len).step_by(SUM_RANGE) {
        push.begin = begin as u32;
        push.end = (begin + SUM_RANGE).min(len) as u32;
        push.resume = u32::from(begin > 0);
        super::elementwise(rec, kernel, bindings, bytemuck::bytes_of(&push), n)?;
    }
    Ok(())
}

/// Whether the one-dispatch softmax kernel's `loops` loops over `views` fit llvmpipe's
/// loop limit ([`super::LOOP_ITERATIONS_MAX`]); if not, the `*_ranges` kernels run
/// each loop as a phase over ranges of the views (same order, same results).
fn fits_one_dispatch(views: usize, loops: usize) -> bool {
    loops * (views + 1) <= super::LOOP_ITERATIONS_MAX
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct RangePush for
        SOFTMAX_VIEWS_RANGES_MAX, SOFTMAX_VIEWS_RANGES_SUM, SOFTMAX_VIEWS_RANGES_WRITE,
        SOFTMAX_VIEWS_BACKWARD_RANGES_DOT, SOFTMAX_VIEWS_BACKWARD_RANGES_WRITE
    {
        views: u32,
        m: u32,
        begin: u32,
        end: u32,
        resume: u32,
    }
}

/// Records each of `phases` (kernel, bindings) over the views in ranges of `SUM_RANGE`.
fn softmax_phases(rec: &mut Recorder<'_>, phases: &[(crate::kernels::KernelId, &[&Tensor])], views: usize, m: u32) -> Result<()> {
    for &(kernel, bindings) in phases {
        for begin in (0..views).step_by(SUM_RANGE) {
            let push = RangePush { views: views as u32, m, begin: begin as u32, end: (begin + SUM_RANGE).min(views) as u32, resume: u32::from(begin > 0) };
            super::elementwise(rec, kernel, bindings, bytemuck::bytes_of(&push), m)?;
        }
    }
    Ok(())
}

/// The number of maps per view, N, of a `[V·N, C, H, W]` tensor.
fn maps_per_view(op: &str, name: &str, t: &Tensor, views: usize) -> Result<usize> {
    if views == 0 {
        return Err(bad_argument(format!("{op}: views"), "at least 1", views));
    }
    let expected = || mismatch(op, &format!("shape of {name}"), format!("[V·N, C, H, W] with V = {views} dividing V·N"), t.shape());
    match *t.dims() {
        [vn, _, _, _] if vn % views == 0 => Ok(vn / views),
        _ => Err(expected()),
    }
}

/// Records the masked softmax over `views` candidates of `x` into `y` (both f32,
/// `mask` u32, all three the same shape `[V·N, C, H, W]`).
pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, mask: &Tensor, views: usize, y: &Tensor) -> Result<()> {
    let op = "softmax_views";
    x.expect_dtype(&format!("{op} (x)"), DType::F32)?;
    mask.expect_dtype(&format!("{op} (mask)"), DType::U32)?;
    if mask.dims() != x.dims() {
        return Err(mismatch(op, "shape of mask", x.shape(), mask.shape()));
    }
    x.expect_same(&format!("{op} (y)"), y)?;
    maps_per_view(op, "x", x, views)?;
    let m = (x.numel() / views) as u32;
    if !fits_one_dispatch(views, 3) {
        let state = rec.tensor(&[m as usize, 3], DType::F32)?;
        let phases: [(_, &[&Tensor]); 3] =
            [(ids::SOFTMAX_VIEWS_RANGES_MAX, &[x, mask, &state]), (ids::SOFTMAX_VIEWS_RANGES_SUM, &[x, mask, &state]), (ids::SOFTMAX_VIEWS_RANGES_WRITE, &[x, mask, &state, y])];
        return softmax_phases(rec, &phases, views, m);
    }
    let push = SoftmaxPush { views: views as u32, m };
    super::elementwise(rec, ids::SOFTMAX_VIEWS, &[x, mask, y], bytemuck::bytes_of(&push), m)
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, mask: &Tensor, views: usize) -> Result<Tensor> {
    let y = rec.tensor(x.dims(), DType::F32)?;
    forward_into(rec, x, mask, views, &y)?;
    Ok(y)
}

/// Records `dx` from the forward's output `y` and the upstream `dy`.
pub fn backward_into(rec: &mut Recorder<'_>, y: &Tensor, dy: &Tensor, views: usize, dx: &Tensor) -> Result<()> {
    let op = "softmax_views_backward";
    y.expect_dtype(&format!("{op} (y)"), DType::F32)?;
    y.expect_same(&format!("{op} (dy)"), dy)?;
    y.expect_same(&format!("{op} (dx)"), dx)?;
    maps_per_view(op, "y", y, views)?;
    let m = (y.numel() / views) as u32;
    if !fits_one_dispatch(views, 2) {
        let s = rec.tensor(&[m as usize], DType::F32)?;
        let phases: [(_, &[&Tensor]); 2] = [(ids::SOFTMAX_VIEWS_BACKWARD_RANGES_DOT, &[y, dy, &s]), (ids::SOFTMAX_VIEWS_BACKWARD_RANGES_WRITE, &[y, dy, &s, dx])];
        return softmax_phases(rec, &phases, views, m);
    }
    let push = SoftmaxPush { views: views as u32, m };
    super::elementwise(rec, ids::SOFTMAX_VIEWS_BACKWARD, &[y, dy, dx], bytemuck::bytes_of(&push), m)
}

pub fn backward(rec: &mut Recorder<'_>, y: &Tensor, dy: &Tensor, views: usize) -> Result<Tensor> {
    let dx = rec.tensor(y.dims(), DType::F32)?;
    backward_into(rec, y, dy, views, &dx)?;
    Ok(dx)
}

/// Checks `a [V·N, 1, H, W]` against `g [V·N, C, H, W]`; returns the push constants and
/// the output's dims `[N, C, H, W]`.
fn weighted_sum_sizes(op: &str, a: &Tensor, g: &Tensor, views: usize) -> Result<(WeightedSumPush, [usize; 4])> {
    a.expect_dtype(&format!("{op} (a)"), DType::F32)?;
    g.expect_dtype(&format!("{op} (g)"), DType::F32)?;
    let n = maps_per_view(op, "g", g, views)?;
    let &[vn, c, h, w] = g.dims() else { return Err(mismatch(op, "shape of g", "[V·N, C, H, W]", g.shape())) };
    if a.dims() != [vn, 1, h, w] {
        return Err(mismatch(op, "shape of a", format!("[{vn}, 1, {h}, {w}] (V·N, 1, H, W of g)"), a.shape()));
    }
    let push = WeightedSumPush {
        views: views as u32,
        total: (n * c * h * w) as u32,
        chw: (c * h * w) as u32,
        hw: (h * w) as u32,
        nhw: (n * h * w) as u32,
        begin: 0,
        end: 0,
        resume: 0,
    };
    Ok((push, [n, c, h, w]))
}

/// Records `out = Σ_v a[v]·g[v]` into `out [N, C, H, W]`.
pub fn weighted_sum_into(rec: &mut Recorder<'_>, a: &Tensor, g: &Tensor, views: usize, out: &Tensor) -> Result<()> {
    let op = "weighted_sum_views";
    let (push, dims) = weighted_sum_sizes(op, a, g, views)?;
    if out.dims() != dims || out.dtype() != DType::F32 {
        return Err(mismatch(op, "out", format!("f32 {dims:?}"), format!("{} {}", out.dtype(), out.shape())));
    }
    in_ranges(rec, ids::WEIGHTED_SUM_VIEWS, &[a, g, out], push, views, push.total)
}

pub fn weighted_sum(rec: &mut Recorder<'_>, a: &Tensor, g: &Tensor, views: usize) -> Result<Tensor> {
    let (_, dims) = weighted_sum_sizes("weighted_sum_views", a, g, views)?;
    let out = rec.tensor(&dims, DType::F32)?;
    weighted_sum_into(rec, a, g, views, &out)?;
    Ok(out)
}

/// Gradients of the weighted sum's inputs, shaped like them.
#[derive(Debug)]
pub struct WeightedSumGrads {
    pub da: Tensor,
    pub dg: Tensor,
}

/// Records `da` and `dg` from the upstream `dout [N, C, H, W]`.
pub fn weighted_sum_backward_into(rec: &mut Recorder<'_>, a: &Tensor, g: &Tensor, dout: &Tensor, views: usize, grads: &WeightedSumGrads) -> Result<()> {
    let op = "weighted_sum_views_backward";
    // Both checked before anything is recorded.
    weighted_sum_backward_sizes(op, a, g, dout, views)?;
    g.expect_same(&format!("{op} (dg)"), &grads.dg)?;
    weighted_sum_grad_weights_into(rec, a, g, dout, views, &grads.da)?;
    weighted_sum_grad_maps_into(rec, a, g, dout, views, &grads.dg)
}

/// The push constants of a weighted sum's backward and `dout`'s dims, checked.
fn weighted_sum_backward_sizes(op: &str, a: &Tensor, g: &Tensor, dout: &Tensor, views: usize) -> Result<(WeightedSumPush, [usize; 4])> {
    let (push, dims) = weighted_sum_sizes(op, a, g, views)?;
    if dout.dims() != dims || dout.dtype() != DType::F32 {
        return Err(mismatch(op, "dout", format!("f32 {dims:?}"), format!("{} {}", dout.dtype(), dout.shape())));
    }
    Ok((push, dims))
}

/// `da` alone: `da[v,n,p] = Σ_c dout[n,c,p]·g[v,n,c,p]`.
pub fn weighted_sum_grad_weights_into(rec: &mut Recorder<'_>, a: &Tensor, g: &Tensor, dout: &Tensor, views: usize, da: &Tensor) -> Result<()> {
    let op = "weighted_sum_views_backward";
    let (push, dims) = weighted_sum_backward_sizes(op, a, g, dout, views)?;
    a.expect_same(&format!("{op} (da)"), da)?;
    in_ranges(rec, ids::WEIGHTED_SUM_VIEWS_GRAD_WEIGHTS, &[g, dout, da], push, dims[1], super::count(a))
}

/// `dg` alone: `dg[v,n,c,p] = a[v,n,p]·dout[n,c,p]`.
pub fn weighted_sum_grad_maps_into(rec: &mut Recorder<'_>, a: &Tensor, g: &Tensor, dout: &Tensor, views: usize, dg: &Tensor) -> Result<()> {
    let op = "weighted_sum_views_backward";
    let (push, _) = weighted_sum_backward_sizes(op, a, g, dout, views)?;
    g.expect_same(&format!("{op} (dg)"), dg)?;
    super::elementwise(rec, ids::WEIGHTED_SUM_VIEWS_GRAD_MAPS, &[a, dout, dg], bytemuck::bytes_of(&push), super::count(g))
}

pub fn weighted_sum_backward(rec: &mut Recorder<'_>, a: &Tensor, g: &Tensor, dout: &Tensor, views: usize) -> Result<WeightedSumGrads> {
    let grads = WeightedSumGrads { da: rec.tensor(a.dims(), DType::F32)?, dg: rec.tensor(g.dims(), DType::F32)? };
    weighted_sum_backward_into(rec, a, g, dout, views, &grads)?;
    Ok(grads)
}

/// Backward of the softmax, from its saved output.
struct SoftmaxBackward {
    y: Tensor,
    views: usize,
}

impl Backward for SoftmaxBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(backward(rec, &self.y, dy, self.views)?)])
    }
}

/// The masked softmax over `views` candidates on the tape (`mask` u32, non-zero =
/// keep: data, no gradient).
pub fn softmax_views_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, mask: &Tensor, views: usize) -> Result<Var> {
    let y = forward(rec, x.value(), mask, views)?;
    let saved = y.clone();
    Ok(tape.record(&[x], y, || SoftmaxBackward { y: saved, views }))
}

/// Backward of the weighted sum: each input's gradient only where it is needed.
struct WeightedSumBackward {
    a: Tensor,
    g: Tensor,
    views: usize,
}

impl Backward for WeightedSumBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dout: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let (a, g) = (&self.a, &self.g);
        let da = if needs[0] {
            let da = rec.tensor(a.dims(), DType::F32)?;
            weighted_sum_grad_weights_into(rec, a, g, dout, self.views, &da)?;
            Some(da)
        } else {
            None
        };
        let dg = if needs[1] {
            let dg = rec.tensor(g.dims(), DType::F32)?;
            weighted_sum_grad_maps_into(rec, a, g, dout, self.views, &dg)?;
            Some(dg)
        } else {
            None
        };
        Ok(vec![da, dg])
    }
}

/// `Σ_v a[v]·g[v]` on the tape (weights `a [V·N, 1, H, W]`, maps `g [V·N, C, H, W]`).
pub fn weighted_sum_var(tape: &mut Tape, rec: &mut Recorder<'_>, a: &Var, g: &Var, views: usize) -> Result<Var> {
    let out = weighted_sum(rec, a.value(), g.value(), views)?;
    Ok(tape.record(&[a, g], out, || WeightedSumBackward { a: a.value().clone(), g: g.value().clone(), views }))
}

/// f64 reference of the masked softmax (`x`, `mask` of V equal blocks of M).
pub fn reference(x: &[f64], mask: &[u32], views: usize) -> Vec<f64> {
    let m = x.len() / views;
    let mut y = vec![0.0; x.len()];
    for q in 0..m {
        let kept: Vec<usize> = (0..views).map(|v| v * m + q).filter(|&e| mask[e] != 0).collect();
        let top = kept.iter().map(|&e| x[e]).fold(f64::NEG_INFINITY, f64::max);
        let total: f64 = kept.iter().map(|&e| (x[e] - top).exp()).sum();
        for &e in &kept {
            y[e] = (x[e] - top).exp() / total;
        }
    }
    y
}

/// f64 reference of the softmax backward from its output: (dx, scale), with scale
/// `y·(|dy| + Σ_u |y_u·dy_u|)`, the magnitude of the terms of dx.
pub fn reference_backward(y: &[f64], dy: &[f64], views: usize) -> (Vec<f64>, Vec<f64>) {
    let m = y.len() / views;
    let mut dx = vec![0.0; y.len()];
    let mut scale = vec![0.0; y.len()];
    for q in 0..m {
        let s: f64 = (0..views).map(|v| y[v * m + q] * dy[v * m + q]).sum();
        let s_abs: f64 = (0..views).map(|v| (y[v * m + q] * dy[v * m + q]).abs()).sum();
        for v in 0..views {
            let e = v * m + q;
            dx[e] = y[e] * (dy[e] - s);
            scale[e] = y[e].abs() * (dy[e].abs() + s_abs);
        }
    }
    (dx, scale)
}

/// Sizes of a weighted sum: V views of N maps of C channels, H·W pixels.
#[derive(Clone, Copy, Debug)]
pub struct WeightedSumDims {
    pub views: usize,
    pub n: usize,
    pub c: usize,
    pub hw: usize,
}

impl WeightedSumDims {
    fn out_len(&self) -> usize {
        self.n * self.c * self.hw
    }

    /// (index into a of view v, index into g of view v) for output element `idx`.
    fn at(&self, v: usize, idx: usize) -> (usize, usize) {
        let pos = idx / (self.c * self.hw) * self.hw + idx % self.hw;
        (v * self.n * self.hw + pos, v * self.out_len() + idx)
    }
}

/// f64 reference of the weighted sum: (out, Σ|terms| per output).
pub fn weighted_sum_reference(a: &[f64], g: &[f64], dims: WeightedSumDims) -> (Vec<f64>, Vec<f64>) {
    (0..dims.out_len())
        .map(|idx| {
            (0..dims.views).map(|v| dims.at(v, idx)).map(|(ia, ig)| a[ia] * g[ig]).fold((0.0, 0.0), |(s, m), t| (s + t, m + t.abs()))
        })
        .unzip()
}

/// f64 reference of the weighted sum's backward: (da, Σ|terms| of da, dg).
pub fn weighted_sum_reference_backward(a: &[f64], g: &[f64], dout: &[f64], dims: WeightedSumDims) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut da = vec![0.0; a.len()];
    let mut da_scale = vec![0.0; a.len()];
    let mut dg = vec![0.0; g.len()];
    for (idx, &d) in dout.iter().enumerate() {
        for v in 0..dims.views {
            let (ia, ig) = dims.at(v, idx);
            let t = d * g[ig];
            da[ia] += t;
            da_scale[ia] += t.abs();
            dg[ig] = a[ia] * d;
        }
    }
    (da, da_scale, dg)
}
