//! The Vulkan context: instance (with the validation layer on request), the chosen
//! device and its compute queue, the memory allocator, pipelines, and the list of
//! submissions still in flight.

use super::device_info::{self, DeviceInfo};
use super::pipelines::Pipelines;
use super::specialize::Specialize;
use super::profile::ProfileTable;
use super::recorder::Submission;
use super::validation::{self, Messenger, ValidationSink};
use crate::error::{Error, Result, VkContext};
use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};
use std::ffi::CStr;
use std::mem::ManuallyDrop;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// How to create a [`Context`]. [`Options::from_env`] reads the `MVREFINE_*`
/// variables documented in the README.
#[derive(Clone, Debug, Default)]
pub struct Options {
    /// Device index or case-insensitive name substring (`MVREFINE_DEVICE`).
    pub device: Option<String>,
    /// Enable the Khronos validation layer with synchronization validation (`MVREFINE_VALIDATE=1`).
    pub validate: bool,
    /// Time every dispatch and print a per-kernel table when the context ends (`MVREFINE_PROFILE=1`).
    pub profile: bool,
    /// Where the pipeline cache lives (`MVREFINE_CACHE_DIR`; `none` disables it).
    /// Default: the user's cache directory, `mvrefine/` inside it.
    pub cache_dir: CacheDir,
    /// Move data through staging buffers even where device memory is host-visible
    /// (`MVREFINE_FORCE_STAGING=1`), which is what discrete GPUs need.
    pub force_staging: bool,
    /// Use descriptor pools even where push descriptors exist (`MVREFINE_NO_PUSH_DESCRIPTORS=1`).
    pub no_push_descriptors: bool,
    /// Specialize kernels before pipeline creation (`MVREFINE_SPECIALIZE=1|0`; default:
    /// on CPU devices). See src/vk/specialize.rs.
    pub specialize: Specialize,
    /// Start each new pipeline's compile at once with a zero-sized dispatch
    /// (`MVREFINE_WARM_UP=1|0`; `None`, the default: on CPU devices). See src/vk/warm_up.rs.
    pub warm_up: Option<bool>,
    /// Threads that create new pipelines while the host records
    /// (`MVREFINE_PIPELINE_THREADS`; 0: the recording thread creates them; `None`, the
    /// default: one a core). See `request` in src/vk/pipelines.rs.
    pub pipeline_threads: Option<usize>,
    /// Caps the device memory the engine allocates (`MVREFINE_DEVICE_MEMORY`, bytes with
    /// an optional K, M, G or T suffix, e.g. `512M`): the device then acts as a smaller
    /// one, for tests of the out-of-memory paths. Default: the device's largest heap.
    pub device_memory: Option<String>,
    /// This process's rank among the ranks of an MPI job on its node: with no
    /// `device`, it picks the device (rank i takes device i mod n). The caller reads it
    /// from its launcher (`cluster::local_rank`); `from_env` leaves it unset.
    pub local_rank: Option<usize>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub enum CacheDir {
    #[default]
    UserDefault,
    At(PathBuf),
    Disabled,
}

impl Options {
    pub fn from_env() -> Options {
        let flag = |name: &str| std::env::var(name).is_ok_and(|v| !matches!(v.trim(), "" | "0" | "false" | "no" | "off"));
        let cache_dir = match std::env::var("MVREFINE_CACHE_DIR") {
            Ok(v) if v.trim() == "none" => CacheDir::Disabled,
            Ok(v) if !v.trim().is_empty() => CacheDir::At(PathBuf::from(v)),
            _ => CacheDir::UserDefault,
        };
        Options {
            device: std::env::var("MVREFINE_DEVICE").ok().filter(|v| !v.trim().is_empty()),
            validate: flag("MVREFINE_VALIDATE"),
            profile: flag("MVREFINE_PROFILE"),
            cache_dir,
            force_staging: flag("MVREFINE_FORCE_STAGING"),
            no_push_descriptors: flag("MVREFINE_NO_PUSH_DESCRIPTORS"),
            specialize: Specialize::from_env_value(std::env::var("MVREFINE_SPECIALIZE").ok().as_deref()),
            warm_up: std::env::var("MVREFINE_WARM_UP").ok().filter(|v| !v.trim().is_empty()).map(|_| flag("MVREFINE_WARM_UP")),
            pipeline_threads: std::env::var("MVREFINE_PIPELINE_THREADS").ok().filter(|v| !v.trim().is_empty()).and_then(|v| {
                let parsed = v.trim().parse().ok();
                if parsed.is_none() {
                    log::warn!("MVREFINE_PIPELINE_THREADS={v:?} is not a number of threads; using one a core");
                }
                parsed
            }),
            device_memory: std::env::var("MVREFINE_DEVICE_MEMORY").ok().filter(|v| !v.trim().is_empty()),
            local_rank: None,
        }
    }

