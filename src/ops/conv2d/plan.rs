//! The plan of one pass of one conv on one device class: the variant choose.rs
//! picks, turned into the kernels it records, their specialization constants, push
//! constants and workgroups, and the steps around them (a subsample, chunk sums,
//! Winograd's transforms). A pure function of ([`DeviceClass`], shape, pass); plans are
//! made once per key and kept in a process-wide map ([`cached`]), so that what a layer
//! runs can be printed, and the launchers (launch.rs) only record them.

use super::choose::*;
use super::policy::{DeviceClass, SG_LANES};
use super::winograd::{self, WinogradPlan};
use super::{Conv2dShape, ConvPush, CH_BLOCK, GRAD_WEIGHT_MAX_BLOCK, GRAD_WEIGHT_OC_BLOCK, PX_BLOCK};
use crate::error::{Error, Result};
use crate::kernels::{ids, KernelId, Specialization};
use crate::ops::{loop_budget, LOOP_ITERATIONS_MAX};
use std::collections::HashMap;
use std::sync::{Arc, LazyLock, Mutex, PoisonError};

/// One direction of a conv.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Pass {
    Forward,
    GradInput,
    GradWeight,
}

impl Pass {
    pub const ALL: [Pass; 3] = [Pass::Forward, Pass::GradInput, Pass::GradWeight];

    pub fn name(self) -> &'static str {
        match self {
            Pass::Forward => "forward",
            Pass::GradInput => "grad-input",
            Pass::GradWeight => "grad-weight",
        }
    }
}

/// A variant of either family: the forward's kernels also run grad inputs (as the
/// transposed conv), the grad weight has its own.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Variant {
    Forward(ForwardVariant),
    GradWeight(GradWeightVariant),
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Variant::Forward(v) => v.fmt(f),
            Variant::GradWeight(v) => v.fmt(f),
        }
    }
}

/// What a plan is made for: the cache's key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PlanKey {
    pub class: DeviceClass,
    pub shape: Conv2dShape,
    pub pass: Pass,
    /// Whether the forward adds a bias (false for the gradients, which do not depend on it).
    pub bias: bool,
    /// A variant forced by kernel-test (`None`: the class's choice); one that cannot run
    /// the shape on the class runs as the plain kernel.
    pub forced: Option<Variant>,
}

/// How one pass of one conv runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvPlan {
    pub pass: Pass,
    pub shape: Conv2dShape,
    pub bias: bool,
    pub variant: Variant,
    pub route: Route,
}

/// The steps of a plan.
#[derive(Clone, Debug, PartialEq)]
pub enum Route {
    /// One kernel writes the result.
    Kernel(KernelLaunch),
    /// One kernel writes `chunks` partial sums of the result, which are then added (grad
    /// weights over many pixels).
    Chunked { launch: KernelLaunch, chunks: usize },
    /// A strided 1×1 conv as the stride-1 1×1 conv `inner` over its input picked every
    /// `stride` pixels (src/ops/subsample.rs): a subsample of x first (forward, grad
    /// weight), or a scatter of the grad input after.
    Subsampled { stride: usize, inner: Box<ConvPlan> },
    /// Winograd's transforms around a 1×1 conv's products (src/ops/conv2d/winograd.rs).
    Winograd(WinogradPlan),
}

/// One conv kernel's dispatch.
#[derive(Clone, Debug, PartialEq)]
pub struct KernelLaunch {
    pub kernel: KernelId,
    pub spec: Specialization,
    pub workgroups: usize,
    pub(super) push: ConvPush,
    /// The conv the kernel runs: the transposed conv of a grad input, a 1×1 grad weight
    /// over flattened images (the launcher reshapes x and dy to it), else the conv itself.
    pub(super) runs: Conv2dShape,
}

