//! The pairwise geometry of one location, built on the device once per forward and
//! shared by every scale's aggregation (and by the geometric-consistency loss): the
//! ordered pairs, the targets' low-quality inverse depth and ids at the five scales,
//! the occlusion masks, and the inputs of the feature transform's MLP.
//!
//! Pairs are grouped by *candidate*: for k = 1..V−1, candidate k of target view t is
//! source view (t + k) mod V. Each group holds one pair per target, so its warped maps
//! `[V, C, H, W]` line up with the targets, and the candidates of all targets stack
//! view-major into `[V·V, C, H, W]` (candidate 0 = the target itself), the layout of
//! the softmax and the weighted sum over views ([`crate::ops::softmax_views`]). It
//! also bounds memory: one candidate's maps at a time, whatever V is.

use super::arch::POSE_ENTRIES;
use crate::error::Result;
use crate::geometry::occlusion;
use crate::geometry::pyramid;
use crate::geometry::warp::{relative, PairGeometry, Pairs};
use crate::ops::{copy, fill, softmax_views};
use crate::tensor::{DType, Tensor};
use crate::vk::{Context, Recorder};
use std::sync::Arc;

/// Pose of a view: world_from_camera, row-major.
pub type Pose = [[f64; 4]; 4];

/// The views of one location, as the network gets them.
pub struct LocationViews<'a> {
    /// Raw low-quality inverse depth `[V, 1, H, W]` (channel 0 of the features).
    pub idepth: &'a Tensor,
    /// Triangle ids `[V, 1, H, W]` (u32, full resolution).
    pub ids: &'a Tensor,
}

/// One scale of a location's geometry.
pub struct ScaleGeometry {
    /// The targets' low-quality inverse depth at this scale `[V, 1, H_s, W_s]`.
    pub idepth: Tensor,
    /// Per candidate k = 1..V−1 (index k−1): m_{t,(t+k) mod V} `[V, 1, H_s, W_s]`, 1.0 = seen.
    pub masks: Vec<Tensor>,
    /// `[V·V, 1, H_s, W_s]` u32, non-zero = keep: candidate 0 (the target) always, then the masks.
    pub keep: Tensor,
}

pub struct LocationGeometry {
    pub views: usize,
    /// Per candidate k = 1..V−1 (index k−1): the pairs (t, (t + k) mod V) for t = 0..V.
    pub candidates: Vec<Arc<Pairs>>,
    /// Scales 0..=4.
    pub scales: Vec<ScaleGeometry>,
}

/// The source view of candidate `k` of target `t`.
pub fn candidate_source(t: usize, k: usize, views: usize) -> usize {
    (t + k) % views
}

/// The 12 free entries of a rigid transform.
pub fn free_entries(m: &Pose) -> [f32; POSE_ENTRIES] {
    let mut out = [0.0; POSE_ENTRIES];
    for r in 0..3 {
        for c in 0..3 {
            out[3 * r + c] = m[r][c] as f32;
        }
        out[9 + r] = m[r][3] as f32;
    }
    out
}

/// What a location's geometry needs from the host, uploaded with its batch (a
/// recording cannot upload): the pairs of each candidate group with their intrinsics
/// and T_{n,t}, and the MLP's pose inputs.
pub struct LocationPairs {
    /// Per candidate k = 1..V−1 (index k−1): the pairs (t, (t + k) mod V) for t = 0..V.
    pub candidates: Vec<Arc<Pairs>>,
    /// Per candidate: the 12 free entries of T_{t,n} = P_t⁻¹·P_n for each target,
    /// `[V, 12]` (rotation row-major, then translation): the MLP's input.
    pub pose_entries: Vec<Tensor>,
}

impl LocationPairs {
    /// The pairs of a location of V ≥ 2 views.
    pub fn new(ctx: &Context, intrinsics: &[[f64; 4]], poses: &[Pose]) -> Result<LocationPairs> {
        let v = poses.len();
        let candidates = (1..v)
            .map(|k| {
                let table: Vec<(usize, usize)> = (0..v).map(|t| (t, candidate_source(t, k, v))).collect();
                let geometry = table.iter().map(|&(t, n)| PairGeometry { target: intrinsics[t], source: intrinsics[n], t_nt: relative(&poses[n], &poses[t]) }).collect();
                Pairs::new(ctx, table, geometry).map(Arc::new)
            })
            .collect::<Result<Vec<_>>>()?;
        let pose_entries = (1..v)
            .map(|k| {
                let entries: Vec<f32> = (0..v).flat_map(|t| free_entries(&relative(&poses[t], &poses[candidate_source(t, k, v)]))).collect();
                ctx.tensor_from_f32(&[v, POSE_ENTRIES], &entries)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(LocationPairs { candidates, pose_entries })
    }
}

impl LocationGeometry {
    /// Records the geometry of a location of `V ≥ 2` views at `scales` scales.
    pub fn new(rec: &mut Recorder<'_>, pairs: &LocationPairs, views: &LocationViews<'_>, scales: u32) -> Result<LocationGeometry> {
        let v = pairs.candidates.len() + 1;
        let candidates = pairs.candidates.clone();
        let mut levels = Vec::new();
        for s in 0..scales {
            let (idepth, ids) = if s == 0 { (views.idepth.clone(), views.ids.clone()) } else { (pyramid::subsample(rec, views.idepth, s)?, pyramid::subsample(rec, views.ids, s)?) };
            let masks = candidates.iter().map(|pairs| occlusion::mask(rec, pairs, &idepth, &ids, views.ids, s)).collect::<Result<Vec<_>>>()?;
            let block = idepth.numel();
            let keep = rec.tensor(&[v * v, 1, idepth.dims()[2], idepth.dims()[3]], DType::F32)?;
            fill::fill_range_bits(rec, &keep, 0, block, 1.0f32.to_bits())?;
            for (k, mask) in masks.iter().enumerate() {
                copy::copy_range(rec, mask, 0, &keep, (k + 1) * block, block)?;
            }
            // The occlusion masks are 1.0 or 0.0: as u32, non-zero or zero.
            levels.push(ScaleGeometry { idepth, masks, keep: keep.bitcast(DType::U32) });
        }
        Ok(LocationGeometry { views: v, candidates, scales: levels })
    }

    /// The weights of the average over the kept candidates, `[V·V, 1, H_s, W_s]`:
    /// 1 / (1 + Σ_n m_{t,n}) where kept, 0 elsewhere (the masked softmax of zero scores).
    pub fn average_weights(&self, rec: &mut Recorder<'_>, scale: usize) -> Result<Tensor> {
        let keep = &self.scales[scale].keep;
        let zeros = rec.tensor(keep.dims(), DType::F32)?;
        fill::fill(rec, &zeros, 0.0)?;
        softmax_views::forward(rec, &zeros, keep, self.views)
    }
}
