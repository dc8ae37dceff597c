//! `mvrefine refine`: the low-quality mesh rendered along a trajectory (the rig and
//! sampling of `render`, no high-quality mesh), each location's views corrected by the
//! network, and the corrected depths fused back into 3-D:
//!
//! - `views/LLLLLL_VIEW.exr`: the corrected inverse depth (`idepth`; 0 where the
//!   low-quality mesh has no surface, which the network does not invent), the low-quality
//!   one (`idepth_lq`), colour and camera-frame normal (what fusion reads back on a
//!   resume), and `views/LLLLLL_VIEW.png` (low-quality above corrected);
//! - `points.ply`: the corrected depths back-projected, voxel-downsampled
//!   ([`super::points`]);
//! - `mesh.ply`: the TSDF fusion of the corrected depths on the device
//!   ([`super::tsdf`]) at a voxel matched to the views' pixel footprint
//!   ([`footprint_voxel`]) and its surface, with vertex colours; both files are
//!   streamed: the points and surface of the blocks no later view reaches are written
//!   as those blocks leave the device ([`super::tsdf::stream`]), into temporary files
//!   that become the PLY files at the end, so the host memory does not grow with the
//!   trajectory's length; then the surface is simplified within `simplify` metres and
//!   drawn from a few locations (`mesh-view-K.png`, [`crate::eval::mesh_pictures`]),
//!   both of which read it back whole (skipped past [`POST_STEP_TRIANGLES`]);
//! - with `also_uncorrected`, `points_uncorrected.ply` and `mesh_uncorrected.ply` from
//!   the low-quality depths, as the control;
//! - `refine.json`: what the run was asked (a folder holding another run is refused).
//!
//! Everything is checked before anything is written: the mesh, trajectory, rig and
//! weights load, the weights' resolution is the rig's, the options are in range, and
//! the trajectory sees the mesh (one raster pass over every location, no network).
//! The run resumes by location: a location whose view files all read back is fused
//! from them instead of being rendered and corrected again.

use super::consistency::{Consistency, Kept};
use super::fusion::{self, FuseRule, FusionView, Tsdf, Window};
use super::points::PointCloud;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use crate::cluster::Cluster;
use crate::data::exr_io::{self, Samples};
use crate::data::dataset::Split;
use crate::data::preview;
use crate::eval::mesh_pictures::{pictures_along, render_if_it_fits, write_rendered, Colouring};
use crate::error::{shorten, Error, Result};
use crate::geometry::{sample_views, Intrinsics, Rig, Sampling, Trajectory, ViewSample};
use crate::model::geometry::Pose;
use crate::model::{Batch, Model, Preset};
use crate::render::ply_write::PlyStream;
use crate::render::raster::{GpuMesh, FEATURES};
use crate::render::views::{pose_rows, render_views};
use crate::render::Mesh;
use crate::vk::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

const FORMAT: &str = "mvrefine-refine-1";

/// Channels of a refined view file.
const VIEW_CHANNELS: [(&str, bool); 8] = [
    ("idepth", false),
    ("idepth_lq", false),
    ("R", false),
    ("G", false),
    ("B", false),
    ("normal.X", false),
    ("normal.Y", false),
    ("normal.Z", false),
];

/// What a refine run is asked to do.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RefineOptions {
    pub mesh: PathBuf,
    pub trajectory: PathBuf,
    /// None: the built-in rig of the weights' resolution (Rig::default at 96×288,
    /// rigs/default-48x144.toml at 48×144).
    pub rig: Option<PathBuf>,
    pub weights: PathBuf,
    /// Travelled metres between locations.
    pub spacing: f64,
    /// TSDF voxel and point-cloud voxel, metres (None: matched to the views' pixel
    /// footprint where they are fused, [`footprint_voxel`]).
    pub voxel: Option<f64>,
    /// TSDF truncation τ, metres (None: 4 voxels).
    pub truncation: Option<f64>,
    /// Depths further than this are not fused, metres.
    pub max_depth: f64,
    pub near: f64,
    pub far: f64,
    pub also_uncorrected: bool,
    /// Keep a pixel's correction only where it moves the inverse depth by more than
    /// this (m⁻¹); elsewhere the low-quality depth stays. 0: every correction.
    #[serde(default)]
    pub min_correction: f64,
    /// The relative dead zone τ on d* ([`crate::model::dead_zone`]): a correction
    /// smaller than τ of the low-quality inverse depth is not applied. 0: off.
    #[serde(default)]
    pub dead_zone: f64,
    /// Only the first this many locations (of the split's, with `split`).
    pub locations: Option<usize>,
    /// Only the locations of this split of the trajectory (`render`'s: the first 80%
    /// train, the next 10% validation, the last 10% test).
    #[serde(default)]
    pub split: Option<Split>,
    /// The multi-view check a pixel must pass to be fused ([`consistency`]); runs of
    /// before it had none.
    #[serde(default = "no_consistency")]
    pub consistency: Consistency,
    /// Where the check drops a corrected pixel, fuse its low-quality depth instead (so
    /// refining never leaves a hole the low-quality mesh did not have).
    #[serde(default)]
    pub fallback: bool,
    /// The meshes are simplified where the surface moves by at most this, metres
    /// (meshoptimizer's edge collapse, [`Mesh::simplified`]); 0: as marching
    /// tetrahedra made them (runs of before did not simplify).
    #[serde(default)]
    pub simplify: f64,
}

