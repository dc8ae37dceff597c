//! kernel-test's checks and benches of `ops::losses` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, Check, CheckCx, Comparison, OpDev, Tolerance};

// ---- checks

#[derive(Clone, Copy, Debug, PartialEq)]
enum Loss {
    Berhu,
    Gradient,
    Mean,
}

/// What the inputs are: random (mask mostly valid), an empty mask, or target = pred
/// (every error 0: berHu's c = 0, every Sobel difference 0).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Inputs {
    Random,
    EmptyMask,
    ZeroError,
}

/// Central differences only on inputs up to this many elements.
const FINITE_DIFFERENCE_ELEMENTS: usize = 2_000;

struct Case {
    loss: Loss,
    dims: Vec<usize>,
    pred: Vec<f64>,
    target: Vec<f64>,
    mask: Vec<u32>,
    tensors: [Tensor; 3],
}

impl Case {
    fn new(cx: &mut CheckCx<'_>, loss: Loss, inputs: Inputs, dims: &[usize]) -> Result<Case> {
        let n: usize = dims.iter().product();
        let pred = cx.uniform(n);
        let target = if inputs == Inputs::ZeroError { pred.clone() } else { cx.uniform(n) };
        // ≈ 80% valid; 95% for the Sobel loss, whose eroded mask keeps 0.95⁹ ≈ 63% of that.
        let keep = if loss == Loss::Gradient { -0.9 } else { -0.6 };
        let mask: Vec<u32> = if inputs == Inputs::EmptyMask { vec![0; n] } else { cx.uniform(n).iter().map(|&u| u32::from(u > keep)).collect() };
        let tensors = [cx.ctx.tensor_from_f32(dims, &pred)?, cx.ctx.tensor_from_f32(dims, &target)?, cx.ctx.tensor_from_u32(dims, &mask)?];
        Ok(Case { loss, dims: dims.to_vec(), pred: harness::to_f64(&pred), target: harness::to_f64(&target), mask, tensors })
    }

    fn planes(&self) -> Planes {
        let k = self.dims.len();
        Planes { h: if k >= 2 { self.dims[k - 2] } else { 1 }, w: self.dims[k - 1] }
    }

    /// The reference loss of `pred` (with berHu's c from the unperturbed inputs).
    fn reference(&self, pred: &[f64], c: f64) -> (f64, f64) {
        match self.loss {
            Loss::Berhu => berhu_reference(pred, &self.target, &self.mask, c),
            Loss::Gradient => gradient_loss_reference(pred, &self.target, &self.mask, self.planes()),
            Loss::Mean => masked_mean_reference(pred, &self.mask),
        }
    }

    fn reference_backward(&self, c: f64, dloss: f64) -> Vec<f64> {
        match self.loss {
            Loss::Berhu => berhu_reference_backward(&self.pred, &self.target, &self.mask, c, dloss),
            Loss::Gradient => gradient_loss_reference_backward(&self.pred, &self.target, &self.mask, self.planes(), dloss),
            Loss::Mean => masked_mean_reference_backward(&self.mask, dloss),
        }
    }

    fn threshold(&self) -> f64 {
        berhu_threshold_reference(&self.pred, &self.target, &self.mask)
    }

    fn inputs(&self) -> Masked<'_> {
        let [pred, target, mask] = &self.tensors;
        Masked { pred, target, mask }
    }

    fn forward(&self, rec: &mut Recorder<'_>) -> Result<LossOutput> {
        match self.loss {
            Loss::Berhu => berhu(rec, self.inputs()),
            Loss::Gradient => gradient_loss(rec, self.inputs()),
            Loss::Mean => masked_mean(rec, self.inputs().pred, self.inputs().mask),
        }
    }

    fn backward(&self, rec: &mut Recorder<'_>, forward: &LossOutput, dloss: &Tensor) -> Result<Tensor> {
        match self.loss {
            Loss::Berhu => berhu_backward(rec, self.inputs(), forward, dloss),
            Loss::Gradient => gradient_loss_backward(rec, self.inputs(), forward, dloss),
            Loss::Mean => masked_mean_backward(rec, self.inputs().mask, forward, dloss),
        }
    }
}

