//! The stable embedding API: what a robotics stack links to correct depth against a
//! mesh map online, in plain host types. Re-exported at the crate root; the C ABI
//! ([`ffi`], `include/mvrefine.h`) is a thin layer over it. docs/embedding.md has the
//! whole picture.
//!
//! - [`Engine`]: one Vulkan device, chosen as the `mvrefine` command line chooses it.
//! - [`Mesh`]: a triangle mesh, from an OBJ or PLY file or from vertex and index slices.
//! - [`Renderer`]: a mesh on the device; renders the low-quality feature [`Views`] of
//!   [`Camera`]s (intrinsics and a `world_from_camera` pose).
//! - [`Refiner`]: a network from a checkpoint; corrects one location's views in one
//!   forward, giving each view's inverse depth as an [`Image`].
//! - [`Map`]: `mvrefine refine`'s fusion online: locations added one at a time, the
//!   mesh near a pose or of everything on request, saved and loaded.
//!
//! Conventions (DESIGN.md): OpenCV camera axes, pixel (row i, column j) centred at
//! (u, v) = (j, i), poses `world_from_camera` as row-major 4×4 in metres, inverse depth
//! 1/z in m⁻¹ with 0 where there is no surface. Images are row-major f32, row 0 first:
//! the layout of a `sensor_msgs/Image` with encoding `32FC1` (step = 4·width).
//!
//! # Thread safety
//!
//! Every type here is `Send` and `Sync`. An [`Engine`] is a cheap handle (clones share
//! the device); the Vulkan context records one submission at a time, so it sits behind
//! a mutex, and the renders and forwards of everything made from one engine run one at
//! a time, in whichever order the threads come. For work that runs in parallel, give
//! each thread an engine of its own (each its own Vulkan device and memory).
//!
//! # Example
//!
//! ```
//! use mvrefine::{Camera, Engine, Intrinsics, Mesh, Refiner, Renderer};
//! # fn main() -> mvrefine::Result<()> {
//! // A wall 5 m in front of four cameras that look at it from slightly apart.
//! let wall = Mesh::from_slices(&[-20.0, -10.0, 5.0, 20.0, -10.0, 5.0, 20.0, 10.0, 5.0, -20.0, 10.0, 5.0], None, &[0, 1, 2, 0, 2, 3])?;
//! let engine = Engine::new()?;
//! let renderer = Renderer::new(&engine, &wall)?;
//! let k = Intrinsics { fx: 72.0, fy: 72.0, cx: 71.5, cy: 23.5, width: 144, height: 48 };
//! let cameras: Vec<Camera> = (0..4).map(|i| Camera::new(k, Camera::translation(0.1 * i as f64, 0.0, 0.0))).collect();
//! let views = renderer.render(&cameras)?;
//! assert!((views.idepth(0)[24 * 144 + 72] - 0.2).abs() < 1e-4); // 1 / 5 m
//!
//! let refiner = Refiner::load(&engine, concat!(env!("CARGO_MANIFEST_DIR"), "/weights/tiny-street.safetensors"))?;
//! let corrected = refiner.correct(&views)?;
//! assert_eq!((corrected.len(), corrected[0].data.len()), (4, 48 * 144));
//! # Ok(())
//! # }
//! ```

// `mvrefine bench embed`: times this API against its C ABI; not part of the stable API.
#[doc(hidden)]
#[cfg(feature = "dev")]
pub mod embed_bench;
pub mod ffi;
mod map;
mod map_file;

pub use map::{Map, MapOptions, MapStats};

use crate::error::{mismatch, Error, Result};
use crate::geometry::Intrinsics;
use crate::model::geometry::Pose;
use crate::model::{Aggregation, Model, ModelConfig, Preset, Transform};
use crate::render::raster::{GpuMesh, FEATURES};
use crate::render::Mesh;
use crate::vk::{Context, Options};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// Clip distances of [`Renderer`] unless set (the command line's `--near`, `--far`).
pub const DEFAULT_NEAR: f64 = 0.1;
pub const DEFAULT_FAR: f64 = 1000.0;

/// One Vulkan device and the engine's state on it. Clones share it.
#[derive(Clone)]
pub struct Engine {
    context: Arc<Mutex<Context>>,
}

