//! 2-D convolution, NCHW f32, with PyTorch's semantics: weight `[C_out, C_in/groups,
//! kh, kw]`, optional bias `[C_out]`, stride, zero padding, dilation and groups
//! (grouped and depthwise included),
//! `y[b, o, oy, ox] = bias[o] + Σ_{ci, ky, kx} weight[o, ci, ky, kx] ·
//! x[b, g·C_in/groups + ci, oy·stride − padding + ky·dilation, ox·stride − padding + kx·dilation]`
//! with `g = o / (C_out/groups)`, and its backward as three gathers (input, weight,
//! bias), deterministic and without atomics.
//!
//! Here the shape, the params and the entry points. Each entry point asks for the
//! plan of its pass ([`plan::cached`]: made once per device class, shape and pass) and
//! records it: choose.rs picks the variant for a [`DeviceClass`] under its [`Policy`]
//! (policy.rs), plan.rs turns it into kernels and workgroups, launch.rs (and
//! winograd.rs for Winograd's transforms) binds the tensors. reference.rs holds the f64
//! references, checks.rs (the `dev` feature) kernel-test's rows, the golden op and the benches.

use crate::autograd::{Backward, Tape, Var};
use crate::error::{mismatch, Error, Result};
use crate::kernels::ids;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

#[cfg(feature = "dev")]
pub mod checks;
mod choose;
mod launch;
pub mod plan;
mod policy;
mod reference;
#[cfg(test)]
pub(crate) mod tests;
mod winograd;

pub use choose::{forward_variant, grad_weight_variant, shuffle_variant, ForwardVariant, GradWeightVariant, GRAD_WEIGHT_TILES, ROWS_TILES, ROWS_WIDE_TILES, SUBGROUP_TILES};
pub use plan::{plan_for, ConvPlan, Pass, PlanKey, Variant};
pub use policy::{DeviceClass, Policy};
pub use reference::*;

/// Output (or input) channels × pixels of a row that one invocation of the forward and
/// grad-input kernels computes (`CH_BLOCK`, `PX_BLOCK` in kernels/include/conv2d.glsl),
/// and output channels of a grad-weight block (`OC_BLOCK` in conv2d_grad_weight.comp).
const CH_BLOCK: usize = 8;
const PX_BLOCK: usize = 8;
const GRAD_WEIGHT_OC_BLOCK: usize = 4;
/// Most weights that one grad-weight invocation accumulates (OC_BLOCK × input channels
/// × rows × kw): it takes all kernel rows (kh) where they fit, one row otherwise, and
/// as many input channels (1, 2, 4 or 8) as fit then.
const GRAD_WEIGHT_MAX_BLOCK: usize = 36;

/// Stride, zero padding (the same on all four sides), dilation and groups.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Conv2dParams {
    pub stride: usize,
    pub padding: usize,
    pub dilation: usize,
    pub groups: usize,
}

impl Default for Conv2dParams {
    fn default() -> Self {
        Conv2dParams { stride: 1, padding: 0, dilation: 1, groups: 1 }
    }
}

impl Conv2dParams {
    /// The network's convention: padding = k/2 (same size at stride 1, exact halving at
    /// stride 2 for odd k and even sides), no dilation, no groups.
    pub fn same(kernel: usize, stride: usize) -> Conv2dParams {
        Conv2dParams { stride, padding: kernel / 2, ..Conv2dParams::default() }
    }
}

/// The validated geometry of a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Conv2dShape {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub kh: usize,
    pub kw: usize,
    pub ho: usize,
    pub wo: usize,
    pub params: Conv2dParams,
}

/// Largest padded extent or dilated kernel the kernels' i32 index arithmetic allows.
const MAX_EXTENT: usize = 1 << 30;

fn dims4(op: &str, what: &str, dims: &[usize]) -> Result<[usize; 4]> {
    dims.try_into().map_err(|_| mismatch(op, &format!("rank of {what}"), 4usize, format!("{} (shape {dims:?})", dims.len())))
}

