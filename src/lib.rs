//! mvrefine: corrects 3-D reconstructions from several rendered views, on a compute
//! engine written on raw Vulkan.
//!
//! The engine: a [`Context`] on one Vulkan device, [`Tensor`]s in device memory, and a
//! [`Recorder`] that collects many kernel dispatches into one submission. Each op in
//! [`ops`] launches its kernels, and carries its backward and its f64 CPU reference;
//! [`check`] holds the numeric checks that `kernel-test` and `cargo test` run.

pub mod autograd;
pub mod check;
pub mod data;
pub mod error;
pub mod eval;
pub mod files;
pub mod geometry;
pub mod kernels;
pub mod model;
pub mod ops;
pub mod refine;
pub mod render;
pub mod tensor;
pub mod train;
pub mod vk;

pub use error::{Error, Result};
pub use tensor::{DType, Shape, Tensor};
pub use vk::{Context, Options, Recorder};
