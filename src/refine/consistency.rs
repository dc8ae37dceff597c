//! Multi-view consistency of depth views before fusion.
//!
//! The network's correction of a pixel is a guess from one location's four views; the
//! views of the neighbouring locations (0.65 m apart) see the same surfaces again and
//! were corrected independently. A pixel's point is kept only where other views agree
//! with it, the way multi-view stereo fuses its depth maps (COLMAP's fusion, Gipuma):
//! its point X is taken into each other view j; where X projects onto a pixel of j
//! with a depth z_j, X *agrees* with j if its depth in j is within `tolerance · z_j` of
//! z_j, and X lies in j's *free space* if it is nearer than z_j by more than that (j
//! sees through X, so X is not a surface). X further than z_j is occluded in j and
//! says nothing. A pixel stays if at least `min_agreeing` views agree and at most
//! `max_free_space` see through it.
//!
//! Only views of other locations are asked: one location's views were corrected in one
//! forward, so their errors are not independent (and the rig's views hardly overlap).
//! The check runs on the host in f64 (one projection per pixel and neighbour view).

use super::tsdf::DepthView;
use crate::error::{bad_argument, Error, Result};
use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};

/// The consistency a pixel must have to be fused.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Consistency {
    /// Other views that must see the pixel's point on their own surface; 0 keeps every
    /// pixel (no check).
    pub min_agreeing: usize,
    /// Relative depth tolerance of agreement (and of free space), a fraction of the
    /// other view's depth.
    pub tolerance: f64,
    /// Other views that may see through the point.
    pub max_free_space: usize,
    /// Neighbouring locations on each side whose views are asked.
    pub window: usize,
}

impl Consistency {
    /// No check: every pixel is fused.
    pub const OFF: Consistency = Consistency { min_agreeing: 0, tolerance: 0.02, max_free_space: usize::MAX, window: 0 };

    pub fn validate(&self) -> Result<()> {
        if !(self.tolerance.is_finite() && self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(bad_argument("--consistency-tolerance", "a value in (0, 1) (a fraction of the depth)", self.tolerance.to_string()));
        }
        if self.min_agreeing > 0 && self.window == 0 {
            return Err(Error::InvalidArgument("--consistency-window: must be ≥ 1 location when --consistent-views is above 0".into()));
        }
        Ok(())
    }
}

/// What [`filter`] kept.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Kept {
    /// Pixels with a surface before the check.
    pub surface: usize,
    /// Of those, the pixels kept.
    pub kept: usize,
}

/// A view's pose as the check uses it.
struct Posed<'a> {
    view: &'a DepthView<'a>,
    world_from_camera: DMat4,
    camera_from_world: DMat4,
}

impl<'a> Posed<'a> {
    fn new(view: &'a DepthView<'a>) -> Posed<'a> {
        let rows: [f64; 16] = std::array::from_fn(|i| view.world_from_camera[i / 4][i % 4]);
        let world_from_camera = crate::geometry::camera::mat4_from_rows(&rows);
        Posed { view, world_from_camera, camera_from_world: world_from_camera.inverse() }
    }

    /// The surface depth this view sees where `x` (world) projects, and x's depth in
    /// this view; None where x is behind the camera, outside the image or on no surface.
    fn depth_at(&self, x: DVec3) -> Option<(f64, f64)> {
        let p = self.camera_from_world.transform_point3(x);
        if p.z <= 1e-9 {
            return None;
        }
        let v = self.view;
        let d = v.idepth[crate::geometry::camera::nearest_pixel(v.fx, v.fy, v.cx, v.cy, v.width, v.height, p)?];
        (d > 0.0).then(|| (1.0 / f64::from(d), p.z))
    }
}