impl Conv2dShape {
    /// Validates the input shape `[N, C_in, H, W]`, the weight shape `[C_out,
    /// C_in/groups, kh, kw]` and the params, and derives the output size.
    pub fn new(op: &str, x: &[usize], weight: &[usize], params: Conv2dParams) -> Result<Conv2dShape> {
        let [n, c_in, h, w] = dims4(op, "input x [N, C_in, H, W]", x)?;
        let [c_out, cin_g, kh, kw] = dims4(op, "weight [C_out, C_in/groups, kh, kw]", weight)?;
        let Conv2dParams { stride, padding, dilation, groups } = params;
        for (name, v) in [("stride", stride), ("dilation", dilation), ("groups", groups)] {
            if v == 0 || v >= MAX_EXTENT {
                return Err(mismatch(op, name, format!("1..{MAX_EXTENT}"), v));
            }
        }
        if c_in % groups != 0 {
            return Err(mismatch(op, "groups", format!("a divisor of the input channels C_in = {c_in}"), groups));
        }
        if c_out % groups != 0 {
            return Err(mismatch(op, "groups", format!("a divisor of the output channels C_out = {c_out} (weight dim 0)"), groups));
        }
        if cin_g != c_in / groups {
            return Err(mismatch(
                op,
                "weight dim 1 (C_in/groups)",
                format!("{} (C_in {c_in} / groups {groups})", c_in / groups),
                format!("{cin_g} (weight shape {weight:?})"),
            ));
        }
        if padding >= MAX_EXTENT || h + 2 * padding >= MAX_EXTENT || w + 2 * padding >= MAX_EXTENT {
            return Err(mismatch(op, "padding", format!("padded sides below {MAX_EXTENT}"), padding));
        }
        let span = |k: usize| (k - 1).checked_mul(dilation).filter(|&s| s < MAX_EXTENT).map(|s| s + 1);
        let (Some(span_h), Some(span_w)) = (span(kh), span(kw)) else {
            return Err(mismatch(op, "dilated kernel size", format!("below {MAX_EXTENT}"), format!("{kh}x{kw} dilated by {dilation}")));
        };
        if span_h > h + 2 * padding || span_w > w + 2 * padding {
            return Err(Error::InvalidArgument(format!(
                "{op}: the kernel {kh}x{kw} (dilation {dilation}, spanning {span_h}x{span_w}) is larger than the padded input \
                 {}x{} (input {h}x{w}, padding {padding}): the output would be empty",
                h + 2 * padding,
                w + 2 * padding
            )));
        }
        let ho = (h + 2 * padding - span_h) / stride + 1;
        let wo = (w + 2 * padding - span_w) / stride + 1;
        Ok(Conv2dShape { n, c_in, h, w, c_out, kh, kw, ho, wo, params })
    }

    pub fn x_dims(&self) -> [usize; 4] {
        [self.n, self.c_in, self.h, self.w]
    }

    pub fn weight_dims(&self) -> [usize; 4] {
        [self.c_out, self.cin_g(), self.kh, self.kw]
    }

    pub fn y_dims(&self) -> [usize; 4] {
        [self.n, self.c_out, self.ho, self.wo]
    }

    pub fn cin_g(&self) -> usize {
        self.c_in / self.params.groups
    }

    pub fn cout_g(&self) -> usize {
        self.c_out / self.params.groups
    }

    /// Multiply-adds of the forward (also of each of grad-input and grad-weight).
    pub fn macs(&self) -> f64 {
        (self.n * self.c_out * self.ho * self.wo) as f64 * (self.cin_g() * self.kh * self.kw) as f64
    }

