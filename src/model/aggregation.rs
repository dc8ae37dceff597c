//! Aggregation of one location's views at one scale (MODEL.md): every view's map F_t
//! combined with the other views' maps warped into it, masked by the occlusion test.
//!
//! - average: `out_t = (F_t + Σ_n m_{t,n}·G_{t,n}) / (1 + Σ_n m_{t,n})`, as the weighted
//!   sum over the candidates with the masked softmax of zero scores as weights;
//! - attention: the scorer `a` on `[F_t; G_{t,n}]` per candidate, the masked softmax
//!   over {t} ∪ N, and the weighted sum. The scorer's first conv is linear in its input,
//!   so `conv1([F_t; G]) = conv1_t(F_t) + conv1_g(G)` with its weight split by input
//!   channels: the target's half runs once per target, the candidate's half once over all
//!   candidates stacked (5/8 of the multiply-adds at V = 4), and the later layers run on
//!   the stack too (one dispatch each instead of one a candidate).
//!
//! Candidate 0 of each target is the target itself (G_{t,t} = F_t); candidates
//! 1..V−1 are the groups of [`LocationGeometry::candidates`].

use super::arch::{self, Stage};
use super::config::{Aggregation, ModelConfig};
use super::geometry::LocationGeometry;
use super::transform;
use crate::autograd::Var;
use crate::error::Result;
use crate::geometry::warp;
use crate::nn::Step;
use crate::ops::conv2d::Conv2dParams;

/// `out` `[V, C, H_s, W_s]` for the stage output `f` of one location's V views.
/// `filters` holds the feature transform's W per candidate group (if it has one).
pub fn aggregate(step: &mut Step<'_>, config: &ModelConfig, stage: &Stage, geometry: &LocationGeometry, filters: &[Var], f: &Var) -> Result<Var> {
    let v = geometry.views;
    if config.aggregation == Aggregation::None || v == 1 {
        return Ok(f.clone());
    }
    let scale = &geometry.scales[stage.scale as usize];
    let idepth = step.data(scale.idepth.clone());
    let mut candidates = vec![f.clone()];
    for (k, pairs) in geometry.candidates.iter().enumerate() {
        let (warped, _, out) = warp::warp_var(&mut step.tape, &mut step.rec, pairs, f, &idepth, stage.scale)?;
        candidates.push(if config.has_transform() { transform::apply(step, config.transform, stage.name, &warped, &out.xn, &filters[k])? } else { warped });
    }
    let refs: Vec<&Var> = candidates.iter().collect();
    let stacked = step.concat_batch(&refs)?;
    let weights = match config.aggregation {
        Aggregation::Average => {
            let w = geometry.average_weights(&mut step.rec, stage.scale as usize)?;
            step.data(w)
        }
        _ => {
            let scores = scores(step, stage.name, f, &stacked)?;
            step.softmax_views(&scores, &scale.keep, v)?
        }
    };
    step.weighted_sum_views(&weights, &stacked, v)
}

/// The attention scorer `conv3x3(2C→32) → ELU → conv1x1(32→32) → ELU → conv1x1(32→1)` of
/// `[F_t; G]` for every candidate G of `stacked` (candidate-major, the targets `f`
/// within each): `[V·V, 1, H, W]` in the same order.
fn scores(step: &mut Step<'_>, stage: &str, f: &Var, stacked: &Var) -> Result<Var> {
    let p = arch::scorer(stage);
    let &[views, c, h, w] = f.value().dims() else { unreachable!("stage maps are NCHW") };
    let (conv1, bias) = step.weight_and_bias(&p.conv1)?;
    let halves = step.split(&conv1, &[c, c])?;
    let target = step.conv_with(f, &halves[0], Some(&bias), Conv2dParams::same(3, 1))?;
    // The scorer's hidden maps of all candidates at once outgrow one binding at many
    // views (8 views at 96×288: 226 MB): run it on as many candidates as fit.
    let candidates = stacked.value().dims()[0] / views;
    let hidden_bytes = (views * arch::AGGREGATION_WIDTH * h * w * 4) as u64;
    let fit = (step.ctx.info().max_storage_buffer_range / hidden_bytes).max(1) as usize;
    let chunks: Vec<usize> = (0..candidates).step_by(fit).map(|k| fit.min(candidates - k) * views).collect();
    let parts = if chunks.len() == 1 { vec![stacked.clone()] } else { step.split_batch(stacked, &chunks)? };
    let mut scores = Vec::with_capacity(parts.len());
    for part in &parts {
        let candidate = step.conv_with(part, &halves[1], None, Conv2dParams::same(3, 1))?;
        let h = step.elu_add_repeated(&candidate, &target)?;
        let h = step.conv(&h, &p.conv2, Conv2dParams::same(1, 1), true)?;
        let h = step.elu(&h)?;
        scores.push(step.conv(&h, &p.conv3, Conv2dParams::same(1, 1), true)?);
    }
    if scores.len() == 1 {
        return Ok(scores.pop().expect("one part"));
    }
    let refs: Vec<&Var> = scores.iter().collect();
    step.concat_batch(&refs)
}
