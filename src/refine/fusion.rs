//! The fusion path `mvrefine refine` ([`super::job`]) and the embedding API's map
//! ([`crate::api::Map`]) share: locations of depth views come in order; each is
//! checked against the views of the locations around it ([`consistency`]) once the
//! `window` locations after it are there ([`Window`]), and integrated into a device
//! TSDF ([`Tsdf`]) whose blocks go to the host when no view is near them and come
//! back to the device before a view reaches them again, so the device holds the blocks
//! near the current stretch and the result is that of a volume that never evicted.

use super::consistency::{self, Consistency, Kept};
use super::tsdf::stream::SurfaceStream;
use super::tsdf::{Blocks, DepthView, PackedBlocks, Volume, BLOCK_SIDE};
use crate::error::Result;
use crate::geometry::Intrinsics;
use crate::model::geometry::Pose;
use crate::vk::Context;
use std::collections::VecDeque;
use std::path::Path;

/// One view to fuse: its camera, the inverse depth proposed for it and, where the
/// rule falls back, the depth to fuse where the check drops a proposed pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct FusionView {
    pub intrinsics: Intrinsics,
    /// world_from_camera, row-major, metres (rigid).
    pub world_from_camera: Pose,
    /// Row-major `[height, width]`, m⁻¹, 0 = no surface.
    pub idepth: Vec<f32>,
    /// Same layout: what [`FuseRule::fallback`] fuses where the check drops a pixel
    /// (`refine`: the low-quality depth).
    pub fallback: Option<Vec<f32>>,
    /// Same layout, in [0, 1].
    pub color: Option<Vec<[f32; 3]>>,
}

impl FusionView {
    /// The view with `idepth` as the depth fusion and the check read.
    pub fn depth<'a>(&'a self, idepth: &'a [f32], max_depth: f64) -> DepthView<'a> {
        let k = self.intrinsics;
        DepthView { width: k.width as usize, height: k.height as usize, idepth, color: self.color.as_deref(), fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy, world_from_camera: self.world_from_camera, max_depth: Some(max_depth) }
    }

    /// The camera centre (world, metres).
    pub fn centre(&self) -> [f64; 3] {
        [self.world_from_camera[0][3], self.world_from_camera[1][3], self.world_from_camera[2][3]]
    }
}

/// What a location's views must pass to be fused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FuseRule {
    pub consistency: Consistency,
    /// Where the check drops a proposed pixel, fuse the view's fallback depth there.
    pub fallback: bool,
    /// Depths further than this are not fused, metres.
    pub max_depth: f64,
}

/// A location in the window: its views and what the caller keeps beside them.
#[derive(Clone, Debug)]
pub struct Entry<T> {
    /// The location's number in the stream (0 for the first pushed).
    pub number: usize,
    pub views: Vec<FusionView>,
    pub extra: T,
}

/// The locations the consistency check still needs: those not fused yet and the
/// `window` before the next one to fuse.
#[derive(Clone, Debug)]
pub struct Window<T> {
    pub rule: FuseRule,
    entries: VecDeque<Entry<T>>,
    added: usize,
    fused: usize,
}

impl<T> Window<T> {
    pub fn new(rule: FuseRule) -> Window<T> {
        Window { rule, entries: VecDeque::new(), added: 0, fused: 0 }
    }

    /// A window as [`entries`](Self::entries), [`added`](Self::added) and
    /// [`fused`](Self::fused) described it (a saved map's).
    pub fn restored(rule: FuseRule, entries: Vec<Entry<T>>, added: usize, fused: usize) -> Window<T> {
        Window { rule, entries: entries.into(), added, fused }
    }

    /// Appends the next location.
    pub fn push(&mut self, views: Vec<FusionView>, extra: T) {
        self.entries.push_back(Entry { number: self.added, views, extra });
        self.added += 1;
    }

    /// Takes the last pushed location back out (a call that failed after pushing it).
    pub fn pop_last(&mut self) {
        if self.entries.pop_back().is_some() {
            self.added -= 1;
        }
    }

    /// Locations pushed.
    pub fn added(&self) -> usize {
        self.added
    }

    /// Locations fused.
    pub fn fused(&self) -> usize {
        self.fused
    }

