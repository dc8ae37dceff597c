//! The inverse-depth warp between the views of a location (DESIGN.md's homogeneous
//! point): for every ordered pair (target t, source n) and target pixel, the source's
//! C-channel map sampled bilinearly at p_n, the reprojected inverse depth d̃, the point
//! x_n and the validity mask; all pairs in one dispatch. Backward with respect to the
//! source map (atomic scatter, float atomics or a compare-and-swap fallback) and to
//! the target's inverse depth (through d̃ and through the sampling position, each
//! optional).

use crate::check::{self, golden, Check, CheckCx, Comparison, Tolerance};
use crate::error::{mismatch, Error, Result};
use crate::kernels::{ids, KernelId};
use crate::tensor::{DType, Tensor};
use crate::vk::{Context, Recorder};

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

/// Bilinear taps of position p: (x, y, weight) for the four neighbours.
fn taps(p: [f64; 2]) -> [(i64, i64, f64); 4] {
    let (x0, y0) = (p[0].floor(), p[1].floor());
    let (fx, fy) = (p[0] - x0, p[1] - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    [(x0, y0, (1.0 - fx) * (1.0 - fy)), (x0 + 1, y0, fx * (1.0 - fy)), (x0, y0 + 1, (1.0 - fx) * fy), (x0 + 1, y0 + 1, fx * fy)]
}

/// Host data of a batch for the references: src [N, C, H, W], idepth [N, H, W].
pub struct Batch<'a> {
    pub src: &'a [f64],
    pub idepth: &'a [f64],
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

/// One pair and target pixel, with its projection, as [`Batch::each_projection`] visits them.
pub struct Visit<'g> {
    pub q: usize,
    pub t: usize,
    pub n: usize,
    pub geometry: &'g PairGeometry,
    pub px: usize,
    pub d: f64,
    pub xn: [f64; 4],
    pub p: [f64; 2],
    pub front: bool,
}

impl Batch<'_> {
    /// Calls `visit` for every pair of `table` and every target pixel.
    pub fn each_projection<'g>(&self, table: &[(usize, usize)], geometry: &'g [PairGeometry], scale: f64, mut visit: impl FnMut(Visit<'g>)) {
        let hw = self.h * self.w;
        for (q, (&(t, n), g)) in table.iter().zip(geometry).enumerate() {
            for px in 0..hw {
                let d = self.idepth[t * hw + px];
                let (xn, p, front) = g.project(px / self.w, px % self.w, d, scale);
                visit(Visit { q, t, n, geometry: g, px, d, xn, p, front });
            }
        }
    }

    fn sample(&self, n: usize, c: usize, p: [f64; 2]) -> f64 {
        taps(p)
            .iter()
            .filter(|&&(x, y, _)| x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h)
            .map(|&(x, y, wt)| wt * self.src[((n * self.c + c) * self.h + y as usize) * self.w + x as usize])
            .sum()
    }

    /// One pair's outputs at target pixel (i, j) with inverse depth d:
    /// (warped channels, reprojected inverse depth, x_n, valid).
    pub fn pixel(&self, g: &PairGeometry, n: usize, i: usize, j: usize, d: f64, scale: f64) -> (Vec<f64>, f64, [f64; 4], bool) {
        let (xn, p, front) = g.project(i, j, d, scale);
        let warped = (0..self.c).map(|c| if front { self.sample(n, c, p) } else { 0.0 }).collect();
        let inside = p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (self.w - 1) as f64 && p[1] <= (self.h - 1) as f64;
        (warped, if front { xn[3] / xn[2] } else { 0.0 }, xn, front && inside)
    }
}

