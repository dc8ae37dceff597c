//! Datasets of views: EXR files, PNG previews.

pub mod exr_io;
pub mod preview;