fn no_consistency() -> Consistency {
    Consistency::OFF
}

/// What a run did.
pub struct RefineReport {
    pub locations: usize,
    pub views: usize,
    /// Locations fused from the files of an earlier run (resumed).
    pub resumed: usize,
    pub points: usize,
    pub mesh_vertices: usize,
    pub mesh_triangles: usize,
    /// Corrected pixels with a surface, and those the consistency check confirmed.
    pub kept: Kept,
    pub tsdf_blocks: usize,
    /// The TSDF voxel (metres) and why it was chosen, for the log.
    pub voxel: f64,
    pub voxel_reason: String,
    /// Triangles of the corrected mesh before simplification (`mesh_triangles` after).
    pub unsimplified_triangles: usize,
    pub tsdf_bytes: u64,
    /// The most device memory the engine held (allocator blocks) after a location's
    /// fusion or at the end, bytes.
    pub device_peak_bytes: u64,
    /// Seconds spent rendering, correcting and writing the locations done now (not
    /// the resumed ones), and in all.
    pub location_seconds: f64,
    pub seconds: f64,
    pub written: Vec<PathBuf>,
}

/// One fused depth source: its point cloud and TSDF volume, and the point cloud's file.
struct Fusion {
    cloud: PointCloud,
    points: PlyStream,
    tsdf: Tsdf,
}

impl Fusion {
    /// A fusion whose points and surface stream into `points` and `mesh` as the blocks
    /// they lie in become final.
    fn new(ctx: &Context, voxel: f64, truncation: f64, points: &Path, mesh: &Path) -> Result<Fusion> {
        Ok(Fusion { cloud: PointCloud::new(voxel)?, points: PlyStream::point_cloud(points)?, tsdf: Tsdf::streaming(ctx, voxel, truncation, mesh)? })
    }

    /// Fuses a location's views with `depths` (already checked), counting what the
    /// check kept.
    fn add(&mut self, ctx: &Context, views: &[FusionView], depths: &[Vec<f32>], normals: &[Vec<[f32; 3]>], kept: Kept, max_depth: f64, reach: f64) -> Result<()> {
        for ((view, depth), normal) in views.iter().zip(depths).zip(normals) {
            self.cloud.add_view(&view.depth(depth, max_depth), Some(normal))?;
        }
        self.tsdf.fuse(ctx, views, depths, kept, max_depth, reach)
    }

    /// Moves the blocks farther than `reach` from every camera centre still to come off
    /// the device, into the streamed surface: the volume's device memory follows the
    /// blocks near the trajectory's current stretch, not the street's length, and the
    /// host holds only those of them still waiting for their neighbours. No later view
    /// reaches them, nor any block (allocated or not) farther than `reach`, so they are
    /// final; so are their points (a later view's points are nearer its camera than
    /// `reach`), which go to the point cloud's file with them.
    fn evict(&mut self, ctx: &Context, later: &ImmutableKdTree<f64, 3>, reach: f64) -> Result<()> {
        let side = self.tsdf.block_side();
        let far = |c: [i32; 3]| later.nearest_one::<SquaredEuclidean>(&fusion::block_centre(c, side)).distance > reach * reach;
        self.cloud.take_points(far).write_to(&mut self.points)?;
        self.tsdf.evict(ctx, far)
    }
}

/// Locations fused between two evictions.
const EVICT_EVERY: usize = 8;

/// One view's host data: corrected and low-quality inverse depth, colour, normal.
struct ViewData {
    idepth: Vec<f32>,
    idepth_lq: Vec<f32>,
    color: Vec<[f32; 3]>,
    normal: Vec<[f32; 3]>,
}

fn invalid_option(name: &str, message: impl std::fmt::Display) -> Error {
    Error::InvalidArgument(format!("--{name}: {message}"))
}