    fn cache_path(&self) -> Option<PathBuf> {
        match &self.cache_dir {
            CacheDir::Disabled => None,
            CacheDir::At(p) => Some(p.clone()),
            CacheDir::UserDefault => dirs::cache_dir().map(|d| d.join("mvrefine")),
        }
    }
}

/// Device memory in use, from [`Context::memory`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryReport {
    /// Bytes in live allocations (tensors, pooled buffers, staging).
    pub allocated_bytes: u64,
    /// Bytes of the device memory blocks the allocator holds.
    pub block_bytes: u64,
    /// Bytes of released tensor buffers kept for reuse (part of `allocated_bytes`).
    pub pooled_bytes: u64,
}

/// The engine's handle on one device. Dropping it waits for work still in flight.
/// Tensors keep the device alive after the `Context` itself is gone.
pub struct Context {
    pub(crate) shared: Arc<Shared>,
}

pub(crate) struct Shared {
    _entry: ash::Entry,
    pub instance: ash::Instance,
    messenger: Option<Messenger>,
    pub info: DeviceInfo,
    pub device: ash::Device,
    pub queue: Mutex<vk::Queue>,
    pub push_descriptor: Option<ash::khr::push_descriptor::Device>,
    pub allocator: Mutex<ManuallyDrop<Allocator>>,
    pub command_pool: Mutex<vk::CommandPool>,
    pub pipelines: Pipelines,
    pub in_flight: Mutex<Vec<Submission>>,
    /// Set while a [`Recorder`](super::Recorder) is open: buffer state is tracked in
    /// recording order, so only one may record at a time.
    pub recording: AtomicBool,
    pub profile: Option<Mutex<ProfileTable>>,
    pub next_buffer_id: AtomicU64,
    pub pool: super::pool::BufferPool,
    pub options: Options,
    /// The most device memory buffers may take, and where that figure comes from.
    pub memory_limit: (u64, String),
    /// Bytes of device memory the live buffers take (pooled ones included).
    pub memory_in_use: AtomicU64,
}

/// Locks a mutex, recovering the data if a panicking thread poisoned it (the engine's
/// state stays consistent: every critical section is a handful of plain assignments).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn load_entry() -> Result<ash::Entry> {
    // SAFETY: loading the system's Vulkan loader library; nothing else runs its code yet.
    unsafe { ash::Entry::load() }.map_err(|e| Error::NoVulkanLoader(e.to_string()))
}

