//! The C ABI over [`crate::api`]: the functions `include/mvrefine.h` declares
//! (tests/capi.rs checks the header against this file).
//!
//! - Handles are opaque: each is the number of an entry in a registry of live objects,
//!   never reused, so a destroyed, foreign or garbage handle is refused with
//!   `MVR_ERROR_INVALID_HANDLE` instead of being dereferenced. A call takes its
//!   object's `Arc` from the registry, so another thread destroying the handle at the
//!   same time frees it only after that call.
//! - Every function returns an [`MvrStatus`]; a failure leaves its message for
//!   `mvr_last_error()` on the calling thread.
//! - Buffers are the caller's; each comes with its length in elements, checked.
//! - No panic unwinds into C: every body runs in `catch_unwind` (`MVR_ERROR_INTERNAL`,
//!   which an internal fault the engine detects returns too).

use super::{Camera, Engine, Map, MapOptions, MapStats, Refiner, Renderer};
use crate::error::{Error, ErrorKind};
use crate::geometry::{Intrinsics, Rig};
use crate::render::raster::FEATURES;
use crate::render::Mesh;
use std::cell::RefCell;
use std::collections::HashMap;
use std::ffi::{c_char, CStr, CString};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, LazyLock, Mutex};

/// What a call returns (`mvr_status` in the header).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MvrStatus {
    Ok = 0,
    /// A required pointer argument is null.
    NullPointer = 1,
    /// A handle that is not live: destroyed, of another kind, or never made.
    InvalidHandle = 2,
    /// A buffer's length is not what the call needs (the message says what is).
    BufferSize = 3,
    /// An argument is out of range or malformed (a camera, a preset name, a mesh).
    InvalidArgument = 4,
    /// A file cannot be read or is not what was expected.
    File = 5,
    /// Inputs that do not fit each other, e.g. views of another size than the checkpoint's.
    Mismatch = 6,
    /// No Vulkan loader, driver or matching device; a device that cannot be created.
    Device = 7,
    /// A bug inside mvrefine: a fault it detected ([`Error::Internal`]), or a panic
    /// caught at the boundary.
    Internal = 8,
    /// What the call needs does not fit the device's memory (or MVREFINE_DEVICE_MEMORY).
    OutOfMemory = 9,
}

/// `mvr_camera`: one view's size, intrinsics (pixels) and world_from_camera pose
/// (row-major 4×4, metres).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MvrCamera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub world_from_camera: [f64; 16],
}

impl From<&MvrCamera> for Camera {
    fn from(c: &MvrCamera) -> Camera {
        Camera::new(Intrinsics { fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy, width: c.width, height: c.height }, c.world_from_camera)
    }
}

impl From<&Camera> for MvrCamera {
    fn from(c: &Camera) -> MvrCamera {
        let k = &c.intrinsics;
        MvrCamera { width: k.width, height: k.height, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy, world_from_camera: c.world_from_camera }
    }
}

/// `mvr_map_options` and `mvr_map_stats` are the Rust API's structs, laid out for C.
pub type MvrMapOptions = MapOptions;
pub type MvrMapStats = MapStats;

macro_rules! opaque {
    ($($name:ident),*) => {$(
        /// An opaque handle type of the header.
        #[repr(C)]
        pub struct $name {
            _private: [u8; 0],
        }
    )*};
}
opaque!(MvrEngine, MvrMesh, MvrRig, MvrRenderer, MvrRefiner, MvrMap);

/// A live object behind a handle.
#[derive(Clone)]
enum Object {
    Engine(Engine),
    Mesh(Arc<Mesh>),
    Rig(Arc<Rig>),
    Renderer(Arc<Renderer>),
    Refiner(Arc<Refiner>),
    Map(Arc<Map>),
}

impl Object {
    fn kind(&self) -> &'static str {
        match self {
            Object::Engine(_) => "mvr_engine",
            Object::Mesh(_) => "mvr_mesh",
            Object::Rig(_) => "mvr_rig",
            Object::Renderer(_) => "mvr_renderer",
            Object::Refiner(_) => "mvr_refiner",
            Object::Map(_) => "mvr_map",
        }
    }
}

