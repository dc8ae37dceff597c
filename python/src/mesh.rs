//! `mvrefine.Mesh`: from a file, or from numpy vertex and triangle arrays (an Open3D
//! `TriangleMesh`'s included: float64 vertices and colours are rounded to float32, and
//! int32 or int64 triangles taken as indices when none is negative).

use crate::arrays::{borrow, from_vec, shape_of, Axis};
use crate::errors::{on_device, InvalidArgumentError};
use numpy::{PyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;

/// A triangle mesh: vertex positions (metres), per-vertex colours in [0, 1] and
/// triangles as vertex indices.
///
/// ``Mesh.load(path)`` reads an OBJ or PLY file (``warnings`` says what was skipped:
/// faces of fewer than 3 vertices, zero-area faces, ...). ``Mesh(vertices, triangles,
/// colors=None)`` takes arrays: ``vertices`` float32 (N, 3), ``triangles`` uint32
/// (M, 3), ``colors`` float32 (N, 3) or None (grey). So that an Open3D mesh's
/// ``np.asarray(m.vertices)``, ``np.asarray(m.triangles)`` and
/// ``np.asarray(m.vertex_colors)`` go in as they are, float64 vertices and colours are
/// rounded to the nearest float32 (a copy: the engine renders float32), and int32 or
/// int64 triangles are taken as indices if none is negative. The mesh is checked as a
/// file is: indices in range, coordinates finite.
#[pyclass(module = "mvrefine", frozen)]
pub struct Mesh {
    pub inner: Arc<mvrefine::Mesh>,
    warnings: Vec<String>,
}

/// `array` as float32 (N, 3): borrowed if float32, rounded from float64.
fn floats(name: &str, array: &Bound<'_, PyAny>, rows: Option<usize>) -> PyResult<Vec<f32>> {
    let axes = [rows.map_or(Axis::Any("N"), Axis::Len), Axis::Len(3)];
    if is_dtype(array, "float64") {
        let a = borrow::<f64>("Mesh()", name, array, &axes)?;
        return Ok(a.as_slice().expect("contiguous, checked").iter().map(|&x| x as f32).collect());
    }
    Ok(borrow::<f32>("Mesh()", name, array, &axes)?.as_slice().expect("contiguous, checked").to_vec())
}

fn is_dtype(array: &Bound<'_, PyAny>, name: &str) -> bool {
    array.cast::<PyUntypedArray>().is_ok_and(|a| a.dtype().to_string() == name)
}

/// `array` as uint32 (M, 3) indices, from uint32, int32 or int64.
fn indices(array: &Bound<'_, PyAny>) -> PyResult<Vec<u32>> {
    let axes = [Axis::Any("M"), Axis::Len(3)];
    let convert = |values: &mut dyn Iterator<Item = i64>| -> PyResult<Vec<u32>> {
        values.map(|v| u32::try_from(v).map_err(|_| InvalidArgumentError::new_err(format!("Mesh(): `triangles`: index {v}: expected 0 to {}", u32::MAX)))).collect()
    };
    if is_dtype(array, "int32") {
        let a = borrow::<i32>("Mesh()", "triangles", array, &axes)?;
        return convert(&mut a.as_slice().expect("contiguous, checked").iter().map(|&v| i64::from(v)));
    }
    if is_dtype(array, "int64") {
        let a = borrow::<i64>("Mesh()", "triangles", array, &axes)?;
        return convert(&mut a.as_slice().expect("contiguous, checked").iter().copied());
    }
    Ok(borrow::<u32>("Mesh()", "triangles", array, &axes)?.as_slice().expect("contiguous, checked").to_vec())
}

impl Mesh {
    /// A mesh the engine made (a map's surface).
    pub fn of(mesh: mvrefine::Mesh) -> Mesh {
        Mesh { inner: Arc::new(mesh), warnings: Vec::new() }
    }
}

#[pymethods]
impl Mesh {
    #[new]
    #[pyo3(signature = (vertices, triangles, colors = None))]
    fn new(vertices: &Bound<'_, PyAny>, triangles: &Bound<'_, PyAny>, colors: Option<&Bound<'_, PyAny>>) -> PyResult<Mesh> {
        let positions = floats("vertices", vertices, None)?;
        let n = shape_of(vertices)?[0];
        let colors = colors.map(|c| floats("colors", c, Some(n))).transpose()?;
        let triangles = indices(triangles)?;
        let mesh = mvrefine::Mesh::from_slices(&positions, colors.as_deref(), &triangles).map_err(crate::errors::to_py)?;
        Ok(Mesh::of(mesh))
    }

    /// Reads an OBJ or PLY file (by its extension).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Mesh> {
        let (mesh, warnings) = on_device(py, || mvrefine::Mesh::load_with_warnings(&path))?;
        Ok(Mesh { inner: Arc::new(mesh), warnings })
    }

    /// What loading the file skipped, one line a kind (empty for arrays).
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    #[getter]
    fn vertex_count(&self) -> usize {
        self.inner.positions.len()
    }

    #[getter]
    fn triangle_count(&self) -> usize {
        self.inner.triangles.len()
    }

    /// The vertex positions, float32 (N, 3) (a copy).
    #[getter]
    fn vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        from_vec(py, &[self.inner.positions.len(), 3], self.inner.positions.as_flattened().to_vec())
    }

    /// The vertex colours in [0, 1], float32 (N, 3) (a copy).
    #[getter]
    fn colors<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        from_vec(py, &[self.inner.colors.len(), 3], self.inner.colors.as_flattened().to_vec())
    }

    /// The triangles' vertex indices, uint32 (M, 3) (a copy).
    #[getter]
    fn triangles<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<u32>> {
        from_vec(py, &[self.inner.triangles.len(), 3], self.inner.triangles.as_flattened().to_vec())
    }

    /// Writes the mesh as a binary PLY file with vertex colours (a temporary renamed
    /// over ``path``: a process killed meanwhile leaves the previous file), the GIL
    /// released meanwhile. Open3D's ``read_triangle_mesh`` reads it.
    fn write_ply(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        on_device(py, || self.inner.write_ply(&path))
    }

    fn __repr__(&self) -> String {
        format!("Mesh({} vertices, {} triangles)", self.inner.positions.len(), self.inner.triangles.len())
    }
}
