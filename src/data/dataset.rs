//! Datasets of rendered views: for every view along a trajectory, the low-quality
//! mesh's features (MODEL.md's 8 channels and triangle ids) and the high-quality
//! mesh's inverse depth and ids, as EXR files, plus `index.json` describing them.
//!
//! Rendering is resumable: the index is written first, then every view whose two
//! files are missing or unreadable is rendered (in batches, one submission each) and
//! written atomically. The index names the rule of the triangle ids in the files
//! (`ids`, [`crate::render::ids::RULE`]; an index without the field is of the former
//! 1 mm rule): resuming into a folder of another rule is refused, since the occlusion
//! test compares the ids of views that may come from both. Reading a folder of the
//! former rule is allowed: its views are all of one rule. A reader yields batches of B locations × V views as device
//! tensors, location-major.

use super::exr_io::{self, Samples};
use crate::cluster::Cluster;
use crate::error::{shorten, Error, Result};
use crate::files::excerpt;
use crate::geometry::camera::mat4_to_rows;
use crate::geometry::{sample_views_of_first, Intrinsics, Rig, Sampling, Trajectory};
use crate::render::ids;
use crate::render::raster::{self, GpuMesh, RasterCamera, CHANNEL_NAMES, FEATURES};
use crate::render::Mesh;
use crate::tensor::{DType, Tensor};
use crate::vk::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const FORMAT: &str = "mvrefine-dataset-1";
/// `mvrefine render`'s clip distances (metres) unless told otherwise.
pub const DEFAULT_NEAR: f64 = 0.1;
pub const DEFAULT_FAR: f64 = 1000.0;
/// Views rendered per submission.
const VIEWS_PER_SUBMISSION: usize = 16;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Validation,
    Test,
}

impl Split {
    /// The paper's split along the trajectory: the first 80% of the locations train,
    /// the next 10% validation, the last 10% test.
    pub fn of(location: usize, locations: usize) -> Split {
        let f = (location as f64 + 0.5) / locations.max(1) as f64;
        if f < 0.8 {
            Split::Train
        } else if f < 0.9 {
            Split::Validation
        } else {
            Split::Test
        }
    }
}

/// One view of the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewEntry {
    pub location: usize,
    /// Index of the rig view.
    pub view: usize,
    pub view_name: String,
    pub perturbation: usize,
    pub split: Split,
    pub intrinsics: Intrinsics,
    /// world_from_camera, row-major.
    pub world_from_camera: [f64; 16],
    /// Relative to the dataset folder.
    pub lq_file: String,
    pub hq_file: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Index {
    pub format: String,
    /// The rule of the triangle ids in the view files ([`ids::RULE`] or, for an index
    /// written before the field, [`ids::RULE_1MM`]).
    #[serde(default = "former_id_rule")]
    pub ids: String,
    /// The meshes and trajectory the views were rendered from, relative to the dataset
    /// folder (indices written before 2026-12-25: as given to `render`). For the
    /// record only: nothing reads them back.
    pub lq_mesh: PathBuf,
    pub hq_mesh: PathBuf,
    pub trajectory: PathBuf,
    pub rig: Rig,
    pub sampling: Sampling,
    pub near: f64,
    pub far: f64,
    pub locations: usize,
    pub views: Vec<ViewEntry>,
}