static REGISTRY: LazyLock<Mutex<HashMap<u64, Object>>> = LazyLock::new(Default::default);
/// Handle numbers start high and odd-looking so that small integers cast to handles
/// are never live; each is used once.
static NEXT_HANDLE: AtomicU64 = AtomicU64::new(0x6d76_7200_0001);

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

/// A failed call: its status and message.
struct Failure {
    status: MvrStatus,
    message: String,
}

type Outcome<T = ()> = std::result::Result<T, Failure>;

fn fail(status: MvrStatus, message: impl Into<String>) -> Failure {
    Failure { status, message: message.into() }
}

impl From<Error> for Failure {
    fn from(e: Error) -> Failure {
        let status = match e.kind() {
            ErrorKind::Device => MvrStatus::Device,
            ErrorKind::Mismatch => MvrStatus::Mismatch,
            ErrorKind::OutOfMemory => MvrStatus::OutOfMemory,
            ErrorKind::File => MvrStatus::File,
            ErrorKind::InvalidArgument => MvrStatus::InvalidArgument,
            ErrorKind::Internal => MvrStatus::Internal,
        };
        fail(status, e.to_string())
    }
}

/// Runs a call's body: its outcome as a status, the message kept for `mvr_last_error`,
/// a panic caught.
fn run(body: impl FnOnce() -> Outcome) -> MvrStatus {
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)).unwrap_or_else(|panic| {
        let what = panic.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| panic.downcast_ref::<String>().cloned()).unwrap_or_default();
        Err(fail(MvrStatus::Internal, format!("internal error (a panic inside mvrefine, caught): {what}")))
    });
    let (status, message) = match outcome {
        Ok(()) => (MvrStatus::Ok, String::new()),
        Err(f) => (f.status, f.message),
    };
    LAST_ERROR.with(|e| *e.borrow_mut() = CString::new(message.replace('\0', " ")).unwrap_or_default());
    status
}

fn registry() -> std::sync::MutexGuard<'static, HashMap<u64, Object>> {
    crate::vk::context::lock(&REGISTRY)
}

/// Registers `object` and writes its handle to `out` (checked non-null first).
fn register<H>(out: *mut *mut H, object: impl FnOnce() -> Outcome<Object>) -> Outcome {
    let out = non_null_mut(out, "out")?;
    let object = object()?;
    let handle = NEXT_HANDLE.fetch_add(1, Ordering::Relaxed);
    registry().insert(handle, object);
    // SAFETY: `out` is non-null and, by the header's contract, points at a handle variable.
    unsafe { *out = handle as usize as *mut H };
    Ok(())
}

/// The live object behind `handle`, if it is of `kind`.
fn lookup<H>(handle: *const H, kind: &'static str) -> Outcome<Object> {
    if handle.is_null() {
        return Err(fail(MvrStatus::NullPointer, format!("the {kind} handle is null")));
    }
    let object = registry().get(&(handle as usize as u64)).cloned();
    match object {
        Some(o) if o.kind() == kind => Ok(o),
        Some(o) => Err(fail(MvrStatus::InvalidHandle, format!("the handle is an {}, not an {kind}", o.kind()))),
        None => Err(fail(MvrStatus::InvalidHandle, format!("{handle:p} is not a live {kind} (destroyed, or never created)"))),
    }
}

/// Removes a live handle of `kind`; its object is freed once no call uses it.
fn destroy<H>(handle: *mut H, kind: &'static str) -> MvrStatus {
    run(|| {
        lookup(handle, kind)?;
        registry().remove(&(handle as usize as u64));
        Ok(())
    })
}

macro_rules! lookup_as {
    ($handle:expr, $variant:ident, $kind:literal) => {
        match lookup($handle, $kind)? {
            Object::$variant(x) => x,
            _ => unreachable!("lookup checked the kind"),
        }
    };
}

/// An object `make` makes on the device of `engine` (a handle), with the validation
/// layer's messages printed.
fn made_on(engine: *mut MvrEngine, make: impl FnOnce(&Engine) -> Outcome<Object>) -> Outcome<Object> {
    let engine = lookup_as!(engine, Engine, "mvr_engine");
    let made = make(&engine);
    report_validation(&engine);
    made
}

