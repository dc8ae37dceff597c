//! Meshes in, mesh-feature views out: mesh loading and writing ([`mesh`]),
//! rasterisation on the device ([`raster`]) and triangle ids ([`ids`]).

pub mod ids;
pub mod mesh;
pub mod raster;

pub use mesh::Mesh;
