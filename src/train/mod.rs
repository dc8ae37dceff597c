//! Training, on top of [`crate::model`] and [`crate::nn`] (parameters, the optimiser,
//! checkpoints): the run's configuration, MODEL.md's loss, and the training loop of
//! `mvrefine train`.

pub mod config;
pub mod loss;
pub mod trainer;
