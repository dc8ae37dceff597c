//! The feature transform (MODEL.md): an MLP g maps the 12 free entries of T_{t,n} to a
//! matrix W_{t,n} ∈ R^{32×36} per ordered pair, shared by the five scales; at each
//! scale `G_{t,n} = P_out(W_{t,n} · [P_in(F_{t←n}); x_n])`.
//!
//! - literal: as written — P_in (1×1 conv), the dynamic 1×1 filter, P_out (1×1 conv);
//! - fused: the composed matrices `M_f = P_out·W_f·P_in` (C×C), `M_x = P_out·W_x`
//!   (C×4) and the bias `β = P_out·W_f·b_in + b_out`, so that
//!   `G = [M_f | M_x]·[F_{t←n}; x_n] + β`: one dynamic filter (with β as its bias) on the
//!   warped maps and no 32-channel intermediates, from the same parameters (W = [W_f | W_x]).
//!   That is C·(C+4) multiply-adds a pixel against 2·32·C + 32·36 for the literal form,
//!   fewer up to C = 64; at the wider scales (S3, E: 128 and 256 channels) the fused mode
//!   evaluates the literal form, which there also saves composing M_f (the same function,
//!   [`FUSED_MAX_CHANNELS`]).

use super::arch::{self, AGGREGATION_WIDTH, MLP_LAYERS, POINT_CHANNELS};
use super::config::Transform;
use crate::nn::{ParamPath, Step};
use crate::autograd::Var;
use crate::error::Result;
use crate::ops::conv2d::Conv2dParams;
use crate::ops::linear::{Dims, Strides};
use crate::tensor::Tensor;

/// The widest maps the fused mode composes the transform for (see the module docs).
pub const FUSED_MAX_CHANNELS: usize = 64;

/// W_{t,n} for the targets of one candidate group: `[V, 32, 36]` from their `[V, 12]`
/// pose entries.
pub fn filters(step: &mut Step<'_>, pose_entries: &Tensor) -> Result<Var> {
    let mut h = step.data(pose_entries.clone());
    for layer in 0..MLP_LAYERS {
        h = step.linear(&h, &arch::mlp_layer(layer))?;
        if layer + 1 < MLP_LAYERS {
            h = step.elu(&h)?;
        }
    }
    let pairs = pose_entries.dims()[0];
    step.reshape(&h, &[pairs, AGGREGATION_WIDTH, AGGREGATION_WIDTH + POINT_CHANNELS])
}

/// G for one candidate group at stage `stage`: `warped` `[V, C, H, W]` (F_{t←n}),
/// `xn` `[V, 4, H, W]`, `w` the group's `[V, 32, 36]` filters.
pub fn apply(step: &mut Step<'_>, how: Transform, stage: &str, warped: &Var, xn: &Tensor, w: &Var) -> Result<Var> {
    let arch::ProjectionParams { p_in, p_out } = arch::projection(stage);
    let xn = step.data(xn.clone());
    let channels = warped.value().dims()[1];
    let how = if how == Transform::Fused && channels > FUSED_MAX_CHANNELS { Transform::Literal } else { how };
    match how {
        Transform::Off => Ok(warped.clone()),
        Transform::Literal => {
            let f = step.conv(warped, &p_in, Conv2dParams::same(1, 1), true)?;
            let y = step.dynamic_filter(&f, &xn, w, None)?;
            step.conv(&y, &p_out, Conv2dParams::same(1, 1), true)
        }
        Transform::Fused => {
            let (filter, bias) = composed(step, &p_in, &p_out, channels, w)?;
            step.dynamic_filter(warped, &xn, &filter, Some(&bias))
        }
    }
}

/// The fused form's `[M_f | M_x]` `[V, C, C+4]` and `β` `[V, C]`.
fn composed(step: &mut Step<'_>, p_in: &ParamPath, p_out: &ParamPath, c: usize, w: &Var) -> Result<(Var, Var)> {
    let (a, k) = (AGGREGATION_WIDTH, AGGREGATION_WIDTH + POINT_CHANNELS);
    let pairs = w.value().dims()[0];
    let (w_in, b_in) = step.weight_and_bias(p_in)?; // [32, C, 1, 1], [32]
    let (w_out, b_out) = step.weight_and_bias(p_out)?; // [C, 32, 1, 1], [C]
    let broadcast = |rows: usize, cols: usize| Strides { batch: 0, ..Strides::row_major(rows, cols) };

    // W = [W_f | W_x]: its columns as two tensors [V, 32, 32] and [V, 32, 4].
    let rows = step.reshape(w, &[pairs * a, k, 1, 1])?;
    let parts = step.split(&rows, &[a, POINT_CHANNELS])?;
    let (w_f, w_x) = (step.reshape(&parts[0], &[pairs, a, a])?, step.reshape(&parts[1], &[pairs, a, POINT_CHANNELS])?);

    // M_f = P_out·(W_f·P_in), M_x = P_out·W_x.
    let w_f_p_in = step.matmul(Dims { batches: pairs, m: a, n: c, k: a }, &w_f, Strides::row_major(a, a), &w_in, broadcast(a, c), None)?;
    let m_f = step.matmul(Dims { batches: pairs, m: c, n: c, k: a }, &w_out, broadcast(c, a), &w_f_p_in, Strides::row_major(a, c), None)?;
    let m_x = step.matmul(Dims { batches: pairs, m: c, n: POINT_CHANNELS, k: a }, &w_out, broadcast(c, a), &w_x, Strides::row_major(a, POINT_CHANNELS), None)?;
    let m_f = step.reshape(&m_f, &[pairs * c, c, 1, 1])?;
    let m_x = step.reshape(&m_x, &[pairs * c, POINT_CHANNELS, 1, 1])?;
    let filter = step.concat(&[&m_f, &m_x])?;
    let filter = step.reshape(&filter, &[pairs, c, c + POINT_CHANNELS])?;

    // βᵀ = (W_f·b_in)ᵀ·P_outᵀ + b_out, one row per pair.
    let w_f_b_in = step.matmul(Dims { batches: pairs, m: a, n: 1, k: a }, &w_f, Strides::row_major(a, a), &b_in, Strides { batch: 0, row: 1, col: 1 }, None)?;
    let p_out_t = Strides { batch: 0, ..Strides::transposed(a, c) };
    let beta = step.matmul(Dims { batches: pairs, m: 1, n: c, k: a }, &w_f_b_in, Strides::row_major(1, a), &w_out, p_out_t, Some(&b_out))?;
    let beta = step.reshape(&beta, &[pairs, c])?;
    Ok((filter, beta))
}