impl Index {
    /// Checks what readers rely on: a valid rig and sampling, views, valid cameras and
    /// clip distances, each view naming a rig view, a location and a perturbation that
    /// exist, and view files inside the dataset folder.
    pub fn validate(&self) -> std::result::Result<(), String> {
        raster::check_clip(self.near, self.far).map_err(|e| format!("fields `near`, `far`: {e}"))?;
        self.rig.validate().map_err(|e| format!("field `rig`: {e}"))?;
        self.sampling.validate().map_err(|e| format!("field `sampling`: {e}"))?;
        if self.views.is_empty() {
            return Err("field `views`: expected at least one view".into());
        }
        for (i, v) in self.views.iter().enumerate() {
            let at = |m: String| format!("views[{i}]: {m}");
            v.intrinsics.validate().map_err(at)?;
            let pose = crate::geometry::camera::mat4_from_rows(&v.world_from_camera);
            crate::geometry::camera::check_rigid(&pose, 1e-3).map_err(|e| at(format!("field `world_from_camera`: {e}")))?;
            let rig_view = self.rig.views.get(v.view).ok_or_else(|| at(format!("field `view`: {} is not a view of the rig's {}", v.view, self.rig.views.len())))?;
            if rig_view.name != v.view_name {
                return Err(at(format!("field `view_name`: {} is not rig view {}'s name {}", excerpt(&v.view_name), v.view, excerpt(&rig_view.name))));
            }
            if v.location >= self.locations {
                return Err(at(format!("field `location`: {} is past the index's {} locations", v.location, self.locations)));
            }
            if v.perturbation > self.sampling.perturbations {
                return Err(at(format!("field `perturbation`: {} exceeds the sampling's {}", v.perturbation, self.sampling.perturbations)));
            }
            for (field, file) in [("lq_file", &v.lq_file), ("hq_file", &v.hq_file)] {
                if !crate::files::is_inside(file) {
                    return Err(at(format!("field `{field}`: {}: expected a path inside the dataset folder", excerpt(file))));
                }
            }
        }
        Ok(())
    }
}

fn former_id_rule() -> String {
    ids::RULE_1MM.into()
}

fn file_error(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::file(path, message)
}

/// What [`render`] is asked to do.
pub struct RenderJob<'a> {
    pub lq_mesh: &'a Path,
    pub hq_mesh: &'a Path,
    pub trajectory: &'a Path,
    pub rig: Rig,
    pub sampling: Sampling,
    pub near: f64,
    pub far: f64,
    /// Render only the first this many locations (for demos and tests).
    pub max_locations: Option<usize>,
    pub out: &'a Path,
}

/// What [`render`] did.
pub struct RenderReport {
    pub rendered: usize,
    pub skipped: usize,
    pub index: PathBuf,
}

/// The camera of a view entry.
pub fn camera(entry: &ViewEntry, near: f64, far: f64) -> RasterCamera {
    let m = entry.world_from_camera;
    let rows = std::array::from_fn(|r| std::array::from_fn(|c| m[4 * r + c]));
    RasterCamera::from_pose(entry.intrinsics, rows, near, far)
}

/// The channels of a low-quality view file: the 8 features then `id`.
pub fn lq_channels() -> Vec<(&'static str, bool)> {
    CHANNEL_NAMES.iter().map(|&n| (n, false)).chain([("id", true)]).collect()
}

/// The channels of a high-quality view file.
pub const HQ_CHANNELS: [(&str, bool); 2] = [("idepth", false), ("id", true)];

/// Renders the dataset (see the module docs), calling `progress(done, total)`.
pub fn render(ctx: &Context, job: &RenderJob<'_>, progress: impl FnMut(usize, usize)) -> Result<RenderReport> {
    render_sharded(ctx, job, &Cluster::single(), progress)
}