impl RefineOptions {
    fn truncation(&self, voxel: f64) -> f64 {
        self.truncation.unwrap_or(4.0 * voxel)
    }

    fn check_numbers(&self) -> Result<()> {
        let positive = |name: &str, v: f64| if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid_option(name, format!("must be > 0 and finite, got {v}"))) };
        positive("spacing", self.spacing)?;
        self.voxel.map_or(Ok(()), |v| positive("voxel", v))?;
        self.truncation.map_or(Ok(()), |t| positive("truncation", t))?;
        positive("max-depth", self.max_depth)?;
        positive("near", self.near)?;
        if !(self.far.is_finite() && self.far > self.near) {
            return Err(invalid_option("far", format!("must be finite and > --near ({}), got {}", self.near, self.far)));
        }
        if let Some(voxel) = self.voxel {
            self.check_truncation(voxel)?;
        }
        if !(self.simplify.is_finite() && self.simplify >= 0.0) {
            return Err(invalid_option("simplify", format!("must be ≥ 0 and finite (metres; 0: off), got {}", self.simplify)));
        }
        if !(self.min_correction.is_finite() && self.min_correction >= 0.0) {
            return Err(invalid_option("min-correction", format!("must be ≥ 0 and finite (m⁻¹), got {}", self.min_correction)));
        }
        crate::model::dead_zone::validate(self.dead_zone).map_err(|m| invalid_option("dead-zone", m))?;
        if self.locations == Some(0) {
            return Err(invalid_option("locations", "expected at least 1"));
        }
        self.consistency.validate()
    }

    /// An explicit truncation must be at least the voxel (checked again once the
    /// voxel is matched to the views).
    fn check_truncation(&self, voxel: f64) -> Result<()> {
        match self.truncation {
            Some(t) if t < voxel => Err(invalid_option("truncation", format!("must be ≥ the voxel ({voxel} m), got {t}"))),
            _ => Ok(()),
        }
    }
}

/// Locations, evenly spaced, whose low-quality views [`footprint_voxel`] measures.
const FOOTPRINT_LOCATIONS: usize = 16;

/// The voxel as a fraction of the median pixel footprint: a surface sampled every
/// footprint needs a lattice of half that to be resolved (Nyquist); on the demo street
/// a whole footprint's voxel (6 cm) lost 0.01 of F-score at τ = 5 cm (docs/refine.md).
const FOOTPRINT_FRACTION: f64 = 0.5;

/// The TSDF voxel matched to what the views resolve where they are fused: half the
/// median, over the surface pixels within `--max-depth` of the low-quality views of up
/// to [`FOOTPRINT_LOCATIONS`] evenly spaced locations, of a pixel's footprint there (its
/// depth over the focal length), to the millimetre. A finer voxel adds triangles, not
/// detail: a 48×144 view's pixel is 7–14 cm wide at 5–10 m. Returns the voxel and why.
fn footprint_voxel(ctx: &Context, mesh: &GpuMesh, rig: &Rig, by_location: &[Vec<&ViewSample>], opts: &RefineOptions) -> Result<(f64, String)> {
    let picks = FOOTPRINT_LOCATIONS.min(by_location.len());
    let mut footprints = Vec::new();
    for views in (0..picks).map(|k| &by_location[k * by_location.len() / picks]) {
        let (features, _) = render_views(ctx, mesh, rig, views, opts.near, opts.far)?;
        let host = features.download_f32()?;
        let hw = host.len() / (views.len() * FEATURES);
        for (v, sample) in views.iter().enumerate() {
            let k = rig.views[sample.view].intrinsics;
            let focal = (k.fx * k.fy).sqrt();
            let fused = host[v * FEATURES * hw..(v * FEATURES + 1) * hw].iter().map(|&d| f64::from(d)).filter(|&d| d > 0.0 && 1.0 / d <= opts.max_depth);
            footprints.extend(fused.map(|d| 1.0 / (d * focal)));
        }
    }
    if footprints.is_empty() {
        return Err(Error::file(&opts.trajectory, format!("no low-quality surface within --max-depth {} m in the views of {picks} locations, to match the voxel to: pass --voxel", opts.max_depth)));
    }
    let middle = footprints.len() / 2;
    let median = *footprints.select_nth_unstable_by(middle, f64::total_cmp).1;
    let voxel = (FOOTPRINT_FRACTION * median * 1000.0).round().max(1.0) / 1000.0;
    let why = format!(
        "voxel {voxel} m: half the median pixel footprint ({median:.3} m: depth / focal length) of the {} surface pixels within --max-depth {} m in the low-quality views of {picks} of the {} locations (--voxel overrides)",
        footprints.len(),
        opts.max_depth,
        by_location.len()
    );
    Ok((voxel, why))
}