fn non_null<T>(p: *const T, name: &str) -> Outcome<*const T> {
    if p.is_null() { Err(fail(MvrStatus::NullPointer, format!("`{name}` is null"))) } else { Ok(p) }
}

fn non_null_mut<T>(p: *mut T, name: &str) -> Outcome<*mut T> {
    if p.is_null() { Err(fail(MvrStatus::NullPointer, format!("`{name}` is null"))) } else { Ok(p) }
}

/// A C string argument as UTF-8.
fn string<'a>(p: *const c_char, name: &str) -> Outcome<&'a str> {
    // SAFETY: non-null, and by the header's contract a NUL-terminated string.
    let s = unsafe { CStr::from_ptr(non_null(p, name)?) };
    s.to_str().map_err(|_| fail(MvrStatus::InvalidArgument, format!("`{name}` is not UTF-8")))
}

/// A caller's input array of `len` elements (empty where `len` is 0, even if null).
fn slice<'a, T>(p: *const T, len: usize, name: &str) -> Outcome<&'a [T]> {
    if len == 0 {
        return Ok(&[]);
    }
    // SAFETY: non-null, and by the header's contract `len` readable elements.
    Ok(unsafe { std::slice::from_raw_parts(non_null(p, name)?, len) })
}

/// Checks that a caller's input array holds exactly `expected` elements.
fn expect_len(len: usize, expected: usize, name: &str, what: &str) -> Outcome {
    if len == expected { Ok(()) } else { Err(fail(MvrStatus::BufferSize, format!("`{name}` has {len} elements; expected {expected} ({what})"))) }
}

/// A caller's output array, which must hold exactly `expected` elements.
fn out_slice<'a, T>(p: *mut T, len: usize, expected: usize, name: &str, what: &str) -> Outcome<&'a mut [T]> {
    let p = non_null_mut(p, name)?;
    if len != expected {
        return Err(fail(MvrStatus::BufferSize, format!("`{name}` has {len} elements; expected {expected} ({what})")));
    }
    // SAFETY: non-null, and by the header's contract `len` writable elements.
    Ok(unsafe { std::slice::from_raw_parts_mut(p, len) })
}

fn cameras(p: *const MvrCamera, count: usize) -> Outcome<Vec<Camera>> {
    if count == 0 {
        return Err(fail(MvrStatus::InvalidArgument, "`count` is 0: expected at least one camera"));
    }
    Ok(slice(p, count, "cameras")?.iter().map(Camera::from).collect())
}

/// Prints the validation layer's messages since the last call (where
/// `MVREFINE_VALIDATE=1`) on stderr: a C program has no logger of ours to see them.
fn report_validation(engine: &Engine) {
    for m in engine.take_validation_messages() {
        eprintln!("mvrefine: vulkan: {m}");
    }
}

static VERSION: &CStr = match CStr::from_bytes_with_nul(concat!(env!("CARGO_PKG_VERSION"), "\0").as_bytes()) {
    Ok(v) => v,
    Err(_) => panic!("the crate version has no NUL"),
};

/// The library's version, `MAJOR.MINOR.PATCH` (static storage).
#[no_mangle]
pub extern "C" fn mvr_version() -> *const c_char {
    VERSION.as_ptr()
}

/// The message of the last call on this thread that failed ("" after a success); valid
/// until the thread's next call.
#[no_mangle]
pub extern "C" fn mvr_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// # Safety
/// `device` is null or a NUL-terminated string; `out` points at a handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_engine_create(device: *const c_char, out: *mut *mut MvrEngine) -> MvrStatus {
    run(|| {
        register(out, || {
            let engine = if device.is_null() { Engine::new()? } else { Engine::with_device(string(device, "device")?)? };
            Ok(Object::Engine(engine))
        })
    })
}

/// # Safety
/// `engine` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_engine_destroy(engine: *mut MvrEngine) -> MvrStatus {
    destroy(engine, "mvr_engine")
}

