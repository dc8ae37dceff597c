//! Training views rendered on the fly: scene folders (a low- and a high-quality mesh and a
//! trajectory, as `mvrefine synth` writes them) on the device, and every batch's views
//! rendered from them at poses drawn along the train split of each trajectory, with
//! fresh perturbations, instead of read from a fixed set of EXR files.
//!
//! A batch is a pure function of the seed and the step ([`Scenes::draw`]): the location
//! is a travelled distance drawn uniformly over the train stretches of all scenes (the
//! train split of `render`: the locations whose place along the trajectory is in its
//! first 80%), each view unperturbed with probability 1/(1 + `perturbations`), as in a
//! rendered dataset, else perturbed by [`perturbation`]'s magnitudes. The rendered views
//! are those of `mvrefine render` at the same pose, bit for bit: the same rasteriser on
//! the same meshes.
//!
//! Validation keeps fixed views: the unperturbed views of `render`'s validation
//! locations ([`Scenes::validation_items`]), rendered the same way every time.

use super::dataset::{Batch, Split, ViewEntry};
use crate::error::{Error, Result};
use crate::geometry::camera::mat4_to_rows;
use crate::geometry::trajectory::perturbation;
use crate::geometry::{sample_views, Rig, Sampling, Trajectory};
use crate::render::raster::{self, GpuMesh, FEATURES};
use crate::render::Mesh;
use crate::tensor::DType;
use crate::vk::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

/// The file names a scene folder may use for each part, in order of preference.
const LQ_NAMES: [&str; 2] = ["lq.obj", "lq.ply"];
const HQ_NAMES: [&str; 2] = ["hq.obj", "hq.ply"];
const TRAJECTORY_NAMES: [&str; 3] = ["trajectory.kitti.txt", "trajectory.tum.txt", "trajectory.txt"];

use super::dataset::{DEFAULT_FAR as FAR, DEFAULT_NEAR as NEAR};

/// Train locations whose unperturbed views are rendered when a scene is opened, to
/// check that the trajectory sees both meshes.
const VISIBILITY_PROBES: usize = 4;

/// The paths of a scene folder's parts.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneFiles {
    pub lq: PathBuf,
    pub hq: PathBuf,
    pub trajectory: PathBuf,
}

impl SceneFiles {
    /// The parts of the scene folder `dir`; an error names the folder and the part missing.
    pub fn find(dir: &Path) -> Result<SceneFiles> {
        if !dir.is_dir() {
            return Err(Error::file(dir, "not a folder: expected a scene folder with lq.obj (or .ply), hq.obj (or .ply) and trajectory.kitti.txt, as `mvrefine synth` writes it"));
        }
        let pick = |names: &[&str], what: &str| -> Result<PathBuf> {
            names.iter().map(|n| dir.join(n)).find(|p| p.is_file()).ok_or_else(|| Error::file(dir, format!("no {what} in the scene folder: expected one of {}", names.join(", "))))
        };
        Ok(SceneFiles { lq: pick(&LQ_NAMES, "low-quality mesh")?, hq: pick(&HQ_NAMES, "high-quality mesh")?, trajectory: pick(&TRAJECTORY_NAMES, "trajectory")? })
    }
}

/// One scene on the device.
pub struct Scene {
    pub dir: PathBuf,
    pub files: SceneFiles,
    lq: GpuMesh,
    hq: GpuMesh,
    trajectory: Trajectory,
    /// Sample locations of the trajectory at the sampling's spacing (as `render`'s).
    locations: usize,
    /// Metres of path that train poses are drawn from: the span of the train locations.
    train_span: f64,
}

/// The scenes a run trains on, with the rig and sampling of their views.
pub struct Scenes {
    pub scenes: Vec<Scene>,
    pub rig: Rig,
    pub sampling: Sampling,
}

/// One batch item: a location's views, and the scene they are rendered from (on-the-fly
/// data; 0 for the items of a rendered dataset, whose views name their files).
#[derive(Clone, Debug, PartialEq)]
pub struct Item {
    pub scene: usize,
    pub views: Vec<ViewEntry>,
}

