//! The tape's gradient through the whole network against central differences of the
//! f64 reference (crate::model::reference), for any weights on any batch: the fresh
//! tiny networks of tests/model.rs, and a trained checkpoint on a rendered location
//! (`mvrefine check-gradients`), where a wrong gradient through the aggregation would
//! show only once the attention scores and dynamic filters are far from their start.
//!
//! The loss is L = Σ c·Δ* over every pixel of every view with fixed random weights c in
//! [−1, 1]: its gradient reaches every parameter through every path the training loss's
//! does. The occlusion masks (not differentiable) are the device's, in both.

use crate::autograd::Var;
use crate::data::dataset::{Dataset, Split};
use crate::dev::harness::Tolerance;
use crate::error::{Error, Result};
use crate::model::io::ForwardInput;
use crate::model::reference::{self, RefInputs, RefOutputs, RefParams, RefTensor};
use crate::model::{Aggregation, Batch, Model, ModelConfig, Step};
use crate::ops::{binary, reduce};
use crate::vk::Context;
use std::path::Path;

/// The occlusion masks of a forward, `[location][scale][k − 1]`, each `[V, 1, H_s, W_s]`
/// (candidate k of target t is view (t + k) mod V).
pub type Masks = Vec<Vec<Vec<Vec<f32>>>>;

/// One sampled parameter element: d L / d θ by the tape and by central differences.
#[derive(Clone, Debug)]
pub struct GradientRow {
    pub name: String,
    pub index: usize,
    pub tape: f64,
    pub finite_difference: f64,
}

/// The rows of one check, with the scale each row's error is judged on.
pub struct GradientCheck {
    pub config: ModelConfig,
    pub rows: Vec<GradientRow>,
}

impl GradientCheck {
    /// Each row's scale: its own |finite difference| plus 1% of the largest, so that a
    /// parameter whose gradient is nearly zero is judged on the network's scale.
    pub fn scale(&self, row: &GradientRow) -> f64 {
        let largest = self.rows.iter().fold(0.0f64, |m, r| m.max(r.finite_difference.abs()));
        row.finite_difference.abs() + 0.01 * largest
    }

    /// The rows outside `tol`.
    pub fn failures(&self, tol: Tolerance) -> Vec<&GradientRow> {
        self.rows.iter().filter(|r| !tol.allows((r.tape - r.finite_difference).abs(), self.scale(r))).collect()
    }

    /// A markdown table of every row, with its relative error on its scale.
    pub fn markdown(&self, tol: Tolerance) -> String {
        let mut out = format!("d L / d θ of {} (L = Σ c·Δ*), the tape against central differences of the f64 reference ({} tolerance: {:e} relative):\n\n", self.config, tol.name, tol.rel);
        out += "| parameter | element | tape | finite differences | error / scale |\n|---|---|---|---|---|\n";
        for r in &self.rows {
            out += &format!("| {} | {} | {:.6e} | {:.6e} | {:.2e} |\n", r.name, r.index, r.tape, r.finite_difference, (r.tape - r.finite_difference).abs() / self.scale(r));
        }
        out
    }
}

/// Names of a sample of parameters from every kind of block of `config`.
pub fn sampled_parameters(config: &ModelConfig) -> Vec<&'static str> {
    let mut names = vec![
        "encoder.s0.proj.conv1.weight",
        "encoder.s0.proj.gn1.weight",
        "encoder.s1.proj.shortcut.conv.weight",
        "encoder.s2.res1.gn2.bias",
        "encoder.e.res5.conv2.weight",
        "decoder.u3.up.conv1.weight",
        "decoder.u1.up.shortcut.gn.weight",
        "decoder.u0.up.conv2.weight",
        "decoder.out.res2.conv1.weight",
        "decoder.out.conv.weight",
        "decoder.out.conv.bias",
    ];
    if config.aggregation == Aggregation::Attention {
        names.extend(["aggregation.s0.scorer.conv1.weight", "aggregation.s2.scorer.conv2.bias", "aggregation.e.scorer.conv3.weight"]);
    }
    if config.has_transform() {
        names.extend(["transform.mlp.0.weight", "transform.mlp.2.bias", "transform.mlp.3.weight", "transform.mlp.3.bias", "transform.s0.p_in.weight", "transform.s1.p_out.bias", "transform.e.p_in.bias"]);
    }
    names
}