/// # Safety
/// `path` is a NUL-terminated string; `out` points at a handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_mesh_load(path: *const c_char, out: *mut *mut MvrMesh) -> MvrStatus {
    run(|| register(out, || Ok(Object::Mesh(Arc::new(Mesh::load(string(path, "path")?.as_ref())?)))))
}

/// # Safety
/// `positions` holds 3·`vertex_count` floats, `colors` is null or holds as many,
/// `triangles` holds 3·`triangle_count` indices; `out` points at a handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_mesh_create(positions: *const f32, vertex_count: usize, colors: *const f32, triangles: *const u32, triangle_count: usize, out: *mut *mut MvrMesh) -> MvrStatus {
    run(|| {
        register(out, || {
            let (Some(nv), Some(nt)) = (vertex_count.checked_mul(3), triangle_count.checked_mul(3)) else {
                return Err(fail(MvrStatus::InvalidArgument, "vertex or triangle count overflows"));
            };
            let colors = if colors.is_null() { None } else { Some(slice(colors, nv, "colors")?) };
            Ok(Object::Mesh(Arc::new(Mesh::from_slices(slice(positions, nv, "positions")?, colors, slice(triangles, nt, "triangles")?)?)))
        })
    })
}

/// # Safety
/// `mesh` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_mesh_destroy(mesh: *mut MvrMesh) -> MvrStatus {
    destroy(mesh, "mvr_mesh")
}

/// # Safety
/// `path` is a NUL-terminated string; `out` points at a handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_rig_load(path: *const c_char, out: *mut *mut MvrRig) -> MvrStatus {
    run(|| register(out, || Ok(Object::Rig(Arc::new(Rig::load(string(path, "path")?.as_ref())?)))))
}

/// # Safety
/// `rig` is a handle or null; `count` points at a size_t.
#[no_mangle]
pub unsafe extern "C" fn mvr_rig_view_count(rig: *const MvrRig, count: *mut usize) -> MvrStatus {
    run(|| {
        let rig = lookup_as!(rig, Rig, "mvr_rig");
        // SAFETY: checked non-null; the caller's size_t.
        unsafe { *non_null_mut(count, "count")? = rig.views.len() };
        Ok(())
    })
}

/// # Safety
/// `world_from_pose` holds 16 doubles; `cameras` holds `count` cameras.
#[no_mangle]
pub unsafe extern "C" fn mvr_rig_cameras(rig: *const MvrRig, world_from_pose: *const f64, cameras: *mut MvrCamera, count: usize) -> MvrStatus {
    run(|| {
        let rig = lookup_as!(rig, Rig, "mvr_rig");
        let pose: [f64; 16] = slice(world_from_pose, 16, "world_from_pose")?.try_into().expect("16 elements");
        let out = out_slice(cameras, count, rig.views.len(), "cameras", "one a view of the rig")?;
        for (o, c) in out.iter_mut().zip(rig.cameras(&pose)) {
            *o = MvrCamera::from(&c);
        }
        Ok(())
    })
}

/// # Safety
/// `rig` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_rig_destroy(rig: *mut MvrRig) -> MvrStatus {
    destroy(rig, "mvr_rig")
}

/// # Safety
/// `engine` and `mesh` are handles or null; `out` points at a handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_renderer_create(engine: *mut MvrEngine, mesh: *const MvrMesh, out: *mut *mut MvrRenderer) -> MvrStatus {
    run(|| {
        register(out, || {
            let mesh = lookup_as!(mesh, Mesh, "mvr_mesh");
            made_on(engine, |e| Ok(Object::Renderer(Arc::new(Renderer::new(e, &mesh)?))))
        })
    })
}

/// # Safety
/// `cameras` holds `count` cameras; `features` holds `features_len` floats and `ids`
/// `ids_len` u32 (count·8·h·w and count·h·w).
#[no_mangle]
pub unsafe extern "C" fn mvr_renderer_render(renderer: *mut MvrRenderer, cameras_in: *const MvrCamera, count: usize, features: *mut f32, features_len: usize, ids: *mut u32, ids_len: usize) -> MvrStatus {
    run(|| {
        let renderer = lookup_as!(renderer, Renderer, "mvr_renderer");
        let cameras = cameras(cameras_in, count)?;
        let (h, w) = super::check_cameras(&cameras)?;
        let features = out_slice(features, features_len, count.saturating_mul(FEATURES * h * w), "features", "count × 8 channels × height × width")?;
        let ids = out_slice(ids, ids_len, count.saturating_mul(h * w), "ids", "count × height × width")?;
        let views = renderer.render(&cameras);
        report_validation(&renderer.engine);
        let views = views?;
        features.copy_from_slice(&views.features);
        ids.copy_from_slice(&views.ids);
        Ok(())
    })
}