fn check_forward(cx: &mut CheckCx<'_>, dims: &[usize], loss: Loss, inputs: Inputs) -> Result<Comparison> {
    let case = Case::new(cx, loss, inputs, dims)?;
    let mut rec = cx.ctx.recorder()?;
    let out = case.forward(&mut rec)?;
    rec.submit()?;
    let (want, scale) = case.reference(&case.pred, case.threshold());
    Ok(cx.compare(&out.loss.download_f32()?, &[want], Some(&[scale]), Tolerance::LOSS))
}

fn check_backward(cx: &mut CheckCx<'_>, dims: &[usize], loss: Loss, inputs: Inputs) -> Result<Comparison> {
    let case = Case::new(cx, loss, inputs, dims)?;
    let dloss_data = cx.uniform(1);
    let dloss64 = f64::from(dloss_data[0]);
    let c = case.threshold();
    let want = case.reference_backward(c, dloss64);
    // (a) Against central differences of dloss·loss, c held constant. Not at target =
    // pred, where every element sits on a kink of |·|.
    if case.pred.len() <= FINITE_DIFFERENCE_ELEMENTS && inputs != Inputs::ZeroError {
        harness::finite_difference(&format!("{loss:?} loss backward"), &case.pred, &want, |p| dloss64 * case.reference(p, c).0)?;
    }
    let dloss = cx.ctx.tensor_from_f32(&[1], &dloss_data)?;
    let mut rec = cx.ctx.recorder()?;
    let out = case.forward(&mut rec)?;
    let grad = case.backward(&mut rec, &out, &dloss)?;
    rec.submit()?;
    Ok(cx.compare(&grad.download_f32()?, &want, None, Tolerance::LOSS))
}

/// The losses are reductions: two runs of forward and backward must agree bit for bit.
fn check_repeatable(cx: &mut CheckCx<'_>, dims: &[usize], loss: Loss) -> Result<Comparison> {
    let case = Case::new(cx, loss, Inputs::Random, dims)?;
    let dloss = cx.ctx.tensor_from_f32(&[1], &cx.uniform(1))?;
    let mut runs = Vec::new();
    for _ in 0..2 {
        let mut rec = cx.ctx.recorder()?;
        let out = case.forward(&mut rec)?;
        let grad = case.backward(&mut rec, &out, &dloss)?;
        rec.submit()?;
        let mut values = out.loss.download_f32()?;
        values.extend(out.stats.download_f32()?.iter().skip(usize::from(loss != Loss::Berhu)));
        values.extend(grad.download_f32()?);
        runs.push(values);
    }
    Ok(cx.compare(&runs[1], &harness::to_f64(&runs[0]), None, Tolerance::EXACT))
}

/// [N, C, H, W]: one pixel (no interior pixel for the Sobel loss), 7×13, odd planes,
/// several channels, and the network's 16 maps (4 locations × 4 views) at 96×288.
const SHAPES: &[&[usize]] = &[&[1, 1, 1, 1], &[1, 1, 7, 13], &[2, 1, 5, 9], &[3, 2, 4, 3], &[16, 1, 96, 288]];
/// Degenerate inputs (empty mask, zero error) at a small and the real shape.
const DEGENERATE_SHAPES: &[&[usize]] = &[&[2, 1, 5, 9], &[16, 1, 96, 288]];

macro_rules! loss_checks {
    ($($name:literal, $shapes:expr, $loss:ident, $inputs:ident, $run:ident;)*) => {
        static CHECKS: &[Check] = &[
            $(Check { name: $name, shapes: $shapes, run: |cx, dims| $run(cx, dims, Loss::$loss, Inputs::$inputs) },)*
            Check { name: "berhu[repeat]", shapes: REAL_SHAPE, run: |cx, dims| check_repeatable(cx, dims, Loss::Berhu) },
            Check { name: "gradient_loss[repeat]", shapes: REAL_SHAPE, run: |cx, dims| check_repeatable(cx, dims, Loss::Gradient) },
            Check { name: "masked_mean[repeat]", shapes: REAL_SHAPE, run: |cx, dims| check_repeatable(cx, dims, Loss::Mean) },
        ];
    };
}
const REAL_SHAPE: &[&[usize]] = &[&[16, 1, 96, 288]];

