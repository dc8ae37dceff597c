//! The f64 CPU reference of TSDF allocation and integration: the same algorithm as the
//! kernels (see the module docs of [`super`]), in f64, rounding the stored tsdf and
//! colour to the device's grid (i16, u8; floor(x + 0.5)) after every update, so that
//! device and reference agree to one quantum.
//!
//! Allocation is exact here: a block is allocated by a view when the pixel's segment
//! meets the closed block (slab test), not by walking it, and the view is integrated
//! into exactly the blocks its segments meet (allocated by it or by an earlier view),
//! as the device integrates its touched list. For the check, the reference
//! also records which blocks the segments meet within `margin` of the block (the
//! *loose* set) and which they meet more than `margin` inside it (*robust*), and
//! whether some view's segments came within the margin of a block without meeting it
//! robustly (so the device may or may not have integrated that view there); and each
//! voxel records whether any decision of its integration (nearest pixel, the −τ cut,
//! behind the camera) was within a margin of going the other way. Only what is
//! unambiguous is compared with the device's f32 result.

use super::integrate::camera_from_world;
use super::{Blocks, DepthView, Voxel, BLOCK_SIDE, BLOCK_VOXELS, COLOR_SCALE, TSDF_SCALE};
use std::collections::{BTreeMap, BTreeSet};

/// Block coordinates must stay within this (the device's `KEY_RANGE`).
const KEY_RANGE: f64 = 1_048_000.0;
/// Margins of the ambiguity flags: block-boundary distance (m), pixel rounding (px),
/// the −τ cut and z = 0 (m).
pub const BLOCK_MARGIN_M: f64 = 1e-4;
pub const PIXEL_MARGIN: f64 = 2e-3;
pub const DEPTH_MARGIN_M: f64 = 1e-4;

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RefVoxel {
    /// The stored tsdf (a multiple of 1/32767).
    pub tsdf: f64,
    pub weight: u32,
    /// The stored colour (multiples of 1/255).
    pub color: [f64; 3],
    /// A decision of some view's update was within a margin of the other outcome.
    pub ambiguous: bool,
}

#[derive(Clone, Debug)]
pub struct RefBlock {
    /// The view (0-based, in integration order) that allocated the block.
    pub first_view: usize,
    pub voxels: Vec<RefVoxel>,
}

/// When segments met a block within / beyond the margin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Touch {
    pub first_loose: usize,
    pub first_robust: Option<usize>,
    /// Some view met the block within the margin but not robustly.
    pub ambiguous: bool,
}

pub struct Reference {
    pub voxel_size: f64,
    pub truncation: f64,
    pub max_weight: u32,
    /// The blocks allocated (exact slab test).
    pub blocks: BTreeMap<[i32; 3], RefBlock>,
    /// Every block a segment came within the margin of.
    pub touched: BTreeMap<[i32; 3], Touch>,
    views: usize,
}

/// Whether the segment a + t·(b − a), t ∈ [0, 1], meets the box [lo, hi] (per axis).
fn segment_meets_box(a: [f64; 3], b: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        let d = b[k] - a[k];
        if d == 0.0 {
            if a[k] < lo[k] || a[k] > hi[k] {
                return false;
            }
            continue;
        }
        let (mut near, mut far) = ((lo[k] - a[k]) / d, (hi[k] - a[k]) / d);
        if near > far {
            std::mem::swap(&mut near, &mut far);
        }
        t0 = t0.max(near);
        t1 = t1.min(far);
        if t0 > t1 {
            return false;
        }
    }
    true
}

fn apply(m: &[[f64; 4]], p: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
}

/// Whether the view's f32 inverse depth counts as a surface (the device's test, on the
/// same f32 values).
fn has_depth(d: f32, min_idepth: f32) -> bool {
    d > 0.0 && !d.is_infinite() && d >= min_idepth
}

/// floor(x + 0.5): the rounding of the device's stored values.
fn round_half_up(x: f64) -> f64 {
    (x + 0.5).floor()
}

impl Reference {
    pub fn new(voxel_size: f32, truncation: f32, max_weight: u32) -> Reference {
        Reference {
            voxel_size: f64::from(voxel_size),
            truncation: f64::from(truncation),
            max_weight,
            blocks: BTreeMap::new(),
            touched: BTreeMap::new(),
            views: 0,
        }
    }

    /// Allocates the view's blocks, then integrates it into the blocks its segments meet.
    pub fn integrate(&mut self, view: &DepthView<'_>) {
        let keys = self.allocate(view);
        let m = camera_from_world(&view.world_from_camera);
        for key in keys {
            for l in 0..BLOCK_VOXELS {
                let g = [key[0] * 8 + (l % 8) as i32, key[1] * 8 + (l / 8 % 8) as i32, key[2] * 8 + (l / 64) as i32];
                let voxel = &mut self.blocks.get_mut(&key).expect("listed").voxels[l];
                update(voxel, view, &m, g, self.voxel_size, self.truncation, self.max_weight);
            }
        }
        self.views += 1;
    }

