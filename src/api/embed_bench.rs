//! `mvrefine bench embed`: the per-location latency of an embedding — render a rig's
//! four views of a mesh and correct them in one forward — through the Rust API
//! ([`crate::api`]) and through the C ABI ([`crate::api::ffi`], called as C calls it:
//! handles, caller-owned buffers, status codes), the two alternating run by run (ABBA).
//! Each side has an engine of its own (as a C program would), warmed by one run first.
//! The weights are freshly initialised (the latency does not depend on their values).

use super::ffi::{self, MvrCamera, MvrEngine, MvrMesh, MvrRefiner, MvrRenderer, MvrStatus};
use super::{Camera, Engine, Refiner, Renderer};
use crate::data::synth::{self, SynthConfig};
use crate::dev::harness::bench::BenchDevice;
use crate::error::{Error, Result};
use crate::geometry::Rig;
use crate::model::Preset;
use crate::render::raster::FEATURES;
use crate::render::Mesh;
use std::ffi::CString;
use std::ptr::{null, null_mut};
use std::time::Instant;

/// One preset's latencies: medians of `runs` timed locations each.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    pub preset: String,
    pub views: usize,
    pub rust_ms: f64,
    pub c_ms: f64,
    /// (C − Rust) / Rust.
    pub overhead: f64,
}

/// The C side's handles, destroyed on drop.
struct CSide {
    engine: *mut MvrEngine,
    mesh: *mut MvrMesh,
    renderer: *mut MvrRenderer,
    refiner: *mut MvrRefiner,
}

fn check(status: MvrStatus) -> Result<()> {
    if status == MvrStatus::Ok {
        return Ok(());
    }
    // SAFETY: mvr_last_error returns a valid NUL-terminated string.
    let message = unsafe { std::ffi::CStr::from_ptr(ffi::mvr_last_error()) }.to_string_lossy().into_owned();
    Err(Error::InvalidArgument(format!("C ABI: status {status:?}: {message}")))
}

impl CSide {
    fn new(mesh: &Mesh, preset: Preset) -> Result<CSide> {
        let mut side = CSide { engine: null_mut(), mesh: null_mut(), renderer: null_mut(), refiner: null_mut() };
        let positions: Vec<f32> = mesh.positions.iter().flatten().copied().collect();
        let colors: Vec<f32> = mesh.colors.iter().flatten().copied().collect();
        let triangles: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        let preset = CString::new(preset.name()).expect("no NUL in a preset name");
        // SAFETY: the arrays hold what the counts say; the out pointers are the struct's.
        unsafe {
            check(ffi::mvr_engine_create(null(), &mut side.engine))?;
            check(ffi::mvr_mesh_create(positions.as_ptr(), mesh.positions.len(), colors.as_ptr(), triangles.as_ptr(), mesh.triangles.len(), &mut side.mesh))?;
            check(ffi::mvr_renderer_create(side.engine, side.mesh, &mut side.renderer))?;
            check(ffi::mvr_refiner_init(side.engine, preset.as_ptr(), 0, &mut side.refiner))?;
        }
        Ok(side)
    }

    /// One location: render into the caller's buffers, correct into another.
    fn location(&self, cameras: &[MvrCamera], features: &mut [f32], ids: &mut [u32], idepth: &mut [f32]) -> Result<()> {
        let n = cameras.len();
        // SAFETY: every buffer's length is passed with it.
        unsafe {
            check(ffi::mvr_renderer_render(self.renderer, cameras.as_ptr(), n, features.as_mut_ptr(), features.len(), ids.as_mut_ptr(), ids.len()))?;
            check(ffi::mvr_refiner_correct(self.refiner, cameras.as_ptr(), n, features.as_ptr(), features.len(), ids.as_ptr(), ids.len(), idepth.as_mut_ptr(), idepth.len()))
        }
    }
}

impl Drop for CSide {
    fn drop(&mut self) {
        // SAFETY: handles this struct made (null ones are refused with a status).
        unsafe {
            ffi::mvr_refiner_destroy(self.refiner);
            ffi::mvr_renderer_destroy(self.renderer);
            ffi::mvr_mesh_destroy(self.mesh);
            ffi::mvr_engine_destroy(self.engine);
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The built-in rig of a preset's image size.
fn rig_for(preset: Preset) -> Result<Rig> {
    let (h, w) = preset.image_size();
    Rig::built_in(h, w).ok_or_else(|| Error::InvalidArgument(format!("no built-in rig of {h}×{w} views")))
}

/// Measures each preset (`runs` timed locations a side), calling `line` with each row's
/// text; returns the device with the rows.
pub fn run(presets: &[Preset], runs: usize, line: &mut dyn FnMut(&str)) -> Result<(BenchDevice, Vec<Row>)> {
    if runs == 0 {
        return Err(Error::InvalidArgument("--runs: expected at least 1".into()));
    }
    // A 10 m street (seed 1); the location a third of the way along.
    let scene = synth::generate(&SynthConfig { length: 10.0, seed: 1, ..SynthConfig::default() })?;
    let pose = crate::geometry::camera::mat4_to_rows(&scene.trajectory.poses[scene.trajectory.poses.len() / 3]);
    let mut rows: Vec<Row> = Vec::new();
    let mut device = None;
    for &preset in presets {
        let cameras: Vec<Camera> = rig_for(preset)?.cameras(&pose);
        let c_cameras: Vec<MvrCamera> = cameras.iter().map(MvrCamera::from).collect();
        let (h, w) = preset.image_size();
        let n = cameras.len();
        let engine = Engine::new()?;
        if device.is_none() {
            let named = BenchDevice { name: engine.device_name(), driver: engine.driver() };
            line(&format!("{}; median of {runs} locations a side, alternating", named.header()));
            device = Some(named);
        }
        let renderer = Renderer::new(&engine, &scene.lq)?;
        let refiner = Refiner::initialised(&engine, preset.name(), 0)?;
        let c_side = CSide::new(&scene.lq, preset)?;
        let (mut features, mut ids, mut idepth) = (vec![0f32; n * FEATURES * h * w], vec![0u32; n * h * w], vec![0f32; n * h * w]);
        let rust_location = || -> Result<()> { refiner.correct(&renderer.render(&cameras)?).map(drop) };
        // Warm-up: the pipelines of both engines.
        rust_location()?;
        c_side.location(&c_cameras, &mut features, &mut ids, &mut idepth)?;
        let (mut rust, mut c) = (Vec::new(), Vec::new());
        // Which side goes first alternates too (ABBA): the one after a switch of engine
        // may pay for caches the other engine took.
        for i in 0..2 * runs {
            let t = Instant::now();
            if (i + i / 2) % 2 == 0 {
                rust_location()?;
                rust.push(t.elapsed().as_secs_f64() * 1e3);
            } else {
                c_side.location(&c_cameras, &mut features, &mut ids, &mut idepth)?;
                c.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (rust_ms, c_ms) = (median(rust), median(c));
        if rows.is_empty() {
            line(&format!("{:<8} {:>5} {:>14} {:>14} {:>10}", "preset", "views", "Rust API ms", "C ABI ms", "overhead"));
        }
        let row = Row { preset: preset.name().to_string(), views: n, rust_ms, c_ms, overhead: (c_ms - rust_ms) / rust_ms };
        line(&format!("{:<8} {:>5} {:>14.2} {:>14.2} {:>9.1}%", row.preset, row.views, row.rust_ms, row.c_ms, 100.0 * row.overhead));
        rows.push(row);
    }
    let device = device.ok_or_else(|| Error::InvalidArgument("--preset: expected at least one preset".into()))?;
    Ok((device, rows))
}