/// How much each warped value depends on where it is sampled: |∂warped/∂p| times the
/// reach of p_n's rounding ([`PairGeometry::position_reach`]). The warp's tolerance is
/// relative to |warped| plus this.
pub fn sampling_sensitivity(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], scale: f64) -> Vec<f64> {
    let (c, h, w) = (batch.c, batch.h, batch.w);
    let hw = h * w;
    let mut out = vec![0.0; table.len() * c * hw];
    batch.each_projection(table, geometry, scale, |v| {
        if !v.front {
            return;
        }
        let [reach_x, reach_y] = v.geometry.position_reach(v.px / w, v.px % w, v.d, scale);
        let (x0, y0) = (v.p[0].floor() as i64, v.p[1].floor() as i64);
        for ch in 0..c {
            let tap = |x: i64, y: i64| if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h { batch.src[((v.n * c + ch) * h + y as usize) * w + x as usize] } else { 0.0 };
            let slope_x = (tap(x0 + 1, y0) - tap(x0, y0)).abs().max((tap(x0 + 1, y0 + 1) - tap(x0, y0 + 1)).abs());
            let slope_y = (tap(x0, y0 + 1) - tap(x0, y0)).abs().max((tap(x0 + 1, y0 + 1) - tap(x0 + 1, y0)).abs());
            out[(v.q * c + ch) * hw + v.px] = slope_x * reach_x + slope_y * reach_y;
        }
    });
    out
}

/// The f64 reference of [`warp`]: (warped, reproj, xn, valid), laid out as the device's.
pub fn reference(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], scale: f64) -> [Vec<f64>; 4] {
    let (c, hw) = (batch.c, batch.h * batch.w);
    let p = table.len();
    let mut out = [vec![0.0; p * c * hw], vec![0.0; p * hw], vec![0.0; p * 4 * hw], vec![0.0; p * hw]];
    batch.each_projection(table, geometry, scale, |v| {
        let (q, px) = (v.q, v.px);
        let inside = v.p[0] >= 0.0 && v.p[1] >= 0.0 && v.p[0] <= (batch.w - 1) as f64 && v.p[1] <= (batch.h - 1) as f64;
        for ch in 0..c {
            out[0][(q * c + ch) * hw + px] = if v.front { batch.sample(v.n, ch, v.p) } else { 0.0 };
        }
        out[1][q * hw + px] = if v.front { v.xn[3] / v.xn[2] } else { 0.0 };
        for k in 0..4 {
            out[2][(q * 4 + k) * hw + px] = v.xn[k];
        }
        out[3][q * hw + px] = f64::from(u8::from(v.front && inside));
    });
    out
}

/// The f64 reference of [`backward_src`], and each element's magnitude: the sum over
/// its terms of |dwarped| · (weight + the weight's sensitivity to p_n).
pub fn reference_backward_src(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], dwarped: &[f64], scale: f64, views: usize) -> (Vec<f64>, Vec<f64>) {
    let (c, h, w) = (batch.c, batch.h, batch.w);
    let hw = h * w;
    let (mut dsrc, mut magnitude) = (vec![0.0; views * c * hw], vec![0.0; views * c * hw]);
    batch.each_projection(table, geometry, scale, |v| {
        if !v.front {
            return;
        }
        // A weight moves by at most |δp|₁ when p does.
        let [reach_x, reach_y] = v.geometry.position_reach(v.px / w, v.px % w, v.d, scale);
        for (x, y, wt) in taps(v.p) {
            if x < 0 || y < 0 || x as usize >= w || y as usize >= h {
                continue;
            }
            for ch in 0..c {
                let g = dwarped[(v.q * c + ch) * hw + v.px];
                let at = ((v.n * c + ch) * h + y as usize) * w + x as usize;
                dsrc[at] += wt * g;
                magnitude[at] += g.abs() * (wt + reach_x + reach_y);
            }
        }
    });
    (dsrc, magnitude)
}

