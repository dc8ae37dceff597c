//! The training losses of MODEL.md ("Losses"), each a mean over its own pixel set, as a
//! scalar on the device (no host round trip), with its backward:
//!
//! - [`berhu`]: berHu(e) of e = Δ* − Δ (`pred − target`) over the valid mask V:
//!   |e| if |e| ≤ c, else (e² + c²)/(2c), with c = 0.2·max|e| over V in the whole batch,
//!   treated as a constant (no gradient through c). c = 0 (every error in V is 0) gives
//!   |e| everywhere, i.e. a loss of 0.
//! - [`gradient_loss`]: ½(|Sx(Δ*) − Sx(Δ)| + |Sy(Δ*) − Sy(Δ)|) with the un-normalised 3×3
//!   Sobel operator (Sx = [[-1,0,1],[-2,0,2],[-1,0,1]] as a correlation, Sy its
//!   transpose; computed as Sx(e), Sy(e) since they are linear), over the pixels whose
//!   whole 3×3 neighbourhood is inside the image and in V (the eroded mask).
//! - [`masked_mean`]: the mean of a map over a mask ([`masked_mean_var`] on the tape).
//!
//! Masks are u32 tensors of the loss's shape, non-zero = in the set (V = d_hq > 0).
//! Every mean divides by its set's size; an empty set gives a loss of 0 and a zero
//! gradient. Subgradients at the kinks of |·|: sign(0) = 0 (GLSL `sign`), so a pixel
//! with e = 0 (berHu) or Sx = 0 / Sy = 0 (gradient loss) contributes no gradient there.
//!
//! Reductions are deterministic: workgroups of 1024 elements reduce in a fixed tree
//! (`loss_partial`), and one workgroup adds the group results in a fixed order
//! (`loss_finish`); the max is exact anyway.

use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Result};
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub(crate) mod checks;

/// c = BERHU_THRESHOLD · max|e| over V.
pub const BERHU_THRESHOLD: f32 = 0.2;
/// Elements one workgroup of `loss_partial` reduces (WG_SIZE · ITEMS).
const PARTIAL_CHUNK: usize = 1024;

/// What a loss's forward leaves on the device: the scalar `loss [1]`, and `stats [2]`
/// for its backward: `[c, count]` (c, the berHu threshold, is only set by [`berhu`];
/// count is the size of the pixel set, as f32).
#[derive(Debug)]
pub struct LossOutput {
    pub loss: Tensor,
    pub stats: Tensor,
}

/// A prediction Δ*, its target Δ and the mask of the pixels that count (V), for
/// [`berhu`] and [`gradient_loss`]: `pred`, `target` f32 and `mask` u32, one shape.
#[derive(Clone, Copy, Debug)]
pub struct Masked<'a> {
    pub pred: &'a Tensor,
    pub target: &'a Tensor,
    pub mask: &'a Tensor,
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct PlanePush for
        LOSS_PARTIAL_BERHU, LOSS_PARTIAL_BERHU_MAX, LOSS_PARTIAL_MEAN, LOSS_PARTIAL_SOBEL,
        SOBEL_LOSS_BACKWARD_SIGNS, SOBEL_LOSS_BACKWARD_GATHER
    {
        n: u32,
        h: u32,
        w: u32,
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct FinishPush for LOSS_FINISH_MAX, LOSS_FINISH_MEAN {
        groups: u32,
        factor: f32,
    }
}

/// Checks that `pred` and `target` are f32 of one shape and `mask` u32 of that shape.
fn expect_inputs(op: &str, pred: &Tensor, target: Option<&Tensor>, mask: &Tensor) -> Result<()> {
    pred.expect_dtype(&format!("{op} (pred)"), DType::F32)?;
    if let Some(target) = target {
        pred.expect_same(&format!("{op} (target)"), target)?;
    }
    mask.expect_dtype(&format!("{op} (mask)"), DType::U32)?;
    if mask.dims() != pred.dims() {
        return Err(mismatch(op, "shape of mask", pred.shape(), mask.shape()));
    }
    Ok(())
}