/// # Safety
/// `renderer` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_renderer_destroy(renderer: *mut MvrRenderer) -> MvrStatus {
    destroy(renderer, "mvr_renderer")
}

/// # Safety
/// `engine` is a handle or null; `checkpoint` a NUL-terminated string; `out` points at
/// a handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_refiner_load(engine: *mut MvrEngine, checkpoint: *const c_char, out: *mut *mut MvrRefiner) -> MvrStatus {
    run(|| {
        register(out, || made_on(engine, |e| Ok(Object::Refiner(Arc::new(Refiner::load(e, string(checkpoint, "checkpoint")?)?)))))
    })
}

/// # Safety
/// `engine` is a handle or null; `preset` a NUL-terminated string; `out` points at a
/// handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_refiner_init(engine: *mut MvrEngine, preset: *const c_char, seed: u64, out: *mut *mut MvrRefiner) -> MvrStatus {
    run(|| {
        register(out, || made_on(engine, |e| Ok(Object::Refiner(Arc::new(Refiner::initialised(e, string(preset, "preset")?, seed)?)))))
    })
}

/// # Safety
/// `refiner` is a handle or null; `width` and `height` point at uint32_t.
#[no_mangle]
pub unsafe extern "C" fn mvr_refiner_image_size(refiner: *const MvrRefiner, width: *mut u32, height: *mut u32) -> MvrStatus {
    run(|| {
        let refiner = lookup_as!(refiner, Refiner, "mvr_refiner");
        let (width, height) = (non_null_mut(width, "width")?, non_null_mut(height, "height")?);
        let (h, w) = refiner.image_size();
        // SAFETY: checked non-null; the caller's uint32_t.
        unsafe { (*width, *height) = (w as u32, h as u32) };
        Ok(())
    })
}

/// # Safety
/// `refiner` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_refiner_set_fill_holes(refiner: *mut MvrRefiner, fill: i32) -> MvrStatus {
    run(|| {
        lookup_as!(refiner, Refiner, "mvr_refiner").set_fill_holes(fill != 0);
        Ok(())
    })
}

/// # Safety
/// `cameras` holds `count` cameras; `features`, `ids` and `idepth` hold `features_len`,
/// `ids_len` and `idepth_len` elements (count·8·h·w, count·h·w, count·h·w).
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn mvr_refiner_correct(refiner: *mut MvrRefiner, cameras_in: *const MvrCamera, count: usize, features: *const f32, features_len: usize, ids: *const u32, ids_len: usize, idepth: *mut f32, idepth_len: usize) -> MvrStatus {
    run(|| {
        let refiner = lookup_as!(refiner, Refiner, "mvr_refiner");
        let cameras = cameras(cameras_in, count)?;
        let (h, w) = super::check_cameras(&cameras)?;
        expect_len(features_len, count.saturating_mul(FEATURES * h * w), "features", "count × 8 channels × height × width")?;
        expect_len(ids_len, count.saturating_mul(h * w), "ids", "count × height × width")?;
        let out = out_slice(idepth, idepth_len, count.saturating_mul(h * w), "idepth", "count × height × width")?;
        let corrected = refiner.correct_parts(&cameras, slice(features, features_len, "features")?, slice(ids, ids_len, "ids")?);
        report_validation(&refiner.engine);
        for (o, image) in out.chunks_exact_mut(h * w).zip(corrected?) {
            o.copy_from_slice(&image.data);
        }
        Ok(())
    })
}

/// # Safety
/// `refiner` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_refiner_destroy(refiner: *mut MvrRefiner) -> MvrStatus {
    destroy(refiner, "mvr_refiner")
}