/// The rig a run uses, and checks that it has the weights' resolution.
fn rig_for(opts: &RefineOptions, preset: Preset) -> Result<Rig> {
    let (h, w) = preset.image_size();
    let rig = match &opts.rig {
        Some(path) => Rig::load(path)?,
        None => Rig::built_in(h, w).ok_or_else(|| Error::InvalidArgument(format!("no built-in rig of {h}×{w} views: pass --rig")))?,
    };
    if let Some(v) = rig.views.iter().find(|v| (v.intrinsics.height as usize, v.intrinsics.width as usize) != (h, w)) {
        let what = opts.rig.as_ref().map_or("the built-in rig".to_string(), |p| p.display().to_string());
        return Err(Error::file(
            &opts.weights,
            format!("the weights are of the {preset} preset, for views of {h}×{w}; {what} has view {:?} of {}×{}: pass a rig of the weights' resolution", v.name, v.intrinsics.height, v.intrinsics.width),
        ));
    }
    Ok(rig)
}

/// The options as `refine.json` records them: the input files relative to the run's
/// folder, so that a run names no folder of the machine it was made on and still
/// resumes when the run and its inputs move together.
fn recorded(opts: &RefineOptions, out: &Path) -> RefineOptions {
    let base = std::fs::canonicalize(out).unwrap_or_else(|_| out.to_path_buf());
    let relative = |p: &Path| pathdiff::diff_paths(p, &base).unwrap_or_else(|| p.to_path_buf());
    RefineOptions { mesh: relative(&opts.mesh), trajectory: relative(&opts.trajectory), rig: opts.rig.as_deref().map(relative), weights: relative(&opts.weights), ..opts.clone() }
}

/// Refuses a folder that holds something other than this run; true if it holds this run.
fn check_out_folder(out: &Path, opts: &RefineOptions) -> Result<bool> {
    if out.exists() && !out.is_dir() {
        return Err(Error::file(out, "is not a folder: --out needs a folder for the run"));
    }
    let manifest = out.join("refine.json");
    if manifest.exists() {
        let text = std::fs::read_to_string(&manifest).map_err(|e| Error::file(&manifest, format!("cannot read: {e}")))?;
        let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::file(&manifest, format!("not a refine manifest: {}", shorten(e))))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
            return Err(Error::file(&manifest, format!("field `format`: expected {FORMAT:?}")));
        }
        let theirs: RefineOptions = serde_json::from_value(value["options"].clone()).map_err(|e| Error::file(&manifest, format!("field `options`: {e}")))?;
        // Manifests written before the paths were recorded relative hold them absolute.
        let ours = recorded(opts, out);
        if theirs != ours && &theirs != opts {
            let ours = serde_json::to_value(&ours).unwrap_or_default();
            let fields: Vec<String> = ours.as_object().into_iter().flatten().filter(|(k, v)| value["options"].get(k.as_str()) != Some(v)).map(|(k, _)| k.clone()).collect();
            return Err(Error::file(out, format!("holds another refine run (its refine.json differs in {}): use another --out, or the same options to resume it", fields.join(", "))));
        }
        return Ok(true);
    }
    let occupied = std::fs::read_dir(out).map(|d| d.flatten().any(|e| e.file_name() != crate::files::LOCK_FILE)).unwrap_or(false);
    if occupied {
        return Err(Error::file(out, "is not empty and holds no refine run (no refine.json): use an empty or new folder"));
    }
    Ok(false)
}

fn view_stem(sample: &ViewSample, rig: &Rig) -> String {
    format!("views/{:06}_{}", sample.location, rig.views[sample.view].name)
}

/// Refines along the trajectory (see the module docs); `progress(done, total, what)`
/// reports per location.
pub fn run(ctx: &Context, opts: &RefineOptions, out: &Path, progress: &mut dyn FnMut(usize, usize, &str)) -> Result<RefineReport> {
    let report = run_on(ctx, &Cluster::single(), opts, out, progress)?;
    report.ok_or_else(|| Error::Internal("refine: a job of one process has no other rank to report".into()))
}

