//! The exception classes: `mvrefine.Error` and one subclass per kind of failure, the
//! engine's [`ErrorKind`]s and the C ABI's other statuses (`mvr_status`), each with
//! its kind's name as the class attribute `kind`.

use mvrefine::error::ErrorKind;
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

create_exception!(mvrefine, Error, PyException, "Every failure of mvrefine: the message says what was expected; `kind` names the failure (a subclass each).");
create_exception!(mvrefine, DeviceError, Error, "No Vulkan loader, driver or matching device, or a device that cannot be created (MVR_ERROR_DEVICE).");
create_exception!(mvrefine, MismatchError, Error, "Inputs that do not fit each other, e.g. views of another size than the checkpoint's (MVR_ERROR_MISMATCH).");
create_exception!(mvrefine, OutOfMemoryError, Error, "What the call needs does not fit the device's memory, or MVREFINE_DEVICE_MEMORY's cap (MVR_ERROR_OUT_OF_MEMORY).");
create_exception!(mvrefine, FileError, Error, "A file that cannot be read or is not what was expected; the message names it (MVR_ERROR_FILE).");
create_exception!(mvrefine, InvalidArgumentError, Error, "An argument out of range or malformed: a camera, a preset name, a mesh (MVR_ERROR_INVALID_ARGUMENT).");
create_exception!(mvrefine, ShapeError, Error, "A numpy array of the wrong dtype, shape or layout; the message names the argument, the expected and the given (MVR_ERROR_BUFFER_SIZE).");
create_exception!(mvrefine, InternalError, Error, "A bug inside mvrefine: a fault no input should cause, or a panic caught at the boundary (MVR_ERROR_INTERNAL).");

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let classes = [
        ("Error", py.get_type::<Error>(), "error"),
        ("DeviceError", py.get_type::<DeviceError>(), "device"),
        ("MismatchError", py.get_type::<MismatchError>(), "mismatch"),
        ("OutOfMemoryError", py.get_type::<OutOfMemoryError>(), "out_of_memory"),
        ("FileError", py.get_type::<FileError>(), "file"),
        ("InvalidArgumentError", py.get_type::<InvalidArgumentError>(), "invalid_argument"),
        ("ShapeError", py.get_type::<ShapeError>(), "shape"),
        ("InternalError", py.get_type::<InternalError>(), "internal"),
    ];
    for (name, class, kind) in classes {
        class.setattr("kind", kind)?;
        m.add(name, class)?;
    }
    Ok(())
}

/// The engine's error as the exception of its kind.
pub fn to_py(e: mvrefine::Error) -> PyErr {
    let message = e.to_string();
    match e.kind() {
        ErrorKind::Device => DeviceError::new_err(message),
        ErrorKind::Mismatch => MismatchError::new_err(message),
        ErrorKind::OutOfMemory => OutOfMemoryError::new_err(message),
        ErrorKind::File => FileError::new_err(message),
        ErrorKind::InvalidArgument => InvalidArgumentError::new_err(message),
        ErrorKind::Internal => InternalError::new_err(message),
    }
}

/// Runs `work` (device or other long work on plain Rust values) with the GIL released,
/// so that other Python threads run meanwhile, its error as an exception and a panic
/// caught as an [`InternalError`] (as the C ABI does) rather than unwinding into Python.
pub fn on_device<T: Send>(py: Python<'_>, work: impl FnOnce() -> mvrefine::Result<T> + Send) -> PyResult<T> {
    let outcome = py.detach(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(work)));
    match outcome {
        Ok(result) => result.map_err(to_py),
        Err(panic) => {
            let what = panic.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| panic.downcast_ref::<String>().cloned()).unwrap_or_default();
            Err(InternalError::new_err(format!("internal error (a panic inside mvrefine, caught): {what}")))
        }
    }
}
