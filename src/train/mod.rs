//! Training: parameters with dotted names, Adam with the learning-rate schedule and
//! global gradient-norm clipping, checkpoints, and the training loop of `mvrefine train`.

pub mod checkpoint;
pub mod config;
pub mod loss;
pub mod optimizer;
pub mod params;
pub mod trainer;

pub use optimizer::{Optimizer, Schedule};
pub use params::{ParamVars, Parameter, Parameters};