/// [`run`] as one rank of `cluster`. With several ranks, every rank checks the inputs;
/// rank 0 writes the manifest (and holds the folder's lock); each rank corrects the
/// locations of its share (every `size`-th one) and writes their view files; then rank 0
/// fuses every location from the files, in order, exactly as a resumed one-process run
/// does, so the outputs are a one-process run's. Rank 0 returns the report; the other
/// ranks `None`.
pub fn run_on(ctx: &Context, cluster: &Cluster, opts: &RefineOptions, out: &Path, progress: &mut dyn FnMut(usize, usize, &str)) -> Result<Option<RefineReport>> {
    let started = std::time::Instant::now();
    // 1. Everything checked before anything is written.
    opts.check_numbers()?;
    let resuming = check_out_folder(out, opts)?;
    if !opts.weights.is_file() {
        return Err(Error::file(&opts.weights, "no such weights file"));
    }
    let model = Model::load(ctx, &opts.weights)?;
    let rig = rig_for(opts, model.config.preset)?;
    let mesh = Mesh::load_logging(&opts.mesh, cluster.is_root())?;
    let trajectory = Trajectory::load(&opts.trajectory, None)?;
    let sampling = Sampling { spacing: opts.spacing, perturbations: 0, ..Sampling::default() };
    let mut samples = sample_views(&trajectory, &rig, &sampling)?;
    let total_locations = samples.iter().map(|s| s.location + 1).max().unwrap_or(0);
    let mut chosen: Vec<usize> = (0..total_locations).filter(|&l| opts.split.is_none_or(|split| Split::of(l, total_locations) == split)).collect();
    chosen.truncate(opts.locations.unwrap_or(usize::MAX));
    samples.retain(|s| chosen.binary_search(&s.location).is_ok());
    if samples.is_empty() {
        return Err(Error::file(&opts.trajectory, "the trajectory gives no location (is it shorter than one --spacing?)"));
    }
    let locations = chosen.len();
    let gpu_mesh = GpuMesh::upload(ctx, &mesh.positions, &mesh.colors, &mesh.triangles)?;
    let by_location: Vec<Vec<&ViewSample>> = chosen.iter().map(|&l| samples.iter().filter(|s| s.location == l).collect()).collect();
    if !resuming {
        let mut seen = false;
        for views in &by_location {
            progress(0, locations, &format!("checking location {}: does the trajectory see the mesh?", views[0].location));
            let (_, ids) = render_views(ctx, &gpu_mesh, &rig, views, opts.near, opts.far)?;
            if ids.download_u32()?.iter().any(|&id| id != 0) {
                seen = true;
                break;
            }
        }
        if !seen {
            return Err(Error::file(&opts.trajectory, format!("no view along the trajectory sees a surface of {} (between --near {} and --far {} m)", opts.mesh.display(), opts.near, opts.far)));
        }
    }
    // Measured on every run (also a resumed one, which must fuse at the same voxel):
    // the low-quality views do not change.
    let (voxel, voxel_reason) = match opts.voxel {
        Some(v) => (v, format!("voxel {v} m: --voxel")),
        None => footprint_voxel(ctx, &gpu_mesh, &rig, &by_location, opts)?,
    };
    opts.check_truncation(voxel)?;

    // 2. The run's folder and manifest.
    let _lock = if cluster.is_root() {
        let lock = crate::files::FolderLock::acquire(out)?;
        crate::files::create_dir_all(&out.join("views"))?;
        let manifest = serde_json::json!({ "format": FORMAT, "options": recorded(opts, out) });
        crate::files::write_atomically(&out.join("refine.json"), serde_json::to_string_pretty(&manifest).unwrap_or_default().as_bytes())?;
        Some(lock)
    } else {
        None
    };

    // 2b. Over several ranks: each corrects its share of the locations into view files.
    let (mut resumed, mut location_seconds) = (0, 0.0);
    let sharded = cluster.size() > 1;
    if sharded {
        cluster.barrier();
        let mine: Vec<&Vec<&ViewSample>> = by_location.iter().enumerate().filter(|(i, _)| cluster.owns_location(*i)).map(|(_, v)| v).collect();
        for (k, views) in mine.iter().enumerate() {
            progress(k, mine.len(), &format!("location {} (this rank's share)", views[0].location));
            let stems: Vec<String> = views.iter().map(|s| view_stem(s, &rig)).collect();
            if read_location(out, &stems)?.is_some() {
                resumed += 1;
                continue;
            }
            let t = std::time::Instant::now();
            let data = correct_location(ctx, &model, &gpu_mesh, &rig, views, opts)?;
            write_location(out, &stems, views, &rig, &data)?;
            location_seconds += t.elapsed().as_secs_f64();
        }
        let mut counts = [resumed as f64, location_seconds];
        cluster.sum_f64(&mut counts);
        (resumed, location_seconds) = (counts[0] as usize, counts[1]);
        // Every view file is written before rank 0 fuses them.
        cluster.barrier();
        if !cluster.is_root() {
            return Ok(None);
        }
    }

    // 3. Per location: correct (or read back) and write; each location is fused once
    //    the locations within the consistency window after it are there.
    let truncation = opts.truncation(voxel);
    let (points_path, mesh_path) = (|suffix: &str| out.join(format!("points{suffix}.ply")), |suffix: &str| out.join(format!("mesh{suffix}.ply")));
    let new_fusion = |suffix: &str| Fusion::new(ctx, voxel, truncation, &points_path(suffix), &mesh_path(suffix));
    let mut corrected = new_fusion("")?;
    let mut uncorrected = if opts.also_uncorrected { Some(new_fusion("_uncorrected")?) } else { None };
    let reach_of_views = fusion::reach(rig.views.iter().map(|v| v.intrinsics), opts.max_depth, truncation, voxel);
    let rule = FuseRule { consistency: opts.consistency, fallback: opts.fallback, max_depth: opts.max_depth };
    let mut window: Window<Vec<Vec<[f32; 3]>>> = Window::new(rule);
    let mut device_peak = 0;
    // The corrected depth fusion reads: a correction smaller than --min-correction is
    // dropped (the low-quality depth stays); gated once, as a location enters the window.
    let gate = |d: &mut ViewData| {
        for (c, &lq) in d.idepth.iter_mut().zip(&d.idepth_lq) {
            if !(f64::from((*c - lq).abs()) > opts.min_correction) {
                *c = lq;
            }
        }
    };
    for (i, views) in by_location.iter().enumerate() {
        let l = views[0].location;
        progress(i, locations, &format!("location {l}"));
        let stems: Vec<String> = views.iter().map(|s| view_stem(s, &rig)).collect();
        let mut data = match read_location(out, &stems)? {
            Some(data) => {
                // Over several ranks, every location is read back; resumed counts those there before.
                resumed += usize::from(!sharded);
                data
            }
            None => {
                let t = std::time::Instant::now();
                let data = correct_location(ctx, &model, &gpu_mesh, &rig, views, opts)?;
                write_location(out, &stems, views, &rig, &data)?;
                location_seconds += t.elapsed().as_secs_f64();
                data
            }
        };
        data.iter_mut().for_each(gate);
        let (fusion_views, normals) = data.into_iter().zip(views.iter()).map(|(d, s)| {
            let k = rig.views[s.view].intrinsics;
            (FusionView { intrinsics: k, world_from_camera: pose_rows(&s.world_from_camera), idepth: d.idepth, fallback: Some(d.idepth_lq), color: Some(d.color) }, d.normal)
        }).unzip();
        window.push(fusion_views, normals);
        while let Some(at) = window.next_ready(i + 1 == locations) {
            let checked = window.checked(at);
            let entry = window.location(at);
            let kept = checked.iter().fold(Kept::default(), |k, (_, c)| Kept { surface: k.surface + c.surface, kept: k.kept + c.kept });
            let depths: Vec<Vec<f32>> = checked.into_iter().map(|(d, _)| d).collect();
            corrected.add(ctx, &entry.views, &depths, &entry.extra, kept, opts.max_depth, reach_of_views)?;
            // The control is what this fusion makes of a network that corrects nothing: the
            // check passes the low-quality depth or falls back to it, so it is fused whole.
            if let Some(u) = uncorrected.as_mut() {
                let lq: Vec<Vec<f32>> = entry.views.iter().map(|v| v.fallback.clone().unwrap_or_default()).collect();
                let surface = lq.iter().flatten().filter(|&&d| d > 0.0).count();
                u.add(ctx, &entry.views, &lq, &entry.extra, Kept { surface, kept: surface }, opts.max_depth, reach_of_views)?;
            }
            window.mark_fused(at);
            device_peak = device_peak.max(ctx.memory().block_bytes);
            let fused = window.fused();
            if fused % EVICT_EVERY == 0 && fused < locations {
                let later: Vec<[f64; 3]> = samples.iter().filter(|s| s.location > chosen[at]).map(|s| s.world_from_camera.w_axis.truncate().to_array()).collect();
                let later = ImmutableKdTree::new_from_slice(&later);
                for fusion in std::iter::once(&mut corrected).chain(uncorrected.as_mut()) {
                    fusion.evict(ctx, &later, reach_of_views)?;
                }
            }
        }
    }
    progress(locations, locations, "extracting the surface");

    // 4. The point clouds and meshes.
    let mut written = Vec::new();
    let tsdf_blocks = corrected.tsdf.block_count();
    let pictures = pictures_along(&samples, &rig);
    // (points, vertices, triangles, triangles before the simplification)
    let mut write = |mut fusion: Fusion, suffix: &str| -> Result<(usize, usize, usize, usize)> {
        fusion.cloud.take_points(|_| true).write_to(&mut fusion.points)?;
        fusion.points.finish()?;
        let streamed = fusion.tsdf.finish_surface()?.ok_or_else(|| Error::Internal("refine: its volume streams no surface".into()))?;
        if streamed.triangles == 0 {
            return Err(Error::InvalidArgument(format!("refine: the fused volume has no surface (is --max-depth {} m below every depth?)", opts.max_depth)));
        }
        let (mesh, stem) = (mesh_path(suffix), format!("mesh{suffix}"));
        written.extend([points_path(suffix), mesh.clone()]);
        if streamed.triangles > POST_STEP_TRIANGLES {
            log::warn!("{stem}.ply: {} triangles, neither simplified nor pictured: both hold the whole surface on the host (at most {POST_STEP_TRIANGLES} triangles); a coarser --voxel makes fewer", streamed.triangles);
            return Ok((fusion.cloud.len(), streamed.vertices, streamed.triangles, streamed.triangles));
        }
        // Post steps on the finished surface, read back from its file.
        let surface = Mesh::load_logging(&mesh, false)?;
        let surface = if opts.simplify > 0.0 {
            let simplified = surface.simplified(0.0, opts.simplify).without_degenerate_triangles();
            simplified.write_ply(&mesh)?;
            simplified
        } else {
            surface
        };
        let views = write_rendered(&render_if_it_fits(ctx, &surface, &pictures, &Colouring::Shaded, &format!("{stem}.ply"), (opts.near, opts.far))?, out, &stem)?;
        written.extend(views);
        let (vertices, triangles) = if opts.simplify > 0.0 { (surface.positions.len(), surface.triangles.len()) } else { (streamed.vertices, streamed.triangles) };
        Ok((fusion.cloud.len(), vertices, triangles, streamed.triangles))
    };
    let (kept, tsdf_bytes) = (corrected.tsdf.kept, corrected.tsdf.volume.device_bytes());
    let (points, mesh_vertices, mesh_triangles, unsimplified_triangles) = write(corrected, "")?;
    if let Some(u) = uncorrected {
        write(u, "_uncorrected")?;
    }
    Ok(Some(RefineReport {
        locations,
        views: samples.len(),
        resumed,
        points,
        mesh_vertices,
        mesh_triangles,
        kept,
        tsdf_blocks,
        voxel,
        voxel_reason,
        unsimplified_triangles,
        tsdf_bytes,
        device_peak_bytes: device_peak.max(ctx.memory().block_bytes),
        location_seconds,
        seconds: started.elapsed().as_secs_f64(),
        written,
    }))
}