/// [`render`] as one rank of a job: every rank checks the inputs and samples the same
/// views; rank 0 alone writes `index.json` (and holds the folder's lock), then each
/// rank renders the views of its locations (round robin), and every rank returns once
/// all are written. The files are those of a one-process run, since each view's files
/// depend on that view alone. `progress` counts this rank's views; the report, every
/// rank's.
pub fn render_sharded(ctx: &Context, job: &RenderJob<'_>, cluster: &Cluster, mut progress: impl FnMut(usize, usize)) -> Result<RenderReport> {
    // Everything is checked before anything is written.
    raster::check_clip(job.near, job.far)?;
    if job.max_locations == Some(0) {
        return Err(Error::InvalidArgument("--locations 0: expected at least one location to render".into()));
    }
    let trajectory = Trajectory::load(job.trajectory, None)?;
    let samples = sample_views_of_first(&trajectory, &job.rig, &job.sampling, job.max_locations)?;
    let locations = samples.iter().map(|s| s.location + 1).max().unwrap_or(0);
    if samples.is_empty() {
        return Err(file_error(job.trajectory, "the trajectory gives no view to render (is it shorter than one sample spacing?)"));
    }
    let lq_mesh = Mesh::load_logging(job.lq_mesh, cluster.is_root())?;
    // One mesh for both (a test of the pipeline): read, and its warnings said, once.
    let hq_mesh = if job.hq_mesh == job.lq_mesh { lq_mesh.clone() } else { Mesh::load_logging(job.hq_mesh, cluster.is_root())? };
    let index_path = job.out.join("index.json");
    let _lock = if cluster.is_root() {
        refuse_another_id_rule(&index_path)?;
        let lock = crate::files::FolderLock::acquire(job.out)?;
        crate::files::create_dir_all(&job.out.join("views"))?;
        Some(lock)
    } else {
        None
    };
    let views: Vec<ViewEntry> = samples
        .iter()
        .map(|s| {
            let name = &job.rig.views[s.view].name;
            let stem = format!("views/{:06}_{name}_p{}", s.location, s.perturbation);
            ViewEntry {
                location: s.location,
                view: s.view,
                view_name: name.clone(),
                perturbation: s.perturbation,
                split: Split::of(s.location, locations),
                intrinsics: job.rig.views[s.view].intrinsics,
                world_from_camera: mat4_to_rows(&s.world_from_camera),
                lq_file: format!("{stem}.lq.exr"),
                hq_file: format!("{stem}.hq.exr"),
            }
        })
        .collect();
    let index = Index {
        format: FORMAT.into(),
        ids: ids::RULE.into(),
        lq_mesh: crate::files::relative_to(job.out, job.lq_mesh),
        hq_mesh: crate::files::relative_to(job.out, job.hq_mesh),
        trajectory: crate::files::relative_to(job.out, job.trajectory),
        rig: job.rig.clone(),
        sampling: job.sampling.clone(),
        near: job.near,
        far: job.far,
        locations,
        views,
    };
    if cluster.is_root() {
        let json = serde_json::to_string_pretty(&index).map_err(|e| file_error(&index_path, e))?;
        crate::files::write_atomically(&index_path, json.as_bytes())?;
    }
    // The other ranks write views only once rank 0 has checked the folder and written the index.
    cluster.barrier();

    // Resume: a view is done when both its files read back.
    let mine: Vec<&ViewEntry> = index.views.iter().filter(|v| cluster.owns_location(v.location)).collect();
    let todo: Vec<&ViewEntry> = mine.iter().copied().filter(|v| !view_complete(job.out, v)).collect();
    let skipped = mine.len() - todo.len();
    progress(skipped, mine.len());
    if !todo.is_empty() {
        let upload = |mesh: &Mesh| GpuMesh::upload(ctx, &mesh.positions, &mesh.colors, &mesh.triangles);
        let (lq, hq) = (upload(&lq_mesh)?, upload(&hq_mesh)?);
        let mut done = skipped;
        for batch in todo.chunks(VIEWS_PER_SUBMISSION) {
            render_batch(ctx, &lq, &hq, batch, job.near, job.far, job.out)?;
            done += batch.len();
            progress(done, mine.len());
        }
    }
    let mut counts = [todo.len() as f64, skipped as f64];
    cluster.sum_f64(&mut counts);
    // Rank 0 (and its lock) stays until every rank's views are written.
    cluster.barrier();
    Ok(RenderReport { rendered: counts[0] as usize, skipped: counts[1] as usize, index: index_path })
}