impl KernelLaunch {
    /// `spec`: the kernel's specialization constants by name.
    fn new(kernel: KernelId, spec: &[(&str, usize)], runs: &Conv2dShape, push: ConvPush, invocations: usize) -> Result<KernelLaunch> {
        let workgroups = invocations.div_ceil(kernel.info().workgroup_size[0] as usize);
        let spec: Vec<(&str, u32)> = spec.iter().map(|&(name, value)| (name, value as u32)).collect();
        Ok(KernelLaunch { kernel, spec: kernel.specialize(&spec)?, workgroups, push, runs: *runs })
    }
}

impl ConvPlan {
    /// The kernels the plan records with their specialization constants, in recording
    /// order, each loop over chunks of images once.
    pub fn kernels(&self) -> Vec<(KernelId, Specialization)> {
        let none = Specialization::default;
        match &self.route {
            Route::Kernel(l) => vec![(l.kernel, l.spec.clone())],
            Route::Chunked { launch, .. } => vec![(launch.kernel, launch.spec.clone()), (ids::SUM_CHUNKS, none())],
            Route::Subsampled { inner, .. } if self.pass == Pass::GradInput => {
                let mut kernels = inner.kernels();
                kernels.push((ids::SUBSAMPLE_BACKWARD, none()));
                kernels
            }
            Route::Subsampled { inner, .. } => [vec![(ids::SUBSAMPLE_FORWARD, none())], inner.kernels()].concat(),
            Route::Winograd(w) => w.kernels(),
        }
    }
}

impl std::fmt::Display for KernelLaunch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {:?} × {} workgroups", self.kernel.info().name, self.spec, self.workgroups)
    }
}

/// `variant: steps`, e.g. `rows px16 c16: conv2d_sg_rows_q16c2_nobias [3, 3, 1, 8, 1, 0, 3] × 432 workgroups`.
impl std::fmt::Display for ConvPlan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: ", self.variant)?;
        match &self.route {
            Route::Kernel(l) => write!(f, "{l}"),
            Route::Chunked { launch, chunks } => write!(f, "{launch} into {chunks} partial sums, added"),
            Route::Subsampled { stride, inner } if self.pass == Pass::GradInput => write!(f, "over every {stride}th pixel ({inner}), scattered back"),
            Route::Subsampled { stride, inner } => write!(f, "over every {stride}th pixel, subsampled ({inner})"),
            Route::Winograd(w) => write!(f, "{w}"),
        }
    }
}

/// The plan for `key`, made for it alone.
pub fn plan(key: &PlanKey) -> Result<ConvPlan> {
    let (class, s) = (&key.class, &key.shape);
    let wrong = |forced: Variant| Error::InvalidArgument(format!("conv2d {}: {forced} is no variant of this pass", key.pass.name()));
    match (key.pass, key.forced) {
        (Pass::Forward, None) => forward(class, s, key.bias, None),
        (Pass::Forward, Some(Variant::Forward(v))) => forward(class, s, key.bias, Some(v)),
        (Pass::GradInput, None) => grad_input(class, s, None),
        (Pass::GradInput, Some(Variant::Forward(v))) => grad_input(class, s, Some(v)),
        (Pass::GradWeight, None) => grad_weight(class, s, None),
        (Pass::GradWeight, Some(Variant::GradWeight(v))) => grad_weight(class, s, Some(v)),
        (_, Some(v)) => Err(wrong(v)),
    }
}

static PLANS: LazyLock<Mutex<HashMap<PlanKey, Arc<ConvPlan>>>> = LazyLock::new(Mutex::default);

/// The plan for `key`, made the first time it is asked for and kept for the process.
pub fn cached(key: &PlanKey) -> Result<Arc<ConvPlan>> {
    let plans = || PLANS.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(plan) = plans().get(key) {
        return Ok(Arc::clone(plan));
    }
    let made = Arc::new(plan(key)?);
    Ok(Arc::clone(plans().entry(*key).or_insert(made)))
}

/// The plan of `pass` of conv `shape` (with a bias where `bias`) on the device of `info`,
/// as the entry points run it.
pub fn plan_for(info: &crate::vk::DeviceInfo, shape: &Conv2dShape, pass: Pass, bias: bool) -> Result<Arc<ConvPlan>> {
    cached(&PlanKey { class: DeviceClass::of(info), shape: *shape, pass, bias: bias && pass == Pass::Forward, forced: None })
}

