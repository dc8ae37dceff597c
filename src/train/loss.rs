//! The training loss of one batch (MODEL.md, "Losses"), recorded on the step's tape:
//!
//! `L = L_data + 0.1·L_grad + 0.1·L_gc + 1e-6·L_reg`, each part a mean over its own
//! pixel set (the regulariser a plain sum), each returned as its own [`Var`] so that the
//! trainer can download every scalar after the submission.
//!
//! - **data** ([`losses::berhu_var`]): berHu(Δ* − Δ) over V = {d_hq > 0}; the threshold
//!   c = 0.2·max|Δ* − Δ| over V in the whole batch is computed inside the op and is a
//!   constant (no gradient through c).
//! - **gradient** ([`losses::gradient_loss_var`]): ½(|Sx(Δ*) − Sx(Δ)| + |Sy(Δ*) − Sy(Δ)|)
//!   with the un-normalised 3×3 Sobel operator, over the pixels whose whole 3×3
//!   neighbourhood lies inside the image and in V (the op erodes V).
//! - **geometric consistency**: for every ordered pair (t, n ≠ t) of each location, the
//!   predicted inverse depth of n, d*_n, warped into t with t's own prediction d*_t as
//!   the depth (scale 0, bilinear, taps outside the image count zero), against the
//!   reprojected inverse depth d̃*_{t;n} = x_n(4)/x_n(3) of the same warp:
//!   `|warp(d*_n)_{t←n} − d̃*_{t;n}|`. Its pixel set is, per pair, the target pixels that
//!   are co-visible by the *low-quality* ids (the occlusion mask m_{t,n} at scale 0,
//!   computed from d_lq by the forward's geometry, or here with
//!   [`LocationGeometry::new`] when the forward built none) **and** project validly with
//!   the *predicted* depth (the warp's `valid`: in front of n and inside its image). The
//!   loss is one mean over the union of all pairs' sets (all pairs of all locations
//!   concatenated along the batch dimension). Gradients reach **both** views: d*_n
//!   through the sampled values (the warp's scatter to the source), and d*_t through the
//!   reprojected value d̃*_{t;n} **and** through the sampling position p_n (the bilinear
//!   sample's slope times ∂p_n/∂d*_t); then through d* = max(d_lq + Δ*, 0) to Δ*. The
//!   masks are data: no gradient flows through the pixel set. |x| is `relu(x) +
//!   relu(−x)`, so its subgradient at 0 is 0, like the other losses' sign(0) = 0. With
//!   one view per location there is no pair: the term is a constant zero (a leaf that
//!   requires no gradient), still added into the total, where it changes no bit.
//! - **regulariser** ([`reduce::sum_of_squares_var`]): Σ w² over the parameters whose
//!   `regularised` flag is set (conv and linear weights; no biases, no GN parameters),
//!   looked up by name among the step's parameter variables.
//!
//! The total is recorded as `((data + 0.1·gradient) + 0.1·consistency) + 1e-6·regulariser`,
//! each product and each sum one correctly rounded f32 operation (a scale and an add
//! kernel), so the host reproduces it bit for bit from the four downloaded parts.

use crate::autograd::Var;
use crate::error::{mismatch, Result};
use crate::model::geometry::{LocationGeometry, LocationViews};
use crate::model::network::location_views;
use crate::model::{self, Step};
use crate::nn::Parameters;
use crate::ops::losses::TapedLoss;
use crate::ops::{binary, concat, fill, losses, reduce, relu, scale};
use crate::tensor::{DType, Tensor};
use crate::vk::Context;

/// Weight of the Sobel gradient loss in the total.
pub const GRADIENT_WEIGHT: f32 = 0.1;
/// Weight of the geometric-consistency loss in the total.
pub const CONSISTENCY_WEIGHT: f32 = 0.1;
/// Weight of the L2 regulariser in the total.
pub const REGULARISER_WEIGHT: f32 = 1e-6;