/// The plane size (H, W) of a `[N, C, H, W]` tensor, for the Sobel kernels.
fn planes(op: &str, t: &Tensor) -> Result<(u32, u32)> {
    match *t.dims() {
        [_, _, h, w] => Ok((h as u32, w as u32)),
        _ => Err(mismatch(op, "shape of pred", "[N, C, H, W]", t.shape())),
    }
}

/// Checks the backward's `stats [2]` and `dloss [1]`.
fn expect_scalars(op: &str, stats: &Tensor, dloss: &Tensor) -> Result<()> {
    stats.expect_dtype(&format!("{op} (stats)"), DType::F32)?;
    dloss.expect_dtype(&format!("{op} (dloss)"), DType::F32)?;
    if stats.numel() != 2 {
        return Err(mismatch(op, "elements of stats (from the forward)", 2usize, stats.numel()));
    }
    if dloss.numel() != 1 {
        return Err(mismatch(op, "elements of dloss (the gradient of a scalar)", 1usize, dloss.numel()));
    }
    Ok(())
}

/// The checks of a backward of `pred` against `target` over `mask`: inputs, the
/// forward's stats, `dloss`, and `dpred` shaped like `pred`.
fn expect_backward(op: &str, inputs: Masked<'_>, forward: &LossOutput, dloss: &Tensor, dpred: &Tensor) -> Result<()> {
    let Masked { pred, target, mask } = inputs;
    expect_inputs(op, pred, Some(target), mask)?;
    expect_scalars(op, &forward.stats, dloss)?;
    pred.expect_same(&format!("{op} (dpred)"), dpred)
}

/// Records the first pass (`kernel` of loss_partial) over `n` elements; returns the
/// partial results and their number.
fn partial_pass(rec: &mut Recorder<'_>, kernel: KernelId, inputs: &[&Tensor], push: PlanePush) -> Result<(Tensor, u32)> {
    let groups = (push.n as usize).div_ceil(PARTIAL_CHUNK);
    let partial = rec.tensor(&[groups, 2], DType::F32)?;
    let grid = super::grid(rec, groups as u64)?;
    let mut bindings = inputs.to_vec();
    bindings.push(&partial);
    rec.dispatch(kernel, &bindings, bytemuck::bytes_of(&push), grid)?;
    Ok((partial, groups as u32))
}

/// Records the mean of the partial sums into `out.loss`, and the count into `out.stats[1]`.
fn finish_mean(rec: &mut Recorder<'_>, partial: &Tensor, groups: u32, out: &LossOutput) -> Result<()> {
    let push = FinishPush { groups, factor: 1.0 };
    rec.dispatch(ids::LOSS_FINISH_MEAN, &[partial, &out.loss, &out.stats], bytemuck::bytes_of(&push), [1, 1, 1])
}

fn new_output(rec: &Recorder<'_>) -> Result<LossOutput> {
    Ok(LossOutput { loss: rec.tensor(&[1], DType::F32)?, stats: rec.tensor(&[2], DType::F32)? })
}

fn element_push(t: &Tensor) -> PlanePush {
    PlanePush { n: super::count(t), h: 1, w: 1 }
}

/// Records the berHu loss of `pred − target` over `mask`.
pub fn berhu(rec: &mut Recorder<'_>, inputs: Masked<'_>) -> Result<LossOutput> {
    let Masked { pred, target, mask } = inputs;
    expect_inputs("berhu", pred, Some(target), mask)?;
    let out = new_output(rec)?;
    let push = element_push(pred);
    let (partial, groups) = partial_pass(rec, ids::LOSS_PARTIAL_BERHU_MAX, &[pred, target, mask], push)?;
    let finish = FinishPush { groups, factor: BERHU_THRESHOLD };
    rec.dispatch(ids::LOSS_FINISH_MAX, &[&partial, &out.stats], bytemuck::bytes_of(&finish), [1, 1, 1])?;
    let (partial, groups) = partial_pass(rec, ids::LOSS_PARTIAL_BERHU, &[pred, target, mask, &out.stats], push)?;
    finish_mean(rec, &partial, groups, &out)?;
    Ok(out)
}