/// The most triangles of a refined surface that is read back whole to be simplified and
/// pictured: reading it back costs about 100 bytes a triangle on the host (measured: a
/// 22 M-triangle surface took refine's peak RSS from 1.0 to 3.1 GB), so this keeps the
/// post steps within ≈1.2 GB; a longer street's surface at a fine voxel stays as it was
/// streamed (the demo street's is 3.9 M at the default voxel, 10.8 M at 2 cm).
pub const POST_STEP_TRIANGLES: usize = 12_000_000;

/// Renders one location's views and corrects them.
fn correct_location(ctx: &Context, model: &Model, mesh: &GpuMesh, rig: &Rig, views: &[&ViewSample], opts: &RefineOptions) -> Result<Vec<ViewData>> {
    let (features, ids) = render_views(ctx, mesh, rig, views, opts.near, opts.far)?;
    let host = features.download_f32()?;
    let intrinsics: Vec<Intrinsics> = views.iter().map(|s| rig.views[s.view].intrinsics).collect();
    let poses = views.iter().map(|s| pose_rows(&s.world_from_camera)).collect();
    let corrected = correct_views(ctx, model, features, ids, &host, &intrinsics, poses, Keep { fill_holes: false, dead_zone: opts.dead_zone })?;
    let hw = host.len() / (views.len() * FEATURES);
    let plane = |v: usize, c: usize| &host[(v * FEATURES + c) * hw..(v * FEATURES + c + 1) * hw];
    Ok(corrected.into_iter().enumerate().map(|(v, idepth)| ViewData { idepth, idepth_lq: plane(v, 0).to_vec(), color: feature_triples(&host, hw, v, 1), normal: feature_triples(&host, hw, v, 4) }).collect())
}

