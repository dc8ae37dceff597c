//! The inverse-depth warp between the views of a location (DESIGN.md's homogeneous
//! point): for every ordered pair (target t, source n) and target pixel, the source's
//! C-channel map sampled bilinearly at p_n, the reprojected inverse depth d̃, the point
//! x_n and the validity mask; all pairs in one dispatch. Backward with respect to the
//! source map (atomic scatter, float atomics or a compare-and-swap fallback) and to
//! the target's inverse depth (through d̃ and through the sampling position, each
//! optional).

use crate::error::{mismatch, Error, Result};
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::{Context, Recorder};

#[cfg(feature = "dev")]
pub(crate) mod checks;
mod reference;

pub use reference::*;

/// The geometry of one ordered pair, at full resolution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairGeometry {
    /// Target intrinsics fx, fy, cx, cy.
    pub target: [f64; 4],
    /// Source intrinsics fx, fy, cx, cy.
    pub source: [f64; 4],
    /// T_{n,t} = P_n⁻¹ · P_t, row-major.
    pub t_nt: [[f64; 4]; 4],
}

impl PairGeometry {
    /// How far f32 rounding can move p_n, in units of the rounding error: per axis,
    /// the magnitudes of the terms that make it up (the sums in T·x_t, the division
    /// by z, the principal point), so that cancellation is accounted for.
    pub fn position_reach(&self, i: usize, j: usize, d: f64, scale: f64) -> [f64; 2] {
        let [tfx, tfy, tcx, tcy] = self.target.map(|v| v * scale);
        let [sfx, sfy, scx, scy] = self.source.map(|v| v * scale);
        let xt = [(j as f64 - tcx) / tfx, (i as f64 - tcy) / tfy, 1.0, d];
        let terms: [f64; 3] = std::array::from_fn(|k| (0..4).map(|m| (self.t_nt[k][m] * xt[m]).abs()).sum());
        let xn: [f64; 3] = std::array::from_fn(|k| (0..4).map(|m| self.t_nt[k][m] * xt[m]).sum());
        let z = xn[2].abs().max(1e-12);
        [
            sfx * (terms[0] / z + xn[0].abs() * terms[2] / (z * z)) + scx.abs() + 1.0,
            sfy * (terms[1] / z + xn[1].abs() * terms[2] / (z * z)) + scy.abs() + 1.0,
        ]
    }

    fn floats(&self) -> impl Iterator<Item = f32> + '_ {
        self.target.iter().chain(&self.source).chain(self.t_nt.iter().flatten()).map(|&v| v as f32)
    }

    /// The pair's projection of target pixel (i, j) with inverse depth d at a scale
    /// whose factor is `scale` = 2^-s: (x_n, p_n, in front).
    pub fn project(&self, i: usize, j: usize, d: f64, scale: f64) -> ([f64; 4], [f64; 2], bool) {
        let [tfx, tfy, tcx, tcy] = self.target.map(|v| v * scale);
        let [sfx, sfy, scx, scy] = self.source.map(|v| v * scale);
        let xt = [(j as f64 - tcx) / tfx, (i as f64 - tcy) / tfy, 1.0, d];
        let xn: [f64; 4] = std::array::from_fn(|k| (0..4).map(|m| self.t_nt[k][m] * xt[m]).sum());
        let front = xn[2] > 0.0;
        let p = if front { [sfx * xn[0] / xn[2] + scx, sfy * xn[1] / xn[2] + scy] } else { [-1e9, -1e9] };
        (xn, p, front)
    }
}

/// The ordered pairs of a batch of views: `(target view, source view)` indices into
/// the batch, with their geometry, on the device. Target-major with the same number of
/// pairs per target where the depth backward needs it.
pub struct Pairs {
    pub table: Vec<(usize, usize)>,
    pub geometry: Vec<PairGeometry>,
    gpu_table: Tensor,
    gpu_geometry: Tensor,
}

