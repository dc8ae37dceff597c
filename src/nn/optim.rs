//! One optimiser step on the device: the global gradient norm and clipping factor,
//! then Adam on every parameter with the scheduled learning rate. Recorded into the
//! same submission as the forward and backward passes. The optimiser owns Adam's
//! moments ([`Moments`], by parameter name, as candle's `VarAdamW`); checkpoints
//! save and restore them beside the weights ([`super::checkpoint`]).

use super::params::{ParamVars, Parameter, Parameters};
use crate::autograd::Gradients;
use crate::error::{mismatch, Error, Result};
use crate::ops::optim::{self, Adam};
use crate::tensor::Tensor;
use crate::vk::{Context, Recorder};

/// Linear learning rate from `start` to `end` over `steps` steps, then `end` (the floor).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Schedule {
    pub start: f32,
    pub end: f32,
    pub steps: u64,
}

impl Default for Schedule {
    /// MODEL.md: 1e-4 to 5e-6 over 120 000 steps.
    fn default() -> Schedule {
        Schedule { start: 1e-4, end: 5e-6, steps: 120_000 }
    }
}

impl Schedule {
    /// The learning rate of step `step` (counting from 1).
    pub fn lr(&self, step: u64) -> f32 {
        let t = if self.steps == 0 { 1.0 } else { (step.saturating_sub(1) as f64 / self.steps as f64).min(1.0) };
        (f64::from(self.start) + (f64::from(self.end) - f64::from(self.start)) * t) as f32
    }
}

/// Adam's first and second moments of one parameter.
pub struct Moment {
    pub name: String,
    pub m: Tensor,
    pub v: Tensor,
}

/// Adam's moments of every parameter, in the parameters' order, found by name.
pub struct Moments {
    list: Vec<Moment>,
}

impl Moments {
    /// Zero moments, of the shape of each of `params`.
    pub fn zeros(ctx: &Context, params: &Parameters) -> Result<Moments> {
        let mut list = Vec::with_capacity(params.len());
        for p in params.iter() {
            let (dims, zeros) = (p.value.dims(), vec![0.0; p.value.numel()]);
            list.push(Moment { name: p.name.clone(), m: ctx.tensor_from_f32(dims, &zeros)?, v: ctx.tensor_from_f32(dims, &zeros)? });
        }
        Ok(Moments { list })
    }

    pub fn get(&self, name: &str) -> Option<&Moment> {
        self.list.iter().find(|m| m.name == name)
    }

    pub fn iter(&self) -> impl Iterator<Item = &Moment> {
        self.list.iter()
    }
}

pub struct Optimizer {
    pub adam: Adam,
    pub schedule: Schedule,
    /// Global gradient-norm clipping threshold (MODEL.md: 80).
    pub clip_norm: f32,
    /// Steps taken so far.
    pub step: u64,
    moments: Moments,
}

impl Optimizer {
    /// MODEL.md's Adam, schedule and clipping at step 0, with zero moments for `params`.
    pub fn new(ctx: &Context, params: &Parameters) -> Result<Optimizer> {
        Ok(Optimizer { adam: Adam::default(), schedule: Schedule::default(), clip_norm: 80.0, step: 0, moments: Moments::zeros(ctx, params)? })
    }

    /// The moments, by parameter name (what a checkpoint saves and loads into).
    pub fn moments(&self) -> &Moments {
        &self.moments
    }

    /// Records one step over the parameters whose gradients `grads` holds (`vars`: the
    /// parameters' variables by name). Returns the `[norm, factor]` tensor of the
    /// clipping (the norm is of the unclipped gradients).
    pub fn record_step(&mut self, rec: &mut Recorder<'_>, params: &Parameters, vars: &ParamVars, grads: &Gradients) -> Result<Tensor> {
        let mut pairs = Vec::with_capacity(params.len());
        for p in params.iter() {
            let var = vars.get(&p.name).ok_or_else(|| mismatch("optimizer", "parameter variables", format!("one named {}", p.name), "none"))?;
            if let Some(g) = grads.get(var) {
                pairs.push((p, g));
            }
        }
        self.record_step_on(rec, &pairs)
    }

    /// Records one step over `(parameter, its gradient)` pairs (gradients that are not a
    /// tape's: e.g. averaged over MPI ranks); returns the clipping's `[norm, factor]`.
    pub fn record_step_on(&mut self, rec: &mut Recorder<'_>, pairs: &[(&Parameter, &Tensor)]) -> Result<Tensor> {
        let moments = pairs
            .iter()
            .map(|(p, _)| self.moments.get(&p.name).ok_or_else(|| Error::Internal(format!("optimizer: no moments for parameter {} (made for other parameters)", p.name))))
            .collect::<Result<Vec<_>>>()?;
        let all: Vec<&Tensor> = pairs.iter().map(|(_, g)| *g).collect();
        let clip = optim::clip_factor(rec, &all, self.clip_norm)?;
        self.step += 1;
        let lr = self.schedule.lr(self.step);
        for ((p, g), moment) in pairs.iter().zip(moments) {
            optim::adam_step(rec, self.adam, lr, self.step, &p.value, g, &moment.m, &moment.v, &clip)?;
        }
        Ok(clip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_is_linear_then_constant() {
        let s = Schedule::default();
        assert_eq!(s.lr(1), 1e-4);
        assert!((s.lr(60_001) - 5.25e-5).abs() < 1e-9);
        assert_eq!(s.lr(120_001), 5e-6);
        assert_eq!(s.lr(500_000), 5e-6);
    }
}