/// The local loss of target pixel `px` of view `t`: Σ over its pairs of
/// dwarped·warped + dreproj·reproj, as a function of its inverse depth.
fn pixel_loss(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], dwarped: &[f64], dreproj: &[f64], t: usize, px: usize, d: f64, scale: f64) -> f64 {
    let (c, hw) = (batch.c, batch.h * batch.w);
    table
        .iter()
        .zip(geometry)
        .enumerate()
        .filter(|(_, (&(tt, _), _))| tt == t)
        .map(|(q, (&(_, n), g))| {
            let (warped, reproj, _, _) = batch.pixel(g, n, px / batch.w, px % batch.w, d, scale);
            warped.iter().enumerate().map(|(ch, v)| v * dwarped[(q * c + ch) * hw + px]).sum::<f64>() + reproj * dreproj[q * hw + px]
        })
        .sum()
}

/// The f64 reference of [`backward_depth`] with both paths, from the analytic
/// derivatives, with the sum of |terms| of each element; `kinks[i]` marks pixels whose sampling position is within `margin`
/// of an integer (where the bilinear sample is not differentiable).
pub fn reference_backward_depth(batch: &Batch<'_>, table: &[(usize, usize)], geometry: &[PairGeometry], dwarped: &[f64], dreproj: &[f64], scale: f64, views: usize, margin: f64) -> (Vec<f64>, Vec<f64>, Vec<bool>) {
    let (c, h, w) = (batch.c, batch.h, batch.w);
    let hw = h * w;
    let (mut grad, mut magnitude, mut kinks) = (vec![0.0; views * hw], vec![0.0; views * hw], vec![false; views * hw]);
    batch.each_projection(table, geometry, scale, |v| {
        if !v.front {
            return;
        }
        let (q, px, xn, p, g) = (v.q, v.px, v.xn, v.p, v.geometry);
        let frac = |x: f64| (x - x.round()).abs();
        kinks[v.t * hw + px] |= frac(p[0]) < margin || frac(p[1]) < margin || xn[2] < margin;
        let slope = [g.t_nt[0][3], g.t_nt[1][3], g.t_nt[2][3], g.t_nt[3][3]];
        let z = xn[2];
        let mut total = dreproj[q * hw + px] * (slope[3] * z - xn[3] * slope[2]) / (z * z);
        let mut size = total.abs();
        let dp = [g.source[0] * scale * (slope[0] * z - xn[0] * slope[2]) / (z * z), g.source[1] * scale * (slope[1] * z - xn[1] * slope[2]) / (z * z)];
        let (fx, fy) = (p[0] - p[0].floor(), p[1] - p[1].floor());
        let dwx = [-(1.0 - fy), 1.0 - fy, -fy, fy];
        let dwy = [-(1.0 - fx), -fx, 1.0 - fx, fx];
        for (k, (x, y, _)) in taps(p).into_iter().enumerate() {
            if x < 0 || y < 0 || x as usize >= w || y as usize >= h {
                continue;
            }
            let products = (0..c).map(|ch| dwarped[(q * c + ch) * hw + px] * batch.src[((v.n * c + ch) * h + y as usize) * w + x as usize]);
            let (dot, abs_dot) = products.fold((0.0, 0.0), |(s, a), t| (s + t, a + t.abs()));
            total += dot * (dwx[k] * dp[0] + dwy[k] * dp[1]);
            size += abs_dot * (dwx[k].abs() * dp[0].abs() + dwy[k].abs() * dp[1].abs());
        }
        grad[v.t * hw + px] += total;
        magnitude[v.t * hw + px] += size;
    });
    (grad, magnitude, kinks)
}