    pub fn entries(&self) -> impl Iterator<Item = &Entry<T>> {
        self.entries.iter()
    }

    /// The next location to fuse, where the `window` locations after it are there (or
    /// `finishing`: the stream has ended, and it is checked against those before it).
    pub fn next_ready(&self, finishing: bool) -> Option<usize> {
        let at = self.fused;
        (at < self.added && (finishing || at + self.rule.consistency.window < self.added)).then_some(at)
    }

    /// Location `at` (still in the window).
    pub fn location(&self, at: usize) -> &Entry<T> {
        self.entries.iter().find(|e| e.number == at).expect("the location is in the window")
    }

    /// Location `at`'s views checked against the views of the other locations within
    /// the window around it: each view's depth to fuse and what the check kept.
    pub fn checked(&self, at: usize) -> Vec<(Vec<f32>, Kept)> {
        let (rule, reach) = (&self.rule, self.rule.consistency.window);
        let neighbours: Vec<DepthView> = self.entries.iter().filter(|e| e.number != at && e.number.abs_diff(at) <= reach).flat_map(|e| e.views.iter().map(|v| v.depth(&v.idepth, rule.max_depth))).collect();
        self.location(at).views.iter().map(|view| {
            let (mut idepth, kept) = consistency::filter(&view.depth(&view.idepth, rule.max_depth), &neighbours, &rule.consistency);
            if let (true, Some(fallback)) = (rule.fallback, &view.fallback) {
                for ((d, &f), &proposed) in idepth.iter_mut().zip(fallback).zip(&view.idepth) {
                    if *d == 0.0 && proposed > 0.0 {
                        *d = f;
                    }
                }
            }
            (idepth, kept)
        }).collect()
    }

    /// Records that location `at` (the one [`next_ready`](Self::next_ready) gave) is
    /// fused, and lets go of the locations no later one is checked against.
    pub fn mark_fused(&mut self, at: usize) {
        debug_assert_eq!(at, self.fused);
        self.fused += 1;
        let reach = self.rule.consistency.window;
        while self.entries.front().is_some_and(|e| e.number < self.fused && e.number + reach < self.fused) {
            self.entries.pop_front();
        }
    }
}

/// How far from its centre a view of `intrinsics` reaches: (max depth + τ) along its
/// longest pixel ray, plus half a block's diagonal (blocks are judged by their centres).
pub fn reach(intrinsics: impl IntoIterator<Item = Intrinsics>, max_depth: f64, truncation: f64, voxel: f64) -> f64 {
    let longest_ray = intrinsics.into_iter().map(|k| {
        let (u, w) = ((k.cx + 0.5).max(f64::from(k.width) - 0.5 - k.cx), (k.cy + 0.5).max(f64::from(k.height) - 0.5 - k.cy));
        (1.0 + (u / k.fx).powi(2) + (w / k.fy).powi(2)).sqrt()
    }).fold(1.0, f64::max);
    (max_depth + truncation) * longest_ray + 0.5 * 3f64.sqrt() * voxel * BLOCK_SIDE as f64
}

/// A TSDF volume on the device with the blocks it evicted: on the host, or, where its
/// surface is streamed ([`Tsdf::streaming`]), meshed into a file as they become final.
pub struct Tsdf {
    pub volume: Volume,
    /// Blocks off the device, packed as the device stores them (none where streamed).
    pub host: PackedBlocks,
    /// Where evicted blocks go instead of `host`: their surface, into a file.
    surface: Option<SurfaceStream>,
    /// Blocks evicted into the streamed surface.
    streamed: usize,
    /// What the checks of the locations fused kept.
    pub kept: Kept,
}

impl Tsdf {
    pub fn new(ctx: &Context, voxel: f64, truncation: f64) -> Result<Tsdf> {
        Ok(Tsdf { volume: Volume::new(ctx, voxel as f32, truncation as f32)?, host: PackedBlocks::default(), surface: None, streamed: 0, kept: Kept::default() })
    }

