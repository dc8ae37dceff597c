//! [`Map`]: online fusion for a robot. Locations come one at a time (each a few views'
//! inverse depth with their cameras: the [`Refiner`](super::Refiner)'s corrections or
//! raw depth); each is checked against the locations around it with `mvrefine
//! refine`'s consistency rule and fused into refine's device TSDF, whose blocks go to
//! the host when no view is near them ([`crate::refine::fusion`]: the same code
//! `refine` runs). The mesh of the blocks near a pose, or of everything, comes out on
//! request; the map saves to a file and loads again ([`super::map_file`]).

use super::{check_cameras, Camera, Engine, Image, Views, FEATURE_CHANNELS};
use crate::error::{mismatch, Error, Result};
use crate::refine::consistency::{Consistency, Kept};
use crate::refine::fusion::{self, block_centre, distance2, FuseRule, FusionView, Tsdf, Window};
use crate::refine::tsdf::marching_tetrahedra::marching_tetrahedra;
use crate::render::Mesh;
use serde::{Deserialize, Serialize};
use std::sync::{Mutex, MutexGuard};

/// How a [`Map`] fuses: `mvrefine refine`'s options of the same names, and its
/// defaults ([`MapOptions::default`]). Laid out for C: `mvr_map_options`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapOptions {
    /// TSDF voxel, metres (`--voxel`, 0.02).
    pub voxel: f64,
    /// TSDF truncation τ, metres; 0: four voxels (`--truncation`).
    pub truncation: f64,
    /// Depths further than this are not fused, metres (`--max-depth`, 6).
    pub max_depth: f64,
    /// Views of the other locations that must agree with a pixel for it to be fused;
    /// 0 fuses every pixel (`--consistent-views`, 2).
    pub consistent_views: u32,
    /// Agreement tolerance, a fraction of the depth (`--consistency-tolerance`, 0.02).
    pub consistency_tolerance: f64,
    /// Locations on each side a location is checked against (`--consistency-window`,
    /// 4): a location is fused once this many after it have been added.
    pub consistency_window: u32,
    /// Views that may see through a pixel's point (`--free-space-views`, 1).
    pub free_space_views: u32,
    /// Where the check drops a pixel, fuse the rendered views' low-quality depth there
    /// (`--fallback lq`, the default; only where a location comes with its features).
    pub fallback: bool,
}

impl Default for MapOptions {
    fn default() -> MapOptions {
        MapOptions { voxel: 0.02, truncation: 0.0, max_depth: 6.0, consistent_views: 2, consistency_tolerance: 0.02, consistency_window: 4, free_space_views: 1, fallback: true }
    }
}

impl MapOptions {
    /// τ in metres (four voxels where 0).
    pub fn truncation(&self) -> f64 {
        if self.truncation == 0.0 { 4.0 * self.voxel } else { self.truncation }
    }

    pub(super) fn rule(&self) -> FuseRule {
        let consistency = Consistency { min_agreeing: self.consistent_views as usize, tolerance: self.consistency_tolerance, max_free_space: self.free_space_views as usize, window: self.consistency_window as usize };
        FuseRule { consistency, fallback: self.fallback, max_depth: self.max_depth }
    }

    /// Checks every field; the message names it.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: f64| if v.is_finite() && v > 0.0 { Ok(()) } else { Err(Error::InvalidArgument(format!("map options: `{name}` must be > 0 and finite, got {v}"))) };
        positive("voxel", self.voxel)?;
        positive("max_depth", self.max_depth)?;
        if !(self.truncation == 0.0 || self.truncation.is_finite() && self.truncation >= self.voxel) {
            return Err(Error::InvalidArgument(format!("map options: `truncation` must be 0 (four voxels) or ≥ `voxel` ({} m) and finite, got {}", self.voxel, self.truncation)));
        }
        self.rule().consistency.validate().map_err(|e| Error::InvalidArgument(format!("map options: {e}")))
    }
}

/// What a [`Map`] holds, for watching its memory. Laid out for C: `mvr_map_stats`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MapStats {
    /// Locations added, and of those fused (the rest wait for their later neighbours).
    pub locations: usize,
    pub fused: usize,
    /// Blocks of 8×8×8 voxels on the device, and off it on the host.
    pub device_blocks: usize,
    pub host_blocks: usize,
    /// Device memory of the volume (capacity included), bytes.
    pub device_bytes: u64,
    /// Host memory of the evicted blocks and of the views the window keeps, bytes.
    pub host_bytes: u64,
    /// Pixels with a surface the checks saw, and of those the pixels fused as proposed.
    pub surface_pixels: usize,
    pub kept_pixels: usize,
}