impl Pairs {
    pub fn new(ctx: &Context, table: Vec<(usize, usize)>, geometry: Vec<PairGeometry>) -> Result<Pairs> {
        if table.is_empty() || table.len() != geometry.len() {
            return Err(mismatch("pairs", "geometry entries", table.len(), geometry.len()));
        }
        if table.len() > 65535 {
            return Err(mismatch("pairs", "number of pairs", "at most 65535", table.len()));
        }
        let flat: Vec<u32> = table.iter().flat_map(|&(t, n)| [t as u32, n as u32]).collect();
        let floats: Vec<f32> = geometry.iter().flat_map(PairGeometry::floats).collect();
        if floats.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument("pairs: the geometry has a NaN or infinite value".into()));
        }
        Ok(Pairs { gpu_table: ctx.tensor_from_u32(&[table.len(), 2], &flat)?, gpu_geometry: ctx.tensor_from_f32(&[table.len(), 24], &floats)?, table, geometry })
    }

    /// Every ordered pair (t, n ≠ t) of the `views` views of each of `locations`
    /// locations (location-major, as the batch is), target-major; `geometry(b, t, n)`
    /// gives each pair's geometry (t, n are view indices within the location).
    pub fn all_ordered(ctx: &Context, locations: usize, views: usize, geometry: impl Fn(usize, usize, usize) -> PairGeometry) -> Result<Pairs> {
        let (mut table, mut geo) = (Vec::new(), Vec::new());
        for b in 0..locations {
            for t in 0..views {
                for n in (0..views).filter(|&n| n != t) {
                    table.push((b * views + t, b * views + n));
                    geo.push(geometry(b, t, n));
                }
            }
        }
        Pairs::new(ctx, table, geo)
    }

    pub fn len(&self) -> usize {
        self.table.len()
    }

    pub(crate) fn geometry_tensor(&self) -> &Tensor {
        &self.gpu_geometry
    }

    pub(crate) fn table_tensor(&self) -> &Tensor {
        &self.gpu_table
    }

    pub fn is_empty(&self) -> bool {
        self.table.is_empty()
    }

    /// Pairs per target view, if the table is target-major with an equal count for
    /// each of the views `0..views` (what the depth backward gathers over).
    fn per_target(&self, views: usize) -> Option<usize> {
        let g = self.table.len() / views.max(1);
        (g * views == self.table.len() && self.table.iter().enumerate().all(|(q, &(t, _))| t == q / g.max(1))).then_some(g)
    }

    fn check_views(&self, op: &str, views: usize) -> Result<()> {
        match self.table.iter().flat_map(|&(t, n)| [t, n]).max() {
            Some(m) if m < views => Ok(()),
            m => Err(mismatch(op, "view indices of the pairs", format!("< {views} (the batch's views)"), format!("{m:?}"))),
        }
    }
}

/// What the forward warp produces, one map per pair.
pub struct Warped {
    /// [P, C, H, W]
    pub warped: Tensor,
    /// [P, 1, H, W]: x_n(4) / x_n(3), 0 behind the camera
    pub reproj: Tensor,
    /// [P, 4, H, W]
    pub xn: Tensor,
    /// [P, 1, H, W]: 1.0 where x_n(3) > 0 and p_n is inside [0, W−1] × [0, H−1]
    pub valid: Tensor,
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push {
        channels: u32,
        height: u32,
        width: u32,
        scale: f32,
    }
}

crate::push_constants! {
    /// The push constants of the forward and the source gradient: channels [c_begin, c_end)
    /// of a dispatch.
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct ChannelPush for WARP, WARP_BACKWARD_SRC_ATOMIC_FLOAT, WARP_BACKWARD_SRC_CAS {
        base: Push,
        c_begin: u32,
        c_end: u32,
    }
}

/// Most channels one forward or source-gradient dispatch handles: an invocation loops
/// over the channels (four taps each in the gradient, and a compare-and-swap add is a
/// loop too), so more are split into ranges, within llvmpipe's loop limit
/// ([`crate::ops::LOOP_ITERATIONS_MAX`]).
const CHANNEL_RANGE: usize = 4096;

/// Records `kernel` once per range of [`CHANNEL_RANGE`] of the `base.channels`.
fn by_channel_ranges(rec: &mut Recorder<'_>, kernel: KernelId, bindings: &[&Tensor], base: Push, groups: [u32; 3]) -> Result<()> {
    let c = base.channels as usize;
    for begin in (0..c.max(1)).step_by(CHANNEL_RANGE) {
        let push = ChannelPush { base, c_begin: begin as u32, c_end: (begin + CHANNEL_RANGE).min(c) as u32 };
        rec.dispatch(kernel, bindings, bytemuck::bytes_of(&push), groups)?;
    }
    Ok(())
}

/// Checks `src` [N, C, H, W] and `idepth` [N, 1, H, W] and returns (N, C, H, W).
fn dims_of(op: &str, src: &Tensor, idepth: &Tensor) -> Result<(usize, usize, usize, usize)> {
    src.expect_dtype(op, DType::F32)?;
    idepth.expect_dtype(op, DType::F32)?;
    let d = src.dims();
    if d.len() != 4 || idepth.dims() != [d[0], 1, d[2], d[3]] {
        return Err(mismatch(op, "shapes of src and idepth", "[N, C, H, W] and [N, 1, H, W]", format!("{} and {}", src.shape(), idepth.shape())));
    }
    Ok((d[0], d[1], d[2], d[3]))
}

