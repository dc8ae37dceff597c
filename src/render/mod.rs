//! Meshes in, mesh-feature views out: rasterisation on the device and triangle ids.

pub mod ids;
pub mod raster;
