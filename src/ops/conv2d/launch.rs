//! Recording a plan: the tensors bound to its kernels, the scratch its steps need. No
//! choice is made here; [`super::plan`] made them all.

use super::plan::{ConvPlan, KernelLaunch, Route, Variant};
use super::{winograd, GradWeightVariant};
use crate::error::{Error, Result};
use crate::ops::subsample;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;

fn record(rec: &mut Recorder<'_>, launch: &KernelLaunch, bindings: &[&Tensor]) -> Result<()> {
    let grid = crate::ops::grid(rec, launch.workgroups as u64)?;
    rec.dispatch_specialized(launch.kernel, &launch.spec, bindings, bytemuck::bytes_of(&launch.push), grid)
}

fn not_of_this_pass(plan: &ConvPlan) -> Error {
    Error::Internal(format!("conv2d {}: the plan {plan} is not one of this pass", plan.pass.name()))
}

/// `y = conv2d(x, weight) + bias` as `plan` says.
pub(super) fn forward(rec: &mut Recorder<'_>, plan: &ConvPlan, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, y: &Tensor) -> Result<()> {
    match &plan.route {
        Route::Kernel(launch) => {
            let mut bindings = vec![x, weight, y];
            bindings.extend(bias);
            record(rec, launch, &bindings)
        }
        Route::Subsampled { stride, inner } => {
            let picked = rec.tensor(&inner.shape.x_dims(), DType::F32)?;
            subsample::forward_into(rec, x, *stride, &picked)?;
            forward(rec, inner, &picked, weight, bias, y)
        }
        Route::Winograd(w) => winograd::launch_conv(rec, w, [x, weight, y], bias),
        Route::Chunked { .. } => Err(not_of_this_pass(plan)),
    }
}

/// `dx` from `dy` and the weight as `plan` says.
pub(super) fn grad_input(rec: &mut Recorder<'_>, plan: &ConvPlan, dy: &Tensor, weight: &Tensor, dx: &Tensor) -> Result<()> {
    match &plan.route {
        Route::Kernel(launch) => record(rec, launch, &[dy, weight, dx]),
        Route::Subsampled { stride, inner } => {
            let picked = rec.tensor(&inner.shape.x_dims(), DType::F32)?;
            grad_input(rec, inner, dy, weight, &picked)?;
            subsample::backward_into(rec, &picked, *stride, dx)
        }
        Route::Winograd(w) => winograd::launch_conv(rec, w, [dy, weight, dx], None),
        Route::Chunked { .. } => Err(not_of_this_pass(plan)),
    }
}

/// `dweight` from the forward's input `x` and `dy` as `plan` says.
pub(super) fn grad_weight(rec: &mut Recorder<'_>, plan: &ConvPlan, x: &Tensor, dy: &Tensor, dweight: &Tensor) -> Result<()> {
    // The subgroup kernel binds dy twice: as floats and as quads.
    let bindings = |x, dy, out| match plan.variant {
        Variant::GradWeight(GradWeightVariant::Subgroup { .. }) => vec![x, dy, out, dy],
        _ => vec![x, dy, out],
    };
    match &plan.route {
        Route::Kernel(launch) => {
            let (x, dy) = as_run(launch, x, dy)?;
            record(rec, launch, &bindings(&x, &dy, dweight))
        }
        Route::Chunked { launch, chunks } => {
            let (x, dy) = as_run(launch, x, dy)?;
            let per_chunk = dweight.numel();
            let partial = rec.tensor(&[*chunks, per_chunk], DType::F32)?;
            record(rec, launch, &bindings(&x, &dy, &partial))?;
            crate::ops::sum_chunks(rec, &partial, dweight, per_chunk, *chunks)
        }
        Route::Subsampled { stride, inner } => {
            let picked = rec.tensor(&inner.shape.x_dims(), DType::F32)?;
            subsample::forward_into(rec, x, *stride, &picked)?;
            grad_weight(rec, inner, &picked, dy, dweight)
        }
        Route::Winograd(w) => winograd::launch_grad_weight(rec, w, x, dy, dweight),
    }
}

/// x and dy as the conv the kernel runs sees them (a 1×1 conv's images flattened into rows).
fn as_run(launch: &KernelLaunch, x: &Tensor, dy: &Tensor) -> Result<(Tensor, Tensor)> {
    Ok((x.reshape(&launch.runs.x_dims())?, dy.reshape(&launch.runs.y_dims())?))
}
