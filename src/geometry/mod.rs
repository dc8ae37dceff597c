//! Cameras and poses ([`camera`]), the view rig ([`rig`]) and trajectories with their
//! sampling into views ([`trajectory`]). Conventions (DESIGN.md): OpenCV camera axes,
//! poses as `world_from_camera` 4×4 in metres, T_{n,t} = P_n⁻¹·P_t.

pub mod camera;
pub mod rig;
pub mod trajectory;

pub use camera::{read_pose, relative_pose, write_pose, Intrinsics};
pub use rig::{PoseFrame, Rig, RigView};
pub use trajectory::{sample_views, PoseFormat, Sampling, Trajectory, ViewSample};
