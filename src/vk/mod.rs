//! Raw Vulkan: instance and device, memory, pipelines and their cache, command
//! recording with automatic barriers, timestamps.

pub(crate) mod buffer;
pub(crate) mod context;
pub mod device_info;
pub(crate) mod pipelines;
pub(crate) mod pool;
pub(crate) mod profile;
pub(crate) mod recorder;
pub(crate) mod specialize;
pub(crate) mod validation;
pub(crate) mod warm_up;

pub use context::{list_devices, CacheDir, Context, MemoryReport, Options};
pub use device_info::DeviceInfo;
pub use pipelines::PipelineStats;
pub use recorder::Recorder;
pub use specialize::Specialize;
