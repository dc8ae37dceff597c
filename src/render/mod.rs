//! Meshes in, mesh-feature views out: mesh loading and OBJ writing ([`mesh`]), PLY
//! writing of meshes and point clouds ([`ply_write`]), rasterisation on the device
//! ([`raster`]), views of many cameras in one submission ([`views`]) and triangle ids
//! ([`ids`]).

pub mod ids;
pub mod mesh;
pub mod ply_write;
pub mod raster;
pub mod views;

pub use mesh::Mesh;
pub use ply_write::write_point_cloud_ply;
