//! The `mvrefine` Python module: the embedding API of `src/api/` (Engine, Mesh, Rig,
//! Renderer, Refiner, Map) with numpy arrays in and out, built by maturin as
//! `mvrefine._mvrefine` and re-exported by `python/mvrefine/__init__.py`.
//!
//! One file a class (or two close ones): a new class is one more file and one more `add_class` line below. The helpers every class shares:
//! [`errors`] (the exception classes, and [`errors::on_device`], which releases the
//! GIL around device work) and [`arrays`] (numpy arguments checked: dtype, shape,
//! C-contiguity, with the argument's name in the message).

mod arrays;
mod camera;
mod data;
mod engine;
mod errors;
mod map;
mod mesh;
mod points;
mod refine;
mod render;

use pyo3::prelude::*;

#[pymodule]
fn _mvrefine(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("FEATURE_CHANNELS", mvrefine::api::FEATURE_CHANNELS)?;
    m.add("DEFAULT_NEAR", mvrefine::api::DEFAULT_NEAR)?;
    m.add("DEFAULT_FAR", mvrefine::api::DEFAULT_FAR)?;
    errors::register(m)?;
    m.add_class::<engine::Engine>()?;
    m.add_class::<mesh::Mesh>()?;
    m.add_class::<camera::Camera>()?;
    m.add_class::<camera::Rig>()?;
    m.add_class::<render::Views>()?;
    m.add_class::<render::Renderer>()?;
    m.add_class::<refine::Refiner>()?;
    m.add_class::<points::PointCloud>()?;
    m.add_class::<map::Map>()?;
    m.add_function(wrap_pyfunction!(data::load_trajectory, m)?)?;
    m.add_function(wrap_pyfunction!(data::synth, m)?)?;
    Ok(())
}
