//! `mvrefine.Map`: online fusion (the Rust API's `Map`): locations in one at a time,
//! the mesh of everything or of the blocks near a pose out, saved and loaded.

use crate::arrays::{borrow, matrix4, Axis};
use crate::camera::Camera;
use crate::engine::Engine;
use crate::errors::on_device;
use crate::mesh::Mesh;
use crate::render::Views;
use mvrefine::api::FEATURE_CHANNELS;
use mvrefine::MapOptions;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// A dict of the named fields of `value` (MapOptions', MapStats'), keyed by field name.
macro_rules! fields {
    ($py:expr, $value:expr; $($field:ident),*) => {{
        let dict = PyDict::new($py);
        $(dict.set_item(stringify!($field), $value.$field)?;)*
        Ok(dict)
    }};
}

/// A growing map: ``mvrefine refine``'s device TSDF, with eviction of the blocks no
/// view reaches to the host, and its consistency check over neighbouring locations.
///
/// ``Map(engine, **options)`` takes ``refine``'s fusion options by name, each defaulting
/// to refine's: ``voxel`` (0.02 m), ``truncation`` (0: four voxels), ``max_depth``
/// (6 m), ``consistent_views`` (2), ``consistency_tolerance`` (0.02),
/// ``consistency_window`` (4), ``free_space_views`` (1), ``fallback`` (True).
/// ``Map.load(engine, path)`` reads a saved map. A location is fused once
/// ``consistency_window`` more have come, or at ``finish()``. A bad call raises and
/// leaves the map as it was. Device work releases the GIL; calls on one map take turns.
#[pyclass(module = "mvrefine", frozen)]
pub struct Map {
    inner: mvrefine::Map,
}

#[pymethods]
impl Map {
    #[new]
    #[pyo3(signature = (engine, *, voxel = None, truncation = None, max_depth = None, consistent_views = None, consistency_tolerance = None, consistency_window = None, free_space_views = None, fallback = None))]
    #[allow(clippy::too_many_arguments)] // refine's options by name, as keywords
    fn new(py: Python<'_>, engine: &Engine, voxel: Option<f64>, truncation: Option<f64>, max_depth: Option<f64>, consistent_views: Option<u32>, consistency_tolerance: Option<f64>, consistency_window: Option<u32>, free_space_views: Option<u32>, fallback: Option<bool>) -> PyResult<Map> {
        let d = MapOptions::default();
        let options = MapOptions {
            voxel: voxel.unwrap_or(d.voxel),
            truncation: truncation.unwrap_or(d.truncation),
            max_depth: max_depth.unwrap_or(d.max_depth),
            consistent_views: consistent_views.unwrap_or(d.consistent_views),
            consistency_tolerance: consistency_tolerance.unwrap_or(d.consistency_tolerance),
            consistency_window: consistency_window.unwrap_or(d.consistency_window),
            free_space_views: free_space_views.unwrap_or(d.free_space_views),
            fallback: fallback.unwrap_or(d.fallback),
        };
        Ok(Map { inner: on_device(py, || mvrefine::Map::new(&engine.inner, options))? })
    }

    /// Reads a map ``save`` wrote; its blocks start on the host.
    #[staticmethod]
    fn load(py: Python<'_>, engine: &Engine, path: PathBuf) -> PyResult<Map> {
        Ok(Map { inner: on_device(py, || mvrefine::Map::load(&engine.inner, &path))? })
    }