/// `view`'s inverse depth with the pixels that `others` do not confirm set to 0 (no
/// surface); see the module docs.
pub fn filter(view: &DepthView<'_>, others: &[DepthView<'_>], consistency: &Consistency) -> (Vec<f32>, Kept) {
    let surface = view.idepth.iter().filter(|&&d| d > 0.0).count();
    if consistency.min_agreeing == 0 {
        return (view.idepth.to_vec(), Kept { surface, kept: surface });
    }
    let this = Posed::new(view);
    let others: Vec<Posed> = others.iter().map(Posed::new).collect();
    let mut kept = 0;
    let idepth = view.idepth.iter().enumerate().map(|(i, &d)| {
        if d <= 0.0 {
            return d;
        }
        let z = 1.0 / f64::from(d);
        let (u, w) = ((i % view.width) as f64, (i / view.width) as f64);
        let x = this.world_from_camera.transform_point3(DVec3::new((u - view.cx) / view.fx * z, (w - view.cy) / view.fy * z, z));
        let (mut agreeing, mut free) = (0, 0);
        for (surface_depth, depth) in others.iter().filter_map(|o| o.depth_at(x)) {
            let tolerance = consistency.tolerance * surface_depth;
            if (depth - surface_depth).abs() <= tolerance {
                agreeing += 1;
            } else if depth < surface_depth - tolerance {
                free += 1;
            }
        }
        if agreeing >= consistency.min_agreeing && free <= consistency.max_free_space {
            kept += 1;
            d
        } else {
            0.0
        }
    }).collect();
    (idepth, Kept { surface, kept })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at (x, 0, 0) looking along +z at the plane z = 5 (depth 5 everywhere).
    fn plane_view(x: f64, idepth: &[f32]) -> DepthView<'_> {
        DepthView {
            width: 16,
            height: 8,
            idepth,
            color: None,
            fx: 10.0,
            fy: 10.0,
            cx: 7.5,
            cy: 3.5,
            world_from_camera: [[1.0, 0.0, 0.0, x], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
            max_depth: None,
        }
    }

    const CHECK: Consistency = Consistency { min_agreeing: 2, tolerance: 0.02, max_free_space: 1, window: 1 };

    #[test]
    fn a_plane_seen_three_times_is_kept_where_two_others_see_it() {
        let plane = vec![0.2f32; 128];
        let (left, right) = (plane_view(-0.5, &plane), plane_view(0.5, &plane));
        let (kept, count) = filter(&plane_view(0.0, &plane), &[left, right], &CHECK);
        // The others are 0.5 m to either side: at depth 5 with f = 10 that is one pixel,
        // so the first and last columns fall outside one of them.
        for (i, &d) in kept.iter().enumerate() {
            let column = i % 16;
            let expected = if column == 0 || column == 15 { 0.0 } else { 0.2 };
            assert_eq!(d, expected, "pixel {i}");
        }
        assert_eq!(count, Kept { surface: 128, kept: 112 });
    }

    #[test]
    fn a_point_off_the_surface_is_dropped_and_within_tolerance_kept() {
        let plane = vec![0.2f32; 128];
        let mut bumped = plane.clone();
        bumped[3 * 16 + 8] = 1.0 / 4.0; // 1 m in front of the plane: both others see through it
        bumped[3 * 16 + 9] = 1.0 / 6.0; // 1 m behind: occluded in both, agreeing with none
        bumped[4 * 16 + 8] = 1.0 / 5.05; // 1% off: agrees
        let (left, right) = (plane_view(-0.5, &plane), plane_view(0.5, &plane));
        let (kept, _) = filter(&plane_view(0.0, &bumped), &[left, right], &CHECK);
        assert_eq!(kept[3 * 16 + 8], 0.0);
        assert_eq!(kept[3 * 16 + 9], 0.0);
        assert_eq!(kept[4 * 16 + 8], 1.0 / 5.05);
        assert_eq!(kept[4 * 16 + 9], 0.2);
    }

    #[test]
    fn free_space_beyond_the_allowance_drops_a_point_others_agree_with() {
        let plane = vec![0.2f32; 128];
        let behind = vec![1.0 / 7.0f32; 128];
        let views = [plane_view(-0.5, &plane), plane_view(0.5, &plane), plane_view(0.0, &behind), plane_view(0.1, &behind)];
        let check = Consistency { max_free_space: 1, ..CHECK };
        let (kept, _) = filter(&plane_view(0.0, &plane), &views, &check);
        assert_eq!(kept[3 * 16 + 8], 0.0, "two views see through it");
        let (kept, _) = filter(&plane_view(0.0, &plane), &views, &Consistency { max_free_space: 2, ..CHECK });
        assert_eq!(kept[3 * 16 + 8], 0.2);
    }

    #[test]
    fn off_keeps_everything_and_bad_tolerances_are_refused() {
        let plane = vec![0.2f32; 128];
        let (kept, count) = filter(&plane_view(0.0, &plane), &[], &Consistency::OFF);
        assert_eq!((kept, count), (plane.clone(), Kept { surface: 128, kept: 128 }));
        for t in [0.0, -0.1, 1.0, f64::NAN] {
            let e = Consistency { tolerance: t, ..CHECK }.validate().unwrap_err().to_string();
            assert!(e.contains("--consistency-tolerance"), "{e}");
        }
        assert!(Consistency { window: 0, ..CHECK }.validate().is_err());
    }
}