impl Engine {
    /// The device the command line would choose: `MVREFINE_DEVICE` if set (an index
    /// of `mvrefine info` or a name substring), else a discrete GPU over an integrated
    /// one, over a virtual one, over a CPU device; the other `MVREFINE_*` variables
    /// (validation, cache folder, ...) apply as documented in the README.
    pub fn new() -> Result<Engine> {
        Engine::with_options(crate::cluster::device_options())
    }

    /// The device `device` names (an index of `mvrefine info` or a case-insensitive
    /// name substring), the rest of the options from the environment.
    pub fn with_device(device: &str) -> Result<Engine> {
        Engine::with_options(Options { device: Some(device.to_string()), ..crate::cluster::device_options() })
    }

    /// The engine on a context made with `options` (the unstable engine's own options).
    pub fn with_options(options: Options) -> Result<Engine> {
        Ok(Engine { context: Arc::new(Mutex::new(Context::with_options(options)?)) })
    }

    /// The chosen device's name, as `mvrefine info` prints it.
    pub fn device_name(&self) -> String {
        self.context().info().name.clone()
    }

    /// The chosen device's driver and its version (`llvmpipe Mesa 25.0.7 (LLVM 15.0.6)`).
    pub fn driver(&self) -> String {
        self.context().info().driver_line()
    }

    /// Validation-layer messages (warnings and errors) since the last call, where
    /// `MVREFINE_VALIDATE=1` enabled the layer: the tests fail on any.
    pub fn take_validation_messages(&self) -> Vec<String> {
        self.context().take_validation_messages()
    }

    /// The context, for one whole operation (a render or a forward).
    fn context(&self) -> MutexGuard<'_, Context> {
        crate::vk::context::lock(&self.context)
    }
}

/// A pinhole camera: intrinsics (pixels, with the image size) and its pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// world_from_camera, row-major 4×4, metres: rigid, last row 0 0 0 1.
    pub world_from_camera: [f64; 16],
}

impl Camera {
    pub fn new(intrinsics: Intrinsics, world_from_camera: [f64; 16]) -> Camera {
        Camera { intrinsics, world_from_camera }
    }

    /// A pose without rotation at (x, y, z): the camera looks along the world's +z.
    pub fn translation(x: f64, y: f64, z: f64) -> [f64; 16] {
        [1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, y, 0.0, 0.0, 1.0, z, 0.0, 0.0, 0.0, 1.0]
    }

    fn pose(&self) -> Pose {
        std::array::from_fn(|r| std::array::from_fn(|c| self.world_from_camera[4 * r + c]))
    }

    fn check(&self, i: usize) -> Result<()> {
        self.intrinsics.validate().map_err(|e| Error::InvalidArgument(format!("camera {i}: {e}")))?;
        let m = crate::geometry::camera::mat4_from_rows(&self.world_from_camera);
        crate::geometry::camera::check_rigid(&m, 1e-4).map_err(|e| Error::InvalidArgument(format!("camera {i}: world_from_camera: {e}")))
    }
}

/// Checks that `cameras` are at least one, valid, and of one size: that size (h, w).
fn check_cameras(cameras: &[Camera]) -> Result<(usize, usize)> {
    let first = cameras.first().ok_or_else(|| Error::InvalidArgument("no camera given: expected at least one".into()))?;
    for (i, c) in cameras.iter().enumerate() {
        c.check(i)?;
        if (c.intrinsics.width, c.intrinsics.height) != (first.intrinsics.width, first.intrinsics.height) {
            return Err(mismatch("views", format!("size of camera {i}").as_str(), format!("{}×{} (camera 0's; one size a call)", first.intrinsics.height, first.intrinsics.width), format!("{}×{}", c.intrinsics.height, c.intrinsics.width)));
        }
    }
    Ok((first.intrinsics.height as usize, first.intrinsics.width as usize))
}

/// Row-major f32 image (`sensor_msgs/Image`, encoding `32FC1`): pixel (row i, column j)
/// is `data[i * width + j]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

/// Rendered views of one size, on the host: per view its camera, the 8 feature
/// channels `[d_lq, r, g, b, nx, ny, nz, area]` (each a row-major h×w plane, view-major:
/// `features[((v * 8 + c) * h + i) * w + j]`) and the triangle ids (`ids[(v * h + i) * w + j]`,
/// 0: background).
#[derive(Clone, Debug, PartialEq)]
pub struct Views {
    pub cameras: Vec<Camera>,
    pub features: Vec<f32>,
    pub ids: Vec<u32>,
}