/// Random poses of `views` cameras looking roughly the same way, a few decimetres apart.
pub(crate) fn random_poses(cx: &mut CheckCx<'_>, views: usize) -> Vec<[[f64; 4]; 4]> {
    (0..views)
        .map(|_| {
            let a = cx.uniform(6);
            let (rx, ry, rz) = (0.06 * f64::from(a[0]), 0.06 * f64::from(a[1]), 0.06 * f64::from(a[2]));
            let (cx_, sx, cy_, sy, cz, sz) = (rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin());
            // R = Rz · Ry · Rx
            let r = [
                [cz * cy_, cz * sy * sx - sz * cx_, cz * sy * cx_ + sz * sx],
                [sz * cy_, sz * sy * sx + cz * cx_, sz * sy * cx_ - cz * sx],
                [-sy, cy_ * sx, cy_ * cx_],
            ];
            let t = [0.3 * f64::from(a[3]), 0.2 * f64::from(a[4]), 0.3 * f64::from(a[5])];
            [[r[0][0], r[0][1], r[0][2], t[0]], [r[1][0], r[1][1], r[1][2], t[1]], [r[2][0], r[2][1], r[2][2], t[2]], [0.0, 0.0, 0.0, 1.0]]
        })
        .collect()
}

/// T_{n,t} = P_n⁻¹ · P_t for rigid poses.
pub fn relative(pn: &[[f64; 4]; 4], pt: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut inv = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = pn[j][i];
        }
        inv[i][3] = -(0..3).map(|k| pn[k][i] * pn[k][3]).sum::<f64>();
    }
    inv[3][3] = 1.0;
    std::array::from_fn(|i| std::array::from_fn(|j| (0..4).map(|k| inv[i][k] * pt[k][j]).sum()))
}

/// A check scene: V views of one location, their maps and inverse depths (a few
/// background zeros), at scale `s` of a full-resolution `full_h × full_w` rig.
pub(crate) struct Scene {
    pub views: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub scale: u32,
    pub src: Vec<f32>,
    pub idepth: Vec<f32>,
    pub table: Vec<(usize, usize)>,
    pub geometry: Vec<PairGeometry>,
}

pub(crate) fn scene(cx: &mut CheckCx<'_>, dims: &[usize]) -> Scene {
    let (views, c, full_h, full_w, scale) = (dims[0], dims[1], dims[2], dims[3], dims[4] as u32);
    let (h, w) = (full_h.div_ceil(1 << scale), full_w.div_ceil(1 << scale));
    let poses = random_poses(cx, views);
    let f = full_w as f64 / 2.0;
    let k = [f, f, (full_w as f64 - 1.0) / 2.0, (full_h as f64 - 1.0) / 2.0];
    let (mut table, mut geometry) = (Vec::new(), Vec::new());
    for t in 0..views {
        for n in (0..views).filter(|&n| n != t) {
            table.push((t, n));
            geometry.push(PairGeometry { target: k, source: k, t_nt: relative(&poses[n], &poses[t]) });
        }
    }
    let src = cx.uniform(views * c * h * w);
    let idepth = cx.uniform(views * h * w).iter().map(|&v| if v > 0.9 { 0.0 } else { 0.3 + 0.25 * v }).collect();
    Scene { views, c, h, w, scale, src, idepth, table, geometry }
}

impl Scene {
    fn tensors(&self, ctx: &Context) -> Result<(Pairs, Tensor, Tensor)> {
        Ok((
            Pairs::new(ctx, self.table.clone(), self.geometry.clone())?,
            ctx.tensor_from_f32(&[self.views, self.c, self.h, self.w], &self.src)?,
            ctx.tensor_from_f32(&[self.views, 1, self.h, self.w], &self.idepth)?,
        ))
    }

    fn factor(&self) -> f64 {
        1.0 / f64::from(1u32 << self.scale)
    }
}