fn create_instance(entry: &ash::Entry, validate: bool) -> Result<(ash::Instance, Option<Messenger>)> {
    let app = vk::ApplicationInfo::default()
        .application_name(c"mvrefine")
        .engine_name(c"mvrefine")
        .api_version(vk::API_VERSION_1_2);
    // SAFETY: plain queries of the loader.
    let layers = unsafe { entry.enumerate_instance_layer_properties() }.vk("vkEnumerateInstanceLayerProperties")?;
    let has_layer = layers.iter().any(|l| l.layer_name_as_c_str() == Ok(validation::LAYER_NAME));
    if validate && !has_layer {
        return Err(Error::NoValidationLayer);
    }
    let instance_extensions =
        unsafe { entry.enumerate_instance_extension_properties(None) }.vk("vkEnumerateInstanceExtensionProperties")?;
    let has_ext = |name: &CStr| instance_extensions.iter().any(|e| e.extension_name_as_c_str() == Ok(name));

    let mut layer_names = Vec::new();
    let mut extension_names = Vec::new();
    let sink = Box::<ValidationSink>::default();
    let sync_validation = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&sync_validation);
    let mut messenger_info = Messenger::create_info(&sink);
    let mut create_info = vk::InstanceCreateInfo::default().application_info(&app);
    if validate {
        layer_names.push(validation::LAYER_NAME.as_ptr());
        let layer_extensions = unsafe { entry.enumerate_instance_extension_properties(Some(validation::LAYER_NAME)) }
            .vk("vkEnumerateInstanceExtensionProperties")?;
        if layer_extensions.iter().any(|e| e.extension_name_as_c_str() == Ok(ash::ext::validation_features::NAME)) {
            extension_names.push(ash::ext::validation_features::NAME.as_ptr());
            create_info = create_info.push_next(&mut features);
        }
        if has_ext(ash::ext::debug_utils::NAME) || layer_extensions.iter().any(|e| e.extension_name_as_c_str() == Ok(ash::ext::debug_utils::NAME)) {
            extension_names.push(ash::ext::debug_utils::NAME.as_ptr());
            // Also chained into instance creation, so messages from vkCreateInstance are seen.
            create_info = create_info.push_next(&mut messenger_info);
        }
    }
    if has_ext(ash::khr::portability_enumeration::NAME) {
        extension_names.push(ash::khr::portability_enumeration::NAME.as_ptr());
        create_info = create_info.flags(vk::InstanceCreateFlags::ENUMERATE_PORTABILITY_KHR);
    }
    create_info = create_info.enabled_layer_names(&layer_names).enabled_extension_names(&extension_names);
    // SAFETY: every pointer in `create_info` refers to locals that outlive the call.
    let instance = match unsafe { entry.create_instance(&create_info, None) } {
        Ok(i) => i,
        // The loader's answer when it finds no driver (no ICD installed).
        Err(vk::Result::ERROR_INCOMPATIBLE_DRIVER) => {
            return Err(Error::NoDevice(" (the Vulkan loader found no driver)".into()));
        }
        Err(result) => return Err(Error::Vulkan { call: "vkCreateInstance", result }),
    };

    let messenger = if validate && extension_names.contains(&ash::ext::debug_utils::NAME.as_ptr()) {
        let loader = ash::ext::debug_utils::Instance::new(entry, &instance);
        let info = Messenger::create_info(&sink);
        // SAFETY: the sink is boxed and kept in the Messenger, which destroys the
        // handle before dropping the sink.
        let handle = unsafe { loader.create_debug_utils_messenger(&info, None) }.vk("vkCreateDebugUtilsMessengerEXT")?;
        Some(Messenger { loader, handle, sink })
    } else {
        None
    };
    Ok((instance, messenger))
}

fn enumerate(instance: &ash::Instance) -> Result<Vec<(vk::PhysicalDevice, DeviceInfo)>> {
    // SAFETY: plain query of a live instance.
    let physicals = unsafe { instance.enumerate_physical_devices() }.vk("vkEnumeratePhysicalDevices")?;
    Ok(physicals.into_iter().enumerate().map(|(i, p)| (p, DeviceInfo::query(instance, p, i))).collect())
}

/// Every device the loader sees (usable or not), without creating a device.
pub fn list_devices() -> Result<Vec<DeviceInfo>> {
    let entry = load_entry()?;
    let (instance, _) = create_instance(&entry, false)?;
    let devices = enumerate(&instance).map(|d| d.into_iter().map(|(_, info)| info).collect());
    // SAFETY: nothing created from this instance is alive.
    unsafe { instance.destroy_instance(None) };
    devices
}

impl Context {
    /// A context configured from the environment ([`Options::from_env`]).
    pub fn new() -> Result<Context> {
        Context::with_options(Options::from_env())
    }