/// The forward: `forced` where it can run, else the class's choice.
pub(super) fn forward(class: &DeviceClass, s: &Conv2dShape, bias: bool, forced: Option<ForwardVariant>) -> Result<ConvPlan> {
    let op = "conv2d";
    let variant = match forced {
        Some(v) => usable_variant(class, s, v, false),
        None => forward_variant(class, s),
    };
    loop_budget(op, || format!("C_in/groups = {} with a {}x{} kernel ({variant})", s.cin_g(), s.kh, s.kw), reduction_loops(s, s.cin_g(), variant))?;
    let plan = |route| ConvPlan { pass: Pass::Forward, shape: *s, bias, variant: Variant::Forward(variant), route };
    if let ForwardVariant::Winograd { tile } = variant {
        return Ok(plan(Route::Winograd(winograd::plan_conv(class, s, None, bias, tile)?)));
    }
    let direct = strided_pointwise_fits(class, s);
    if let Some(sub) = subsampled_pointwise(class, s).filter(|_| variant == ForwardVariant::Pointwise && !direct) {
        let inner = forward(class, &sub, bias, Some(ForwardVariant::Pointwise))?;
        return Ok(plan(Route::Subsampled { stride: s.params.stride, inner: Box::new(inner) }));
    }
    let pick = |[with_bias, without]: [KernelId; 2]| if bias { with_bias } else { without };
    let (kernel, spec, invocations) = match variant {
        ForwardVariant::Plain => {
            let kernel = pick([ids::CONV2D_BIAS, ids::CONV2D_NOBIAS]);
            (kernel, Vec::new(), s.n * s.params.groups * s.cout_g().div_ceil(CH_BLOCK) * s.ho * s.wo.div_ceil(PX_BLOCK))
        }
        ForwardVariant::Rows { px, cpl } => {
            let Some(((Some(kernels), _), quads)) = rows_kernels_for(s, px, cpl) else {
                return Err(Error::Internal(format!("{op}: no two-row forward tile {px}x{cpl}")));
            };
            let tiles = s.n * s.params.groups * s.cout_g().div_ceil(SG_LANES * cpl) * s.ho.div_ceil(ROWS_OUT) * s.wo.div_ceil(px);
            (pick(kernels), rows_spec(class, s, 1, quads), tiles * SG_LANES)
        }
        ForwardVariant::Subgroup { px, cpl } => {
            let (with_bias, without) = subgroup_kernels(px, cpl).ok_or_else(|| Error::Internal(format!("{op}: no subgroup tile {px}x{cpl}")))?;
            let p = &s.params;
            let spec = vec![
                ("KH", s.kh),
                ("KW", s.kw),
                ("STRIDE", p.stride),
                ("DILATION", p.dilation),
                ("SUBGROUP_IS_CLUSTER", class.cluster_is_subgroup()),
                ("UPSAMPLE", 1),
                ("PARITY", 0),
            ];
            let tiles = s.n * p.groups * s.cout_g().div_ceil(SG_LANES * cpl) * s.ho * s.wo.div_ceil(px);
            (pick([with_bias, without]), spec, tiles * SG_LANES)
        }
        ForwardVariant::Pointwise => {
            let spec = vec![("SUBGROUP_IS_CLUSTER", class.cluster_is_subgroup()), ("STRIDE", s.params.stride)];
            (pick([ids::CONV2D_1X1_BIAS, ids::CONV2D_1X1_NOBIAS]), spec, pointwise_tiles(s, s.ho * s.wo) * SG_LANES)
        }
        ForwardVariant::ToOne => {
            let rows = if s.kh == 1 { 1 } else { TO_ONE_ROWS };
            let quads = if s.kh == 1 { s.h * s.w / 4 } else { s.h.div_ceil(rows) * s.w / 4 };
            (pick([ids::CONV2D_TO_ONE_BIAS, ids::CONV2D_TO_ONE_NOBIAS]), vec![("K", s.kh), ("ROWS", rows)], s.n * quads)
        }
        ForwardVariant::Winograd { .. } => unreachable!("planned above"),
    };
    Ok(plan(Route::Kernel(KernelLaunch::new(kernel, &spec, s, s.push(), invocations)?)))
}