/// Feature channels a view has (d_lq, colour, normal, area).
pub const FEATURE_CHANNELS: usize = FEATURES;

impl Views {
    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// Height and width of every view (0, 0 without views).
    pub fn size(&self) -> (usize, usize) {
        self.cameras.first().map_or((0, 0), |c| (c.intrinsics.height as usize, c.intrinsics.width as usize))
    }

    /// View `v`'s inverse depth (channel 0), row-major. Panics if `v` ≥ [`len`](Self::len).
    pub fn idepth(&self, v: usize) -> &[f32] {
        let (h, w) = self.size();
        &self.features[v * FEATURES * h * w..(v * FEATURES + 1) * h * w]
    }
}

/// Checks the cameras and that the buffers hold their views (the layout of [`Views`]).
fn check_views(cameras: &[Camera], features: &[f32], ids: &[u32]) -> Result<(usize, usize)> {
    let (h, w) = check_cameras(cameras)?;
    let n = cameras.len();
    if features.len() != n * FEATURES * h * w {
        return Err(mismatch("views", "length of features", format!("{n} views × {FEATURES} channels × {h}×{w} = {}", n * FEATURES * h * w), features.len()));
    }
    if ids.len() != n * h * w {
        return Err(mismatch("views", "length of ids", format!("{n} views × {h}×{w} = {}", n * h * w), ids.len()));
    }
    Ok((h, w))
}

/// A mesh on an engine's device, ready to render from any cameras.
pub struct Renderer {
    engine: Engine,
    mesh: GpuMesh,
    near: f64,
    far: f64,
}

impl Renderer {
    /// Uploads `mesh` to the engine's device.
    pub fn new(engine: &Engine, mesh: &Mesh) -> Result<Renderer> {
        mesh.validate().map_err(|m| Error::InvalidArgument(format!("mesh: {m}")))?;
        let gpu = GpuMesh::upload(&engine.context(), &mesh.positions, &mesh.colors, &mesh.triangles)?;
        Ok(Renderer { engine: engine.clone(), mesh: gpu, near: DEFAULT_NEAR, far: DEFAULT_FAR })
    }

    /// Sets the clip distances (metres, 0 < near < far): surfaces outside are not drawn.
    pub fn set_clip(&mut self, near: f64, far: f64) -> Result<()> {
        if !(near > 0.0 && far > near && far.is_finite()) {
            return Err(Error::InvalidArgument(format!("clip distances: expected 0 < near < far, finite, got near {near} far {far}")));
        }
        (self.near, self.far) = (near, far);
        Ok(())
    }

    /// Renders the views of `cameras` (one size) in one submission.
    pub fn render(&self, cameras: &[Camera]) -> Result<Views> {
        check_cameras(cameras)?;
        let list: Vec<(Intrinsics, Pose)> = cameras.iter().map(|c| (c.intrinsics, c.pose())).collect();
        let ctx = self.engine.context();
        let (features, ids) = crate::render::views::render_cameras(&ctx, &self.mesh, &list, self.near, self.far)?;
        Ok(Views { cameras: cameras.to_vec(), features: features.download_f32()?, ids: ids.download_u32()? })
    }
}

/// The network of a checkpoint on an engine's device: corrects a location's views.
pub struct Refiner {
    engine: Engine,
    model: Model,
    /// See [`Refiner::set_fill_holes`].
    fill_holes: AtomicBool,
    /// See [`Refiner::set_dead_zone`]: τ's f64 bits.
    dead_zone: AtomicU64,
}

impl Refiner {
    /// The model a checkpoint (`mvrefine train`'s or `export`'s safetensors) holds.
    pub fn load(engine: &Engine, checkpoint: impl AsRef<Path>) -> Result<Refiner> {
        let path = checkpoint.as_ref();
        if !path.is_file() {
            return Err(Error::file(path, "no such checkpoint file"));
        }
        let model = Model::load(&engine.context(), path)?;
        Ok(Refiner { engine: engine.clone(), model, fill_holes: AtomicBool::new(true), dead_zone: AtomicU64::new(0) })
    }