    fn push(&self) -> ConvPush {
        let u = |v: usize| v as u32;
        ConvPush {
            n: u(self.n),
            c_in: u(self.c_in),
            h: u(self.h),
            w: u(self.w),
            c_out: u(self.c_out),
            ho: u(self.ho),
            wo: u(self.wo),
            kh: u(self.kh),
            kw: u(self.kw),
            stride: u(self.params.stride),
            padding: u(self.params.padding),
            dilation: u(self.params.dilation),
            cin_g: u(self.cin_g()),
            cout_g: u(self.cout_g()),
            groups: u(self.params.groups),
            chunks: 1,
        }
    }
}

crate::push_constants! {
    /// Push constants of every conv2d kernel (`Push` in kernels/include/conv2d.glsl).
    #[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    struct ConvPush for
        CONV2D_BIAS, CONV2D_NOBIAS, CONV2D_1X1_BIAS, CONV2D_1X1_NOBIAS, CONV2D_1X1_T, CONV2D_GRAD_BIAS,
        CONV2D_GRAD_INPUT, CONV2D_GRAD_WEIGHT, CONV2D_TO_ONE_BIAS, CONV2D_TO_ONE_NOBIAS,
        CONV2D_TO_ONE_GRAD_WEIGHT, CONV2D_GRAD_WEIGHT_SG_P8C1, CONV2D_GRAD_WEIGHT_SG_P8C2,
        CONV2D_GRAD_WEIGHT_SG_P8C4, CONV2D_GRAD_WEIGHT_SG_P32C1, CONV2D_GRAD_WEIGHT_SG_P32C2,
        CONV2D_GRAD_WEIGHT_SG_P32C4, CONV2D_SG_P8C2_BIAS, CONV2D_SG_P8C2_NOBIAS, CONV2D_SG_P8C4_BIAS,
        CONV2D_SG_P8C4_NOBIAS, CONV2D_SG_P32C1_BIAS, CONV2D_SG_P32C1_NOBIAS, CONV2D_SG_P32C2_BIAS,
        CONV2D_SG_P32C2_NOBIAS, CONV2D_SG_P32C4_BIAS, CONV2D_SG_P32C4_NOBIAS, CONV2D_SG_T8C2,
        CONV2D_SG_T8C4, CONV2D_SG_T32C1, CONV2D_SG_T32C2, CONV2D_SG_T32C4, CONV2D_SG_ROWS_P16C2_BIAS,
        CONV2D_SG_ROWS_P16C2_NOBIAS, CONV2D_SG_ROWS_P16C3_BIAS, CONV2D_SG_ROWS_P16C3_NOBIAS,
        CONV2D_SG_ROWS_P16C4_BIAS, CONV2D_SG_ROWS_P16C4_NOBIAS, CONV2D_SG_ROWS_Q16C2_BIAS,
        CONV2D_SG_ROWS_Q16C2_NOBIAS, CONV2D_SG_ROWS_Q16C3_BIAS, CONV2D_SG_ROWS_Q16C3_NOBIAS,
        CONV2D_SG_ROWS_Q16C4_BIAS, CONV2D_SG_ROWS_Q16C4_NOBIAS, CONV2D_SG_ROWS_T16C2,
        CONV2D_SG_ROWS_T16C3, CONV2D_SG_ROWS_T16C4, CONV2D_SG_ROWS_T32C2, CONV2D_SG_ROWS_T32C3,
        CONV2D_SG_ROWS_T32C4, CONV2D_SG_ROWS_TQ16C2, CONV2D_SG_ROWS_TQ16C3, CONV2D_SG_ROWS_TQ16C4,
        CONV2D_SG_ROWS_TQ32C2, CONV2D_SG_ROWS_TQ32C3, CONV2D_SG_ROWS_TQ32C4
    {
        n: u32,
        c_in: u32,
        h: u32,
        w: u32,
        c_out: u32,
        ho: u32,
        wo: u32,
        kh: u32,
        kw: u32,
        stride: u32,
        padding: u32,
        dilation: u32,
        cin_g: u32,
        cout_g: u32,
        groups: u32,
        /// Chunks of output rows of the subgroup grad-weight kernel (a push constant, not a
        /// specialization constant, so that it makes no new pipelines); 1 elsewhere.
        chunks: u32,
    }
}