fn check_forward(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let s = scene(cx, dims);
    let (pairs, src, idepth) = s.tensors(cx.ctx)?;
    let mut rec = cx.ctx.recorder()?;
    let out = warp(&mut rec, &pairs, &src, &idepth, s.scale)?;
    rec.submit()?;
    let (src64, d64) = (check::to_f64(&s.src), check::to_f64(&s.idepth));
    let batch = Batch { src: &src64, idepth: &d64, c: s.c, h: s.h, w: s.w };
    let want = reference(&batch, &s.table, &s.geometry, s.factor());
    // The mask flips where p_n lies on the border in f32 but not in f64: those
    // pixels are compared for everything but the mask.
    let (mut got, mut wanted) = (Vec::new(), Vec::new());
    for (t, w) in [&out.warped, &out.reproj, &out.xn].into_iter().zip(&want) {
        got.extend(t.download_f32()?);
        wanted.extend(w.iter().copied());
    }
    let sensitivity = sampling_sensitivity(&batch, &s.table, &s.geometry, s.factor());
    let scale: Vec<f64> = wanted.iter().enumerate().map(|(i, w)| w.abs() + sensitivity.get(i).copied().unwrap_or(0.0)).collect();
    let valid = out.valid.download_f32()?;
    let mut comparison = cx.compare(&got, &wanted, Some(&scale), Tolerance::WARP);
    let flips = valid.iter().zip(&want[3]).filter(|(&g, &w)| f64::from(g) != w).count();
    if flips > valid.len() / 1000 {
        comparison.passed = false;
    }
    Ok(comparison)
}

fn check_backward_src(cx: &mut CheckCx<'_>, dims: &[usize], scatter: Scatter) -> Result<Comparison> {
    let s = scene(cx, dims);
    let dwarped = cx.uniform(s.table.len() * s.c * s.h * s.w);
    let (src64, d64, dw64) = (check::to_f64(&s.src), check::to_f64(&s.idepth), check::to_f64(&dwarped));
    let batch = Batch { src: &src64, idepth: &d64, c: s.c, h: s.h, w: s.w };
    let (want, magnitude) = reference_backward_src(&batch, &s.table, &s.geometry, &dw64, s.factor(), s.views);
    if s.h * s.w <= 128 {
        // The warp is linear in src: finite differences of Σ dwarped·warped.
        check::finite_difference("warp_backward_src", &src64, &want, |src| {
            let b = Batch { src, idepth: &d64, c: s.c, h: s.h, w: s.w };
            reference(&b, &s.table, &s.geometry, s.factor())[0].iter().zip(&dw64).map(|(a, b)| a * b).sum()
        })?;
    }
    if scatter == Scatter::FloatAtomics && !cx.ctx.info().float32_atomic_add {
        return Err(Error::MissingFeature { kernel: "warp_backward_src_atomic_float".into(), feature: "shaderBufferFloat32AtomicAdd".into(), device: cx.ctx.info().name.clone() });
    }
    let (pairs, _, idepth) = s.tensors(cx.ctx)?;
    let dw = cx.ctx.tensor_from_f32(&[s.table.len(), s.c, s.h, s.w], &dwarped)?;
    let mut rec = cx.ctx.recorder()?;
    let dsrc = backward_src(&mut rec, &pairs, &[s.views, s.c, s.h, s.w], &idepth, &dw, s.scale, scatter)?;
    rec.submit()?;
    Ok(cx.compare(&dsrc.download_f32()?, &want, Some(&magnitude), Tolerance::WARP))
}