impl Scenes {
    /// Opens every scene folder and uploads its meshes. Everything is checked before a
    /// run writes anything: the folders' parts, the meshes, a trajectory long enough for
    /// train and validation locations, and that its views see both meshes.
    pub fn open(ctx: &Context, dirs: &[PathBuf], rig: Rig, sampling: Sampling) -> Result<Scenes> {
        if dirs.is_empty() {
            return Err(Error::InvalidArgument("--scene: expected at least one scene folder".into()));
        }
        rig.validate().map_err(|m| Error::InvalidArgument(format!("rig: {m}")))?;
        sampling.validate().map_err(Error::InvalidArgument)?;
        let size = (rig.views[0].intrinsics.height, rig.views[0].intrinsics.width);
        if let Some(v) = rig.views.iter().find(|v| (v.intrinsics.height, v.intrinsics.width) != size) {
            return Err(Error::InvalidArgument(format!("rig: view {:?} is {}×{}, the first view {}×{}: the views of a batch share a size", v.name, v.intrinsics.height, v.intrinsics.width, size.0, size.1)));
        }
        let scenes = dirs.iter().map(|dir| Scene::open(ctx, dir, &sampling)).collect::<Result<Vec<_>>>()?;
        let scenes = Scenes { scenes, rig, sampling };
        scenes.check_visible(ctx)?;
        Ok(scenes)
    }

    /// The views' height and width.
    pub fn image_size(&self) -> (usize, usize) {
        let k = &self.rig.views[0].intrinsics;
        (k.height as usize, k.width as usize)
    }

