//! One forward (and, when training, backward) of a network: the recorder that
//! collects its dispatches into one submission, the tape, and the parameters' variables
//! by name. Model code calls the layers on the step, naming each layer's parameters by
//! its [`ParamPath`], instead of threading `(tape, rec)` through every call.

use super::optim::Optimizer;
use super::params::{ParamVars, Parameters};
use super::path::ParamPath;
use crate::autograd::{Gradients, Tape, Var};
use crate::error::{Error, Result};
use crate::ops::conv2d::{self, Conv2dParams};
use crate::ops::group_norm::{self, GroupNormParams};
use crate::ops::linear::{self, Dims, Strides};
use crate::ops::norm_elu::{self, Shuffled, SkipVar};
use crate::ops::{binary, concat, dynamic_filter, elu, normalize, relu, softmax_views};

/// What a block adds to its last group norm before the ELU ([`Step::norm_elu`]).
pub enum BlockSkip<'v> {
    None,
    Residual(&'v Var),
    /// A second tensor and the path of its group norm's parameters.
    Normed(&'v Var, &'v ParamPath),
}
use crate::tensor::Tensor;
use crate::vk::{Context, Recorder};

pub struct Step<'c> {
    pub ctx: &'c Context,
    pub rec: Recorder<'c>,
    pub tape: Tape,
    /// The parameters' variables, by name.
    vars: ParamVars,
}

/// A [`Step`] whose recording so far is submitted: its tape, without a recorder.
pub struct PausedStep<'c> {
    ctx: &'c Context,
    tape: Tape,
    vars: ParamVars,
}

impl<'c> PausedStep<'c> {
    /// Goes on recording the step, on its tape, into a new submission.
    pub fn resume(self) -> Result<Step<'c>> {
        Ok(Step { ctx: self.ctx, rec: self.ctx.recorder()?, tape: self.tape, vars: self.vars })
    }
}