/// The training targets of a batch, on the device (made before the [`Step`]: a
/// recording cannot upload).
pub struct Targets {
    /// f32 `[N, 1, H, W]`: Δ = d_hq − d_lq (everywhere; the losses read it only in V).
    pub delta: Tensor,
    /// u32 `[N, 1, H, W]`: 1 where d_hq > 0 (V), 0 elsewhere.
    pub valid: Tensor,
}

impl Targets {
    /// From the low- and high-quality inverse depths on the host, `dims` = `[N, 1, H, W]`.
    pub fn new(ctx: &Context, d_lq: &[f32], d_hq: &[f32], dims: [usize; 4]) -> Result<Targets> {
        let n: usize = dims.iter().product();
        if dims[1] != 1 {
            return Err(mismatch("loss targets", "dims", "[N, 1, H, W]", format!("{dims:?}")));
        }
        if d_lq.len() != n || d_hq.len() != n {
            return Err(mismatch("loss targets", "elements of d_lq and d_hq", format!("{n} each ({dims:?})"), format!("{} and {}", d_lq.len(), d_hq.len())));
        }
        let delta: Vec<f32> = d_hq.iter().zip(d_lq).map(|(h, l)| h - l).collect();
        let valid: Vec<u32> = d_hq.iter().map(|&h| u32::from(h > 0.0)).collect();
        Ok(Targets { delta: ctx.tensor_from_f32(&dims, &delta)?, valid: ctx.tensor_from_u32(&dims, &valid)? })
    }

    /// From a dataset batch: d_lq is channel 0 of `lq` `[N, 8, H, W]`, d_hq is
    /// `hq_idepth` `[N, 1, H, W]` (both downloaded, then uploaded as Δ and V).
    pub fn from_dataset(ctx: &Context, data: &crate::data::dataset::Batch) -> Result<Targets> {
        let &[n, c, h, w] = data.lq.dims() else {
            return Err(mismatch("loss targets", "shape of lq", "[N, 8, H, W]", data.lq.shape()));
        };
        if data.hq_idepth.dims() != [n, 1, h, w] {
            return Err(mismatch("loss targets", "shape of hq_idepth", format!("[{n}, 1, {h}, {w}] (lq's N, H, W)"), data.hq_idepth.shape()));
        }
        let (lq, hq) = (data.lq.download_f32()?, data.hq_idepth.download_f32()?);
        let hw = h * w;
        let d_lq: Vec<f32> = (0..n).flat_map(|v| lq[v * c * hw..v * c * hw + hw].iter().copied()).collect();
        Targets::new(ctx, &d_lq, &hq, [n, 1, h, w])
    }
}

/// The parts of the loss, each a one-element f32 variable on the step's tape.
pub struct LossParts {
    /// `data + 0.1·gradient + 0.1·consistency + 1e-6·regulariser`: what backward starts from.
    pub total: Var,
    pub data: Var,
    pub gradient: Var,
    pub consistency: Var,
    pub regulariser: Var,
}

/// Records the whole training loss of `batch` given the forward's `output` (see the
/// module's documentation for every term).
pub fn record(step: &mut Step<'_>, params: &Parameters, batch: &model::Batch, output: &model::Output, targets: &Targets) -> Result<LossParts> {
    let terms = record_terms(step, params, batch, output, targets, None)?;
    let parts = [terms.data.loss, terms.gradient.loss, terms.consistency.loss, terms.regulariser];
    weighted_total(step, parts, [1.0, GRADIENT_WEIGHT, CONSISTENCY_WEIGHT, REGULARISER_WEIGHT])
}

/// The four terms of the loss, each with its forward's `stats [c, count]` (the
/// regulariser, a plain sum, has none).
pub struct LossTerms {
    pub data: TapedLoss,
    pub gradient: TapedLoss,
    /// With one view per location, a constant zero whose stats are `[0, 0]`.
    pub consistency: TapedLoss,
    pub regulariser: Var,
}