/// The grad input: as the transposed conv where it has one and a variant other than
/// the plain kernel runs it ([`grad_input_variant`]), else the plain gather kernel.
pub(super) fn grad_input(class: &DeviceClass, s: &Conv2dShape, forced: Option<ForwardVariant>) -> Result<ConvPlan> {
    let op = "conv2d_grad_input";
    // A stride-2 1×1 conv whose dx the transposed 1×1 kernel writes whole runs through it
    // (below); other strided 1×1 convs as a subsample and a 1×1 conv: the 1×1 conv's
    // grad input, scattered back with zeros between.
    let strided_pointwise = matches!(forced, None | Some(ForwardVariant::Pointwise)) && strided_pointwise_grad_input_fits(class, s);
    if let Some(sub) = grad_input_subsampled(class, s, forced).filter(|_| !strided_pointwise) {
        let inner = grad_input(class, &sub, Some(ForwardVariant::Pointwise))?;
        return Ok(ConvPlan { pass: Pass::GradInput, shape: *s, bias: false, variant: inner.variant, route: Route::Subsampled { stride: s.params.stride, inner: Box::new(inner) } });
    }
    let plan = |variant, route| ConvPlan { pass: Pass::GradInput, shape: *s, bias: false, variant: Variant::Forward(variant), route };
    if let Some(t) = transposed(s) {
        let variant = if strided_pointwise { ForwardVariant::Pointwise } else { grad_input_variant(class, s, &t, forced) };
        if variant != ForwardVariant::Plain {
            let what = || format!("C_out/groups = {} with a {}x{} kernel ({variant})", s.cout_g(), s.kh, s.kw);
            loop_budget(op, what, reduction_loops(&t, t.cin_g(), variant))?;
        }
        let transposed_launch =
            |kernel, spec: &[_], invocations| Ok(plan(variant, Route::Kernel(KernelLaunch::new(kernel, spec, &t, t.push(), invocations)?)));
        match variant {
            ForwardVariant::Winograd { tile } => return Ok(plan(variant, Route::Winograd(winograd::plan_conv(class, &t, Some(s), false, tile)?))),
            ForwardVariant::Pointwise => {
                // Tiles over dy's pixels (at stride 1 also dx's); at stride 2 (`STRIDE`) the
                // kernel writes them to dx's even rows and columns, zeros between.
                let spec = [("SUBGROUP_IS_CLUSTER", class.cluster_is_subgroup()), ("STRIDE", s.params.stride)];
                return transposed_launch(ids::CONV2D_1X1_T, &spec, pointwise_tiles(&t, t.h * t.w) * SG_LANES);
            }
            ForwardVariant::Rows { px, cpl } => {
                let Some(((_, kernel), quads)) = rows_kernels_for(&t, px, cpl) else {
                    return Err(Error::Internal(format!("{op}: no two-row tile {px}x{cpl}")));
                };
                let tiles = t.n * t.params.groups * t.cout_g().div_ceil(SG_LANES * cpl) * t.ho.div_ceil(ROWS_OUT) * t.wo.div_ceil(px);
                return transposed_launch(kernel, &rows_spec(class, &t, s.params.stride, quads), tiles * SG_LANES);
            }
            ForwardVariant::Subgroup { px, cpl } => {
                let kernel = match (px, cpl) {
                    (8, 2) => ids::CONV2D_SG_T8C2,
                    (8, 4) => ids::CONV2D_SG_T8C4,
                    (32, 1) => ids::CONV2D_SG_T32C1,
                    (32, 2) => ids::CONV2D_SG_T32C2,
                    _ => ids::CONV2D_SG_T32C4,
                };
                // The transposed conv of a strided one: stride 1 over dy upsampled by the stride.
                let spec = [
                    ("KH", t.kh),
                    ("KW", t.kw),
                    ("STRIDE", 1),
                    ("DILATION", t.params.dilation),
                    ("SUBGROUP_IS_CLUSTER", class.cluster_is_subgroup()),
                    ("UPSAMPLE", s.params.stride),
                    ("PARITY", t.params.padding % 2),
                ];
                let tiles = t.n * t.params.groups * t.cout_g().div_ceil(SG_LANES * cpl) * t.ho * t.wo.div_ceil(px);
                return transposed_launch(kernel, &spec, tiles * SG_LANES);
            }
            ForwardVariant::Plain | ForwardVariant::ToOne => {}
        }
    }
    let what = || format!("C_out/groups = {} with a {}x{} kernel", s.cout_g(), s.kh, s.kw);
    loop_budget(op, what, reduction_loops(s, s.cout_g(), ForwardVariant::Plain))?;
    let blocks = s.n * s.params.groups * s.cin_g().div_ceil(CH_BLOCK) * s.h * s.w.div_ceil(PX_BLOCK);
    // The stride is a specialization constant of the kernel.
    let launch = KernelLaunch::new(ids::CONV2D_GRAD_INPUT, &[("STRIDE", s.params.stride)], s, s.push(), blocks)?;
    Ok(plan(ForwardVariant::Plain, Route::Kernel(launch)))
}