    pub fn with_options(options: Options) -> Result<Context> {
        let entry = load_entry()?;
        let (instance, messenger) = create_instance(&entry, options.validate)?;
        let destroy_instance = |instance: &ash::Instance, messenger: &Option<Messenger>| {
            if let Some(m) = messenger {
                m.destroy();
            }
            // SAFETY: nothing created from the instance is alive on this error path.
            unsafe { instance.destroy_instance(None) };
        };
        let devices = match enumerate(&instance) {
            Ok(d) => d,
            Err(e) => {
                destroy_instance(&instance, &messenger);
                return Err(e);
            }
        };
        let infos: Vec<DeviceInfo> = devices.iter().map(|(_, i)| i.clone()).collect();
        // A rank of an MPI job picks by its local rank unless MVREFINE_DEVICE names one.
        let choice = match (&options.device, options.local_rank) {
            (None, Some(local_rank)) => device_info::choose_for_rank(&infos, local_rank),
            _ => device_info::choose(&infos, options.device.as_deref()),
        };
        let chosen = match choice {
            Ok(i) => i,
            Err(seen) => {
                destroy_instance(&instance, &messenger);
                return Err(match &options.device {
                    Some(wanted) if !devices.is_empty() => Error::DeviceNotFound { wanted: wanted.clone(), seen },
                    _ if devices.is_empty() => Error::NoDevice(String::new()),
                    _ => Error::NoDevice(format!("; devices seen:\n{seen}")),
                });
            }
        };
        let (physical, info) = devices[chosen].clone();
        match Shared::create_device(entry, instance.clone(), messenger, physical, info, options) {
            Ok(shared) => Ok(Context { shared: Arc::new(shared) }),
            Err((e, messenger)) => {
                destroy_instance(&instance, &messenger);
                Err(e)
            }
        }
    }

    pub fn info(&self) -> &DeviceInfo {
        &self.shared.info
    }

    /// Waits for every submission in flight and releases what it held.
    pub fn wait_idle(&self) -> Result<()> {
        self.shared.retire(true)
    }

    /// Validation messages (warnings and errors) seen since the last call.
    pub fn take_validation_messages(&self) -> Vec<String> {
        self.shared.messenger.as_ref().map(|m| m.sink.take()).unwrap_or_default()
    }

    pub fn validation_enabled(&self) -> bool {
        self.shared.messenger.is_some()
    }

    /// Pipeline creation so far: how many, how long, and the on-disk cache used.
    pub fn pipeline_stats(&self) -> super::pipelines::PipelineStats {
        self.shared.pipelines.stats()
    }

    /// The per-kernel timing table, where profiling is on.
    pub fn profile_report(&self) -> Option<String> {
        self.shared.profile.as_ref().map(|p| lock(p).report())
    }

    /// Device time per phase (`Recorder::set_phase`) of the submissions finished since
    /// the last call, where profiling is on: (phase, dispatches, nanoseconds).
    pub fn take_phase_times(&self) -> Option<Vec<(&'static str, u64, f64)>> {
        self.shared.profile.as_ref().map(|p| lock(p).take_phases())
    }

    /// Device time per kernel of the submissions finished since the last call, where
    /// profiling is on: (kernel, dispatches, nanoseconds).
    pub fn take_kernel_times(&self) -> Option<Vec<(&'static str, u64, f64)>> {
        self.shared.profile.as_ref().map(|p| lock(p).take_kernels())
    }

    /// Device memory: what the allocator holds, and how much of it waits in the pool
    /// of released tensor buffers for reuse.
    pub fn memory(&self) -> MemoryReport {
        let report = lock(&self.shared.allocator).generate_report();
        MemoryReport {
            allocated_bytes: report.total_allocated_bytes,
            block_bytes: report.total_capacity_bytes,
            pooled_bytes: self.shared.pool.pooled_bytes(),
        }
    }

    /// Fails with [`Error::OutOfDeviceMemory`] naming `what` if `bytes` more cannot fit
    /// beside what is in use (the pool of released buffers counts as free): the check
    /// before work whose size is known up front.
    pub fn ensure_fits(&self, what: &str, bytes: u64) -> Result<()> {
        let in_use = self.shared.memory_in_use.load(Ordering::Relaxed).saturating_sub(self.shared.pool.pooled_bytes());
        if in_use.saturating_add(bytes) > self.shared.memory_limit.0 {
            return Err(self.shared.out_of_memory(what, bytes, in_use, None));
        }
        Ok(())
    }

    /// Frees the buffers of released tensors that wait for reuse.
    pub fn trim_pool(&self) -> Result<()> {
        self.shared.retire(true)?;
        self.shared.pool.clear();
        Ok(())
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        self.shared.pipelines.wait_for_creations();
        if let Err(e) = self.shared.retire(true) {
            log::error!("waiting for the device at shutdown: {e}");
        }
        // Pooled buffers hold the device alive; tensors still held elsewhere are freed
        // when they are dropped.
        self.shared.pool.close();
    }
}