/// Records the four terms of the loss; the berHu threshold `c` is computed from this
/// batch, or given (`threshold`: the maximum over every rank's part of a batch).
pub fn record_terms(step: &mut Step<'_>, params: &Parameters, batch: &model::Batch, output: &model::Output, targets: &Targets, threshold: Option<f32>) -> Result<LossTerms> {
    let op = "loss";
    let (b, v) = (batch.locations, batch.views);
    let &[n, _, h, w] = batch.features.dims() else {
        return Err(mismatch(op, "shape of the batch's features", "[B·V, 8, H, W]", batch.features.shape()));
    };
    if n != b * v {
        return Err(mismatch(op, "views of the batch's features", format!("B·V = {}", b * v), n));
    }
    let dims = [n, 1, h, w];
    for (what, t) in [("Δ* (output.delta)", output.delta.value()), ("d* (output.idepth)", output.idepth.value()), ("Δ (targets.delta)", &targets.delta)] {
        if t.dims() != dims || t.dtype() != DType::F32 {
            return Err(mismatch(op, what, format!("f32 {dims:?}"), format!("{} {}", t.dtype(), t.shape())));
        }
    }
    if targets.valid.dims() != dims || targets.valid.dtype() != DType::U32 {
        return Err(mismatch(op, "V (targets.valid)", format!("u32 {dims:?}"), format!("{} {}", targets.valid.dtype(), targets.valid.shape())));
    }
    step.rec.set_phase("loss");
    let data = losses::berhu_var_with(&mut step.tape, &mut step.rec, &output.delta, &targets.delta, &targets.valid, threshold)?;
    let gradient = losses::gradient_loss_var_with(&mut step.tape, &mut step.rec, &output.delta, &targets.delta, &targets.valid)?;
    let consistency = if v > 1 {
        consistency(step, batch, output)?
    } else {
        let stats = step.rec.tensor(&[2], DType::F32)?;
        fill::fill(&mut step.rec, &stats, 0.0)?;
        TapedLoss { loss: zero(step)?, stats }
    };
    let regulariser = regulariser(step, params)?;
    step.rec.set_phase("");
    Ok(LossTerms { data, gradient, consistency, regulariser })
}

/// `((w₀·data + w₁·gradient) + w₂·consistency) + w₃·regulariser`, each product and sum
/// one f32 operation (a weight of exactly 1 is no operation at all).
pub fn weighted_total(step: &mut Step<'_>, parts: [Var; 4], weights: [f32; 4]) -> Result<LossParts> {
    step.rec.set_phase("loss");
    let [data, gradient, consistency, regulariser] = parts;
    let weighted = |step: &mut Step<'_>, x: &Var, alpha: f32| if alpha == 1.0 { Ok(x.clone()) } else { scale::scale_var(&mut step.tape, &mut step.rec, x, alpha) };
    let d = weighted(step, &data, weights[0])?;
    let g = weighted(step, &gradient, weights[1])?;
    let c = weighted(step, &consistency, weights[2])?;
    let r = weighted(step, &regulariser, weights[3])?;
    let total = step.add(&d, &g)?;
    let total = step.add(&total, &c)?;
    let total = step.add(&total, &r)?;
    step.rec.set_phase("");
    Ok(LossParts { total, data, gradient, consistency, regulariser })
}

/// A constant zero `[1]` that requires no gradient.
fn zero(step: &mut Step<'_>) -> Result<Var> {
    let t = step.rec.tensor(&[1], DType::F32)?;
    fill::fill(&mut step.rec, &t, 0.0)?;
    Ok(step.data(t))
}

/// Σ w² over the regularised parameters (a constant zero if there are none).
fn regulariser(step: &mut Step<'_>, params: &Parameters) -> Result<Var> {
    let mut vars = Vec::new();
    for p in params.iter().filter(|p| p.regularised) {
        let var = step.param_vars().get(&p.name).ok_or_else(|| mismatch("loss", "parameter variables", format!("one named {}", p.name), "none (the step was made from other parameters)"))?;
        vars.push(var.clone());
    }
    if vars.is_empty() {
        return zero(step);
    }
    let refs: Vec<&Var> = vars.iter().collect();
    reduce::sum_of_squares_var(&mut step.tape, &mut step.rec, &refs)
}


