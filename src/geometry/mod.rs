//! Cameras and poses ([`camera`]), the view rig ([`rig`]), trajectories with their
//! sampling into views ([`trajectory`]), and the geometry between views: warps, the
//! occlusion test, pyramids. Conventions (DESIGN.md): OpenCV camera axes, poses as
//! `world_from_camera` 4×4 in metres, T_{n,t} = P_n⁻¹·P_t.

pub mod camera;
pub mod occlusion;
pub mod pyramid;
pub mod rig;
pub mod trajectory;
pub mod warp;

pub use camera::{read_pose, relative_pose, write_pose, Intrinsics};
pub use rig::{PoseFrame, Rig, RigView};
pub use trajectory::{sample_views, sample_views_of_first, PoseFormat, Sampling, Trajectory, ViewSample};