/// # Safety
/// `out` points at an mvr_map_options.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_options_default(out: *mut MvrMapOptions) -> MvrStatus {
    run(|| {
        // SAFETY: checked non-null; the caller's struct.
        unsafe { *non_null_mut(out, "out")? = MapOptions::default() };
        Ok(())
    })
}

/// # Safety
/// `engine` is a handle or null; `options` null (the defaults) or an mvr_map_options;
/// `out` points at a handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_create(engine: *mut MvrEngine, options: *const MvrMapOptions, out: *mut *mut MvrMap) -> MvrStatus {
    run(|| {
        // SAFETY: non-null, by the header's contract an mvr_map_options.
        let options = if options.is_null() { MapOptions::default() } else { unsafe { *options } };
        register(out, || made_on(engine, |e| Ok(Object::Map(Arc::new(Map::new(e, options)?)))))
    })
}

/// # Safety
/// `engine` is a handle or null; `path` a NUL-terminated string; `out` points at a
/// handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_load(engine: *mut MvrEngine, path: *const c_char, out: *mut *mut MvrMap) -> MvrStatus {
    run(|| {
        register(out, || made_on(engine, |e| Ok(Object::Map(Arc::new(Map::load(e, string(path, "path")?.as_ref())?)))))
    })
}

/// # Safety
/// `cameras` holds `count` cameras; `idepth` holds `idepth_len` floats (count·h·w);
/// `features` is null or holds `features_len` floats (count·8·h·w).
#[no_mangle]
pub unsafe extern "C" fn mvr_map_add(map: *mut MvrMap, cameras_in: *const MvrCamera, count: usize, idepth: *const f32, idepth_len: usize, features: *const f32, features_len: usize) -> MvrStatus {
    run(|| {
        let map = lookup_as!(map, Map, "mvr_map");
        let cameras = cameras(cameras_in, count)?;
        let (h, w) = super::check_cameras(&cameras)?;
        expect_len(idepth_len, count.saturating_mul(h * w), "idepth", "count × height × width")?;
        let features = if features.is_null() {
            None
        } else {
            expect_len(features_len, count.saturating_mul(FEATURES * h * w), "features", "count × 8 channels × height × width")?;
            Some(slice(features, features_len, "features")?)
        };
        let added = map.add(&cameras, slice(idepth, idepth_len, "idepth")?, features);
        report_validation(&map.engine);
        Ok(added?)
    })
}

/// # Safety
/// `map` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_finish(map: *mut MvrMap) -> MvrStatus {
    run(|| {
        let map = lookup_as!(map, Map, "mvr_map");
        let finished = map.finish();
        report_validation(&map.engine);
        Ok(finished?)
    })
}

/// # Safety
/// `world_from_camera` is null (everything) or holds 16 doubles; `out` points at a
/// handle variable.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_mesh(map: *const MvrMap, world_from_camera: *const f64, radius: f64, out: *mut *mut MvrMesh) -> MvrStatus {
    run(|| {
        register(out, || {
            let map = lookup_as!(map, Map, "mvr_map");
            let mesh = if world_from_camera.is_null() {
                map.mesh()
            } else {
                map.mesh_near(&slice(world_from_camera, 16, "world_from_camera")?.try_into().expect("16 elements"), radius)
            };
            report_validation(&map.engine);
            Ok(Object::Mesh(Arc::new(mesh?)))
        })
    })
}

/// # Safety
/// `map` is a handle or null; `path` a NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_save(map: *const MvrMap, path: *const c_char) -> MvrStatus {
    run(|| {
        let map = lookup_as!(map, Map, "mvr_map");
        let saved = map.save(string(path, "path")?.as_ref());
        report_validation(&map.engine);
        Ok(saved?)
    })
}

/// # Safety
/// `map` is a handle or null; `out` points at an mvr_map_stats.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_get_stats(map: *const MvrMap, out: *mut MvrMapStats) -> MvrStatus {
    run(|| {
        let map = lookup_as!(map, Map, "mvr_map");
        // SAFETY: checked non-null; the caller's struct.
        unsafe { *non_null_mut(out, "out")? = map.stats() };
        Ok(())
    })
}