/// The geometric-consistency loss of every ordered pair of every location (V ≥ 2).
fn consistency(step: &mut Step<'_>, batch: &model::Batch, output: &model::Output) -> Result<TapedLoss> {
    let (b, v) = (batch.locations, batch.views);
    if batch.pairs.len() != b {
        return Err(mismatch("loss", "the batch's pairs", format!("one set per location ({b}; made by Batch::new)"), batch.pairs.len()));
    }
    let own_geometry = output.geometry.is_empty();
    if !own_geometry && output.geometry.len() != b {
        return Err(mismatch("loss", "output.geometry", format!("none or one per location ({b})"), output.geometry.len()));
    }
    // The low-quality inverse depth (channel 0 of the features), for geometry built here.
    let d_lq = if own_geometry { Some(concat::channel(&mut step.rec, &batch.features, 0)?) } else { None };
    let idepth = if b == 1 { vec![output.idepth.clone()] } else { step.split_batch(&output.idepth, &vec![v; b])? };
    let (mut maps, mut sets) = (Vec::new(), Vec::new());
    for (loc, d) in idepth.iter().enumerate() {
        let built;
        let geometry = match &d_lq {
            None => &output.geometry[loc],
            Some(d_lq) => {
                let (lq, ids) = (location_views(&mut step.rec, d_lq, loc, v)?, location_views(&mut step.rec, &batch.ids, loc, v)?);
                built = LocationGeometry::new(&mut step.rec, &batch.pairs[loc], &LocationViews { idepth: &lq, ids: &ids }, 1)?;
                &built
            }
        };
        let masks = &geometry.scales.first().ok_or_else(|| mismatch("loss", "scales of the location's geometry", "at least scale 0", 0usize))?.masks;
        if geometry.candidates.len() != v - 1 || masks.len() != v - 1 {
            return Err(mismatch("loss", "candidates of the location's geometry", v - 1, format!("{} pairs groups, {} masks", geometry.candidates.len(), masks.len())));
        }
        for (pairs, mask) in geometry.candidates.iter().zip(masks) {
            let (warped, reproj, out) = crate::geometry::warp::warp_var(&mut step.tape, &mut step.rec, pairs, d, d, 0)?;
            let minus = scale::scale_var(&mut step.tape, &mut step.rec, &reproj, -1.0)?;
            let diff = step.add(&warped, &minus)?;
            maps.push(abs(step, &diff)?);
            // Co-visible by the low-quality ids and valid with the predicted depth: 1.0 / 0.0.
            sets.push(binary::mul(&mut step.rec, mask, &out.valid)?);
        }
    }
    let map = if maps.len() == 1 { maps.swap_remove(0) } else { step.concat_batch(&maps.iter().collect::<Vec<_>>())? };
    let set = if sets.len() == 1 {
        sets.swap_remove(0)
    } else {
        let flat: Vec<Tensor> = sets.iter().map(|s| s.reshape(&[1, s.dims()[0], s.dims()[2], s.dims()[3]])).collect::<Result<_>>()?;
        concat::concat(&mut step.rec, &flat.iter().collect::<Vec<_>>())?.reshape(map.value().dims())?
    };
    // 1.0 / 0.0 read as a non-zero / zero u32 mask (products of non-negative 1.0 and 0.0: never −0.0).
    losses::masked_mean_var_with(&mut step.tape, &mut step.rec, &map, &set.bitcast(DType::U32))
}

/// |x| = relu(x) + relu(−x) (subgradient 0 at 0).
fn abs(step: &mut Step<'_>, x: &Var) -> Result<Var> {
    let pos = relu::relu_var(&mut step.tape, &mut step.rec, x)?;
    let neg = scale::scale_var(&mut step.tape, &mut step.rec, x, -1.0)?;
    let neg = relu::relu_var(&mut step.tape, &mut step.rec, &neg)?;
    step.add(&pos, &neg)
}
