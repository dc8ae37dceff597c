//! `mvrefine.Camera` (a pinhole camera and its pose) and `mvrefine.Rig` (a rig file's
//! cameras at a trajectory pose).

use crate::arrays::{from_vec, matrix4};
use crate::errors::on_device;
use mvrefine::Intrinsics;
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;

const IDENTITY: [f64; 16] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

/// A pinhole camera: intrinsics in pixels (a ROS ``camera_info``'s K), the image size,
/// and its pose ``world_from_camera`` (4×4, metres, OpenCV axes: x right, y down, z
/// forward; the identity when not given). Checked when rendered: a positive size and
/// focal lengths, a rigid pose.
#[pyclass(module = "mvrefine", frozen)]
#[derive(Clone)]
pub struct Camera {
    pub inner: mvrefine::Camera,
}

#[pymethods]
impl Camera {
    #[new]
    #[pyo3(signature = (fx, fy, cx, cy, width, height, world_from_camera = None))]
    fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32, world_from_camera: Option<&Bound<'_, PyAny>>) -> PyResult<Camera> {
        let pose = world_from_camera.map(|p| matrix4("Camera()", "world_from_camera", p)).transpose()?.unwrap_or(IDENTITY);
        Ok(Camera { inner: mvrefine::Camera::new(Intrinsics { fx, fy, cx, cy, width, height }, pose) })
    }

    #[getter]
    fn fx(&self) -> f64 {
        self.inner.intrinsics.fx
    }
    #[getter]
    fn fy(&self) -> f64 {
        self.inner.intrinsics.fy
    }
    #[getter]
    fn cx(&self) -> f64 {
        self.inner.intrinsics.cx
    }
    #[getter]
    fn cy(&self) -> f64 {
        self.inner.intrinsics.cy
    }
    #[getter]
    fn width(&self) -> u32 {
        self.inner.intrinsics.width
    }
    #[getter]
    fn height(&self) -> u32 {
        self.inner.intrinsics.height
    }

    /// The pose, float64 (4, 4) (a copy).
    #[getter]
    fn world_from_camera<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f64>> {
        from_vec(py, &[4, 4], self.inner.world_from_camera.to_vec())
    }

    fn __repr__(&self) -> String {
        let k = &self.inner.intrinsics;
        let p = &self.inner.world_from_camera;
        format!("Camera({}x{}, fx={}, fy={}, cx={}, cy={}, at ({}, {}, {}))", k.width, k.height, k.fx, k.fy, k.cx, k.cy, p[3], p[7], p[11])
    }
}

/// A rig (docs/rig.md): named cameras fixed to a vehicle. ``rig.cameras(pose)`` gives
/// its cameras at one trajectory pose (4×4 world_from_pose in the rig's pose frame, as
/// a KITTI or TUM line or ``load_trajectory`` gives it): what ``mvrefine render`` and
/// ``refine`` render at a location.
#[pyclass(module = "mvrefine", frozen)]
pub struct Rig {
    inner: Arc<mvrefine::Rig>,
}

#[pymethods]
impl Rig {
    /// Reads a rig file (TOML).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Rig> {
        Ok(Rig { inner: Arc::new(on_device(py, || mvrefine::Rig::load(&path))?) })
    }

    /// The views' names, in the rig's order.
    #[getter]
    fn view_names(&self) -> Vec<String> {
        self.inner.views.iter().map(|v| v.name.clone()).collect()
    }

    fn __len__(&self) -> usize {
        self.inner.views.len()
    }

    /// The rig's cameras at ``world_from_pose`` (4×4).
    fn cameras(&self, world_from_pose: &Bound<'_, PyAny>) -> PyResult<Vec<Camera>> {
        let pose = matrix4("Rig.cameras()", "world_from_pose", world_from_pose)?;
        Ok(self.inner.cameras(&pose).into_iter().map(|inner| Camera { inner }).collect())
    }

    fn __repr__(&self) -> String {
        format!("Rig({:?})", self.view_names())
    }
}