/// The model's parameters in f64.
pub fn ref_params(model: &Model) -> Result<RefParams> {
    model.params.iter().map(|p| Ok((p.name.clone(), RefTensor::new(p.value.dims().to_vec(), p.value.download_f32()?.into_iter().map(f64::from).collect())))).collect()
}

/// The f64 reference of `config` on `input`, with the device's occlusion masks.
pub fn reference_forward(config: &ModelConfig, params: &RefParams, input: &ForwardInput, masks: &Masks) -> RefOutputs {
    let features: Vec<f64> = input.features.iter().map(|&x| f64::from(x)).collect();
    let v = input.views;
    let mask = |b: usize, s: u32, t: usize, n: usize| -> Vec<f64> {
        let m = &masks[b][s as usize][(n + v - t) % v - 1];
        let hw = m.len() / v;
        m[t * hw..(t + 1) * hw].iter().map(|&x| f64::from(x)).collect()
    };
    let inputs = RefInputs { locations: input.locations, views: v, height: input.height, width: input.width, features: &features, intrinsics: &input.intrinsics, poses: &input.poses, mask: &mask };
    reference::forward(config, params, &inputs)
}

/// Checks d L / d θ at the element 2/5 into each of `names` (central differences with
/// step `h` on the f64 reference); `c` holds one weight per pixel of Δ*.
pub fn check(ctx: &Context, model: &Model, input: &ForwardInput, c: &[f32], names: &[&str], h: f64) -> Result<GradientCheck> {
    let batch = input.upload(ctx)?;
    // Uploaded before the step's recording opens (an upload cannot be recorded).
    let weights = ctx.tensor_from_f32(&[input.locations * input.views, 1, input.height, input.width], c)?;
    let mut step = Step::training(ctx, &model.params)?;
    let out = model.forward(&mut step, &batch)?;
    let weights = step.data(weights);
    let product = binary::mul_var(&mut step.tape, &mut step.rec, &out.delta, &weights)?;
    let loss = reduce::sum_var(&mut step.tape, &mut step.rec, &product)?;
    let grads = step.backward(&loss)?;
    let vars: Vec<Var> = names.iter().map(|name| step.param(name)).collect::<Result<_>>()?;
    step.submit()?;
    let masks: Masks = out.geometry.iter().map(|g| g.scales.iter().map(|s| s.masks.iter().map(|m| m.download_f32()).collect()).collect()).collect::<Result<_>>()?;

    let base = ref_params(model)?;
    let loss_of = |params: &RefParams| -> f64 { reference_forward(&model.config, params, input, &masks).delta.iter().zip(c).map(|(d, &c)| d * f64::from(c)).sum() };
    let mut rows = Vec::new();
    for (name, var) in names.iter().zip(&vars) {
        let tape = grads.get(var).ok_or_else(|| Error::Internal(format!("gradient check: {name} got no gradient")))?.download_f32()?;
        let index = (tape.len() * 2) / 5;
        let mut probe = base.clone();
        let mut at = |delta: f64| {
            let p = probe.get_mut(*name).expect("a parameter of the model");
            p.data[index] = base[*name].data[index] + delta;
            loss_of(&probe)
        };
        let (up, down) = (at(h), at(-h));
        rows.push(GradientRow { name: (*name).to_string(), index, tape: f64::from(tape[index]), finite_difference: (up - down) / (2.0 * h) });
    }
    Ok(GradientCheck { config: model.config, rows })
}

/// One location of a rendered dataset (perturbation 0, rig order) as a forward input:
/// the `index`-th location of `split`.
pub fn dataset_location(ctx: &Context, data: &Path, split: Split, index: usize) -> Result<ForwardInput> {
    let dataset = Dataset::open(data)?;
    let items: Vec<_> = dataset.items(split).into_iter().filter(|g| g[0].perturbation == 0).collect();
    let item = items.get(index).ok_or_else(|| Error::file(data.join("index.json"), format!("location index {index}: the {split:?} split has {} locations", items.len())))?;
    let batch = Batch::from_dataset(ctx, &dataset.load_batch(ctx, std::slice::from_ref(item))?, 1)?;
    let dims = batch.features.dims().to_vec();
    Ok(ForwardInput {
        locations: 1,
        views: batch.views,
        height: dims[2],
        width: dims[3],
        features: batch.features.download_f32()?,
        ids: batch.ids.download_u32()?,
        intrinsics: batch.intrinsics.clone(),
        poses: batch.poses.clone(),
    })
}