/// Records `dpred` of the berHu loss from the forward's `stats` and the upstream `dloss [1]`.
pub fn berhu_backward_into(rec: &mut Recorder<'_>, inputs: Masked<'_>, forward: &LossOutput, dloss: &Tensor, dpred: &Tensor) -> Result<()> {
    expect_backward("berhu_backward", inputs, forward, dloss, dpred)?;
    let Masked { pred, target, mask } = inputs;
    let n = super::count(pred);
    super::elementwise(rec, ids::LOSS_BACKWARD_BERHU, &[pred, target, mask, &forward.stats, dloss, dpred], bytemuck::bytes_of(&super::Count { n }), n)
}

pub fn berhu_backward(rec: &mut Recorder<'_>, inputs: Masked<'_>, forward: &LossOutput, dloss: &Tensor) -> Result<Tensor> {
    let dpred = rec.tensor(inputs.pred.dims(), DType::F32)?;
    berhu_backward_into(rec, inputs, forward, dloss, &dpred)?;
    Ok(dpred)
}

/// Which loss a [`LossBackward`] differentiates.
#[derive(Clone, Copy)]
enum LossKind {
    Berhu,
    Gradient,
}

/// Backward of a prediction-target loss on the tape: the upstream gradient is the
/// device scalar d loss, so nothing comes back to the host.
struct LossBackward {
    kind: LossKind,
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    forward: LossOutput,
}

impl Backward for LossBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dloss: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let inputs = Masked { pred: &self.pred, target: &self.target, mask: &self.mask };
        let dpred = match self.kind {
            LossKind::Berhu => berhu_backward(rec, inputs, &self.forward, dloss)?,
            LossKind::Gradient => gradient_loss_backward(rec, inputs, &self.forward, dloss)?,
        };
        Ok(vec![Some(dpred)])
    }
}

/// Records the berHu loss of `pred − target` over `mask` with the threshold `c` given
/// instead of computed from this batch: the loss of one rank's part of a batch whose
/// c is the maximum over every rank's (src/train/trainer/distributed.rs). Given the c
/// that [`berhu`] computes, the same loss, bit for bit.
pub fn berhu_with_threshold(rec: &mut Recorder<'_>, inputs: Masked<'_>, c: f32) -> Result<LossOutput> {
    let Masked { pred, target, mask } = inputs;
    expect_inputs("berhu", pred, Some(target), mask)?;
    let out = new_output(rec)?;
    // stats = [c, c]; the mean's finish then writes the count into stats[1].
    super::fill::fill(rec, &out.stats, c)?;
    let (partial, groups) = partial_pass(rec, ids::LOSS_PARTIAL_BERHU, &[pred, target, mask, &out.stats], element_push(pred))?;
    finish_mean(rec, &partial, groups, &out)?;
    Ok(out)
}

/// A loss on the tape and its forward's `stats [c, count]` (for a caller that needs the
/// pixel count or the berHu threshold, as data-parallel training does).
pub struct TapedLoss {
    pub loss: Var,
    pub stats: Tensor,
}

fn loss_var(tape: &mut Tape, rec: &mut Recorder<'_>, kind: LossKind, pred: &Var, target: &Tensor, mask: &Tensor, threshold: Option<f32>) -> Result<TapedLoss> {
    let inputs = Masked { pred: pred.value(), target, mask };
    let forward = match (kind, threshold) {
        (LossKind::Berhu, None) => berhu(rec, inputs)?,
        (LossKind::Berhu, Some(c)) => berhu_with_threshold(rec, inputs, c)?,
        (LossKind::Gradient, _) => gradient_loss(rec, inputs)?,
    };
    let (loss, stats) = (forward.loss.clone(), forward.stats.clone());
    let loss = tape.record(&[pred], loss, || LossBackward { kind, pred: pred.value().clone(), target: target.clone(), mask: mask.clone(), forward });
    Ok(TapedLoss { loss, stats })
}