/// A folder whose index names another id rule (or none: the former rule) holds views
/// this version must not resume into.
fn refuse_another_id_rule(index_path: &Path) -> Result<()> {
    let text = match std::fs::read_to_string(index_path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(file_error(index_path, format!("cannot read: {e}"))),
    };
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| file_error(index_path, format!("not a dataset index: {}", shorten(e))))?;
    let rule = match json.get("ids") {
        None => ids::RULE_1MM,
        Some(v) => v.as_str().ok_or_else(|| file_error(index_path, format!("field `ids`: expected a string, got {v}")))?,
    };
    if rule != ids::RULE {
        return Err(file_error(
            index_path,
            format!(
                "the views in this folder have triangle ids of rule {rule:?}; this version renders ids of rule {:?}, and views of two rules must not be mixed in one dataset: render into a new folder (or delete this one and render again)",
                ids::RULE
            ),
        ));
    }
    Ok(())
}

fn view_complete(dir: &Path, v: &ViewEntry) -> bool {
    let lq = lq_channels();
    exr_io::read(&dir.join(&v.lq_file), &lq).is_ok() && exr_io::read(&dir.join(&v.hq_file), &HQ_CHANNELS).is_ok()
}

/// Renders a batch of views (all of one size) from both meshes in one submission,
/// then writes their files.
fn render_batch(ctx: &Context, lq: &GpuMesh, hq: &GpuMesh, batch: &[&ViewEntry], near: f64, far: f64, out: &Path) -> Result<()> {
    let (w, h) = (batch[0].intrinsics.width as usize, batch[0].intrinsics.height as usize);
    if batch.iter().any(|v| (v.intrinsics.width as usize, v.intrinsics.height as usize) != (w, h)) {
        // Views of other sizes go one at a time.
        for v in batch {
            render_batch(ctx, lq, hq, std::slice::from_ref(v), near, far, out)?;
        }
        return Ok(());
    }
    let n = batch.len();
    let (lq_features, lq_ids) = (ctx.tensor(&[n, FEATURES, h, w], DType::F32)?, ctx.tensor(&[n, 1, h, w], DType::U32)?);
    let (hq_features, hq_ids) = (ctx.tensor(&[n, FEATURES, h, w], DType::F32)?, ctx.tensor(&[n, 1, h, w], DType::U32)?);
    let mut rec = ctx.recorder()?;
    for (k, v) in batch.iter().enumerate() {
        let cam = camera(v, near, far);
        raster::render(&mut rec, lq, &cam, &lq_features, &lq_ids, k)?;
        raster::render(&mut rec, hq, &cam, &hq_features, &hq_ids, k)?;
    }
    rec.submit()?;
    let (lqf, lqi, hqf, hqi) = (lq_features.download_f32()?, lq_ids.download_u32()?, hq_features.download_f32()?, hq_ids.download_u32()?);
    let hw = h * w;
    for (k, v) in batch.iter().enumerate() {
        let plane = |data: &[f32], c: usize| data[(k * FEATURES + c) * hw..(k * FEATURES + c + 1) * hw].to_vec();
        let mut channels: Vec<(&str, Samples)> = CHANNEL_NAMES.iter().enumerate().map(|(c, &name)| (name, Samples::F32(plane(&lqf, c)))).collect();
        channels.push(("id", Samples::U32(lqi[k * hw..(k + 1) * hw].to_vec())));
        exr_io::write(&out.join(&v.lq_file), w, h, channels)?;
        let hq_channels = vec![("idepth", Samples::F32(plane(&hqf, 0))), ("id", Samples::U32(hqi[k * hw..(k + 1) * hw].to_vec()))];
        exr_io::write(&out.join(&v.hq_file), w, h, hq_channels)?;
    }
    Ok(())
}

/// A rendered dataset, opened for reading.
pub struct Dataset {
    pub dir: PathBuf,
    pub index: Index,
}

/// One batch: B locations × V views, location-major (N = B·V).
pub struct Batch {
    /// [N, 8, H, W]: MODEL.md's input channels, unnormalised.
    pub lq: Tensor,
    /// [N, 1, H, W] u32
    pub lq_ids: Tensor,
    /// [N, 1, H, W]
    pub hq_idepth: Tensor,
    /// [N, 1, H, W] u32
    pub hq_ids: Tensor,
    /// The entries, in batch order.
    pub views: Vec<ViewEntry>,
}