/// Feature channels `c, c + 1, c + 2` of view `v` (of `hw` pixels) per pixel: a view's
/// colour (c = 1) or camera-frame normal (c = 4).
pub fn feature_triples(features: &[f32], hw: usize, v: usize, c: usize) -> Vec<[f32; 3]> {
    let plane = |c: usize| &features[(v * FEATURES + c) * hw..(v * FEATURES + c + 1) * hw];
    let (a, b, d) = (plane(c), plane(c + 1), plane(c + 2));
    (0..hw).map(|i| [a[i], b[i], d[i]]).collect()
}

/// What [`correct_views`] keeps of the network's d*.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Keep {
    /// Keep d* where the low-quality mesh has no surface (d_lq = 0) instead of 0.
    pub fill_holes: bool,
    /// The relative dead zone τ on d* (0: off), checked by the caller.
    pub dead_zone: f64,
}

/// One location's rendered views (`features` and `ids` on the device, `host` the same
/// features downloaded) corrected in one forward: each view's inverse depth.
#[allow(clippy::too_many_arguments)]
pub(crate) fn correct_views(ctx: &Context, model: &Model, features: crate::Tensor, ids: crate::Tensor, host: &[f32], intrinsics: &[Intrinsics], poses: Vec<Pose>, rule: Keep) -> Result<Vec<Vec<f32>>> {
    let n = intrinsics.len();
    let k = intrinsics.iter().map(|k| [k.fx, k.fy, k.cx, k.cy]).collect();
    let batch = Batch::new(ctx, 1, n, features, ids, k, poses)?;
    let d_star = model.predict(ctx, &batch)?;
    let hw = d_star.len() / n;
    // `refine` corrects the surfaces the low-quality mesh has: where it has none (d_lq = 0)
    // the network may fill the hole, but fusion is given no invented depth, so it is kept 0.
    let keep = |d: f32, lq: f32| if lq > 0.0 || rule.fill_holes { d } else { 0.0 };
    let lq = |v: usize| &host[v * FEATURES * hw..(v * FEATURES + 1) * hw];
    let view = |v: usize| {
        let mut d: Vec<f32> = d_star[v * hw..(v + 1) * hw].iter().zip(lq(v)).map(|(&d, &l)| keep(d, l)).collect();
        crate::model::dead_zone::apply(&mut d, lq(v), rule.dead_zone);
        d
    };
    Ok((0..n).map(view).collect())
}