/// The device memory buffers may take: the largest device-local heap, or less where
/// `MVREFINE_DEVICE_MEMORY` (`cap`) says so; with a phrase naming where it comes from.
fn memory_limit(memory: &vk::PhysicalDeviceMemoryProperties, cap: Option<&str>) -> Result<(u64, String)> {
    let heaps = &memory.memory_heaps[..memory.memory_heap_count as usize];
    let heap = heaps
        .iter()
        .filter(|h| h.flags.contains(vk::MemoryHeapFlags::DEVICE_LOCAL))
        .chain(heaps.iter())
        .map(|h| h.size)
        .max()
        .unwrap_or(u64::MAX);
    let Some(cap) = cap else { return Ok((heap, "of the device's memory heap".into())) };
    let bytes = parse_bytes(cap).ok_or_else(|| {
        Error::InvalidArgument(format!("MVREFINE_DEVICE_MEMORY={cap:?}: expected a number of bytes, optionally with K, M, G or T (e.g. 512M)"))
    })?;
    Ok((bytes.min(heap), format!("that MVREFINE_DEVICE_MEMORY={cap} allows")))
}

/// `512`, `64K`, `512M`, `2G`, `1T` (binary multiples; a trailing `B` or `iB` is allowed).
pub(crate) fn parse_bytes(text: &str) -> Option<u64> {
    let t = text.trim().trim_end_matches("iB").trim_end_matches('B');
    let (digits, scale) = match t.chars().last()?.to_ascii_uppercase() {
        'K' => (&t[..t.len() - 1], 1u64 << 10),
        'M' => (&t[..t.len() - 1], 1 << 20),
        'G' => (&t[..t.len() - 1], 1 << 30),
        'T' => (&t[..t.len() - 1], 1 << 40),
        _ => (t, 1),
    };
    let value: f64 = digits.trim().parse().ok().filter(|v: &f64| v.is_finite() && *v > 0.0)?;
    let bytes = value * scale as f64;
    (bytes < u64::MAX as f64).then_some(bytes as u64)
}

