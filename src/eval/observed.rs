//! The region a trajectory observes, for comparing meshes on what was seen (the way
//! the DTU benchmark masks its evaluation with the observed region).
//!
//! A mesh fused from views can only recover what the views see; a low-quality mesh of
//! the whole scene also covers what no view sees. Compared on the whole reference,
//! completeness measures the trajectory, not the reconstruction. With a region, the
//! comparison counts:
//!
//! - **reference samples that a view sees**: inside its image, between `near` and the
//!   max depth (depth along the optical axis), and on the reference's own surface there
//!   — its depth within [`VISIBLE_TOLERANCE`] of the reference rendered into that view,
//!   at the pixel it falls on (so occluded samples do not count). These are what
//!   completeness and recall average over.
//! - **the measured mesh's samples inside a view's frustum** (image, near to max depth),
//!   occluded or not. These are what accuracy and precision average over: a mesh is
//!   judged on all it puts where the views look, including surfaces behind the
//!   reference's (which a visibility test against the reference would excuse).

use crate::error::{bad_argument, Result};
use crate::geometry::{Rig, ViewSample};
use crate::render::raster::GpuMesh;
use crate::render::Mesh;
use crate::vk::Context;
use glam::{DMat4, DVec3};

/// A reference sample is visible in a view where its depth z is within
/// `absolute + relative · z` of the rendered reference depth at its pixel: the nearest
/// pixel's ray meets the surface up to half a pixel away, which on a slanted surface
/// changes the depth by a few percent.
pub const VISIBLE_TOLERANCE: (f64, f64) = (0.05, 0.05);

/// One view of the region: its camera and the reference's inverse depth as it sees it.
pub struct ObservedView {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub camera_from_world: DMat4,
    /// The reference's inverse depth, row-major `[height, width]`, 0 = no surface.
    pub reference_idepth: Vec<f32>,
}

/// What a set of views observes (see the module docs).
pub struct ObservedRegion {
    pub views: Vec<ObservedView>,
    pub near: f64,
    pub max_depth: f64,
}

impl ObservedRegion {
    /// Renders `reference` into every view of `samples` (through `rig`), one location's
    /// views a submission.
    pub fn render(ctx: &Context, reference: &Mesh, rig: &Rig, samples: &[ViewSample], near: f64, max_depth: f64) -> Result<ObservedRegion> {
        if !(near.is_finite() && near > 0.0 && max_depth.is_finite() && max_depth > near) {
            return Err(bad_argument("--max-depth", format!("finite and above the near plane ({near} m)"), max_depth.to_string()));
        }
        let mesh = GpuMesh::upload(ctx, &reference.positions, &reference.colors, &reference.triangles)?;
        let mut views = Vec::with_capacity(samples.len());
        let locations = samples.iter().map(|s| s.location).max().map_or(0, |l| l + 1);
        for l in 0..locations {
            let at: Vec<&ViewSample> = samples.iter().filter(|s| s.location == l).collect();
            if at.is_empty() {
                continue;
            }
            let (features, _) = crate::render::views::render_views(ctx, &mesh, rig, &at, near, max_depth * 2.0)?;
            let host = features.download_f32()?;
            for (i, s) in at.iter().enumerate() {
                let k = rig.views[s.view].intrinsics;
                let hw = (k.width * k.height) as usize;
                // Channel 0 of the features is the inverse depth.
                let plane = &host[i * crate::render::raster::FEATURES * hw..][..hw];
                views.push(ObservedView {
                    width: k.width as usize,
                    height: k.height as usize,
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                    camera_from_world: s.world_from_camera.inverse(),
                    reference_idepth: plane.to_vec(),
                });
            }
        }
        Ok(ObservedRegion { views, near, max_depth })
    }

    /// The pixel index and depth of `p` in `view`, where it lies inside its frustum.
    fn project(&self, view: &ObservedView, p: DVec3) -> Option<(usize, f64)> {
        let c = view.camera_from_world.transform_point3(p);
        if !(c.z >= self.near && c.z <= self.max_depth) {
            return None;
        }
        crate::geometry::camera::nearest_pixel(view.fx, view.fy, view.cx, view.cy, view.width, view.height, c).map(|pixel| (pixel, c.z))
    }

    /// Whether `p` lies inside some view's frustum (near to max depth).
    pub fn in_frustum(&self, p: &[f64; 3]) -> bool {
        let p = DVec3::from_array(*p);
        self.views.iter().any(|v| self.project(v, p).is_some())
    }

    /// Whether some view sees `p` on the reference's surface (not occluded).
    pub fn sees(&self, p: &[f64; 3]) -> bool {
        let p = DVec3::from_array(*p);
        self.views.iter().any(|v| {
            self.project(v, p).is_some_and(|(pixel, z)| {
                let d = v.reference_idepth[pixel];
                d > 0.0 && (z - 1.0 / f64::from(d)).abs() <= VISIBLE_TOLERANCE.0 + VISIBLE_TOLERANCE.1 * z
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at the origin looking along +z whose reference is a wall at depth 5.
    fn region() -> ObservedRegion {
        let view = ObservedView { width: 16, height: 8, fx: 10.0, fy: 10.0, cx: 7.5, cy: 3.5, camera_from_world: DMat4::IDENTITY, reference_idepth: vec![0.2; 128] };
        ObservedRegion { views: vec![view], near: 0.1, max_depth: 10.0 }
    }

    #[test]
    fn the_wall_is_seen_what_lies_behind_it_is_not_but_is_in_the_frustum() {
        let r = region();
        assert!(r.sees(&[0.0, 0.0, 5.0]));
        assert!(r.sees(&[0.5, -0.5, 5.2]), "within the tolerance");
        assert!(!r.sees(&[0.0, 0.0, 7.0]), "occluded by the wall");
        assert!(r.in_frustum(&[0.0, 0.0, 7.0]));
        assert!(!r.sees(&[0.0, 0.0, 3.0]), "in front of the wall: free space, not the reference's surface");
        assert!(r.in_frustum(&[0.0, 0.0, 3.0]));
        assert!(!r.in_frustum(&[0.0, 0.0, 11.0]), "beyond the max depth");
        assert!(!r.in_frustum(&[0.0, 0.0, -1.0]), "behind the camera");
        assert!(!r.in_frustum(&[5.0, 0.0, 5.0]), "outside the image (u = 17.5)");
    }
}
