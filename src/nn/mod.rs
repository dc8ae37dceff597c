//! The layer for parameters, below the model and training: named tensors and their
//! dotted paths, the layer calls a model makes on one [`Step`], the optimiser (which
//! owns Adam's moments), and checkpoint reading and writing.
//!
//! - [`path`]: [`ParamPath`], a layer's dotted prefix built part by part (`pp`), so that
//!   each name is spelled once, where the architecture builds the layer's path;
//! - [`params`]: [`Parameters`] (values by name) and [`ParamVars`] (their variables on a tape);
//! - [`step`]: the recorder, tape and parameter variables of one forward (and backward);
//! - [`optim`]: the [`Optimizer`] (Adam, schedule, clipping) and its [`Moments`];
//! - [`checkpoint`]: the `mvrefine-checkpoint-1` safetensors files.
//!
//! `model` builds on this module, `train` on both; nothing here imports either.
pub mod checkpoint;
pub mod optim;
pub mod params;
pub mod path;
pub mod step;

pub use optim::{Moments, Optimizer, Schedule};
pub use params::{ParamVars, Parameter, Parameters};
pub use path::ParamPath;
pub use step::{BlockSkip, PausedStep, Step};
