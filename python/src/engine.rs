//! `mvrefine.Engine`: one Vulkan device.

use crate::errors::on_device;
use pyo3::prelude::*;

/// One Vulkan device and the engine's state on it.
///
/// ``Engine()`` chooses the device as the ``mvrefine`` command line does
/// (``MVREFINE_DEVICE`` if set, else a discrete GPU over an integrated one, over a
/// virtual one, over a CPU device); ``Engine("llvmpipe")`` or ``Engine("1")`` names
/// one by a name substring or an index of ``mvrefine info``. The other ``MVREFINE_*``
/// variables (validation, cache folder) apply. Everything made from one engine takes
/// turns on its device; threads that should run at once need an engine each.
#[pyclass(module = "mvrefine", frozen)]
pub struct Engine {
    pub inner: mvrefine::Engine,
}

#[pymethods]
impl Engine {
    #[new]
    #[pyo3(signature = (device = None))]
    fn new(py: Python<'_>, device: Option<String>) -> PyResult<Engine> {
        let inner = on_device(py, || match device {
            Some(d) => mvrefine::Engine::with_device(&d),
            None => mvrefine::Engine::new(),
        })?;
        Ok(Engine { inner })
    }

    /// The device's name, as ``mvrefine info`` prints it.
    #[getter]
    fn device_name(&self) -> String {
        self.inner.device_name()
    }

    /// The device's driver and its version (``llvmpipe Mesa 25.0.7 (LLVM 15.0.6)``).
    #[getter]
    fn driver(&self) -> String {
        self.inner.driver()
    }

    /// The validation layer's messages (warnings and errors) since the last call, where
    /// ``MVREFINE_VALIDATE=1`` enabled the layer.
    fn take_validation_messages(&self) -> Vec<String> {
        self.inner.take_validation_messages()
    }

    fn __repr__(&self) -> String {
        format!("Engine({:?})", self.inner.device_name())
    }
}