/// The berHu loss of `pred − target` over `mask` on the tape (target and mask are data).
pub fn berhu_var(tape: &mut Tape, rec: &mut Recorder<'_>, pred: &Var, target: &Tensor, mask: &Tensor) -> Result<Var> {
    Ok(berhu_var_with(tape, rec, pred, target, mask, None)?.loss)
}

/// [`berhu_var`] with its stats, and with the threshold c given where `threshold` is
/// `Some` ([`berhu_with_threshold`]).
pub fn berhu_var_with(tape: &mut Tape, rec: &mut Recorder<'_>, pred: &Var, target: &Tensor, mask: &Tensor, threshold: Option<f32>) -> Result<TapedLoss> {
    loss_var(tape, rec, LossKind::Berhu, pred, target, mask, threshold)
}

/// The Sobel gradient loss on the tape.
pub fn gradient_loss_var(tape: &mut Tape, rec: &mut Recorder<'_>, pred: &Var, target: &Tensor, mask: &Tensor) -> Result<Var> {
    Ok(gradient_loss_var_with(tape, rec, pred, target, mask)?.loss)
}

/// [`gradient_loss_var`] with its stats.
pub fn gradient_loss_var_with(tape: &mut Tape, rec: &mut Recorder<'_>, pred: &Var, target: &Tensor, mask: &Tensor) -> Result<TapedLoss> {
    loss_var(tape, rec, LossKind::Gradient, pred, target, mask, None)
}

/// Records the Sobel gradient loss of `pred` against `target` (`[N, C, H, W]`, each
/// H×W plane on its own) over the eroded `mask`.
pub fn gradient_loss(rec: &mut Recorder<'_>, inputs: Masked<'_>) -> Result<LossOutput> {
    let Masked { pred, target, mask } = inputs;
    let op = "gradient_loss";
    expect_inputs(op, pred, Some(target), mask)?;
    let (h, w) = planes(op, pred)?;
    let out = new_output(rec)?;
    let (partial, groups) = partial_pass(rec, ids::LOSS_PARTIAL_SOBEL, &[pred, target, mask], PlanePush { n: super::count(pred), h, w })?;
    finish_mean(rec, &partial, groups, &out)?;
    Ok(out)
}

/// Records `dpred` of the gradient loss from the forward's `stats` and `dloss [1]`.
pub fn gradient_loss_backward_into(rec: &mut Recorder<'_>, inputs: Masked<'_>, forward: &LossOutput, dloss: &Tensor, dpred: &Tensor) -> Result<()> {
    let op = "gradient_loss_backward";
    expect_backward(op, inputs, forward, dloss, dpred)?;
    let Masked { pred, target, mask } = inputs;
    let (h, w) = planes(op, pred)?;
    let push = PlanePush { n: super::count(pred), h, w };
    let signs = rec.tensor(&[pred.numel(), 2], DType::F32)?;
    super::elementwise(rec, ids::SOBEL_LOSS_BACKWARD_SIGNS, &[pred, target, mask, &signs], bytemuck::bytes_of(&push), push.n)?;
    super::elementwise(rec, ids::SOBEL_LOSS_BACKWARD_GATHER, &[&signs, &forward.stats, dloss, dpred], bytemuck::bytes_of(&push), push.n)
}

pub fn gradient_loss_backward(rec: &mut Recorder<'_>, inputs: Masked<'_>, forward: &LossOutput, dloss: &Tensor) -> Result<Tensor> {
    let dpred = rec.tensor(inputs.pred.dims(), DType::F32)?;
    gradient_loss_backward_into(rec, inputs, forward, dloss, &dpred)?;
    Ok(dpred)
}

/// Records the mean of `map` over `mask`.
pub fn masked_mean(rec: &mut Recorder<'_>, map: &Tensor, mask: &Tensor) -> Result<LossOutput> {
    expect_inputs("masked_mean", map, None, mask)?;
    let out = new_output(rec)?;
    let (partial, groups) = partial_pass(rec, ids::LOSS_PARTIAL_MEAN, &[map, mask], element_push(map))?;
    finish_mean(rec, &partial, groups, &out)?;
    Ok(out)
}