/// # Safety
/// `map` is a handle or null.
#[no_mangle]
pub unsafe extern "C" fn mvr_map_destroy(map: *mut MvrMap) -> MvrStatus {
    destroy(map, "mvr_map")
}

/// # Safety
/// `mesh` is a handle or null; the counts point at size_t.
#[no_mangle]
pub unsafe extern "C" fn mvr_mesh_size(mesh: *const MvrMesh, vertex_count: *mut usize, triangle_count: *mut usize) -> MvrStatus {
    run(|| {
        let mesh = lookup_as!(mesh, Mesh, "mvr_mesh");
        let (v, t) = (non_null_mut(vertex_count, "vertex_count")?, non_null_mut(triangle_count, "triangle_count")?);
        // SAFETY: checked non-null; the caller's size_t.
        unsafe { (*v, *t) = (mesh.positions.len(), mesh.triangles.len()) };
        Ok(())
    })
}

/// # Safety
/// `positions` holds `positions_len` floats (3 a vertex), `colors` is null or holds
/// `colors_len` (3 a vertex), `triangles` holds `triangles_len` indices (3 a triangle).
#[no_mangle]
pub unsafe extern "C" fn mvr_mesh_copy(mesh: *const MvrMesh, positions: *mut f32, positions_len: usize, colors: *mut f32, colors_len: usize, triangles: *mut u32, triangles_len: usize) -> MvrStatus {
    run(|| {
        let mesh = lookup_as!(mesh, Mesh, "mvr_mesh");
        let (nv, nt) = (mesh.positions.len(), mesh.triangles.len());
        let positions = out_slice(positions, positions_len, 3 * nv, "positions", "3 × mvr_mesh_size's vertex_count")?;
        let colors = if colors.is_null() { None } else { Some(out_slice(colors, colors_len, 3 * nv, "colors", "3 × mvr_mesh_size's vertex_count")?) };
        let triangles = out_slice(triangles, triangles_len, 3 * nt, "triangles", "3 × mvr_mesh_size's triangle_count")?;
        positions.copy_from_slice(mesh.positions.as_flattened());
        if let Some(c) = colors {
            c.copy_from_slice(mesh.colors.as_flattened());
        }
        triangles.copy_from_slice(mesh.triangles.as_flattened());
        Ok(())
    })
}

/// # Safety
/// `mesh` is a handle or null; `path` a NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn mvr_mesh_write_ply(mesh: *const MvrMesh, path: *const c_char) -> MvrStatus {
    run(|| Ok(lookup_as!(mesh, Mesh, "mvr_mesh").write_ply(string(path, "path")?.as_ref())?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_is_caught_at_the_boundary_as_an_internal_error() {
        assert_eq!(run(|| panic!("a bug")), MvrStatus::Internal);
        // SAFETY: mvr_last_error returns a valid NUL-terminated string.
        let message = unsafe { CStr::from_ptr(mvr_last_error()) }.to_string_lossy().into_owned();
        assert!(message.contains("a bug") && message.contains("internal error"), "{message}");
        assert_eq!(run(|| Ok(())), MvrStatus::Ok);
    }

    /// An internal fault the engine detects (here an upload while a recording is open,
    /// which no C call can cause) is MVR_ERROR_INTERNAL, not an invalid argument.
    #[test]
    fn an_internal_fault_is_the_internal_status() {
        let ctx = crate::vk::Context::with_options(crate::vk::Options::from_env()).unwrap();
        let status = run(|| {
            let t = ctx.tensor_from_f32(&[2], &[0.0; 2])?;
            let _open = ctx.recorder()?;
            t.upload_f32(&[1.0; 2])?;
            Ok(())
        });
        assert_eq!(status, MvrStatus::Internal);
        // SAFETY: mvr_last_error returns a valid NUL-terminated string.
        let message = unsafe { CStr::from_ptr(mvr_last_error()) }.to_string_lossy().into_owned();
        assert!(message.starts_with("internal error") && message.contains("upload while a Recorder is open"), "{message}");
        let messages = ctx.take_validation_messages();
        assert!(messages.is_empty(), "validation messages:\n{}", messages.join("\n"));
    }
}