    /// Freshly initialised weights of a preset (`paper`, `small`, `tiny`) with attention
    /// and the fused transform, seeded as `mvrefine init`: for timing, not correcting.
    pub fn initialised(engine: &Engine, preset: &str, seed: u64) -> Result<Refiner> {
        let config = ModelConfig::new(preset.parse::<Preset>()?, Aggregation::Attention, Transform::Fused);
        let model = Model::init(&engine.context(), config, seed)?;
        Ok(Refiner { engine: engine.clone(), model, fill_holes: AtomicBool::new(true), dead_zone: AtomicU64::new(0) })
    }

    /// Height and width of the views the network takes.
    pub fn image_size(&self) -> (usize, usize) {
        self.model.config.preset.image_size()
    }

    /// A short description: preset, aggregation, transform.
    pub fn describe(&self) -> String {
        let c = &self.model.config;
        format!("{}, {}, {}", c.preset, c.aggregation, c.transform)
    }

    /// Where the low-quality mesh has no surface (d_lq = 0, a hole): `true` (the
    /// default) keeps the network's d* there, as `mvrefine forward` and `eval` do (the
    /// network fills holes it has learnt to fill); `false` keeps 0 there, as `mvrefine
    /// refine` does before fusing (no depth where the mesh has none).
    pub fn set_fill_holes(&self, fill: bool) {
        self.fill_holes.store(fill, Ordering::Relaxed);
    }

    /// The relative dead zone τ (0, the default: off): where the network would change a
    /// pixel's inverse depth by less than τ of it, the low-quality value is kept (as
    /// `--dead-zone` of `mvrefine eval`, `forward` and `refine`). τ in [0, 1).
    pub fn set_dead_zone(&self, tau: f64) -> Result<()> {
        crate::model::dead_zone::validate(tau).map_err(|m| Error::InvalidArgument(format!("refiner: {m}")))?;
        self.dead_zone.store(tau.to_bits(), Ordering::Relaxed);
        Ok(())
    }

    /// Corrects one location's views (rendered by [`Renderer::render`], of the
    /// network's size) in one forward: each view's inverse depth d* =
    /// max(d_lq + Δ*, 0) ([`set_fill_holes`](Self::set_fill_holes) says what holes get).
    pub fn correct(&self, views: &Views) -> Result<Vec<Image>> {
        self.correct_parts(&views.cameras, &views.features, &views.ids)
    }

    /// [`correct`](Self::correct) on borrowed buffers in the layout of [`Views`]'s
    /// fields: what the C ABI and the Python module call, without copying the caller's
    /// arrays.
    pub fn correct_parts(&self, cameras: &[Camera], features: &[f32], ids: &[u32]) -> Result<Vec<Image>> {
        let (h, w) = check_views(cameras, features, ids)?;
        let (mh, mw) = self.image_size();
        if (h, w) != (mh, mw) {
            return Err(mismatch("refiner", "view size", format!("{mh}×{mw}: the checkpoint is of the {} preset", self.model.config.preset), format!("{h}×{w}")));
        }
        let n = cameras.len();
        let intrinsics: Vec<Intrinsics> = cameras.iter().map(|c| c.intrinsics).collect();
        let poses = cameras.iter().map(Camera::pose).collect();
        let ctx = self.engine.context();
        let features_tensor = ctx.tensor_from_f32(&[n, FEATURES, h, w], features)?;
        let ids = ctx.tensor_from_u32(&[n, 1, h, w], ids)?;
        let keep = crate::refine::job::Keep { fill_holes: self.fill_holes.load(Ordering::Relaxed), dead_zone: f64::from_bits(self.dead_zone.load(Ordering::Relaxed)) };
        let corrected = crate::refine::job::correct_views(&ctx, &self.model, features_tensor, ids, features, &intrinsics, poses, keep)?;
        Ok(corrected.into_iter().map(|data| Image { width: w as u32, height: h as u32, data }).collect())
    }
}

impl crate::geometry::Rig {
    /// The rig's cameras at one trajectory pose (`world_from_pose`, row-major 4×4 in
    /// the rig's `pose_frame`, as a KITTI or TUM line gives it): what `mvrefine render`
    /// and `refine` render at a location, without perturbations.
    pub fn cameras(&self, world_from_pose: &[f64; 16]) -> Vec<Camera> {
        let world_from_vehicle = crate::geometry::camera::mat4_from_rows(world_from_pose) * self.pose_frame.pose_from_vehicle();
        self.views.iter().map(|v| Camera::new(v.intrinsics, crate::geometry::camera::mat4_to_rows(&(world_from_vehicle * v.vehicle_from_camera())))).collect()
    }
}
