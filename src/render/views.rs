//! Views of a mesh from cameras in one submission: what `refine`, the online map, the
//! API's renderer and `eval`'s observed-view check all render before they correct.

use super::raster::{self, GpuMesh, RasterCamera, FEATURES};
use crate::error::{mismatch, Error, Result};
use crate::geometry::{Intrinsics, Rig, ViewSample};
use crate::tensor::{DType, Tensor};
use crate::vk::Context;

/// Renders `samples` (views of one size) from the mesh: features `[n, 8, h, w]` and ids.
pub fn render_views(ctx: &Context, mesh: &GpuMesh, rig: &Rig, samples: &[&ViewSample], near: f64, far: f64) -> Result<(Tensor, Tensor)> {
    let cameras: Vec<(Intrinsics, [[f64; 4]; 4])> = samples.iter().map(|s| (rig.views[s.view].intrinsics, pose_rows(&s.world_from_camera))).collect();
    render_cameras(ctx, mesh, &cameras, near, far)
}

/// A pose as the row-major 4×4 the renderer and the network take.
pub fn pose_rows(m: &glam::DMat4) -> [[f64; 4]; 4] {
    let p = crate::geometry::camera::mat4_to_rows(m);
    std::array::from_fn(|r| std::array::from_fn(|c| p[4 * r + c]))
}

/// Renders views of one size (intrinsics and world_from_camera each) in one
/// submission: features `[n, 8, h, w]` and ids `[n, 1, h, w]` on the device.
pub fn render_cameras(ctx: &Context, mesh: &GpuMesh, cameras: &[(Intrinsics, [[f64; 4]; 4])], near: f64, far: f64) -> Result<(Tensor, Tensor)> {
    let k = cameras.first().ok_or_else(|| Error::InvalidArgument("render: no view to render".into()))?.0;
    let (h, w, n) = (k.height as usize, k.width as usize, cameras.len());
    if let Some((i, (other, _))) = cameras.iter().enumerate().find(|(_, (c, _))| (c.width, c.height) != (k.width, k.height)) {
        return Err(mismatch("render", &format!("size of view {i}"), format!("{h}×{w}, view 0's (the views of one call share a size)"), format!("{}×{}", other.height, other.width)));
    }
    let (features, ids) = (ctx.tensor(&[n, FEATURES, h, w], DType::F32)?, ctx.tensor(&[n, 1, h, w], DType::U32)?);
    let mut rec = ctx.recorder()?;
    for (i, (intrinsics, pose)) in cameras.iter().enumerate() {
        let camera = RasterCamera::from_pose(*intrinsics, *pose, near, far);
        raster::render(&mut rec, mesh, &camera, &features, &ids, i)?;
    }
    rec.submit()?;
    Ok((features, ids))
}