/// The grad weight: `forced` where it can run, else the class's choice, for what runs
/// (a strided 1×1 over its subsampled input, a 1×1 over flattened images).
pub(super) fn grad_weight(class: &DeviceClass, s: &Conv2dShape, forced: Option<GradWeightVariant>) -> Result<ConvPlan> {
    // A strided 1×1 conv: the grad weight of a stride-1 1×1 conv over the subsampled x.
    if let Some(sub) = grad_weight_subsampled(class, s).filter(|_| forced.is_none()) {
        let inner = grad_weight(class, &sub, None)?;
        return Ok(ConvPlan { pass: Pass::GradWeight, shape: *s, bias: false, variant: inner.variant, route: Route::Subsampled { stride: s.params.stride, inner: Box::new(inner) } });
    }
    let runs = flattened_pointwise(s).unwrap_or(*s);
    let variant = match forced {
        Some(v) => usable_grad_weight(class, &runs, v),
        None => grad_weight_variant(class, &runs),
    };
    let route = match variant {
        GradWeightVariant::Winograd { tile } => Route::Winograd(winograd::plan_grad_weight(class, &runs, tile)?),
        GradWeightVariant::ToOne => to_one_grad_weight(class, &runs)?,
        GradWeightVariant::Subgroup { px, cpl } => subgroup_grad_weight(class, &runs, px, cpl)?,
        GradWeightVariant::Plain => plain_grad_weight(class, &runs)?,
    };
    Ok(ConvPlan { pass: Pass::GradWeight, shape: *s, bias: false, variant: Variant::GradWeight(variant), route })
}

/// One kernel over `chunks` chunks: partial sums where there are several.
fn chunked(launch: KernelLaunch, chunks: usize) -> Route {
    if chunks == 1 { Route::Kernel(launch) } else { Route::Chunked { launch, chunks } }
}

/// conv2d_to_one_grad_weight.comp: blocks of input channels × chunks of the pixels.
fn to_one_grad_weight(class: &DeviceClass, s: &Conv2dShape) -> Result<Route> {
    let op = "conv2d_grad_weight";
    let kernel = ids::CONV2D_TO_ONE_GRAD_WEIGHT;
    let wg = kernel.info().workgroup_size[0] as usize;
    let (cblocks, quads) = (s.c_in.div_ceil(TO_ONE_GW_CHANNELS), s.n * s.h * s.w / 4);
    let busy = class.policy.to_one_grad_weight_workgroups.div_ceil(cblocks).min(quads / (wg * TO_ONE_GW_QUADS_MIN));
    let chunks = busy.max(quads.div_ceil(wg * LOOP_ITERATIONS_MAX / 2)).max(1);
    loop_budget(op, || format!("N·h·w = {} pixels ({})", 4 * quads, GradWeightVariant::ToOne), quads.div_ceil(chunks * wg) + 10)?;
    chunk_bounds_fit(op, quads, chunks)?;
    let push = ConvPush { chunks: chunks as u32, ..s.push() };
    Ok(chunked(KernelLaunch::new(kernel, &[], s, push, cblocks * chunks * wg)?, chunks))
}

