//! `mvrefine.Refiner`: a checkpoint's network on the device.

use crate::arrays::from_vec;
use crate::engine::Engine;
use crate::errors::on_device;
use crate::render::Views;
use pyo3::prelude::*;
use std::path::PathBuf;

/// The network of a checkpoint (``mvrefine train``'s or ``export``'s safetensors) on an
/// engine's device: corrects one location's views in one forward.
/// ``Refiner.initialised(engine, preset, seed)`` makes freshly initialised weights
/// instead (for timing, not correcting).
#[pyclass(module = "mvrefine", frozen)]
pub struct Refiner {
    inner: mvrefine::Refiner,
    /// The refiner's engine (see `Renderer::engine`).
    engine: mvrefine::Engine,
}

#[pymethods]
impl Refiner {
    #[new]
    fn new(py: Python<'_>, engine: &Engine, checkpoint: PathBuf) -> PyResult<Refiner> {
        Ok(Refiner { inner: on_device(py, || mvrefine::Refiner::load(&engine.inner, &checkpoint))?, engine: engine.inner.clone() })
    }

    /// Fresh weights of a preset (``paper``, ``small``, ``tiny``) with attention and the
    /// fused transform, seeded as ``mvrefine init``.
    #[staticmethod]
    #[pyo3(signature = (engine, preset, seed = 0))]
    fn initialised(py: Python<'_>, engine: &Engine, preset: String, seed: u64) -> PyResult<Refiner> {
        Ok(Refiner { inner: on_device(py, || mvrefine::Refiner::initialised(&engine.inner, &preset, seed))?, engine: engine.inner.clone() })
    }

    /// The engine the refiner is on.
    #[getter]
    fn engine(&self) -> Engine {
        Engine { inner: self.engine.clone() }
    }

    /// (H, W) of the views the network takes (48×144 for ``tiny`` and ``small``).
    #[getter]
    fn image_size(&self) -> (usize, usize) {
        self.inner.image_size()
    }

    /// Preset, aggregation, transform.
    fn describe(&self) -> String {
        self.inner.describe()
    }

    /// Where the mesh has no surface (d_lq = 0): True (the default) keeps the network's
    /// d* there, as ``mvrefine forward`` and ``eval`` do; False keeps 0, as ``mvrefine
    /// refine`` does before fusing.
    fn set_fill_holes(&self, fill: bool) {
        self.inner.set_fill_holes(fill);
    }

    /// Corrects one location's ``views`` (of the network's size) in one forward, the
    /// GIL released meanwhile: each view's inverse depth d* = max(d_lq + Δ*, 0), float32
    /// (V, H, W). The views' arrays are read in place.
    fn correct<'py>(&self, py: Python<'py>, views: &Views) -> PyResult<Bound<'py, PyAny>> {
        let (features, ids) = views.borrow(py, "Refiner.correct()")?;
        let (features, ids) = (features.as_slice()?, ids.as_slice()?);
        let corrected = on_device(py, || self.inner.correct_parts(&views.cameras, features, ids))?;
        let (h, w) = views.size();
        // One array of the views: the API gives an image each, so this is the one copy.
        let data: Vec<f32> = corrected.iter().flat_map(|image| image.data.iter().copied()).collect();
        Ok(from_vec(py, &[corrected.len(), h, w], data).into_any())
    }

    fn __repr__(&self) -> String {
        format!("Refiner({})", self.inner.describe())
    }
}
