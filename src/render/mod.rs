//! Meshes and their rendering into views: mesh loading and writing ([`mesh`]).

pub mod mesh;

pub use mesh::Mesh;
