//! kernel-test's check of the TSDF kernels: random depth and colour views (depths in
//! [1, 3] m, some pixels without depth, some views with a max depth, some without
//! colour) from random poses, fused on the device and by the f64 reference. Compared: the allocated block sets (every
//! block a segment crosses by more than the margin is allocated, and no block further
//! than the margin from every segment), and every voxel of the blocks that no view's
//! segments came within the margin of without crossing them robustly (so that
//! whether each view integrated into them is not in doubt), in quanta of its stored
//! fields. The pool starts at 8 blocks in pages of 16, so that it grows by copying its
//! one page and then by adding pages.

use super::reference::Reference;
use super::{DepthView, Volume, BLOCK_VOXELS, COLOR_SCALE, TSDF_SCALE};
use crate::dev::harness::{Check, CheckCx, Comparison, OpDev, Tolerance};
use crate::error::Result;
use glam::{DMat3, DVec3};

/// A random rigid pose: rotation of up to ~0.35 rad about a random axis, translation
/// within ±0.3 m.
fn random_pose(cx: &mut CheckCx<'_>) -> [[f64; 4]; 4] {
    let r = cx.uniform(6);
    let axis = DVec3::new(f64::from(r[0]), f64::from(r[1]), f64::from(r[2]) + 2.0).normalize();
    let rot = DMat3::from_axis_angle(axis, 0.35 * f64::from(r[3]));
    let t = [0.3 * f64::from(r[4]), 0.3 * f64::from(r[5]), 0.1 * f64::from(r[3])];
    std::array::from_fn(|i| if i == 3 { [0.0, 0.0, 0.0, 1.0] } else { [rot.row(i).x, rot.row(i).y, rot.row(i).z, t[i]] })
}

struct Input {
    pose: [[f64; 4]; 4],
    idepth: Vec<f32>,
    color: Option<Vec<[f32; 3]>>,
    max_depth: Option<f64>,
}

impl Input {
    fn view(&self, w: usize, h: usize) -> DepthView<'_> {
        let f = 0.8 * w.max(h) as f64;
        DepthView {
            width: w,
            height: h,
            idepth: &self.idepth,
            color: self.color.as_deref(),
            fx: f,
            fy: f,
            cx: (w as f64 - 1.0) / 2.0,
            cy: (h as f64 - 1.0) / 2.0,
            world_from_camera: self.pose,
            max_depth: self.max_depth,
        }
    }
}

/// dims: [views, height, width, max weight].
fn check(cx: &mut CheckCx<'_>, dims: &[usize]) -> Result<Comparison> {
    let (views, h, w, max_weight) = (dims[0], dims[1], dims[2], dims[3] as u32);
    let (voxel, tau) = (0.05f32, 0.12f32);
    let mut inputs = Vec::new();
    for v in 0..views {
        let pose = random_pose(cx);
        let idepth: Vec<f32> = cx.uniform(h * w).iter().map(|&r| if r < -0.8 { 0.0 } else { 1.0 / (2.0 + r) }).collect();
        let color: Vec<[f32; 3]> = cx.uniform(3 * h * w).chunks_exact(3).map(|c| [0.5 + 0.5 * c[0], 0.5 + 0.5 * c[1], 0.5 + 0.5 * c[2]]).collect();
        inputs.push(Input { pose, idepth, color: (v % 3 != 2).then_some(color), max_depth: (v % 2 == 1).then_some(2.6) });
    }
    let mut volume = Volume::with_page_blocks(cx.ctx, voxel, tau, 8, 16)?;
    volume.set_max_weight(max_weight)?;
    let mut reference = Reference::new(voxel, tau, max_weight);
    for input in &inputs {
        let view = input.view(w, h);
        volume.integrate(cx.ctx, &view)?;
        reference.integrate(&view);
    }
    let device = volume.download()?;

    // Block sets.
    let robust_missing = reference.touched.iter().filter(|(k, t)| t.first_robust.is_some() && device.coords.binary_search(k).is_err()).count();
    let stray = device.coords.iter().filter(|k| !reference.touched.contains_key(*k)).count();

    let (mut got, mut want, mut weights_differ, mut observed) = (Vec::new(), Vec::new(), 0usize, 0usize);
    for (b, key) in device.coords.iter().enumerate() {
        let (Some(touch), Some(block)) = (reference.touched.get(key), reference.blocks.get(key)) else { continue };
        if touch.ambiguous {
            continue;
        }
        for (d, r) in device.block(b).iter().zip(&block.voxels).take(BLOCK_VOXELS) {
            if r.ambiguous {
                continue;
            }
            weights_differ += usize::from(d.weight != r.weight);
            observed += usize::from(r.weight > 0);
            got.push((f64::from(d.tsdf) * TSDF_SCALE).round() as f32);
            want.push((r.tsdf * TSDF_SCALE).round());
            for k in 0..3 {
                got.push((f64::from(d.color[k]) * COLOR_SCALE).round() as f32);
                want.push((r.color[k] * COLOR_SCALE).round());
            }
        }
    }
    let mut c = cx.compare(&got, &want, None, Tolerance::TSDF);
    // A check that allocates or observes nothing would prove nothing.
    c.passed &= robust_missing == 0 && stray == 0 && weights_differ == 0 && observed > 0 && volume.block_count() == device.coords.len();
    if dims == [3, 24, 40, 2] {
        // This shape must have grown the pool from its 8 blocks, past one page.
        c.passed &= volume.capacity() > 8 && volume.page_count() > 1;
    }
    if !c.passed {
        log::warn!("tsdf check {dims:?}: {robust_missing} robustly crossed blocks missing, {stray} stray blocks, {weights_differ} weights differ, {observed} observed voxels compared");
    }
    Ok(c)
}

static CHECKS: &[Check] =
    &[Check { name: "tsdf", shapes: &[&[1, 1, 1, 255], &[2, 7, 13, 255], &[3, 24, 40, 2], &[4, 30, 30, 255]], run: check }];

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: &[], goldens: &[] };

#[cfg(test)]
mod tests {
    use crate::dev::harness::{format_row, run_checks};
    use crate::vk::{CacheDir, Context, Options};

    #[test]
    fn the_device_volume_matches_the_f64_reference() {
        let ctx = Context::with_options(Options { validate: true, cache_dir: CacheDir::Disabled, ..Options::from_env() }).expect("context");
        let rows = run_checks(&ctx, super::CHECKS.iter(), None, |row| println!("{}", format_row(row)));
        assert_eq!(rows.len(), super::CHECKS[0].shapes.len());
        for row in &rows {
            assert!(row.passed(), "{}", format_row(row));
        }
    }
}
