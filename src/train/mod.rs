//! Training: parameters with dotted names, Adam with the learning-rate schedule and
//! global gradient-norm clipping, and checkpoints.

pub mod checkpoint;
pub mod optimizer;
pub mod params;

pub use optimizer::{Optimizer, Schedule};
pub use params::{ParamVars, Parameter, Parameters};