    /// A volume whose evicted blocks are meshed as they leave, into the PLY file `mesh`
    /// ([`SurfaceStream`]): [`evict`](Self::evict)'s `far` must then be final (no view
    /// still to come reaches those blocks, allocated or not), and
    /// [`finish_surface`](Self::finish_surface) writes the file. The host holds only the
    /// blocks along the border of what is meshed.
    pub fn streaming(ctx: &Context, voxel: f64, truncation: f64, mesh: &Path) -> Result<Tsdf> {
        let surface = Some(SurfaceStream::create(mesh, voxel as f32)?);
        Ok(Tsdf { surface, ..Tsdf::new(ctx, voxel, truncation)? })
    }

    /// Of a streaming volume: meshes the blocks still on the device and writes the
    /// file (not where the surface is empty). None where the volume does not stream.
    pub fn finish_surface(&mut self) -> Result<Option<Streamed>> {
        let Some(surface) = self.surface.take() else { return Ok(None) };
        let most_held = surface.most_held();
        let (vertices, triangles) = surface.finish(self.volume.download_packed()?)?;
        Ok(Some(Streamed { vertices, triangles, most_held }))
    }

    /// Side of a block, metres.
    pub fn block_side(&self) -> f64 {
        f64::from(self.volume.voxel_size()) * BLOCK_SIDE as f64
    }

    /// Fuses one location's views with `depths` (one a view), all or none: the host
    /// blocks within `reach` of a view's centre come back to the device first, so no
    /// block is fused apart from its evicted copy (where the views then do not fit the
    /// device, those blocks stay on it: the volume holds what it held).
    pub fn fuse(&mut self, ctx: &Context, views: &[FusionView], depths: &[Vec<f32>], kept: Kept, max_depth: f64, reach: f64) -> Result<()> {
        let side = self.block_side();
        let near = |c: [i32; 3]| views.iter().any(|v| distance2(block_centre(c, side), v.centre()) <= reach * reach);
        if self.host.coords.iter().any(|&c| near(c)) {
            let mut returning = std::mem::take(&mut self.host);
            self.host = returning.split_off(|c| !near(c));
            // Moved, not changed: the map holds the same blocks whatever comes next.
            if let Err(e) = self.volume.restore(ctx, &returning) {
                self.host.append(returning);
                return Err(e);
            }
        }
        let depth_views: Vec<DepthView> = views.iter().zip(depths).map(|(v, d)| v.depth(d, max_depth)).collect();
        self.volume.integrate_all(ctx, &depth_views)?;
        self.kept.surface += kept.surface;
        self.kept.kept += kept.kept;
        Ok(())
    }

    /// Moves the device blocks `far` picks to the host, or into the streamed surface.
    pub fn evict(&mut self, ctx: &Context, far: impl Fn([i32; 3]) -> bool) -> Result<()> {
        let gone = self.volume.evict_packed(ctx, &far)?;
        match &mut self.surface {
            Some(surface) => {
                self.streamed += gone.len();
                surface.take(gone, far)
            }
            None => {
                self.host.append(gone);
                Ok(())
            }
        }
    }

    /// The blocks `pick` chooses, from the device and the host, decoded and sorted.
    pub fn blocks(&self, pick: impl Fn([i32; 3]) -> bool) -> Result<Blocks> {
        let (device, voxel) = (self.volume.download_packed()?.picked(&pick), self.volume.voxel_size());
        Blocks::merged(vec![device.decode(voxel), self.host.picked(&pick).decode(voxel)])
    }

    /// Every block as the device stores them (device ones first): what a saved map holds.
    pub fn packed(&self) -> Result<PackedBlocks> {
        let mut all = self.volume.download_packed()?;
        all.append(self.host.clone());
        Ok(all)
    }

    /// Blocks fused, on the device, on the host and streamed.
    pub fn block_count(&self) -> usize {
        self.volume.block_count() + self.host.len() + self.streamed
    }
}

/// What a streamed surface came to ([`Tsdf::finish_surface`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Streamed {
    pub vertices: usize,
    pub triangles: usize,
    /// The most evicted blocks held on the host at once, waiting for their neighbours.
    pub most_held: usize,
}

/// The centre of block `c` of blocks of `side` metres (world, metres).
pub fn block_centre(c: [i32; 3], side: f64) -> [f64; 3] {
    c.map(|v| (f64::from(v) + 0.5) * side)
}

pub fn distance2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum()
}
