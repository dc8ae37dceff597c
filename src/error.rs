//! The engine's error type. Every failure a user can cause (bad input, a missing
//! package, a device that lacks a feature) is an `Error` with a message that says what
//! was expected, never a panic.

use crate::tensor::{DType, Shape};
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(
        "no Vulkan loader found ({0}); install one with `apt-get install libvulkan1 mesa-vulkan-drivers` \
         (or run tools/setup)"
    )]
    NoVulkanLoader(String),

    #[error(
        "no Vulkan 1.2 device with a compute queue found; install a driver, e.g. \
         `apt-get install mesa-vulkan-drivers` for the lavapipe CPU device (or run tools/setup){0}"
    )]
    NoDevice(String),

    #[error("the device {wanted:?} (MVREFINE_DEVICE, or the embedding's choice) matches no device; devices seen:\n{seen}")]
    DeviceNotFound { wanted: String, seen: String },

    #[error(
        "MVREFINE_VALIDATE=1 but the Khronos validation layer is not installed; \
         install it with `apt-get install vulkan-validationlayers` (or run tools/setup)"
    )]
    NoValidationLayer,

    #[error("Vulkan call {call} failed: {result}")]
    Vulkan { call: &'static str, result: ash::vk::Result },

    #[error("device memory: {0}")]
    Memory(#[from] gpu_allocator::AllocationError),

    #[error(
        "device memory: {what} needs {}, but {} of the {} {limit_source} are in use already; \
         use smaller images, batches or meshes, or a device with more memory",
        human_bytes(*bytes), human_bytes(*in_use), human_bytes(*limit)
    )]
    OutOfDeviceMemory { what: String, bytes: u64, in_use: u64, limit: u64, limit_source: String },

    /// Inputs that do not fit each other or the op: a tensor of another shape or dtype.
    #[error("{op}: {what}: expected {expected}, got {got}")]
    Mismatch { op: String, what: String, expected: Value, got: Value },

    #[error(
        "{op}: tensor of {bytes} bytes exceeds the device's maximum {range} of {limit} bytes; \
         split the work into smaller tensors"
    )]
    TooLargeForBinding { op: String, bytes: u64, limit: u64, range: &'static str },

    #[error("kernel {kernel} needs the device feature `{feature}`, which {device} does not have")]
    MissingFeature { kernel: String, feature: String, device: String },

    /// A file that cannot be read or written, or holds what was not expected; `field`
    /// names the part of it that was wrong, where one was.
    #[error("{}: {}{message}", path.display(), field.as_ref().map(|f| format!("field `{f}`: ")).unwrap_or_default())]
    File { path: PathBuf, field: Option<String>, message: String },

    /// An argument (an option, a parameter of the API) outside what is allowed.
    #[error("{what}: expected {expected}, got {got}")]
    Argument { what: String, expected: Value, got: Value },

    /// An argument that is wrong in a way a sentence says better than expected/got.
    #[error("{0}")]
    InvalidArgument(String),

    /// A fault inside mvrefine that no input should cause: a broken invariant, a
    /// misused internal interface. The message says which.
    #[error("internal error (a bug in mvrefine): {0}")]
    Internal(String),
}

/// What an error reports as expected or found. Shapes, dtypes and counts stay values,
/// so an embedding can read them without parsing the message; anything else is words.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Value {
    Shape(Vec<usize>),
    DType(DType),
    /// A tensor's dtype and shape, shown as "f32 [1, 8, 4, 4]".
    Tensor(DType, Vec<usize>),
    Count(u64),
    /// A pattern or condition ("[N, C, H, W]", "at least 1"), or a value of another kind.
    Text(String),
}

impl Value {
    pub fn tensor(t: &crate::tensor::Tensor) -> Value {
        Value::Tensor(t.dtype(), t.dims().to_vec())
    }
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::Shape(dims) => write!(f, "{dims:?}"),
            Value::DType(dtype) => write!(f, "{dtype}"),
            Value::Tensor(dtype, dims) => write!(f, "{dtype} {dims:?}"),
            Value::Count(n) => write!(f, "{n}"),
            Value::Text(text) => f.write_str(text),
        }
    }
}

impl From<&Shape> for Value {
    fn from(shape: &Shape) -> Value {
        Value::Shape(shape.dims().to_vec())
    }
}

impl From<&[usize]> for Value {
    fn from(dims: &[usize]) -> Value {
        Value::Shape(dims.to_vec())
    }
}

impl<const N: usize> From<[usize; N]> for Value {
    fn from(dims: [usize; N]) -> Value {
        Value::Shape(dims.to_vec())
    }
}

