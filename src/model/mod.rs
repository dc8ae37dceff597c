//! The paper's network (MODEL.md): the per-view encoder–decoder, the aggregation of a
//! location's views at every scale, and the pose-conditioned feature transform.
//!
//! - [`config`]: what a model is (preset, aggregation, transform);
//! - [`arch`]: the architecture as data, every parameter's name, shape and init;
//! - [`network`]: the [`Model`] (init, checkpoints, the forward of a [`Batch`]);
//! - [`blocks`], [`aggregation`], [`transform`], [`geometry`]: its parts;
//! - [`dead_zone`]: the relative dead zone on d* (a correction too small is not applied);
//! - [`preset_convs`]: every conv of a preset's forward (for the conv benches and checks);
//! - [`reference`]: the same network in f64 on the CPU, for the tests.
//!
//! It builds on [`crate::nn`]: the parameters (named by the paths [`arch`] gives each
//! block and layer), the [`Step`] a forward is recorded into, checkpoints.
pub mod aggregation;
pub mod arch;
pub mod blocks;
pub mod config;
pub mod dead_zone;
pub mod geometry;
pub mod io;
pub mod network;
pub mod preset_convs;
pub mod sample;
pub mod reference;
pub mod transform;

pub use config::{Aggregation, ModelConfig, Preset, Transform};
pub use network::{Batch, Model, Output, OutputInit};
/// The step a model's forward is recorded into ([`crate::nn::Step`]).
pub use crate::nn::Step;