    /// Allocates the blocks the view's segments meet and returns them (sorted).
    fn allocate(&mut self, view: &DepthView<'_>) -> BTreeSet<[i32; 3]> {
        let block = self.voxel_size * BLOCK_SIDE as f64;
        let eps = BLOCK_MARGIN_M / block;
        let (min_idepth, pose, tau) = (view.min_idepth(), &view.world_from_camera, self.truncation);
        // This view's blocks met within the margin (true: robustly), and exactly.
        let mut loose: BTreeMap<[i32; 3], bool> = BTreeMap::new();
        let mut met = BTreeSet::new();
        for px in 0..view.width * view.height {
            let d = view.idepth[px];
            if !has_depth(d, min_idepth) {
                continue;
            }
            let z = 1.0 / f64::from(d);
            let (i, j) = ((px / view.width) as f64, (px % view.width) as f64);
            let rc = [(j - view.cx) / view.fx, (i - view.cy) / view.fy, 1.0];
            let at = |s: f64| -> [f64; 3] { apply(pose, [rc[0] * s, rc[1] * s, s]).map(|v| v / block) };
            let (a, b) = (at((z - tau).max(0.0)), at(z + tau));
            if a.iter().chain(&b).any(|v| v.abs() > KEY_RANGE) {
                continue;
            }
            let lo: [i32; 3] = std::array::from_fn(|k| (a[k].min(b[k]) - eps).floor() as i32);
            let hi: [i32; 3] = std::array::from_fn(|k| (a[k].max(b[k]) + eps).floor() as i32);
            for x in lo[0]..=hi[0] {
                for y in lo[1]..=hi[1] {
                    for zb in lo[2]..=hi[2] {
                        let c = [f64::from(x), f64::from(y), f64::from(zb)];
                        let grown = |e: f64| segment_meets_box(a, b, c.map(|v| v - e), c.map(|v| v + 1.0 + e));
                        if !grown(eps) {
                            continue;
                        }
                        let key = [x, y, zb];
                        let robust = loose.entry(key).or_insert(false);
                        if !*robust && grown(-eps) {
                            *robust = true;
                        }
                        if grown(0.0) {
                            met.insert(key);
                        }
                    }
                }
            }
        }
        for (key, robust) in loose {
            let touch = self.touched.entry(key).or_insert(Touch { first_loose: self.views, first_robust: None, ambiguous: false });
            if robust && touch.first_robust.is_none() {
                touch.first_robust = Some(self.views);
            }
            touch.ambiguous |= !robust;
        }
        for key in &met {
            self.blocks.entry(*key).or_insert_with(|| RefBlock { first_view: self.views, voxels: vec![RefVoxel::default(); BLOCK_VOXELS] });
        }
        met
    }

    /// The reference volume in the device's host form (f32, sorted by coordinates).
    pub fn to_blocks(&self) -> Blocks {
        let mut out = Blocks { voxel_size: self.voxel_size as f32, ..Blocks::default() };
        for (key, block) in &self.blocks {
            out.coords.push(*key);
            out.voxels.extend(block.voxels.iter().map(|v| Voxel { tsdf: v.tsdf as f32, weight: v.weight, color: v.color.map(|c| c as f32) }));
        }
        out
    }
}

/// One view's update of voxel `g` (global voxel coordinates), as tsdf_integrate.comp.
fn update(voxel: &mut RefVoxel, view: &DepthView<'_>, camera_from_world: &[[f64; 4]; 3], g: [i32; 3], voxel_size: f64, tau: f64, max_weight: u32) {
    let pw = g.map(|v| (f64::from(v) + 0.5) * voxel_size);
    let pc = apply(camera_from_world, pw);
    if pc[2].abs() < DEPTH_MARGIN_M {
        voxel.ambiguous = true;
    }
    if pc[2] <= 0.0 {
        return;
    }
    let (u, v) = (view.fx * pc[0] / pc[2] + view.cx + 0.5, view.fy * pc[1] / pc[2] + view.cy + 0.5);
    // Rounding boundaries are the integers of u + 0.5 (the image's borders among them).
    let near_integer = |x: f64| (x - x.round()).abs() < PIXEL_MARGIN;
    if (near_integer(u) && u > -1.0 && u < view.width as f64 + 1.0) || (near_integer(v) && v > -1.0 && v < view.height as f64 + 1.0) {
        voxel.ambiguous = true;
    }
    let (j, i) = (u.floor(), v.floor());
    if !(j >= 0.0 && i >= 0.0 && j < view.width as f64 && i < view.height as f64) {
        return;
    }
    let px = i as usize * view.width + j as usize;
    let d = view.idepth[px];
    if !has_depth(d, view.min_idepth()) {
        return;
    }
    let sdf = 1.0 / f64::from(d) - pc[2];
    if (sdf + tau).abs() < DEPTH_MARGIN_M {
        voxel.ambiguous = true;
    }
    if sdf < -tau {
        return;
    }
    let t = (sdf / tau).min(1.0);
    let w = f64::from(voxel.weight);
    voxel.tsdf = round_half_up((voxel.tsdf * w + t) / (w + 1.0) * TSDF_SCALE).clamp(-TSDF_SCALE, TSDF_SCALE) / TSDF_SCALE;
    if let Some(colour) = view.color {
        let c = colour[px];
        for k in 0..3 {
            voxel.color[k] = round_half_up((voxel.color[k] * w + f64::from(c[k])) / (w + 1.0) * COLOR_SCALE).clamp(0.0, COLOR_SCALE) / COLOR_SCALE;
        }
    }
    voxel.weight = (voxel.weight + 1).min(max_weight);
}
