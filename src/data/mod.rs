//! Data sets: synthetic scenes ([`synth`]), views as EXR files ([`exr_io`]), PNG previews.

pub mod dataset;
pub mod exr_io;
pub mod preview;
pub mod scene;
pub mod synth;
