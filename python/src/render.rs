//! `mvrefine.Views` (one location's rendered views: cameras, features, ids) and
//! `mvrefine.Renderer` (a mesh on the device).

use crate::arrays::{borrow, from_vec, Axis};
use crate::camera::Camera;
use crate::engine::Engine;
use crate::errors::{on_device, InvalidArgumentError};
use crate::mesh::Mesh;
use mvrefine::api::{DEFAULT_FAR, DEFAULT_NEAR, FEATURE_CHANNELS};
use numpy::PyReadonlyArrayDyn;
use pyo3::prelude::*;
use std::sync::Mutex;

/// One location's views, of one size: per view its camera, the 8 feature channels
/// ``[d_lq, r, g, b, nx, ny, nz, area]`` (``features``, float32 (V, 8, H, W)) and the
/// triangle ids (``ids``, uint32 (V, H, W), 0: background).
///
/// ``Renderer.render`` makes them; ``Views(cameras, features, ids)`` wraps arrays of
/// your own (checked: dtype, shape, C-contiguous). Either way the arrays are not
/// copied: ``Refiner.correct`` reads them in place, so do not write into them while a
/// call that uses them runs in another thread.
#[pyclass(module = "mvrefine", frozen)]
pub struct Views {
    pub cameras: Vec<mvrefine::Camera>,
    features: Py<PyAny>,
    ids: Py<PyAny>,
}

impl Views {
    /// The shapes `cameras`' views have: features (V, 8, H, W), ids (V, H, W).
    fn axes(cameras: &[mvrefine::Camera]) -> PyResult<([Axis; 4], [Axis; 3])> {
        let first = cameras.first().ok_or_else(|| InvalidArgumentError::new_err("Views(): `cameras`: none given: expected at least one camera"))?;
        let (v, h, w) = (cameras.len(), first.intrinsics.height as usize, first.intrinsics.width as usize);
        Ok(([Axis::Len(v), Axis::Len(FEATURE_CHANNELS), Axis::Len(h), Axis::Len(w)], [Axis::Len(v), Axis::Len(h), Axis::Len(w)]))
    }

    /// The arrays borrowed for a call, checked again (numpy lets an array be reshaped
    /// in place after it was wrapped).
    pub fn borrow<'py>(&self, py: Python<'py>, call: &str) -> PyResult<(PyReadonlyArrayDyn<'py, f32>, PyReadonlyArrayDyn<'py, u32>)> {
        let (features, ids) = Views::axes(&self.cameras)?;
        Ok((borrow::<f32>(call, "views.features", self.features.bind(py), &features)?, borrow::<u32>(call, "views.ids", self.ids.bind(py), &ids)?))
    }

    pub fn size(&self) -> (usize, usize) {
        self.cameras.first().map_or((0, 0), |c| (c.intrinsics.height as usize, c.intrinsics.width as usize))
    }
}

#[pymethods]
impl Views {
    #[new]
    fn new(cameras: Vec<PyRef<'_, Camera>>, features: Bound<'_, PyAny>, ids: Bound<'_, PyAny>) -> PyResult<Views> {
        let cameras: Vec<mvrefine::Camera> = cameras.iter().map(|c| c.inner).collect();
        let (feature_axes, id_axes) = Views::axes(&cameras)?;
        borrow::<f32>("Views()", "features", &features, &feature_axes)?;
        borrow::<u32>("Views()", "ids", &ids, &id_axes)?;
        Ok(Views { cameras, features: features.unbind(), ids: ids.unbind() })
    }

    #[getter]
    fn cameras(&self) -> Vec<Camera> {
        self.cameras.iter().map(|&inner| Camera { inner }).collect()
    }

    /// float32 (V, 8, H, W): ``[d_lq, r, g, b, nx, ny, nz, area]`` per view.
    #[getter]
    fn features(&self, py: Python<'_>) -> Py<PyAny> {
        self.features.clone_ref(py)
    }

    /// uint32 (V, H, W): triangle ids, 0 where there is no surface.
    #[getter]
    fn ids(&self, py: Python<'_>) -> Py<PyAny> {
        self.ids.clone_ref(py)
    }

    /// float32 (V, H, W): the low-quality inverse depth d_lq (m⁻¹, 0: no surface), a
    /// view of ``features[:, 0]`` (not a copy, so not C-contiguous).
    #[getter]
    fn idepth<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let all = pyo3::types::PySlice::full(py);
        self.features.bind(py).get_item((all, 0))
    }

    /// (H, W) of every view.
    #[getter]
    #[pyo3(name = "size")]
    fn size_py(&self) -> (usize, usize) {
        self.size()
    }

    fn __len__(&self) -> usize {
        self.cameras.len()
    }

    fn __repr__(&self) -> String {
        let (h, w) = self.size();
        format!("Views({} of {w}x{h})", self.cameras.len())
    }
}

/// A mesh on an engine's device, ready to render from any cameras: ``Renderer(engine,
/// mesh, near=0.1, far=1000.0)`` (clip distances in metres: surfaces outside them are
/// not drawn). The mesh may be dropped once the renderer is made.
#[pyclass(module = "mvrefine", frozen)]
pub struct Renderer {
    inner: Mutex<mvrefine::Renderer>,
    /// The renderer's engine (it keeps the device alive, whatever became of the
    /// `Engine` object it was made with).
    engine: mvrefine::Engine,
}

impl Renderer {
    fn inner(&self) -> std::sync::MutexGuard<'_, mvrefine::Renderer> {
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[pymethods]
impl Renderer {
    #[new]
    #[pyo3(signature = (engine, mesh, near = DEFAULT_NEAR, far = DEFAULT_FAR))]
    fn new(py: Python<'_>, engine: &Engine, mesh: &Mesh, near: f64, far: f64) -> PyResult<Renderer> {
        let renderer = on_device(py, || {
            let mut r = mvrefine::Renderer::new(&engine.inner, &mesh.inner)?;
            r.set_clip(near, far)?;
            Ok(r)
        })?;
        Ok(Renderer { inner: Mutex::new(renderer), engine: engine.inner.clone() })
    }

    /// The engine the renderer is on.
    #[getter]
    fn engine(&self) -> Engine {
        Engine { inner: self.engine.clone() }
    }

    /// Sets the clip distances (metres, 0 < near < far, finite).
    fn set_clip(&self, near: f64, far: f64) -> PyResult<()> {
        self.inner().set_clip(near, far).map_err(crate::errors::to_py)
    }

    /// Renders the views of ``cameras`` (a list, one size) in one submission, the GIL
    /// released meanwhile.
    fn render(&self, py: Python<'_>, cameras: Vec<PyRef<'_, Camera>>) -> PyResult<Views> {
        let cameras: Vec<mvrefine::Camera> = cameras.iter().map(|c| c.inner).collect();
        let views = on_device(py, || self.inner().render(&cameras))?;
        let (h, w) = views.size();
        let n = views.len();
        let features = from_vec(py, &[n, FEATURE_CHANNELS, h, w], views.features).into_any().unbind();
        let ids = from_vec(py, &[n, h, w], views.ids).into_any().unbind();
        Ok(Views { cameras: views.cameras, features, ids })
    }
}
