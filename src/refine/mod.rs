//! Refined geometry from views: `mvrefine refine` ([`job`]) corrects the views of a
//! low-quality mesh along a trajectory and fuses them back into a point cloud
//! ([`points`]) and a mesh (TSDF fusion on the device and surface extraction, [`tsdf`]).

pub mod consistency;
pub mod fusion;
pub mod job;
pub mod points;
pub mod tsdf;