loss_checks! {
    "berhu", SHAPES, Berhu, Random, check_forward;
    "berhu_backward", SHAPES, Berhu, Random, check_backward;
    "berhu[empty mask]", DEGENERATE_SHAPES, Berhu, EmptyMask, check_forward;
    "berhu_backward[empty mask]", DEGENERATE_SHAPES, Berhu, EmptyMask, check_backward;
    "berhu[c=0]", DEGENERATE_SHAPES, Berhu, ZeroError, check_forward;
    "berhu_backward[c=0]", DEGENERATE_SHAPES, Berhu, ZeroError, check_backward;
    "gradient_loss", SHAPES, Gradient, Random, check_forward;
    "gradient_loss_backward", SHAPES, Gradient, Random, check_backward;
    "gradient_loss[empty mask]", DEGENERATE_SHAPES, Gradient, EmptyMask, check_forward;
    "gradient_loss_backward[empty mask]", DEGENERATE_SHAPES, Gradient, EmptyMask, check_backward;
    "gradient_loss_backward[zero error]", DEGENERATE_SHAPES, Gradient, ZeroError, check_backward;
    "masked_mean", SHAPES, Mean, Random, check_forward;
    "masked_mean_backward", SHAPES, Mean, Random, check_backward;
    "masked_mean[empty mask]", DEGENERATE_SHAPES, Mean, EmptyMask, check_forward;
    "masked_mean_backward[empty mask]", DEGENERATE_SHAPES, Mean, EmptyMask, check_backward;
}

/// The network's 16 maps (4 locations × 4 views) at 96×288.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "berhu/16x1x96x288", prepare: |ctx| bench_case(ctx, Loss::Berhu, false) },
    bench::OpBench { name: "berhu_backward/16x1x96x288", prepare: |ctx| bench_case(ctx, Loss::Berhu, true) },
    bench::OpBench { name: "gradient_loss/16x1x96x288", prepare: |ctx| bench_case(ctx, Loss::Gradient, false) },
    bench::OpBench { name: "gradient_loss_backward/16x1x96x288", prepare: |ctx| bench_case(ctx, Loss::Gradient, true) },
    bench::OpBench { name: "masked_mean/16x1x96x288", prepare: |ctx| bench_case(ctx, Loss::Mean, false) },
    bench::OpBench { name: "masked_mean_backward/16x1x96x288", prepare: |ctx| bench_case(ctx, Loss::Mean, true) },
];

fn bench_case(ctx: &crate::vk::Context, loss: Loss, backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [16, 1, 96, 288];
    let n: usize = dims.iter().product();
    let pred = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let target = ctx.tensor_from_f32(&dims, &bench::inputs(n).iter().map(|v| v * 0.5).collect::<Vec<_>>())?;
    let mask = ctx.tensor_from_u32(&dims, &bench::inputs(n).iter().map(|&u| u32::from(u > -0.6)).collect::<Vec<_>>())?;
    let dloss = ctx.tensor_from_f32(&[1], &[1.0])?;
    let grad = ctx.tensor(&dims, DType::F32)?;
    let mut rec = ctx.recorder()?;
    let inputs = Masked { pred: &pred, target: &target, mask: &mask };
    let forward = match loss {
        Loss::Berhu => berhu(&mut rec, inputs)?,
        Loss::Gradient => gradient_loss(&mut rec, inputs)?,
        Loss::Mean => masked_mean(&mut rec, &pred, &mask)?,
    };
    rec.submit()?;
    // Bytes each run reads and writes (4 per element of each tensor pass).
    let per_element = match (loss, backward_pass) {
        (Loss::Berhu, false) => 24,
        (Loss::Berhu, true) => 16,
        (Loss::Gradient, false) => 12,
        (Loss::Gradient, true) => 36,
        (Loss::Mean, false) => 8,
        (Loss::Mean, true) => 8,
    };
    let run: bench::RecordRun = Box::new(move |rec| {
        let inputs = Masked { pred: &pred, target: &target, mask: &mask };
        match (loss, backward_pass) {
            (Loss::Berhu, false) => berhu(rec, inputs).map(|_| ()),
            (Loss::Berhu, true) => berhu_backward_into(rec, inputs, &forward, &dloss, &grad),
            (Loss::Gradient, false) => gradient_loss(rec, inputs).map(|_| ()),
            (Loss::Gradient, true) => gradient_loss_backward_into(rec, inputs, &forward, &dloss, &grad),
            (Loss::Mean, false) => masked_mean(rec, &pred, &mask).map(|_| ()),
            (Loss::Mean, true) => masked_mean_backward_into(rec, &mask, &forward, &dloss, &grad),
        }
    });
    Ok((bench::Work::Bytes((per_element * n) as f64), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[] };