fn check_backward_depth(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let s = scene(cx, dims);
    let p = s.table.len();
    let (dwarped, dreproj) = (cx.uniform(p * s.c * s.h * s.w), cx.uniform(p * s.h * s.w));
    let (src64, d64, dw64, dr64) = (check::to_f64(&s.src), check::to_f64(&s.idepth), check::to_f64(&dwarped), check::to_f64(&dreproj));
    let batch = Batch { src: &src64, idepth: &d64, c: s.c, h: s.h, w: s.w };
    let (want, magnitude, kinks) = reference_backward_depth(&batch, &s.table, &s.geometry, &dw64, &dr64, s.factor(), s.views, 1e-3);
    // Central differences of each pixel's local loss, away from the kinks.
    let hw = s.h * s.w;
    let h = Tolerance::FINITE_DIFFERENCE_STEP;
    for t in 0..s.views {
        for px in (0..hw).filter(|&px| !kinks[t * hw + px]) {
            let d = d64[t * hw + px];
            let loss = |d| pixel_loss(&batch, &s.table, &s.geometry, &dw64, &dr64, t, px, d, s.factor());
            let numeric = (loss(d + h) - loss(d - h)) / (2.0 * h);
            let analytic = want[t * hw + px];
            if (numeric - analytic).abs() > 1e-4 * (1.0 + analytic.abs()) {
                return Err(Error::Internal(format!("warp_backward_depth: reference {analytic} vs finite differences {numeric} at view {t} pixel {px}")));
            }
        }
    }
    let (pairs, src, idepth) = s.tensors(cx.ctx)?;
    let dw = cx.ctx.tensor_from_f32(&[p, s.c, s.h, s.w], &dwarped)?;
    let dr = cx.ctx.tensor_from_f32(&[p, 1, s.h, s.w], &dreproj)?;
    let mut rec = cx.ctx.recorder()?;
    let didepth = backward_depth(&mut rec, &pairs, &src, &idepth, Some(&dw), Some(&dr), s.scale)?;
    rec.submit()?;
    let got = didepth.download_f32()?;
    // Away from kinks, where f32 and f64 may pick other taps, the gradients agree.
    let keep: Vec<usize> = (0..got.len()).filter(|&i| !kinks[i]).collect();
    let got: Vec<f32> = keep.iter().map(|&i| got[i]).collect();
    let want: Vec<f64> = keep.iter().map(|&i| want[i]).collect();
    let magnitude: Vec<f64> = keep.iter().map(|&i| magnitude[i]).collect();
    Ok(cx.compare(&got, &want, Some(&magnitude), Tolerance::WARP_GRADIENT))
}

/// (views, channels, full height, full width, scale)
const SCENES: &[&[usize]] = &[&[2, 1, 7, 13, 0], &[3, 3, 16, 24, 0], &[3, 2, 24, 40, 1], &[4, 16, 96, 288, 2], &[4, 32, 96, 288, 0]];
const SMALL_SCENES: &[&[usize]] = &[&[2, 1, 7, 13, 0], &[3, 3, 16, 24, 0], &[3, 2, 24, 40, 1], &[4, 8, 96, 288, 1]];

pub(crate) static CHECKS: &[Check] = &[
    Check { name: "warp", shapes: SCENES, run: check_forward },
    Check { name: "warp_backward_src_atomic_float", shapes: SMALL_SCENES, run: |cx, d| check_backward_src(cx, d, Scatter::FloatAtomics) },
    Check { name: "warp_backward_src_cas", shapes: SMALL_SCENES, run: |cx, d| check_backward_src(cx, d, Scatter::CompareAndSwap) },
    Check { name: "warp_backward_depth", shapes: SMALL_SCENES, run: check_backward_depth },
];

/// Golden op `inverse_depth_warp` (scale; src [1,C,H,W], idepth_t [1,1,H,W], K [3,3],
/// T_nt [4,4] → warped, reproj, valid).
pub(crate) fn golden(ctx: &Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let scale = case.param_usize("scale", Some(0))? as u32;
    let (src_dims, src) = case.input_f32("src")?;
    let (d_dims, d) = case.input_f32("idepth_t")?;
    let geometry = golden_geometry(case)?;
    let pairs = Pairs::new(ctx, vec![(0, 0)], vec![geometry])?;
    // One target and one source: both are view 0 of their own batch.
    let (src_t, d_t) = (ctx.tensor_from_f32(src_dims, src)?, ctx.tensor_from_f32(d_dims, d)?);
    if src_dims.len() != 4 || src_dims[0] != 1 {
        return Err(mismatch(&format!("golden case {}", case.name), "shape of `src`", "[1, C, H, W]", src_dims));
    }
    case.expect_dims("idepth_t", d_dims, &[1, 1, src_dims[2], src_dims[3]])?;
    let mut rec = ctx.recorder()?;
    let out = warp(&mut rec, &pairs, &src_t, &d_t, scale)?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    for (name, t) in [("warped", &out.warped), ("reproj", &out.reproj), ("valid", &out.valid)] {
        result.outputs.insert(name.into(), golden::Array::f32(t.dims(), t.download_f32()?));
    }
    Ok(result)
}