fn expect_dims(op: &str, what: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    t.expect_dtype(op, DType::F32)?;
    if t.dims() != want {
        return Err(mismatch(op, &format!("shape of {what}"), format!("{want:?}"), format!("{:?}", t.dims())));
    }
    Ok(())
}

/// The cached plan of `pass` of conv `s` on the recorder's device.
fn plan_of(rec: &Recorder<'_>, s: &Conv2dShape, pass: Pass, bias: bool, forced: Option<Variant>) -> Result<std::sync::Arc<ConvPlan>> {
    plan::cached(&PlanKey { class: DeviceClass::of(rec.device_info()), shape: *s, pass, bias, forced })
}

/// `y = conv2d(x, weight) + bias` into `y` of shape `[N, C_out, ho, wo]`.
pub fn forward_into(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, params: Conv2dParams, y: &Tensor) -> Result<()> {
    forward_into_variant(rec, x, weight, bias, params, y, None)
}

/// As [`forward_into`] with the variant forced (`None`: [`forward_variant`]'s); a
/// subgroup variant that cannot run the shape on the device runs as the plain one.
pub fn forward_into_variant(
    rec: &mut Recorder<'_>,
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    params: Conv2dParams,
    y: &Tensor,
    variant: Option<ForwardVariant>,
) -> Result<()> {
    let op = "conv2d";
    let s = Conv2dShape::new(op, x.dims(), weight.dims(), params)?;
    x.expect_dtype(op, DType::F32)?;
    weight.expect_dtype(op, DType::F32)?;
    expect_dims(op, "output y", y, &s.y_dims())?;
    if let Some(b) = bias {
        expect_dims(op, "bias [C_out]", b, &[s.c_out])?;
    }
    let plan = plan_of(rec, &s, Pass::Forward, bias.is_some(), variant.map(Variant::Forward))?;
    launch::forward(rec, &plan, x, weight, bias, y)
}

pub fn forward(rec: &mut Recorder<'_>, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, params: Conv2dParams) -> Result<Tensor> {
    let s = Conv2dShape::new("conv2d", x.dims(), weight.dims(), params)?;
    let y = rec.tensor(&s.y_dims(), DType::F32)?;
    forward_into(rec, x, weight, bias, params, &y)?;
    Ok(y)
}

/// `dx` (shape of the forward's input) from the upstream gradient `dy` and the weight.
pub fn grad_input_into(rec: &mut Recorder<'_>, dy: &Tensor, weight: &Tensor, params: Conv2dParams, dx: &Tensor) -> Result<()> {
    grad_input_into_variant(rec, dy, weight, params, dx, None)
}

/// As [`grad_input_into`] with the variant forced (`None`: the one the transposed
/// shape gets from [`forward_variant`]); shapes without a transposed form, or whose
/// variant cannot run, run the plain gather kernel.
pub fn grad_input_into_variant(
    rec: &mut Recorder<'_>,
    dy: &Tensor,
    weight: &Tensor,
    params: Conv2dParams,
    dx: &Tensor,
    variant: Option<ForwardVariant>,
) -> Result<()> {
    let op = "conv2d_grad_input";
    let s = Conv2dShape::new(op, dx.dims(), weight.dims(), params)?;
    dx.expect_dtype(op, DType::F32)?;
    weight.expect_dtype(op, DType::F32)?;
    expect_dims(op, "upstream gradient dy", dy, &s.y_dims())?;
    let plan = plan_of(rec, &s, Pass::GradInput, false, variant.map(Variant::Forward))?;
    launch::grad_input(rec, &plan, dy, weight, dx)
}

/// As [`grad_input_into`]; `x_dims` is the forward's input shape (with stride 2 several
/// input sizes give the same output size).
pub fn grad_input(rec: &mut Recorder<'_>, dy: &Tensor, weight: &Tensor, params: Conv2dParams, x_dims: &[usize]) -> Result<Tensor> {
    Conv2dShape::new("conv2d_grad_input", x_dims, weight.dims(), params)?;
    let dx = rec.tensor(x_dims, DType::F32)?;
    grad_input_into(rec, dy, weight, params, &dx)?;
    Ok(dx)
}