/// conv2d_grad_weight_sg.comp with tiles of `px` pixels × 8·`cpl` output channels.
fn subgroup_grad_weight(class: &DeviceClass, s: &Conv2dShape, px: usize, cpl: usize) -> Result<Route> {
    let op = "conv2d_grad_weight";
    let tiling = GradWeightTiling::new(&class.policy, s, px, cpl);
    chunk_bounds_fit(op, s.n * s.ho * s.wo.div_ceil(px), tiling.chunks)?;
    let kernel = grad_weight_kernel(px, cpl).ok_or_else(|| Error::Internal(format!("{op}: no subgroup tile {px}x{cpl}")))?;
    let p = &s.params;
    // dy read four pixels a fetch where its rows are whole quads.
    let dy_quads = s.wo.is_multiple_of(4);
    let spec = [
        ("KW", s.kw),
        ("STRIDE", p.stride),
        ("DILATION", p.dilation),
        ("SUBGROUP_IS_CLUSTER", class.cluster_is_subgroup()),
        ("ROWS", tiling.rows),
        ("DY_QUADS", usize::from(dy_quads)),
    ];
    let push = ConvPush { chunks: tiling.chunks as u32, ..s.push() };
    Ok(chunked(KernelLaunch::new(kernel, &spec, s, push, tiling.clusters(s) * SG_LANES)?, tiling.chunks))
}

/// conv2d_grad_weight.comp: a block per (block of output channels, `cis` input channels
/// of the group, `rows` kernel rows), `split` invocations per block; stride, kernel
/// width, rows, split and cis are specialization constants.
fn plain_grad_weight(class: &DeviceClass, s: &Conv2dShape) -> Result<Route> {
    let op = "conv2d_grad_weight";
    let rows = if GRAD_WEIGHT_OC_BLOCK * s.kh * s.kw <= GRAD_WEIGHT_MAX_BLOCK { s.kh } else { 1 };
    let fit = GRAD_WEIGHT_MAX_BLOCK / (GRAD_WEIGHT_OC_BLOCK * rows * s.kw);
    let cis = [8, 4, 2].into_iter().find(|&c| c <= fit && c <= s.cin_g()).unwrap_or(1);
    let blocks = s.params.groups * s.cout_g().div_ceil(GRAD_WEIGHT_OC_BLOCK) * s.cin_g().div_ceil(cis) * (s.kh / rows);
    let split = grad_weight_split(s.n * s.ho * s.wo);
    let wg = ids::CONV2D_GRAD_WEIGHT.info().workgroup_size[0] as usize;
    let shared_bytes = GRAD_WEIGHT_OC_BLOCK * cis * rows * s.kw * wg * 4;
    let limit = class.max_shared_memory_bytes as usize;
    if shared_bytes > limit {
        return Err(Error::InvalidArgument(format!(
            "{op}: a kernel {} wide needs {shared_bytes} bytes of workgroup memory, more than the device's {limit}",
            s.kw
        )));
    }
    let positions = (s.n * s.ho * s.wo).div_ceil(split);
    loop_budget(op, || format!("N·ho·wo = {} output positions", s.n * s.ho * s.wo), positions * (cis * (rows * (s.kw + 1) + 1) + 2) + 1)?;
    let spec = [("STRIDE", s.params.stride), ("KW", s.kw), ("ROWS", rows), ("SPLIT", split), ("CIS", cis)];
    // `split` invocations a block: the kernel's workgroups take wg / split blocks each.
    Ok(Route::Kernel(KernelLaunch::new(ids::CONV2D_GRAD_WEIGHT, &spec, s, s.push(), blocks * split)?))
}
