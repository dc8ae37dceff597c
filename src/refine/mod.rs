//! Refined geometry from views: fusion into volumes and surface extraction.

pub mod tsdf;