/// `dweight` (shape of the weight) from the forward's input `x` and `dy`.
pub fn grad_weight_into(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, params: Conv2dParams, dweight: &Tensor) -> Result<()> {
    grad_weight_into_variant(rec, x, dy, params, dweight, None)
}

/// As [`grad_weight_into`] with the variant forced (`None`: [`grad_weight_variant`]'s);
/// a subgroup variant that cannot run the shape on the device runs as the plain one.
pub fn grad_weight_into_variant(
    rec: &mut Recorder<'_>,
    x: &Tensor,
    dy: &Tensor,
    params: Conv2dParams,
    dweight: &Tensor,
    variant: Option<GradWeightVariant>,
) -> Result<()> {
    let op = "conv2d_grad_weight";
    let s = Conv2dShape::new(op, x.dims(), dweight.dims(), params)?;
    x.expect_dtype(op, DType::F32)?;
    dweight.expect_dtype(op, DType::F32)?;
    expect_dims(op, "upstream gradient dy", dy, &s.y_dims())?;
    let plan = plan_of(rec, &s, Pass::GradWeight, false, variant.map(Variant::GradWeight))?;
    launch::grad_weight(rec, &plan, x, dy, dweight)
}

pub fn grad_weight(rec: &mut Recorder<'_>, x: &Tensor, dy: &Tensor, params: Conv2dParams, weight_dims: &[usize]) -> Result<Tensor> {
    Conv2dShape::new("conv2d_grad_weight", x.dims(), weight_dims, params)?;
    let dweight = rec.tensor(weight_dims, DType::F32)?;
    grad_weight_into(rec, x, dy, params, &dweight)?;
    Ok(dweight)
}

/// `dbias[o] = Σ_{b, y, x} dy[b, o, y, x]` into `dbias` of shape `[C_out]`.
pub fn grad_bias_into(rec: &mut Recorder<'_>, dy: &Tensor, dbias: &Tensor) -> Result<()> {
    let op = "conv2d_grad_bias";
    let [n, c_out, ho, wo] = dims4(op, "upstream gradient dy [N, C_out, ho, wo]", dy.dims())?;
    dy.expect_dtype(op, DType::F32)?;
    expect_dims(op, "dbias [C_out]", dbias, &[c_out])?;
    // One workgroup per output channel, each invocation adding every 64th value of each
    // of the N planes.
    let wg = ids::CONV2D_GRAD_BIAS.info().workgroup_size[0] as usize;
    super::loop_budget(op, || format!("N = {n} planes of ho·wo = {}", ho * wo), n * ((ho * wo).div_ceil(wg) + 1) + 1)?;
    // The kernel reads n, c_out, ho and wo only.
    let (n, c_out, ho, wo) = (n as u32, c_out as u32, ho as u32, wo as u32);
    let push = ConvPush { n, c_out, ho, wo, ..bytemuck::Zeroable::zeroed() };
    let grid = super::grid(rec, u64::from(c_out))?;
    rec.dispatch(ids::CONV2D_GRAD_BIAS, &[dy, dbias], bytemuck::bytes_of(&push), grid)
}

pub fn grad_bias(rec: &mut Recorder<'_>, dy: &Tensor) -> Result<Tensor> {
    let [_, c_out, _, _] = dims4("conv2d_grad_bias", "upstream gradient dy [N, C_out, ho, wo]", dy.dims())?;
    let dbias = rec.tensor(&[c_out], DType::F32)?;
    grad_bias_into(rec, dy, &dbias)?;
    Ok(dbias)
}


struct Conv2dBackward {
    x: Tensor,
    weight: Tensor,
    params: Conv2dParams,
}