    /// The batch of step `step` for `seed`: `locations` items of the rig's first `views`
    /// views (a pure function of its arguments).
    pub fn draw(&self, seed: u64, step: u64, locations: usize, views: usize) -> Vec<Item> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6F6E_7468_6566_6C79);
        rng.set_stream(step);
        let total: f64 = self.scenes.iter().map(|s| s.train_span).sum();
        let pose_from_vehicle = self.rig.pose_frame.pose_from_vehicle();
        (0..locations)
            .map(|_| {
                // A distance over the train stretches laid end to end: longer scenes are
                // drawn more often, every metre of train path alike.
                let (mut scene, mut at) = (0, rng.random::<f64>() * total);
                while scene + 1 < self.scenes.len() && at >= self.scenes[scene].train_span {
                    at -= self.scenes[scene].train_span;
                    scene += 1;
                }
                let s = &self.scenes[scene];
                let world_from_vehicle = s.trajectory.pose_at(at.clamp(0.0, s.train_span)).expect("a scene's trajectory has poses") * pose_from_vehicle;
                let views = self.rig.views[..views]
                    .iter()
                    .enumerate()
                    .map(|(view, rig_view)| {
                        let mut world_from_camera = world_from_vehicle * rig_view.vehicle_from_camera();
                        let perturbed = rng.random_range(0..=self.sampling.perturbations) > 0;
                        if perturbed {
                            world_from_camera *= perturbation(&mut rng, &self.sampling);
                        }
                        self.entry(view, usize::from(perturbed), Split::Train, mat4_to_rows(&world_from_camera))
                    })
                    .collect();
                Item { scene, views }
            })
            .collect()
    }

    /// The fixed validation items: for every scene, the unperturbed first `views` views
    /// of `render`'s validation locations.
    pub fn validation_items(&self, views: usize) -> Result<Vec<Item>> {
        let mut items = Vec::new();
        for scene in 0..self.scenes.len() {
            let locations = self.scenes[scene].locations;
            items.extend(self.unperturbed_items(scene, views, |l| Split::of(l, locations) == Split::Validation)?);
        }
        Ok(items)
    }

    /// The unperturbed first `views` views of the scene's sample locations that `keep`
    /// keeps, at `render`'s poses.
    fn unperturbed_items(&self, scene: usize, views: usize, keep: impl Fn(usize) -> bool) -> Result<Vec<Item>> {
        let s = &self.scenes[scene];
        let samples = sample_views(&s.trajectory, &self.rig, &Sampling { perturbations: 0, ..self.sampling.clone() })?;
        Ok((0..s.locations)
            .filter(|&l| keep(l))
            .map(|location| {
                let split = Split::of(location, s.locations);
                let views = samples.iter().filter(|v| v.location == location && v.view < views).map(|v| ViewEntry { location, ..self.entry(v.view, 0, split, mat4_to_rows(&v.world_from_camera)) }).collect();
                Item { scene, views }
            })
            .collect())
    }

    /// Renders the unperturbed views of a few train locations of each scene and refuses
    /// a mesh that none of them sees (another frame, another place, or a trajectory
    /// beside it).
    fn check_visible(&self, ctx: &Context) -> Result<()> {
        for (scene, s) in self.scenes.iter().enumerate() {
            let train = (0..s.locations).filter(|&l| Split::of(l, s.locations) == Split::Train).count();
            let probes: Vec<usize> = (0..VISIBILITY_PROBES).map(|i| i * (train - 1) / (VISIBILITY_PROBES - 1)).collect();
            let items = self.unperturbed_items(scene, self.rig.views.len(), |l| probes.contains(&l))?;
            let batch = self.render(ctx, &items)?;
            for (ids, path) in [(&batch.lq_ids, &s.files.lq), (&batch.hq_ids, &s.files.hq)] {
                if ids.download_u32()?.iter().all(|&id| id == 0) {
                    return Err(Error::file(
                        path,
                        format!(
                            "none of {} views along {} sees this mesh (the rig's views at {} train locations): are the mesh and the trajectory in the same world frame?",
                            batch.views.len(),
                            s.files.trajectory.display(),
                            probes.len()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    fn entry(&self, view: usize, perturbation: usize, split: Split, world_from_camera: [f64; 16]) -> ViewEntry {
        let rig_view = &self.rig.views[view];
        ViewEntry {
            location: 0,
            view,
            view_name: rig_view.name.clone(),
            perturbation,
            split,
            intrinsics: rig_view.intrinsics,
            world_from_camera,
            lq_file: String::new(),
            hq_file: String::new(),
        }
    }

    /// Renders the items' views (location-major) from both meshes of their scenes in one
    /// submission: the batch `Dataset::load_batch` would read from `render`'s files.
    pub fn render(&self, ctx: &Context, items: &[Item]) -> Result<Batch> {
        let views: Vec<(usize, &ViewEntry)> = items.iter().flat_map(|item| item.views.iter().map(move |v| (item.scene, v))).collect();
        let n = views.len();
        if n == 0 {
            return Err(Error::InvalidArgument("render: no views".into()));
        }
        let (h, w) = self.image_size();
        let tensors = |channels: usize, dtype: DType| ctx.tensor(&[n, channels, h, w], dtype);
        let (lq, lq_ids, hq, hq_ids) = (tensors(FEATURES, DType::F32)?, tensors(1, DType::U32)?, tensors(FEATURES, DType::F32)?, tensors(1, DType::U32)?);
        let mut rec = ctx.recorder()?;
        for (k, (scene, v)) in views.iter().enumerate() {
            let camera = super::dataset::camera(v, NEAR, FAR);
            let s = &self.scenes[*scene];
            raster::render(&mut rec, &s.lq, &camera, &lq, &lq_ids, k)?;
            raster::render(&mut rec, &s.hq, &camera, &hq, &hq_ids, k)?;
        }
        let hq_idepth = crate::ops::concat::channel(&mut rec, &hq, 0)?;
        rec.submit()?;
        // Waited for here, so that a step's time for its views is the rendering's; the
        // step reads the views back at once anyway (the loss targets).
        ctx.wait_idle()?;
        Ok(Batch { lq, lq_ids, hq_idepth, hq_ids, views: views.into_iter().map(|(_, v)| v.clone()).collect() })
    }
}

impl Scene {
    fn open(ctx: &Context, dir: &Path, sampling: &Sampling) -> Result<Scene> {
        let files = SceneFiles::find(dir)?;
        let trajectory = Trajectory::load(&files.trajectory, None)?;
        let locations = trajectory.resample(sampling.spacing)?.len();
        let count = |split: Split| (0..locations).filter(|&l| Split::of(l, locations) == split).count();
        let train = count(Split::Train);
        if train < 2 || count(Split::Validation) == 0 {
            return Err(Error::file(
                &files.trajectory,
                format!(
                    "{:.2} m of path give {locations} locations at {} m spacing: too few for a train and a validation split (80% / 10% / 10% of the locations); expected at least 10",
                    trajectory.path_length(),
                    sampling.spacing
                ),
            ));
        }
        let (lq_mesh, hq_mesh) = (Mesh::load(&files.lq)?, Mesh::load(&files.hq)?);
        let upload = |mesh: &Mesh| GpuMesh::upload(ctx, &mesh.positions, &mesh.colors, &mesh.triangles);
        // Train locations sit at 0, spacing, … (train − 1)·spacing: poses are drawn up to
        // half a spacing past the last, never reaching the first validation location.
        let train_span = sampling.spacing * (train as f64 - 0.5);
        Ok(Scene { dir: dir.to_path_buf(), lq: upload(&lq_mesh)?, hq: upload(&hq_mesh)?, trajectory, locations, train_span, files })
    }
}
