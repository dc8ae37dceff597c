//! mvrefine: corrects 3-D reconstructions from several rendered views, on a compute
//! engine written on raw Vulkan.
//!
//! The engine: a [`Context`] on one Vulkan device, [`Tensor`]s in device memory, and a
//! [`Recorder`] that collects many kernel dispatches into one submission. Each op in
//! [`ops`] launches its kernels, and carries its backward and its f64 CPU reference;
//! with the `dev` feature, `dev` holds the numeric checks, benches and golden runner
//! that `kernel-test`, `mvrefine bench` and `cargo test` run.
//!
//! **The stable API** for embedding is [`api`], re-exported here: [`Engine`], [`Mesh`],
//! [`Rig`], [`Renderer`], [`Refiner`] and their plain host types ([`Camera`],
//! [`Intrinsics`], [`Views`], [`Image`]); its C ABI is [`api::ffi`] with
//! `include/mvrefine.h` (docs/embedding.md). The other modules are the engine's
//! internals: public for the binaries, tests and benches, and free to change.

pub mod api;
pub mod autograd;
pub mod cluster;
pub mod data;
#[cfg(feature = "dev")]
pub mod dev;
pub mod error;
pub mod eval;
pub mod files;
pub mod geometry;
pub mod kernels;
pub mod metrics;
pub mod model;
pub mod nn;
pub mod ops;
pub mod plot;
pub mod refine;
pub mod render;
pub mod tensor;
pub mod train;
pub mod vk;

pub use error::{Error, Result};
pub use tensor::{DType, Shape, Tensor};
pub use vk::{Context, Options, Recorder};
pub use api::{Camera, Engine, Image, Map, MapOptions, MapStats, Refiner, Renderer, Views};
pub use geometry::{Intrinsics, Rig};
pub use render::Mesh;
