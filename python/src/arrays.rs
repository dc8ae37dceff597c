//! numpy arguments and results. An argument is checked before anything else happens
//! (dtype, number of axes, each axis' length, C-contiguity), and a mismatch is a
//! `ShapeError` that names the call, the argument, what was expected and what was
//! given. A checked argument is borrowed, not copied; a result takes over the Rust
//! vector it was computed in, also without a copy.

use crate::errors::ShapeError;
use numpy::ndarray::{Array, IxDyn};
use numpy::{Element, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// One axis of an expected shape: a length it must have, or any length (named, for
/// the message: `N` vertices, `V` views).
#[derive(Clone, Copy)]
pub enum Axis {
    Len(usize),
    Any(&'static str),
}

fn shape_text(axes: &[Axis]) -> String {
    let parts: Vec<String> = axes.iter().map(|a| match a {
        Axis::Len(n) => n.to_string(),
        Axis::Any(name) => (*name).to_string(),
    }).collect();
    format!("({})", parts.join(", "))
}

fn given_shape(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(usize::to_string).collect();
    format!("({}{})", parts.join(", "), if shape.len() == 1 { "," } else { "" })
}

/// `array` as a numpy array of `T` in `axes`' shape, C-contiguous, borrowed read-only;
/// `call` and `name` say where it was given (`Views(): features`).
pub fn borrow<'py, T: Element>(call: &str, name: &str, array: &Bound<'py, PyAny>, axes: &[Axis]) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let py = array.py();
    let expected = || format!("expected a C-contiguous {} array of shape {}", numpy::dtype::<T>(py), shape_text(axes));
    let Ok(untyped) = array.cast::<PyUntypedArray>() else {
        let type_name = array.get_type().name().map(|n| n.to_string()).unwrap_or_default();
        return Err(ShapeError::new_err(format!("{call}: `{name}`: {}, got a {type_name}", expected())));
    };
    let dtype = untyped.dtype();
    let shape = untyped.shape();
    let fits = shape.len() == axes.len() && shape.iter().zip(axes).all(|(&n, a)| matches!(a, Axis::Any(_)) || matches!(a, Axis::Len(m) if *m == n));
    if !dtype.is_equiv_to(&numpy::dtype::<T>(py)) || !fits {
        return Err(ShapeError::new_err(format!("{call}: `{name}`: {}, got a {dtype} array of shape {}", expected(), given_shape(shape))));
    }
    if !untyped.is_c_contiguous() {
        return Err(ShapeError::new_err(format!("{call}: `{name}`: {}, got a strided one (make it with numpy.ascontiguousarray)", expected())));
    }
    let typed = array.cast::<PyArrayDyn<T>>()?;
    typed.try_readonly().map_err(|e| ShapeError::new_err(format!("{call}: `{name}`: {e}")))
}

/// The shape of a checked array.
pub fn shape_of(array: &Bound<'_, PyAny>) -> PyResult<Vec<usize>> {
    Ok(array.cast::<PyUntypedArray>()?.shape().to_vec())
}

/// A numpy array of `shape` that takes over `data` (no copy).
pub fn from_vec<'py, T: Element>(py: Python<'py>, shape: &[usize], data: Vec<T>) -> Bound<'py, PyArrayDyn<T>> {
    let array = Array::from_shape_vec(IxDyn(shape), data).expect("the data holds the shape's elements");
    PyArrayDyn::from_owned_array(py, array)
}

/// A 4×4 matrix argument (a pose): anything numpy reads as 4×4 numbers, as f64.
pub fn matrix4(call: &str, name: &str, value: &Bound<'_, PyAny>) -> PyResult<[f64; 16]> {
    let py = value.py();
    let as_f64 = py.import("numpy")?.call_method1("ascontiguousarray", (value, "float64")).map_err(|e| ShapeError::new_err(format!("{call}: `{name}`: expected a 4×4 matrix of numbers: {e}")))?;
    let array = borrow::<f64>(call, name, &as_f64, &[Axis::Len(4), Axis::Len(4)])?;
    Ok(array.as_slice().expect("contiguous, checked").try_into().expect("16 elements, checked"))
}