impl Backward for Conv2dBackward {
    fn backward(&self, rec: &mut Recorder<'_>, dy: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        let dx = if needs[0] { Some(grad_input(rec, dy, &self.weight, self.params, self.x.dims())?) } else { None };
        let dw = if needs[1] { Some(grad_weight(rec, &self.x, dy, self.params, self.weight.dims())?) } else { None };
        let mut grads = vec![dx, dw];
        if needs.len() == 3 {
            grads.push(if needs[2] { Some(grad_bias(rec, dy)?) } else { None });
        }
        Ok(grads)
    }
}

/// conv2d on the tape (inputs x, weight and, if given, bias).
pub fn conv2d_var(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, weight: &Var, bias: Option<&Var>, params: Conv2dParams) -> Result<Var> {
    let y = forward(rec, x.value(), weight.value(), bias.map(Var::value), params)?;
    let mut inputs = vec![x, weight];
    inputs.extend(bias);
    Ok(tape.record(&inputs, y, || Conv2dBackward { x: x.value().clone(), weight: weight.value().clone(), params }))
}

#[cfg(test)]
mod shape_tests {
    use super::*;

    fn error(x: &[usize], weight: &[usize], params: Conv2dParams) -> String {
        match Conv2dShape::new("conv2d", x, weight, params) {
            Ok(s) => panic!("expected an error for x {x:?}, weight {weight:?}, {params:?}; got {s:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn impossible_shapes_and_params_are_clear_errors() {
        let p = Conv2dParams::default();
        let e = error(&[1, 6, 8, 8], &[4, 1, 3, 3], Conv2dParams { groups: 4, ..p });
        assert!(e.contains("groups") && e.contains("C_in = 6"), "{e}");
        let e = error(&[1, 4, 8, 8], &[6, 1, 3, 3], Conv2dParams { groups: 4, ..p });
        assert!(e.contains("groups") && e.contains("C_out = 6"), "{e}");
        let e = error(&[1, 4, 8, 8], &[6, 4, 3, 3], Conv2dParams { groups: 2, ..p });
        assert!(e.contains("weight dim 1") && e.contains("expected 2"), "{e}");
        let e = error(&[1, 4, 5, 8], &[6, 4, 7, 7], Conv2dParams { padding: 0, ..p });
        assert!(e.contains("larger than the padded input"), "{e}");
        let e = error(&[1, 4, 5, 8], &[6, 4, 3, 3], Conv2dParams { dilation: 3, ..p });
        assert!(e.contains("larger than the padded input"), "{e}");
        for (name, bad) in [("stride", Conv2dParams { stride: 0, ..p }), ("groups", Conv2dParams { groups: 0, ..p })] {
            assert!(error(&[1, 4, 8, 8], &[6, 4, 3, 3], bad).contains(name));
        }
        assert!(error(&[4, 8, 8], &[6, 4, 3, 3], p).contains("rank of input"));
        assert!(error(&[1, 4, 8, 8], &[6, 4, 3], p).contains("rank of weight"));
    }

    #[test]
    fn output_sizes_follow_pytorch() {
        let s = |x: [usize; 4], k: usize, params| Conv2dShape::new("conv2d", &x, &[2, x[1], k, k], params).map(|s| (s.ho, s.wo));
        assert_eq!(s([1, 2, 96, 288], 3, Conv2dParams::same(3, 2)).ok(), Some((48, 144)));
        assert_eq!(s([1, 2, 7, 13], 3, Conv2dParams::same(3, 2)).ok(), Some((4, 7)));
        assert_eq!(s([1, 2, 7, 13], 7, Conv2dParams::same(7, 1)).ok(), Some((7, 13)));
        assert_eq!(s([1, 2, 7, 13], 3, Conv2dParams { padding: 2, dilation: 2, ..Conv2dParams::default() }).ok(), Some((7, 13)));
        assert_eq!(s([1, 2, 3, 5], 7, Conv2dParams::same(7, 1)).ok(), Some((3, 5)));
    }
}