impl Shared {
    #[allow(clippy::result_large_err)]
    fn create_device(
        entry: ash::Entry,
        instance: ash::Instance,
        messenger: Option<Messenger>,
        physical: vk::PhysicalDevice,
        info: DeviceInfo,
        options: Options,
    ) -> std::result::Result<Shared, (Error, Option<Messenger>)> {
        let Some(family) = info.compute_queue_family else {
            return Err((Error::NoDevice(format!(": {} has no compute queue", info.name)), messenger));
        };
        // SAFETY: a plain query of a physical device of `instance`.
        let memory = unsafe { instance.get_physical_device_memory_properties(physical) };
        let memory_limit = match memory_limit(&memory, options.device_memory.as_deref()) {
            Ok(l) => l,
            Err(e) => return Err((e, messenger)),
        };
        let priorities = [1.0f32];
        let queue_info = [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
        let use_push_descriptors = info.push_descriptors && !options.no_push_descriptors;
        let mut extensions = Vec::new();
        if use_push_descriptors {
            extensions.push(ash::khr::push_descriptor::NAME.as_ptr());
        }
        if info.float32_atomic_add {
            extensions.push(ash::ext::shader_atomic_float::NAME.as_ptr());
        }
        // Optional features are enabled only where the device reports them.
        let core = vk::PhysicalDeviceFeatures::default().shader_int64(info.shader_int64);
        let mut v12 = vk::PhysicalDeviceVulkan12Features::default().shader_buffer_int64_atomics(info.int64_atomics);
        let mut atomic_float =
            vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default().shader_buffer_float32_atomic_add(true);
        let mut features2 = vk::PhysicalDeviceFeatures2::default().features(core).push_next(&mut v12);
        if info.float32_atomic_add {
            features2 = features2.push_next(&mut atomic_float);
        }
        let create_info = vk::DeviceCreateInfo::default()
            .queue_create_infos(&queue_info)
            .enabled_extension_names(&extensions)
            .push_next(&mut features2);
        // SAFETY: `physical` belongs to `instance`; the create info points at locals.
        let device = match unsafe { instance.create_device(physical, &create_info, None) } {
            Ok(d) => d,
            Err(result) => return Err((Error::Vulkan { call: "vkCreateDevice", result }, messenger)),
        };
        let destroy_device = |device: &ash::Device| unsafe { device.destroy_device(None) };
        // SAFETY: queue 0 of a family requested above.
        let queue = unsafe { device.get_device_queue(family, 0) };
        let allocator = match Allocator::new(&AllocatorCreateDesc {
            instance: instance.clone(),
            device: device.clone(),
            physical_device: physical,
            debug_settings: Default::default(),
            buffer_device_address: false,
            allocation_sizes: Default::default(),
        }) {
            Ok(a) => a,
            Err(e) => {
                destroy_device(&device);
                return Err((e.into(), messenger));
            }
        };
        let pool_info = vk::CommandPoolCreateInfo::default()
            .queue_family_index(family)
            .flags(vk::CommandPoolCreateFlags::TRANSIENT | vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        let command_pool = match unsafe { device.create_command_pool(&pool_info, None) } {
            Ok(p) => p,
            Err(result) => {
                drop(allocator);
                destroy_device(&device);
                return Err((Error::Vulkan { call: "vkCreateCommandPool", result }, messenger));
            }
        };
        let specialize = options.specialize.applies_to(info.device_type);
        let threads = options.pipeline_threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        let pipelines = Pipelines::new(&device, &info, options.cache_path(), use_push_descriptors, specialize, threads);
        let push_descriptor = use_push_descriptors.then(|| ash::khr::push_descriptor::Device::new(&instance, &device));
        let profile = (options.profile && info.timestamp_period_ns.is_some()).then(|| Mutex::new(ProfileTable::default()));
        if options.profile && profile.is_none() {
            log::warn!("MVREFINE_PROFILE=1 but {} has no timestamps on its compute queue; not profiling", info.name);
        }
        Ok(Shared {
            _entry: entry,
            instance,
            messenger,
            info,
            device,
            queue: Mutex::new(queue),
            push_descriptor,
            allocator: Mutex::new(ManuallyDrop::new(allocator)),
            command_pool: Mutex::new(command_pool),
            pipelines,
            in_flight: Mutex::new(Vec::new()),
            recording: AtomicBool::new(false),
            profile,
            next_buffer_id: AtomicU64::new(1),
            pool: Default::default(),
            options,
            memory_limit,
            memory_in_use: AtomicU64::new(0),
        })
    }

    /// Retires finished submissions; with `wait`, waits for all of them first.
    /// [`Error::OutOfDeviceMemory`]: `what` needed `bytes` beside `in_use`, against this
    /// device's limit (`refused`: the driver's result, where it said no first).
    pub(crate) fn out_of_memory(&self, what: &str, bytes: u64, in_use: u64, refused: Option<vk::Result>) -> Error {
        let (limit, source) = &self.memory_limit;
        let limit_source = match refused {
            Some(result) => format!("{source} (the driver refused: {result})"),
            None => source.clone(),
        };
        Error::OutOfDeviceMemory { what: what.to_string(), bytes, in_use, limit: *limit, limit_source }
    }

    pub fn retire(&self, wait: bool) -> Result<()> {
        let mut in_flight = lock(&self.in_flight);
        let mut first_error = None;
        let mut still_running = Vec::new();
        for submission in in_flight.drain(..) {
            match submission.finish(self, wait) {
                Ok(None) => {}
                Ok(Some(pending)) => still_running.push(pending),
                Err(e) => {
                    first_error.get_or_insert(e);
                }
            }
        }
        *in_flight = still_running;
        first_error.map_or(Ok(()), Err)
    }

    pub fn new_buffer_id(&self) -> u64 {
        self.next_buffer_id.fetch_add(1, Ordering::Relaxed)
    }
}

impl Drop for Shared {
    fn drop(&mut self) {
        // Every buffer holds an Arc to this, so none is alive; wait for the rest.
        if let Err(e) = self.retire(true) {
            log::error!("waiting for the device at shutdown: {e}");
        }
        if let Some(profile) = &self.profile {
            eprintln!("{}", lock(profile).report());
        }
        self.pipelines.save_cache(&self.device);
        // SAFETY: the device is idle (all submissions retired) and nothing else uses
        // these handles; the allocator is dropped before the device that owns its memory.
        unsafe {
            self.pipelines.destroy(&self.device);
            self.device.destroy_command_pool(*lock(&self.command_pool), None);
            ManuallyDrop::drop(&mut *lock(&self.allocator));
            self.device.destroy_device(None);
            if let Some(m) = &self.messenger {
                m.destroy();
            }
            self.instance.destroy_instance(None);
        }
    }
}