    /// Writes the map to ``path`` (a temporary renamed over it: a process killed
    /// meanwhile leaves the previous file).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        on_device(py, || self.inner.save(&path))
    }

    /// The options the map fuses with, by name (as ``Map()`` takes them).
    #[getter]
    fn options<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let o = self.inner.options();
        fields!(py, o; voxel, truncation, max_depth, consistent_views, consistency_tolerance, consistency_window, free_space_views, fallback)
    }

    /// Adds one location: its views' ``cameras`` (a list, one size H×W), their inverse
    /// depth ``idepth`` (float32 (V, H, W), m⁻¹, finite, ≥ 0, 0: no surface) and, where
    /// the views were rendered, their ``features`` (float32 (V, 8, H, W), as
    /// ``Views.features``: the colour is fused, d_lq is the fallback).
    #[pyo3(signature = (cameras, idepth, features = None))]
    fn add(&self, py: Python<'_>, cameras: Vec<PyRef<'_, Camera>>, idepth: &Bound<'_, PyAny>, features: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let cameras: Vec<mvrefine::Camera> = cameras.iter().map(|c| c.inner).collect();
        let Some(first) = cameras.first() else {
            // No size to check the arrays against: the engine's error says what is missing.
            return on_device(py, || self.inner.add(&[], &[], None));
        };
        let (v, h, w) = (Axis::Len(cameras.len()), Axis::Len(first.intrinsics.height as usize), Axis::Len(first.intrinsics.width as usize));
        let idepth = borrow::<f32>("Map.add()", "idepth", idepth, &[v, h, w])?;
        let features = features.map(|f| borrow::<f32>("Map.add()", "features", f, &[v, Axis::Len(FEATURE_CHANNELS), h, w])).transpose()?;
        let (idepth, features) = (idepth.as_slice()?, features.as_ref().map(|f| f.as_slice()).transpose()?);
        on_device(py, || self.inner.add(&cameras, idepth, features))
    }

    /// ``add`` of rendered ``views`` and their ``corrected`` inverse depth (float32
    /// (V, H, W), as ``Refiner.correct`` gives it: with ``set_fill_holes(False)`` to fuse
    /// as ``mvrefine refine`` does).
    fn add_corrected(&self, py: Python<'_>, views: &Views, corrected: &Bound<'_, PyAny>) -> PyResult<()> {
        let (features, _) = views.borrow(py, "Map.add_corrected()")?;
        let (h, w) = views.size();
        let corrected = borrow::<f32>("Map.add_corrected()", "corrected", corrected, &[Axis::Len(views.cameras.len()), Axis::Len(h), Axis::Len(w)])?;
        let (features, corrected) = (features.as_slice()?, corrected.as_slice()?);
        on_device(py, || self.inner.add(&views.cameras, corrected, Some(features)))
    }

    /// Fuses the locations still waiting for later neighbours (as ``refine`` does at a
    /// trajectory's end); locations added after are checked against these too.
    fn finish(&self, py: Python<'_>) -> PyResult<()> {
        on_device(py, || self.inner.finish())
    }

    /// The surface of every block fused so far, with vertex colours (a ``Mesh``: its
    /// ``vertices``, ``colors``, ``triangles`` and ``write_ply``); empty where none yet.
    fn mesh(&self, py: Python<'_>) -> PyResult<Mesh> {
        Ok(Mesh::of(on_device(py, || self.inner.mesh())?))
    }

    /// The surface of the blocks whose centres lie within ``radius`` metres of the
    /// camera centre of ``world_from_camera`` (4×4, rigid).
    fn mesh_near(&self, py: Python<'_>, world_from_camera: &Bound<'_, PyAny>, radius: f64) -> PyResult<Mesh> {
        let pose = matrix4("Map.mesh_near()", "world_from_camera", world_from_camera)?;
        Ok(Mesh::of(on_device(py, || self.inner.mesh_near(&pose, radius))?))
    }

    /// What the map holds, by name: ``locations`` added and of those ``fused``,
    /// ``device_blocks`` and ``host_blocks`` (8×8×8 voxels each), ``device_bytes`` and
    /// ``host_bytes``, ``surface_pixels`` the checks saw and ``kept_pixels`` fused.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        fields!(py, s; locations, fused, device_blocks, host_blocks, device_bytes, host_bytes, surface_pixels, kept_pixels)
    }

    fn __repr__(&self) -> String {
        let s = self.inner.stats();
        format!("Map({} locations, {} fused, voxel {} m)", s.locations, s.fused, self.inner.options().voxel)
    }
}