fn scale_factor(scale: u32) -> Result<f32> {
    if scale > 8 {
        return Err(mismatch("warp", "scale", "0..=8", scale));
    }
    Ok(1.0 / (1u32 << scale) as f32)
}

/// `kernel`'s workgroups over `pixels` pixels (x) of `planes` planes (y).
fn grid(kernel: KernelId, pixels: usize, planes: usize) -> [u32; 3] {
    [pixels.div_ceil(crate::ops::workgroup_width(kernel) as usize) as u32, planes as u32, 1]
}

/// Warps every pair's source map into its target at pyramid scale `scale` (the
/// tensors are at that scale; the pair geometry is at full resolution).
pub fn warp(rec: &mut Recorder<'_>, pairs: &Pairs, src: &Tensor, idepth: &Tensor, scale: u32) -> Result<Warped> {
    let (n, c, h, w) = dims_of("warp", src, idepth)?;
    pairs.check_views("warp", n)?;
    let p = pairs.len();
    let out = Warped {
        warped: rec.tensor(&[p, c, h, w], DType::F32)?,
        reproj: rec.tensor(&[p, 1, h, w], DType::F32)?,
        xn: rec.tensor(&[p, 4, h, w], DType::F32)?,
        valid: rec.tensor(&[p, 1, h, w], DType::F32)?,
    };
    let push = Push { channels: c as u32, height: h as u32, width: w as u32, scale: scale_factor(scale)? };
    by_channel_ranges(rec, ids::WARP, &[&pairs.gpu_geometry, &pairs.gpu_table, src, idepth, &out.warped, &out.reproj, &out.xn, &out.valid], push, grid(ids::WARP, h * w, p))?;
    Ok(out)
}

/// How the source-map gradient is accumulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scatter {
    FloatAtomics,
    CompareAndSwap,
}

impl Scatter {
    pub fn best(info: &crate::vk::DeviceInfo) -> Scatter {
        if info.float32_atomic_add { Scatter::FloatAtomics } else { Scatter::CompareAndSwap }
    }
}

/// The gradient of the source maps [N, C, H, W] from `dwarped` [P, C, H, W].
pub fn backward_src(rec: &mut Recorder<'_>, pairs: &Pairs, src_dims: &[usize], idepth: &Tensor, dwarped: &Tensor, scale: u32, scatter: Scatter) -> Result<Tensor> {
    let dsrc = rec.tensor(src_dims, DType::F32)?;
    let (_, c, h, w) = dims_of("warp_backward_src", &dsrc, idepth)?;
    if dwarped.dims() != [pairs.len(), c, h, w] {
        return Err(mismatch("warp_backward_src", "dwarped shape", format!("[{}, {c}, {h}, {w}]", pairs.len()), dwarped.shape()));
    }
    pairs.check_views("warp_backward_src", src_dims[0])?;
    crate::ops::fill::fill(rec, &dsrc, 0.0)?;
    let kernel = match scatter {
        Scatter::FloatAtomics => ids::WARP_BACKWARD_SRC_ATOMIC_FLOAT,
        Scatter::CompareAndSwap => ids::WARP_BACKWARD_SRC_CAS,
    };
    let push = Push { channels: c as u32, height: h as u32, width: w as u32, scale: scale_factor(scale)? };
    by_channel_ranges(rec, kernel, &[&pairs.gpu_geometry, &pairs.gpu_table, idepth, dwarped, &dsrc], push, grid(kernel, h * w, pairs.len()))?;
    Ok(dsrc)
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct DepthPush for WARP_BACKWARD_DEPTH {
        base: Push,
        per_target: u32,
        through_reproj: u32,
        through_position: u32,
        k_begin: u32,
        k_end: u32,
        resume: u32,
    }
}