/// Records `dmap = dloss/count` over the mask (0 elsewhere).
pub fn masked_mean_backward_into(rec: &mut Recorder<'_>, mask: &Tensor, forward: &LossOutput, dloss: &Tensor, dmap: &Tensor) -> Result<()> {
    let op = "masked_mean_backward";
    mask.expect_dtype(&format!("{op} (mask)"), DType::U32)?;
    expect_scalars(op, &forward.stats, dloss)?;
    dmap.expect_dtype(&format!("{op} (dmap)"), DType::F32)?;
    if dmap.dims() != mask.dims() {
        return Err(mismatch(op, "shape of dmap", mask.shape(), dmap.shape()));
    }
    let n = super::count(mask);
    super::elementwise(rec, ids::LOSS_BACKWARD_MEAN, &[mask, &forward.stats, dloss, dmap], bytemuck::bytes_of(&super::Count { n }), n)
}

pub fn masked_mean_backward(rec: &mut Recorder<'_>, mask: &Tensor, forward: &LossOutput, dloss: &Tensor) -> Result<Tensor> {
    let dmap = rec.tensor(mask.dims(), DType::F32)?;
    masked_mean_backward_into(rec, mask, forward, dloss, &dmap)?;
    Ok(dmap)
}

/// Backward of a masked mean on the tape: `dmap = dloss/count` over the mask.
struct MeanBackward {
    mask: Tensor,
    forward: LossOutput,
}

impl Backward for MeanBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dloss: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(masked_mean_backward(rec, &self.mask, &self.forward, dloss)?)])
    }
}

/// The mean of `map` over `mask` on the tape (the mask is data): the geometric
/// consistency loss's mean over its own pixel set.
pub fn masked_mean_var(tape: &mut Tape, rec: &mut Recorder<'_>, map: &Var, mask: &Tensor) -> Result<Var> {
    Ok(masked_mean_var_with(tape, rec, map, mask)?.loss)
}

/// [`masked_mean_var`] with its stats.
pub fn masked_mean_var_with(tape: &mut Tape, rec: &mut Recorder<'_>, map: &Var, mask: &Tensor) -> Result<TapedLoss> {
    let forward = masked_mean(rec, map.value(), mask)?;
    let (loss, stats) = (forward.loss.clone(), forward.stats.clone());
    Ok(TapedLoss { loss: tape.record(&[map], loss, || MeanBackward { mask: mask.clone(), forward }), stats })
}

// ---- f64 references. Each forward returns (loss, Σ|terms| / count), the check's scale.

fn mean_of(terms: impl Iterator<Item = f64>) -> (f64, f64, usize) {
    let (sum, magnitude, count) = terms.fold((0.0, 0.0, 0usize), |(s, m, c), t| (s + t, m + t.abs(), c + 1));
    if count == 0 { (0.0, 0.0, 0) } else { (sum / count as f64, magnitude / count as f64, count) }
}

/// c = 0.2·max|pred − target| over the mask (0 if the mask is empty).
pub fn berhu_threshold_reference(pred: &[f64], target: &[f64], mask: &[u32]) -> f64 {
    let top = (0..pred.len()).filter(|&i| mask[i] != 0).map(|i| (pred[i] - target[i]).abs()).fold(0.0, f64::max);
    f64::from(BERHU_THRESHOLD) * top
}

fn berhu_term(e: f64, c: f64) -> f64 {
    let a = e.abs();
    if a <= c || c <= 0.0 { a } else { (a * a + c * c) / (2.0 * c) }
}

/// The berHu loss with the threshold `c` given (the gradient treats it as a constant).
pub fn berhu_reference(pred: &[f64], target: &[f64], mask: &[u32], c: f64) -> (f64, f64) {
    let (loss, scale, _) = mean_of((0..pred.len()).filter(|&i| mask[i] != 0).map(|i| berhu_term(pred[i] - target[i], c)));
    (loss, scale)
}