impl From<DType> for Value {
    fn from(dtype: DType) -> Value {
        Value::DType(dtype)
    }
}

macro_rules! count_value {
    ($($t:ty),*) => {$(
        impl From<$t> for Value {
            fn from(n: $t) -> Value {
                Value::Count(n as u64)
            }
        }
    )*};
}
count_value!(usize, u32, u64);

impl From<&str> for Value {
    fn from(text: &str) -> Value {
        Value::Text(text.into())
    }
}

impl From<String> for Value {
    fn from(text: String) -> Value {
        Value::Text(text)
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Turns an `ash` result into an [`Error`] that names the failing call.
pub(crate) trait VkContext<T> {
    fn vk(self, call: &'static str) -> Result<T>;
}

impl<T> VkContext<T> for std::result::Result<T, ash::vk::Result> {
    fn vk(self, call: &'static str) -> Result<T> {
        self.map_err(|result| Error::Vulkan { call, result })
    }
}

/// `bytes` for people: "8.0 GiB", "512.0 MiB", "640 bytes".
pub fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["KiB", "MiB", "GiB", "TiB"];
    if bytes < 1024 {
        return format!("{bytes} bytes");
    }
    let mut value = bytes as f64 / 1024.0;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.1} {}", UNITS[unit])
}

/// Shorthand for a [`Error::Mismatch`].
pub(crate) fn mismatch(op: &str, what: &str, expected: impl Into<Value>, got: impl Into<Value>) -> Error {
    Error::Mismatch { op: op.into(), what: what.into(), expected: expected.into(), got: got.into() }
}

/// Shorthand for an [`Error::Argument`].
pub(crate) fn bad_argument(what: impl Into<String>, expected: impl Into<Value>, got: impl Into<Value>) -> Error {
    Error::Argument { what: what.into(), expected: expected.into(), got: got.into() }
}


/// What kind of failure an [`Error`] is, for the embeddings that map it to their own
/// error types (the C ABI's status codes, the Python module's exception classes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// No Vulkan loader, driver or matching device; a device that cannot be created.
    Device,
    /// Inputs that do not fit each other, e.g. views of another size than the checkpoint's.
    Mismatch,
    /// What the call needs does not fit the device's memory (or MVREFINE_DEVICE_MEMORY).
    OutOfMemory,
    /// A file cannot be read or is not what was expected.
    File,
    /// An argument is out of range or malformed.
    InvalidArgument,
    /// A bug inside mvrefine: a fault no input should cause.
    Internal,
}

impl Error {
    /// The kind of failure this is.
    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::NoVulkanLoader(_) | Error::NoDevice(_) | Error::DeviceNotFound { .. } | Error::NoValidationLayer | Error::Vulkan { .. } | Error::Memory(_) | Error::MissingFeature { .. } => ErrorKind::Device,
            Error::Mismatch { .. } => ErrorKind::Mismatch,
            Error::OutOfDeviceMemory { .. } => ErrorKind::OutOfMemory,
            Error::File { .. } => ErrorKind::File,
            Error::TooLargeForBinding { .. } | Error::Argument { .. } | Error::InvalidArgument(_) => ErrorKind::InvalidArgument,
            Error::Internal(_) => ErrorKind::Internal,
        }
    }

    /// An [`Error::File`] for `path` with `message` (what was wrong, and what was expected).
    pub fn file(path: impl AsRef<std::path::Path>, message: impl std::fmt::Display) -> Error {
        Error::File { path: path.as_ref().to_path_buf(), field: None, message: message.to_string() }
    }

    /// An [`Error::File`] for `path` whose `field` (a key, a header entry) is wrong.
    pub fn file_field(path: impl AsRef<std::path::Path>, field: impl Into<String>, message: impl std::fmt::Display) -> Error {
        Error::File { path: path.as_ref().to_path_buf(), field: Some(field.into()), message: message.to_string() }
    }
}

/// A parser's error message (a TOML, JSON or PLY library's, which quote the offending
/// line or value whole) with every line cut after 160 characters (input itself is
/// quoted with [`crate::files::excerpt`]).
pub fn shorten(message: impl std::fmt::Display) -> String {
    const MAX: usize = 160;
    let message = message.to_string();
    let lines: Vec<String> = message
        .lines()
        .map(|line| match line.char_indices().nth(MAX) {
            None => line.to_string(),
            Some((cut, _)) => format!("{}… ({} bytes in all)", &line[..cut], line.len()),
        })
        .collect();
    lines.join("\n")
}