/// The gradient of the targets' inverse depth [N, 1, H, W], through the reprojected
/// inverse depth (`dreproj`) and/or through the sampling position (`dwarped`).
/// Needs the pairs target-major with the same count per view.
pub fn backward_depth(
    rec: &mut Recorder<'_>,
    pairs: &Pairs,
    src: &Tensor,
    idepth: &Tensor,
    dwarped: Option<&Tensor>,
    dreproj: Option<&Tensor>,
    scale: u32,
) -> Result<Tensor> {
    let (n, c, h, w) = dims_of("warp_backward_depth", src, idepth)?;
    let per_target = pairs.per_target(n).ok_or_else(|| {
        Error::Internal(format!("warp_backward_depth: the pairs must be target-major with the same number for each of the {n} views"))
    })?;
    // One invocation gathers over its target's pairs and, through the position, over the
    // four taps of every channel: the pairs are split into ranges that fit llvmpipe's
    // loop limit (resuming from the partial sum, so the order of the adds is kept); the
    // channels of one pair cannot be split without changing that order.
    let per_pair = 1 + if dwarped.is_some() { 4 * (c + 1) } else { 0 };
    crate::ops::loop_budget("warp_backward_depth", || format!("channels = {c} (for one pair)"), per_pair + 1)?;
    let pairs_per_range = (crate::ops::LOOP_ITERATIONS_MAX - 1) / per_pair;
    let p = pairs.len();
    for (name, t, channels) in [("dwarped", dwarped, c), ("dreproj", dreproj, 1)] {
        if let Some(t) = t {
            if t.dims() != [p, channels, h, w] {
                return Err(mismatch("warp_backward_depth", &format!("{name} shape"), format!("[{p}, {channels}, {h}, {w}]"), t.shape()));
            }
        }
    }
    // An absent path reads a (never used) placeholder of the right size.
    let placeholder_w;
    let dwarped_t = match dwarped {
        Some(t) => t,
        None => {
            placeholder_w = rec.tensor(&[p, c, h, w], DType::F32)?;
            &placeholder_w
        }
    };
    let placeholder_r;
    let dreproj_t = match dreproj {
        Some(t) => t,
        None => {
            placeholder_r = rec.tensor(&[p, 1, h, w], DType::F32)?;
            &placeholder_r
        }
    };
    let didepth = rec.tensor(&[n, 1, h, w], DType::F32)?;
    let push = DepthPush {
        base: Push { channels: c as u32, height: h as u32, width: w as u32, scale: scale_factor(scale)? },
        per_target: per_target as u32,
        through_reproj: u32::from(dreproj.is_some()),
        through_position: u32::from(dwarped.is_some()),
        k_begin: 0,
        k_end: 0,
        resume: 0,
    };
    for begin in (0..per_target.max(1)).step_by(pairs_per_range) {
        let range = DepthPush { k_begin: begin as u32, k_end: (begin + pairs_per_range).min(per_target) as u32, resume: u32::from(begin > 0), ..push };
        rec.dispatch(
            ids::WARP_BACKWARD_DEPTH,
            &[&pairs.gpu_geometry, &pairs.gpu_table, src, idepth, dwarped_t, dreproj_t, &didepth],
            bytemuck::bytes_of(&range),
            grid(ids::WARP_BACKWARD_DEPTH, h * w, n),
        )?;
    }
    Ok(didepth)
}

/// Backward of one of the warp's outputs on the tape: the warped maps (to the source
/// maps by scatter and, if the depth requires it, to the target depth through the
/// sampling position) or the reprojected inverse depth d̃ (to the target depth).
struct WarpBackward {
    pairs: std::sync::Arc<Pairs>,
    src: Tensor,
    idepth: Tensor,
    scale: u32,
    reprojected: bool,
}

impl crate::autograd::Backward for WarpBackward {
    fn backward(&self, rec: &mut Recorder<'_>, grad: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let (pairs, src, idepth, scale) = (&self.pairs, &self.src, &self.idepth, self.scale);
        if self.reprojected {
            return Ok(vec![Some(backward_depth(rec, pairs, src, idepth, None, Some(grad), scale)?)]);
        }
        let dsrc = if needs[0] { Some(backward_src(rec, pairs, src.dims(), idepth, grad, scale, Scatter::best(rec.device_info()))?) } else { None };
        let didepth = if needs[1] { Some(backward_depth(rec, pairs, src, idepth, Some(grad), None, scale)?) } else { None };
        Ok(vec![dsrc, didepth])
    }
}

/// The warp on the tape: `(warped, reproj)` as variables, from the source maps and the
/// target depth (the geometric-consistency loss differentiates both: the sampled
/// values reach d*_n, the reprojection and the sampling positions reach d*_t). The
/// point x_n and the mask are returned as plain tensors.
pub fn warp_var(tape: &mut crate::autograd::Tape, rec: &mut Recorder<'_>, pairs: &std::sync::Arc<Pairs>, src: &crate::autograd::Var, idepth: &crate::autograd::Var, scale: u32) -> Result<(crate::autograd::Var, crate::autograd::Var, Warped)> {
    let out = warp(rec, pairs, src.value(), idepth.value(), scale)?;
    let saved = |reprojected| WarpBackward { pairs: pairs.clone(), src: src.value().clone(), idepth: idepth.value().clone(), scale, reprojected };
    let warped = tape.record(&[src, idepth], out.warped.clone(), || saved(false));
    let reproj = tape.record(&[idepth], out.reproj.clone(), || saved(true));
    Ok((warped, reproj, out))
}