pub fn berhu_reference_backward(pred: &[f64], target: &[f64], mask: &[u32], c: f64, dloss: f64) -> Vec<f64> {
    let count = mask.iter().filter(|&&m| m != 0).count();
    (0..pred.len())
        .map(|i| {
            if mask[i] == 0 {
                return 0.0;
            }
            let e = pred[i] - target[i];
            let slope = if e.abs() <= c || c <= 0.0 { sign(e) } else { e / c };
            dloss * slope / count as f64
        })
        .collect()
}

/// sign with sign(0) = 0, the subgradient the kernels use.
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Plane geometry of the gradient loss: `planes` planes of h×w.
#[derive(Clone, Copy, Debug)]
pub struct Planes {
    pub h: usize,
    pub w: usize,
}

/// (Sx(e), Sy(e)) at element i, or None outside the eroded mask.
fn sobel_reference_at(pred: &[f64], target: &[f64], mask: &[u32], planes: Planes, i: usize) -> Option<(f64, f64)> {
    let Planes { h, w } = planes;
    let (r, c) = (i / w % h, i % w);
    if r == 0 || c == 0 || r + 1 >= h || c + 1 >= w {
        return None;
    }
    let at = |dr: isize, dc: isize| (i as isize + dr * w as isize + dc) as usize;
    let taps = [-1isize, 0, 1];
    if taps.iter().any(|&dr| taps.iter().any(|&dc| mask[at(dr, dc)] == 0)) {
        return None;
    }
    let (mut sx, mut sy) = (0.0, 0.0);
    for dr in taps {
        for dc in taps {
            let e = pred[at(dr, dc)] - target[at(dr, dc)];
            sx += (dc * if dr == 0 { 2 } else { 1 }) as f64 * e;
            sy += (dr * if dc == 0 { 2 } else { 1 }) as f64 * e;
        }
    }
    Some((sx, sy))
}

pub fn gradient_loss_reference(pred: &[f64], target: &[f64], mask: &[u32], planes: Planes) -> (f64, f64) {
    let terms = (0..pred.len()).filter_map(|i| sobel_reference_at(pred, target, mask, planes, i)).map(|(sx, sy)| 0.5 * (sx.abs() + sy.abs()));
    let (loss, scale, _) = mean_of(terms);
    (loss, scale)
}

pub fn gradient_loss_reference_backward(pred: &[f64], target: &[f64], mask: &[u32], planes: Planes, dloss: f64) -> Vec<f64> {
    let Planes { w, .. } = planes;
    let signs: Vec<Option<(f64, f64)>> = (0..pred.len()).map(|i| sobel_reference_at(pred, target, mask, planes, i)).collect();
    let count = signs.iter().flatten().count();
    // Sums of ±k/2 are exact; scaled once at the end, like the kernel.
    let mut grad = vec![0.0; pred.len()];
    if count == 0 {
        return grad;
    }
    for (p, s) in signs.iter().enumerate() {
        let Some((sx, sy)) = *s else { continue };
        // p is interior, so all its taps lie in its plane.
        for dr in -1isize..=1 {
            for dc in -1isize..=1 {
                let q = (p as isize + dr * w as isize + dc) as usize;
                let kx = (dc * if dr == 0 { 2 } else { 1 }) as f64;
                let ky = (dr * if dc == 0 { 2 } else { 1 }) as f64;
                grad[q] += 0.5 * (sign(sx) * kx + sign(sy) * ky);
            }
        }
    }
    grad.iter().map(|g| g * dloss / count as f64).collect()
}

pub fn masked_mean_reference(map: &[f64], mask: &[u32]) -> (f64, f64) {
    let (loss, scale, _) = mean_of((0..map.len()).filter(|&i| mask[i] != 0).map(|i| map[i]));
    (loss, scale)
}

pub fn masked_mean_reference_backward(mask: &[u32], dloss: f64) -> Vec<f64> {
    let count = mask.iter().filter(|&&m| m != 0).count();
    mask.iter().map(|&m| if m != 0 { dloss / count as f64 } else { 0.0 }).collect()
}