/// A growing map: refine's device TSDF with eviction and its consistency window.
/// `Send + Sync`; calls on one map take turns (and the engine's work with the rest of
/// the engine's).
pub struct Map {
    pub(super) engine: Engine,
    pub(super) state: Mutex<MapState>,
}

/// Locations fused between two evictions (refine's rate).
const EVICT_EVERY: usize = 8;

pub(super) struct MapState {
    pub(super) options: MapOptions,
    pub(super) tsdf: Tsdf,
    pub(super) window: Window<()>,
}

impl Map {
    /// An empty map on the engine's device.
    pub fn new(engine: &Engine, options: MapOptions) -> Result<Map> {
        options.validate()?;
        let tsdf = Tsdf::new(&engine.context(), options.voxel, options.truncation())?;
        Ok(Map::of(engine, MapState { options, tsdf, window: Window::new(options.rule()) }))
    }

    pub(super) fn of(engine: &Engine, state: MapState) -> Map {
        Map { engine: engine.clone(), state: Mutex::new(state) }
    }

    pub fn options(&self) -> MapOptions {
        self.state().options
    }

    pub(super) fn state(&self) -> MutexGuard<'_, MapState> {
        crate::vk::context::lock(&self.state)
    }

    /// Adds one location: its views' cameras (one size, h×w), their inverse depth
    /// `idepth` (count·h·w, view-major, m⁻¹, 0 where there is no surface: finite and
    /// ≥ 0) and, where the views were rendered, their `features` (count·8·h·w, as
    /// [`Renderer::render`](super::Renderer::render) gives them: the colour is fused
    /// and the low-quality depth is the fallback). The location is fused once
    /// `consistency_window` more have come (or at [`finish`](Self::finish)). A bad call
    /// changes nothing.
    pub fn add(&self, cameras: &[Camera], idepth: &[f32], features: Option<&[f32]>) -> Result<()> {
        let views = location_views(cameras, idepth, features)?;
        let mut state = self.state();
        let ctx = self.engine.context();
        state.window.push(views, ());
        let fused = state.fuse_ready(&ctx, false);
        if fused.is_err() {
            state.window.pop_last();
        }
        fused
    }

    /// [`add`](Self::add) of rendered views and their corrections ([`Refiner::correct`](super::Refiner::correct)).
    pub fn add_corrected(&self, views: &Views, corrected: &[Image]) -> Result<()> {
        let idepth: Vec<f32> = corrected.iter().flat_map(|i| i.data.iter().copied()).collect();
        self.add(&views.cameras, &idepth, Some(&views.features))
    }

    /// Fuses the locations still waiting for later neighbours, each checked against
    /// those before it (as `refine` does at a trajectory's end). Locations added after
    /// are checked against these too.
    pub fn finish(&self) -> Result<()> {
        let mut state = self.state();
        state.fuse_ready(&self.engine.context(), true)
    }

    /// The surface of every block fused so far (marching tetrahedra with vertex
    /// colours); empty where there is none yet.
    pub fn mesh(&self) -> Result<Mesh> {
        self.state().mesh(&self.engine, |_| true)
    }

    /// The surface of the blocks whose centres are within `radius` metres of the
    /// camera centre of `world_from_camera` (row-major 4×4, rigid).
    pub fn mesh_near(&self, world_from_camera: &[f64; 16], radius: f64) -> Result<Mesh> {
        let m = crate::geometry::camera::mat4_from_rows(world_from_camera);
        crate::geometry::camera::check_rigid(&m, crate::geometry::camera::ORTHONORMAL_TOLERANCE).map_err(|e| Error::InvalidArgument(format!("mesh near a pose: world_from_camera: {e}")))?;
        if !(radius.is_finite() && radius > 0.0) {
            return Err(Error::InvalidArgument(format!("mesh near a pose: radius must be > 0 and finite (metres), got {radius}")));
        }
        let centre = [world_from_camera[3], world_from_camera[7], world_from_camera[11]];
        let state = self.state();
        let side = state.tsdf.block_side();
        state.mesh(&self.engine, |c| distance2(block_centre(c, side), centre) <= radius * radius)
    }

    /// What the map holds and the memory it takes.
    pub fn stats(&self) -> MapStats {
        let state = self.state();
        let t = &state.tsdf;
        let window_bytes: usize = state.window.entries().flat_map(|e| &e.views).map(|v| 4 * (v.idepth.len() + v.fallback.as_ref().map_or(0, Vec::len) + 3 * v.color.as_ref().map_or(0, Vec::len))).sum();
        MapStats {
            locations: state.window.added(),
            fused: state.window.fused(),
            device_blocks: t.volume.block_count(),
            host_blocks: t.host.len(),
            device_bytes: t.volume.device_bytes(),
            host_bytes: t.host.bytes() + window_bytes as u64,
            surface_pixels: t.kept.surface,
            kept_pixels: t.kept.kept,
        }
    }
}

