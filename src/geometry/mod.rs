//! Geometry between views: warps, the occlusion test, pyramids.

pub mod occlusion;
pub mod pyramid;
pub mod warp;