/// Writes a location's view files (the PNG preview, then the EXR).
fn write_location(out: &Path, stems: &[String], views: &[&ViewSample], rig: &Rig, data: &[ViewData]) -> Result<()> {
    for ((stem, s), d) in stems.iter().zip(views).zip(data) {
        let k = rig.views[s.view].intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let component = |v: &[[f32; 3]], c: usize| Samples::F32(v.iter().map(|x| x[c]).collect());
        let channels = vec![
            ("idepth", Samples::F32(d.idepth.clone())),
            ("idepth_lq", Samples::F32(d.idepth_lq.clone())),
            ("R", component(&d.color, 0)),
            ("G", component(&d.color, 1)),
            ("B", component(&d.color, 2)),
            ("normal.X", component(&d.normal, 0)),
            ("normal.Y", component(&d.normal, 1)),
            ("normal.Z", component(&d.normal, 2)),
        ];
        let top = d.idepth.iter().chain(&d.idepth_lq).cloned().fold(0.0f32, f32::max);
        let mut rgb = preview::idepth_rgb(&d.idepth_lq, Some(top));
        rgb.extend(preview::idepth_rgb(&d.idepth, Some(top)));
        preview::write_png(&out.join(format!("{stem}.png")), w, 2 * h, &rgb)?;
        // The EXR last: a resume takes a view whose EXR reads back as done.
        exr_io::write(&out.join(format!("{stem}.exr")), w, h, channels)?;
    }
    Ok(())
}

/// A location's views from the files of an earlier run, if every one reads back.
fn read_location(out: &Path, stems: &[String]) -> Result<Option<Vec<ViewData>>> {
    let mut data = Vec::new();
    for stem in stems {
        let Ok(image) = exr_io::read(&out.join(format!("{stem}.exr")), &VIEW_CHANNELS) else { return Ok(None) };
        let f = |c: usize| match &image.channels[c] {
            Samples::F32(v) => v.clone(),
            Samples::U32(_) => Vec::new(),
        };
        let triple = |c: usize| -> Vec<[f32; 3]> {
            let (x, y, z) = (f(c), f(c + 1), f(c + 2));
            x.iter().zip(&y).zip(&z).map(|((a, b), c)| [*a, *b, *c]).collect()
        };
        data.push(ViewData { idepth: f(0), idepth_lq: f(1), color: triple(2), normal: triple(5) });
    }
    Ok(Some(data))
}