impl Dataset {
    pub fn open(dir: &Path) -> Result<Dataset> {
        let path = dir.join("index.json");
        let text = crate::files::read_text(&path, "dataset index (index.json)")?;
        let index: Index = serde_json::from_str(&text).map_err(|e| file_error(&path, format!("not a dataset index: {}", shorten(e))))?;
        if index.format != FORMAT {
            return Err(file_error(&path, format!("field `format`: expected {FORMAT:?}, got {}", excerpt(&index.format))));
        }
        if index.ids != ids::RULE && index.ids != ids::RULE_1MM {
            return Err(file_error(&path, format!("field `ids`: unknown triangle id rule {:?} (this version knows {:?} and {:?}): render the dataset again with this version", index.ids, ids::RULE, ids::RULE_1MM)));
        }
        index.validate().map_err(|m| file_error(&path, m))?;
        Ok(Dataset { dir: dir.to_path_buf(), index })
    }

    /// The groups of views that make one batch item: for each location of `split` and
    /// each perturbation, its rig views in rig order.
    pub fn items(&self, split: Split) -> Vec<Vec<&ViewEntry>> {
        let mut items: Vec<Vec<&ViewEntry>> = Vec::new();
        for v in self.index.views.iter().filter(|v| v.split == split) {
            match items.iter_mut().find(|g| g[0].location == v.location && g[0].perturbation == v.perturbation) {
                Some(g) => g.push(v),
                None => items.push(vec![v]),
            }
        }
        for g in &mut items {
            g.sort_by_key(|v| v.view);
        }
        items
    }

    /// Reads the views of `items` (each a location's V views) into device tensors.
    pub fn load_batch(&self, ctx: &Context, items: &[Vec<&ViewEntry>]) -> Result<Batch> {
        let views: Vec<ViewEntry> = items.iter().flatten().map(|v| (*v).clone()).collect();
        let first = views.first().ok_or_else(|| Error::InvalidArgument("load_batch: no views".into()))?;
        let (w, h) = (first.intrinsics.width as usize, first.intrinsics.height as usize);
        let n = views.len();
        // Refused before any file is read if it cannot fit; the host buffers grow with the
        // files as they are read, not sized by the index (whose sizes a broken file could
        // make huge).
        ctx.ensure_fits(&format!("a batch of {n} views of {w}x{h}"), (n * (FEATURES + 3) * h * w * 4) as u64)?;
        let (mut lq, mut lq_ids, mut hq, mut hq_ids) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let lq_spec = lq_channels();
        for v in &views {
            for (file, spec) in [(&v.lq_file, &lq_spec[..]), (&v.hq_file, &HQ_CHANNELS[..])] {
                let path = self.dir.join(file);
                let image = exr_io::read(&path, spec)?;
                let own = (v.intrinsics.width as usize, v.intrinsics.height as usize);
                if (image.width, image.height) != own || own != (w, h) {
                    return Err(file_error(&path, format!("size {}x{}, expected {w}x{h} (index.json's intrinsics, the batch's size)", image.width, image.height)));
                }
                let is_hq = spec.len() == HQ_CHANNELS.len();
                for samples in image.channels {
                    match (samples, is_hq) {
                        (Samples::F32(s), false) => lq.extend(s),
                        (Samples::U32(s), false) => lq_ids.extend(s),
                        (Samples::F32(s), true) => hq.extend(s),
                        (Samples::U32(s), true) => hq_ids.extend(s),
                    }
                }
            }
        }
        Ok(Batch {
            lq: ctx.tensor_from_f32(&[n, FEATURES, h, w], &lq)?,
            lq_ids: ctx.tensor_from_u32(&[n, 1, h, w], &lq_ids)?,
            hq_idepth: ctx.tensor_from_f32(&[n, 1, h, w], &hq)?,
            hq_ids: ctx.tensor_from_u32(&[n, 1, h, w], &hq_ids)?,
            views,
        })
    }
}
