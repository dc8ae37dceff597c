//! `mvrefine.PointCloud`: corrected views back to world points, voxel-downsampled,
//! written as PLY (`mvrefine refine`'s `points.ply`: the crate's own cloud and writer).

use crate::arrays::{borrow, from_vec, Axis};
use crate::errors::on_device;
use crate::render::Views;
use mvrefine::refine::job::feature_triples;
use mvrefine::refine::points::PointCloud as Cloud;
use mvrefine::refine::tsdf::DepthView;
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Mutex;

/// A float32 (N, 3) array: one point's position, colour or normal a row.
type Rows<'py> = Bound<'py, PyArrayDyn<f32>>;

/// A voxel-downsampled point cloud with colours and normals: ``PointCloud(voxel=0.02)``
/// (metres). ``add(views, idepth)`` back-projects every pixel with a surface (d > 0,
/// within ``max_depth`` metres) to the world, with the view's colour and normal; each
/// occupied voxel keeps the mean of its points. ``write_ply(path)`` writes a binary
/// PLY (x, y, z, normals, colours), as ``mvrefine refine``'s ``points.ply``; Open3D
/// reads it with ``o3d.io.read_point_cloud``.
#[pyclass(module = "mvrefine", frozen)]
pub struct PointCloud {
    inner: Mutex<Cloud>,
}

impl PointCloud {
    fn inner(&self) -> std::sync::MutexGuard<'_, Cloud> {
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[pymethods]
impl PointCloud {
    #[new]
    #[pyo3(signature = (voxel = 0.02))]
    fn new(voxel: f64) -> PyResult<PointCloud> {
        Ok(PointCloud { inner: Mutex::new(Cloud::new(voxel).map_err(crate::errors::to_py)?) })
    }

    /// Adds ``views``' surface points at the inverse depth ``idepth`` (float32 (V, H, W):
    /// ``Refiner.correct``'s, or ``views.idepth`` for the uncorrected ones, copied
    /// contiguous), pixels further than ``max_depth`` metres left out.
    #[pyo3(signature = (views, idepth, max_depth = 6.0))]
    fn add(&self, py: Python<'_>, views: &Views, idepth: &Bound<'_, PyAny>, max_depth: Option<f64>) -> PyResult<()> {
        let (h, w) = views.size();
        let axes = [Axis::Len(views.cameras.len()), Axis::Len(h), Axis::Len(w)];
        let idepth = borrow::<f32>("PointCloud.add()", "idepth", idepth, &axes)?;
        let idepth = idepth.as_slice()?;
        let (features, _) = views.borrow(py, "PointCloud.add()")?;
        let features = features.as_slice()?;
        on_device(py, || {
            let mut cloud = self.inner();
            for (v, camera) in views.cameras.iter().enumerate() {
                let k = camera.intrinsics;
                let p = &camera.world_from_camera;
                let world_from_camera = std::array::from_fn(|r| std::array::from_fn(|c| p[4 * r + c]));
                let color = feature_triples(features, h * w, v, 1);
                let view = DepthView { width: w, height: h, idepth: &idepth[v * h * w..(v + 1) * h * w], color: Some(&color), fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy, world_from_camera, max_depth };
                cloud.add_view(&view, Some(&feature_triples(features, h * w, v, 4)))?;
            }
            Ok(())
        })
    }

    /// Occupied voxels so far.
    fn __len__(&self) -> usize {
        self.inner().len()
    }

    /// The points, sorted by voxel: positions, colours and normals, each float32 (N, 3).
    fn points<'py>(&self, py: Python<'py>) -> (Rows<'py>, Rows<'py>, Rows<'py>) {
        let p = self.inner().points();
        let n = p.positions.len();
        let array = |v: Vec<[f32; 3]>| from_vec(py, &[n, 3], v.into_flattened());
        (array(p.positions), array(p.colors), array(p.normals))
    }

    /// Writes the points as a binary PLY (to a temporary, then renamed).
    fn write_ply(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        on_device(py, || self.inner().write_ply(&path))
    }
}