impl<'c> Step<'c> {
    /// A step that records for backward: every parameter requires its gradient.
    pub fn training(ctx: &'c Context, params: &Parameters) -> Result<Step<'c>> {
        Step::new(ctx, params, Tape::new())
    }

    /// A step that records nothing for backward: intermediates return to the buffer
    /// pool as soon as the model drops them, and later ops of the same recording
    /// reuse them.
    pub fn inference(ctx: &'c Context, params: &Parameters) -> Result<Step<'c>> {
        Step::new(ctx, params, Tape::inference())
    }

    fn new(ctx: &'c Context, params: &Parameters, mut tape: Tape) -> Result<Step<'c>> {
        let vars = params.vars(&mut tape);
        Ok(Step { ctx, rec: ctx.recorder()?, tape, vars })
    }

    /// The variable of parameter `name`.
    pub fn param(&self, name: &str) -> Result<Var> {
        self.vars.get(name).cloned().ok_or_else(|| Error::Internal(format!("the model has no parameter `{name}`")))
    }

    /// The variables of `{path}.weight` and `{path}.bias`.
    pub fn weight_and_bias(&self, path: &ParamPath) -> Result<(Var, Var)> {
        Ok((self.param(&path.weight())?, self.param(&path.bias())?))
    }

    /// The parameters' variables by name (what the optimiser takes).
    pub fn param_vars(&self) -> &ParamVars {
        &self.vars
    }

    /// A tensor that is data, not something to differentiate.
    pub fn data(&mut self, t: Tensor) -> Var {
        self.tape.leaf(t, false)
    }

    /// Conv `{path}.weight` (and `{path}.bias` if `bias`).
    pub fn conv(&mut self, x: &Var, path: &ParamPath, params: Conv2dParams, bias: bool) -> Result<Var> {
        let weight = self.param(&path.weight())?;
        let bias = if bias { Some(self.param(&path.bias())?) } else { None };
        conv2d::conv2d_var(&mut self.tape, &mut self.rec, x, &weight, bias.as_ref(), params)
    }

    /// A conv with the weight (and bias) `weight`, `bias` given as variables: a part of a
    /// parameter, or one computed on the tape.
    pub fn conv_with(&mut self, x: &Var, weight: &Var, bias: Option<&Var>, params: Conv2dParams) -> Result<Var> {
        conv2d::conv2d_var(&mut self.tape, &mut self.rec, x, weight, bias, params)
    }

    /// `ELU(a + b)` with `b` repeated along `a` (ops::elu::add_repeated).
    pub fn elu_add_repeated(&mut self, a: &Var, b: &Var) -> Result<Var> {
        elu::add_repeated_var(&mut self.tape, &mut self.rec, a, b, elu::DEFAULT_ALPHA)
    }

    /// Group norm with `{path}.weight` (γ) and `{path}.bias` (β).
    pub fn group_norm(&mut self, x: &Var, path: &ParamPath, groups: usize) -> Result<Var> {
        let (gamma, beta) = self.weight_and_bias(path)?;
        group_norm::group_norm_var(&mut self.tape, &mut self.rec, x, &gamma, &beta, GroupNormParams::new(groups))
    }

    /// `ELU(GN(a) + skip)` in one pass: GN with `{path}.weight` and `{path}.bias`;
    /// the skip nothing, a residual, or a second group norm `(b, its path)`; `shuffled`
    /// names the input given before its pixel shuffle by 2 (ops::norm_elu::Shuffled).
    pub fn norm_elu(&mut self, a: &Var, path: &ParamPath, groups: usize, skip: BlockSkip<'_>, shuffled: Shuffled) -> Result<Var> {
        let (gamma, beta) = self.weight_and_bias(path)?;
        let params = GroupNormParams::new(groups);
        let skip = match skip {
            BlockSkip::None => SkipVar::None,
            BlockSkip::Residual(r) => SkipVar::Residual(r),
            BlockSkip::Normed(b, b_path) => {
                let (gb, bb) = self.weight_and_bias(b_path)?;
                return norm_elu::norm_elu_var(&mut self.tape, &mut self.rec, (a, &gamma, &beta), SkipVar::Normed(b, &gb, &bb), params, shuffled);
            }
        };
        norm_elu::norm_elu_var(&mut self.tape, &mut self.rec, (a, &gamma, &beta), skip, params, shuffled)
    }

    /// ELU with α = 1, the network's only activation.
    pub fn elu(&mut self, x: &Var) -> Result<Var> {
        elu::elu_var(&mut self.tape, &mut self.rec, x, 1.0)
    }

    pub fn add(&mut self, a: &Var, b: &Var) -> Result<Var> {
        binary::add_var(&mut self.tape, &mut self.rec, a, b)
    }

    /// Linear layer `{path}.weight` [out, in], `{path}.bias` [out] on `x` [B, in].
    pub fn linear(&mut self, x: &Var, path: &ParamPath) -> Result<Var> {
        let (weight, bias) = self.weight_and_bias(path)?;
        linear::linear_var(&mut self.tape, &mut self.rec, x, &weight, Some(&bias))
    }

    /// The batched product of [`linear::matmul_var`] (operands through strides, each
    /// possibly broadcast over the batch).
    pub fn matmul(&mut self, d: Dims, a: &Var, sa: Strides, b: &Var, sb: Strides, bias: Option<&Var>) -> Result<Var> {
        linear::matmul_var(&mut self.tape, &mut self.rec, d, a, sa, b, sb, bias)
    }

    pub fn reshape(&mut self, x: &Var, dims: &[usize]) -> Result<Var> {
        crate::autograd::reshape_var(&mut self.tape, x, dims)
    }

    /// Concatenation along channels.
    pub fn concat(&mut self, parts: &[&Var]) -> Result<Var> {
        concat::concat_var(&mut self.tape, &mut self.rec, parts)
    }

    pub fn split(&mut self, x: &Var, channels: &[usize]) -> Result<Vec<Var>> {
        concat::split_var(&mut self.tape, &mut self.rec, x, channels)
    }

    /// Concatenation along the batch (first) dimension.
    pub fn concat_batch(&mut self, parts: &[&Var]) -> Result<Var> {
        concat::concat_batch_var(&mut self.tape, &mut self.rec, parts)
    }

    pub fn split_batch(&mut self, x: &Var, counts: &[usize]) -> Result<Vec<Var>> {
        concat::split_batch_var(&mut self.tape, &mut self.rec, x, counts)
    }

    /// `W·[f; x] + bias` per pair (ops::dynamic_filter).
    pub fn dynamic_filter(&mut self, f: &Var, x: &Var, w: &Var, bias: Option<&Var>) -> Result<Var> {
        dynamic_filter::dynamic_filter_var(&mut self.tape, &mut self.rec, f, x, w, bias)
    }

    /// The masked softmax over `views` candidates (`keep`: u32, non-zero = kept).
    pub fn softmax_views(&mut self, scores: &Var, keep: &Tensor, views: usize) -> Result<Var> {
        softmax_views::softmax_views_var(&mut self.tape, &mut self.rec, scores, keep, views)
    }

    pub fn weighted_sum_views(&mut self, weights: &Var, maps: &Var, views: usize) -> Result<Var> {
        softmax_views::weighted_sum_var(&mut self.tape, &mut self.rec, weights, maps, views)
    }

    /// Δ* = std·Δ̂ per view, with the input normalisation's statistics.
    pub fn scale_back(&mut self, delta_hat: &Var, stats: &Tensor) -> Result<Var> {
        normalize::scale_back_var(&mut self.tape, &mut self.rec, delta_hat, stats)
    }

    pub fn relu(&mut self, x: &Var) -> Result<Var> {
        relu::relu_var(&mut self.tape, &mut self.rec, x)
    }

    /// Records the backward of `loss` into this step's recorder; the tape is spent.
    pub fn backward(&mut self, loss: &Var) -> Result<Gradients> {
        std::mem::take(&mut self.tape).backward(&mut self.rec, loss)
    }

    /// Records the optimiser's step on the gradients of this step's parameters;
    /// returns the clipping's `[norm, factor]` tensor.
    pub fn optimize(&mut self, optimizer: &mut Optimizer, params: &Parameters, grads: &Gradients) -> Result<Tensor> {
        optimizer.record_step(&mut self.rec, params, &self.vars, grads)
    }

    /// Submits what is recorded so far and keeps the tape: values computed so far can
    /// then be downloaded (and, say, reduced over MPI ranks) before
    /// [`PausedStep::resume`] records the rest of the step.
    pub fn pause(self) -> Result<PausedStep<'c>> {
        let Step { ctx, rec, tape, vars } = self;
        rec.submit()?;
        Ok(PausedStep { ctx, tape, vars })
    }

    /// Submits everything recorded and waits for it.
    pub fn submit(self) -> Result<()> {
        self.rec.submit()
    }
}
