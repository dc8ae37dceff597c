//! Functions on files: a trajectory's poses, and a synthetic street to try things on.

use crate::arrays::from_vec;
use crate::errors::on_device;
use mvrefine::data::synth::{write as write_street, SynthConfig};
use mvrefine::geometry::camera::mat4_to_rows;
use mvrefine::geometry::trajectory::Trajectory;
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// The poses of a trajectory file (KITTI: 12 numbers a line; TUM: ``t x y z qx qy qz
/// qw``), float64 (N, 4, 4) world_from_pose. With ``spacing`` (metres), the poses every
/// ``spacing`` metres of travelled distance instead, as ``mvrefine render`` and
/// ``refine`` sample their locations (their ``--spacing``, 0.65 by default).
#[pyfunction]
#[pyo3(signature = (path, spacing = None))]
pub fn load_trajectory<'py>(py: Python<'py>, path: PathBuf, spacing: Option<f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let poses = on_device(py, || {
        let trajectory = Trajectory::load(&path, None)?;
        match spacing {
            Some(s) => trajectory.resample(s),
            None => Ok(trajectory.poses),
        }
    })?;
    let rows: Vec<f64> = poses.iter().flat_map(mat4_to_rows).collect();
    Ok(from_vec(py, &[poses.len(), 4, 4], rows))
}

/// Writes a synthetic street into the folder ``out`` as ``mvrefine synth`` does
/// (``hq.obj``, ``lq.obj``, ``trajectory.kitti.txt``, ``synth.json``; deterministic for
/// a seed) and returns those paths by name: ``hq``, ``lq``, ``trajectory``.
#[pyfunction]
#[pyo3(signature = (out, seed = 1, length = 30.0))]
pub fn synth<'py>(py: Python<'py>, out: PathBuf, seed: u64, length: f64) -> PyResult<Bound<'py, PyDict>> {
    let written = on_device(py, || write_street(&SynthConfig { seed, length, ..SynthConfig::default() }, &out))?;
    let paths = PyDict::new(py);
    paths.set_item("hq", written.hq)?;
    paths.set_item("lq", written.lq)?;
    paths.set_item("trajectory", written.trajectory)?;
    Ok(paths)
}