/// The pair geometry of a golden case: `K` [3,3] (full resolution, both views) and `T_nt` [4,4].
pub(crate) fn golden_geometry(case: &golden::GoldenCase) -> Result<PairGeometry> {
    let (k_dims, k) = case.input_f32("K")?;
    case.expect_dims("K", k_dims, &[3, 3])?;
    let (t_dims, t) = case.input_f32("T_nt")?;
    case.expect_dims("T_nt", t_dims, &[4, 4])?;
    let intrinsics = [k[0], k[4], k[2], k[5]].map(f64::from);
    Ok(PairGeometry { target: intrinsics, source: intrinsics, t_nt: std::array::from_fn(|i| std::array::from_fn(|j| f64::from(t[4 * i + j]))) })
}

/// MODEL.md's aggregation: all 12 ordered pairs of a 4-view location, a 64-channel map
/// at each of the 5 scales of a 96×288 view (forward warps, and with `backward`, the
/// backward to the source and to the depth).
pub(crate) static BENCHES: &[crate::check::bench::OpBench] = &[
    crate::check::bench::OpBench { name: "warp/12pairs_64ch_5scales", prepare: |ctx| bench_case(ctx, false) },
    crate::check::bench::OpBench { name: "warp_backward/12pairs_64ch_5scales", prepare: |ctx| bench_case(ctx, true) },
];

fn bench_case(ctx: &Context, backward: bool) -> Result<(crate::check::bench::Work, crate::check::bench::RecordRun)> {
    use crate::check::bench;
    let (views, c, h, w) = (4usize, 64usize, 96usize, 288usize);
    let k = [144.0, 144.0, 143.5, 47.5];
    let poses: Vec<[[f64; 4]; 4]> = (0..views)
        .map(|v| {
            let a = 0.02 * v as f64;
            [[a.cos(), 0.0, a.sin(), 0.2 * v as f64], [0.0, 1.0, 0.0, 0.0], [-a.sin(), 0.0, a.cos(), 0.0], [0.0, 0.0, 0.0, 1.0]]
        })
        .collect();
    let pairs = Pairs::all_ordered(ctx, 1, views, |_, t, n| PairGeometry { target: k, source: k, t_nt: relative(&poses[n], &poses[t]) })?;
    let mut levels = Vec::new();
    let mut bytes = 0.0;
    for s in 0..5u32 {
        let (hs, ws) = super::pyramid::level_size(h, w, s);
        let src = ctx.tensor_from_f32(&[views, c, hs, ws], &bench::inputs(views * c * hs * ws))?;
        let depth: Vec<f32> = bench::inputs(views * hs * ws).iter().map(|v| 0.3 + 0.1 * v).collect();
        let depth = ctx.tensor_from_f32(&[views, 1, hs, ws], &depth)?;
        let dwarped = ctx.tensor_from_f32(&[pairs.len(), c, hs, ws], &bench::inputs(pairs.len() * c * hs * ws))?;
        // Per pair and pixel: C values gathered (4 taps) and written.
        bytes += (pairs.len() * hs * ws * c * 4 * (4 + 1)) as f64 * if backward { 2.0 } else { 1.0 };
        levels.push((s, src, depth, dwarped));
    }
    let run: bench::RecordRun = Box::new(move |rec| {
        for (s, src, depth, dwarped) in &levels {
            if backward {
                backward_src(rec, &pairs, src.dims(), depth, dwarped, *s, Scatter::best(rec.device_info()))?;
                backward_depth(rec, &pairs, src, depth, Some(dwarped), None, *s)?;
            } else {
                warp(rec, &pairs, src, depth, *s)?;
            }
        }
        Ok(())
    });
    Ok((bench::Work::Bytes(bytes), run))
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