impl MapState {
    /// Fuses the locations that are ready ([`Window::next_ready`]); before each eighth,
    /// the device blocks no view of the window reaches go to the host (which changes
    /// what the map holds nowhere: [`Tsdf::fuse`] brings back what a view reaches).
    fn fuse_ready(&mut self, ctx: &crate::Context, finishing: bool) -> Result<()> {
        let max_depth = self.options.max_depth;
        while let Some(at) = self.window.next_ready(finishing) {
            let reach = |views: &[FusionView]| fusion::reach(views.iter().map(|v| v.intrinsics), max_depth, self.options.truncation(), self.options.voxel);
            if at > 0 && at % EVICT_EVERY == 0 {
                let centres: Vec<([f64; 3], f64)> = self.window.entries().flat_map(|e| e.views.iter().map(|v| (v.centre(), reach(std::slice::from_ref(v))))).collect();
                let side = self.tsdf.block_side();
                self.tsdf.evict(ctx, |c| centres.iter().all(|&(x, r)| distance2(block_centre(c, side), x) > r * r))?;
            }
            let checked = self.window.checked(at);
            let entry = self.window.location(at);
            let kept = checked.iter().fold(Kept::default(), |k, (_, c)| Kept { surface: k.surface + c.surface, kept: k.kept + c.kept });
            let depths: Vec<Vec<f32>> = checked.into_iter().map(|(d, _)| d).collect();
            let reach = reach(&entry.views);
            self.tsdf.fuse(ctx, &entry.views, &depths, kept, max_depth, reach)?;
            self.window.mark_fused(at);
        }
        Ok(())
    }

    fn mesh(&self, engine: &Engine, pick: impl Fn([i32; 3]) -> bool) -> Result<Mesh> {
        let _ctx = engine.context();
        Ok(marching_tetrahedra(&self.tsdf.blocks(pick)?))
    }
}

/// Checks one location's input and makes its views: the cameras, then the lengths,
/// then every value (the message names the view and pixel).
fn location_views(cameras: &[Camera], idepth: &[f32], features: Option<&[f32]>) -> Result<Vec<FusionView>> {
    let (h, w) = check_cameras(cameras)?;
    let (n, hw) = (cameras.len(), h * w);
    if idepth.len() != n * hw {
        return Err(mismatch("map", "length of idepth", format!("{n} views × {h}×{w} = {}", n * hw), idepth.len()));
    }
    if let Some(f) = features {
        if f.len() != n * FEATURE_CHANNELS * hw {
            return Err(mismatch("map", "length of features", format!("{n} views × {FEATURE_CHANNELS} channels × {h}×{w} = {}", n * FEATURE_CHANNELS * hw), f.len()));
        }
    }
    // `what` of view v, one plane of h×w values, each `ok`.
    let check = |what: &str, v: usize, values: &[f32], ok: fn(f32) -> bool, expected: &str| -> Result<()> {
        match values.iter().position(|&d| !ok(d)) {
            Some(i) => Err(Error::InvalidArgument(format!("map: {what} of view {v} at pixel (row {}, column {}) is {}: expected {expected}", i / w, i % w, values[i]))),
            None => Ok(()),
        }
    };
    let depth_ok = |d: f32| d.is_finite() && d >= 0.0;
    let plane = |f: &[f32], v: usize, c: usize| f[(v * FEATURE_CHANNELS + c) * hw..(v * FEATURE_CHANNELS + c + 1) * hw].to_vec();
    for v in 0..n {
        check("idepth", v, &idepth[v * hw..(v + 1) * hw], depth_ok, "a finite inverse depth ≥ 0 (0: no surface)")?;
        if let Some(f) = features {
            check("features channel 0 (d_lq)", v, &plane(f, v, 0), depth_ok, "a finite inverse depth ≥ 0")?;
            for c in 1..4 {
                check(&format!("features channel {c} (colour)"), v, &plane(f, v, c), |x| (0.0..=1.0).contains(&x), "a colour in [0, 1]")?;
            }
        }
    }
    Ok(cameras.iter().enumerate().map(|(v, c)| {
        let color = features.map(|f| {
            let (r, g, b) = (plane(f, v, 1), plane(f, v, 2), plane(f, v, 3));
            (0..hw).map(|i| [r[i], g[i], b[i]]).collect()
        });
        FusionView { intrinsics: c.intrinsics, world_from_camera: c.pose(), idepth: idepth[v * hw..(v + 1) * hw].to_vec(), fallback: features.map(|f| plane(f, v, 0)), color }
    }).collect())
}
