//! Compute pipelines, created lazily from the kernel table, on worker threads while
//! the host records ([`request`]), and kept in a `VkPipelineCache` that is persisted
//! under the user's cache directory, keyed by device and driver UUID, so that a second
//! run skips the driver's compile. Where the
//! device is a CPU, kernels are specialized before the driver sees them (specialize.rs).
//!
//! Every kernel uses one descriptor-layout shape: set 0, bindings 0..n in order, each
//! of the kind reflection found. Layouts are shared between kernels of the same shape.

use super::context::{lock, Shared};
use super::device_info::{hex, DeviceInfo};
use crate::error::{Error, Result, VkContext};
use crate::kernels::{BindingKind, KernelId};
use ash::vk;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Instant;

/// A pipeline and its layouts. The layouts exist from the request on; the pipeline
/// itself is created on a worker thread (see [`request`]) and [`handle`](Self::handle)
/// waits for it.
pub(crate) struct Pipeline {
    pub layout: vk::PipelineLayout,
    pub set_layout: vk::DescriptorSetLayout,
    creation: Mutex<Creation>,
    settled: Condvar,
}

enum Creation {
    Pending,
    Ready(vk::Pipeline),
    /// Failures, kept so that every waiter can be given the error: a Vulkan call's, or
    /// any other's message.
    CallFailed { call: &'static str, result: vk::Result },
    Failed(String),
}

impl Pipeline {
    /// The created pipeline, waiting for its worker if need be; its creation's error
    /// if that failed.
    pub fn handle(&self) -> Result<vk::Pipeline> {
        let mut creation = lock(&self.creation);
        while matches!(*creation, Creation::Pending) {
            creation = self.settled.wait(creation).unwrap_or_else(|poisoned| poisoned.into_inner());
        }
        match &*creation {
            Creation::Ready(p) => Ok(*p),
            Creation::CallFailed { call, result } => Err(Error::Vulkan { call, result: *result }),
            Creation::Failed(message) => Err(Error::Internal(message.clone())),
            Creation::Pending => unreachable!("waited above"),
        }
    }

    fn settle(&self, result: &Result<vk::Pipeline>) {
        *lock(&self.creation) = match result {
            Ok(p) => Creation::Ready(*p),
            Err(Error::Vulkan { call, result }) => Creation::CallFailed { call, result: *result },
            Err(e) => Creation::Failed(e.to_string()),
        };
        self.settled.notify_all();
    }

    /// The pipeline if it was created; `None` while pending or after a failure.
    fn created(&self) -> Option<vk::Pipeline> {
        match *lock(&self.creation) {
            Creation::Ready(p) => Some(p),
            _ => None,
        }
    }
}

type LayoutKey = (Vec<BindingKind>, u32);

pub(crate) struct Pipelines {
    cache: vk::PipelineCache,
    cache_file: Option<PathBuf>,
    /// Specialize kernels before the driver sees them (src/vk/specialize.rs), caching
    /// the modules here where there is a cache directory.
    specialize: bool,
    cache_dir: Option<PathBuf>,
    loaded_bytes: usize,
    push_descriptors: bool,
    set_layouts: Mutex<HashMap<Vec<BindingKind>, vk::DescriptorSetLayout>>,
    layouts: Mutex<HashMap<LayoutKey, vk::PipelineLayout>>,
    pipelines: Mutex<HashMap<(KernelId, Vec<u32>), Arc<Pipeline>>>,
    /// Threads that create pipelines (`None`: the requesting thread does).
    workers: Option<rayon_core::ThreadPool>,
    /// Creations not finished yet, waited for when the context is dropped: a worker
    /// still in the driver when the process exits can abort it (the driver's C++
    /// unwinding through Rust frames).
    unfinished: Arc<(Mutex<usize>, Condvar)>,
    created: AtomicUsize,
    creation_ns: AtomicU64,
    specialized: AtomicUsize,
    specialized_from_cache: AtomicUsize,
    specialization_ns: AtomicU64,
    warm_ups: AtomicUsize,
    dirty: AtomicBool,
}

/// What pipeline creation cost so far, for kernel-test and benchmarks.
#[derive(Clone, Debug)]
pub struct PipelineStats {
    pub created: usize,
    pub creation_seconds: f64,
    pub cache_file: Option<PathBuf>,
    /// Bytes of cache data loaded from disk at start (0 on a first run).
    pub loaded_bytes: usize,
    /// Whether this device gets kernels specialized before pipeline creation.
    pub specializing: bool,
    /// Modules specialized before creation, how many of them came from the cache, and
    /// the seconds it took (not part of `creation_seconds`).
    pub specialized: usize,
    pub specialized_from_cache: usize,
    pub specialization_seconds: f64,
    /// New pipelines given a warm-up dispatch (src/vk/warm_up.rs).
    pub warm_ups: usize,
    /// Threads that create pipelines while the host records (0: the recording thread
    /// does); `creation_seconds` is summed over them.
    pub worker_threads: usize,
}

impl Pipelines {
    pub fn new(
        device: &ash::Device,
        info: &DeviceInfo,
        cache_dir: Option<PathBuf>,
        push_descriptors: bool,
        specialize: bool,
        threads: usize,
    ) -> Pipelines {
        let cache_file = cache_dir.as_ref().map(|d| {
            d.join(format!("pipelines-{:04x}-{:04x}-{}-{}.bin", info.vendor_id, info.device_id, hex(&info.device_uuid), hex(&info.driver_uuid)))
        });
        // A missing or unreadable file just means a cold start; the driver itself
        // rejects data whose header does not match the device.
        let initial = cache_file.as_ref().and_then(|f| std::fs::read(f).ok()).unwrap_or_default();
        let create = |data: &[u8]| {
            let info = vk::PipelineCacheCreateInfo::default().initial_data(data);
            // SAFETY: valid create info on a live device.
            unsafe { device.create_pipeline_cache(&info, None) }
        };
        let (cache, loaded_bytes) = match create(&initial) {
            Ok(c) => (c, initial.len()),
            Err(e) => {
                log::warn!("pipeline cache data rejected ({e}); starting empty");
                (create(&[]).unwrap_or(vk::PipelineCache::null()), 0)
            }
        };
        Pipelines {
            cache,
            cache_file,
            specialize,
            cache_dir,
            loaded_bytes,
            push_descriptors,
            set_layouts: Mutex::default(),
            layouts: Mutex::default(),
            pipelines: Mutex::default(),
            workers: (threads > 0).then(|| worker_pool(threads)).flatten(),
            unfinished: Arc::default(),
            created: AtomicUsize::new(0),
            creation_ns: AtomicU64::new(0),
            specialized: AtomicUsize::new(0),
            specialized_from_cache: AtomicUsize::new(0),
            specialization_ns: AtomicU64::new(0),
            warm_ups: AtomicUsize::new(0),
            dirty: AtomicBool::new(false),
        }
    }

    pub fn push_descriptors(&self) -> bool {
        self.push_descriptors
    }

    pub fn stats(&self) -> PipelineStats {
        PipelineStats {
            created: self.created.load(Ordering::Relaxed),
            creation_seconds: self.creation_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            cache_file: self.cache_file.clone(),
            loaded_bytes: self.loaded_bytes,
            specializing: self.specialize,
            specialized: self.specialized.load(Ordering::Relaxed),
            specialized_from_cache: self.specialized_from_cache.load(Ordering::Relaxed),
            specialization_seconds: self.specialization_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            warm_ups: self.warm_ups.load(Ordering::Relaxed),
            worker_threads: self.workers.as_ref().map_or(0, |w| w.current_num_threads()),
        }
    }

    /// Creates `kernel`'s pipeline with `spec` and returns it, or the error; counted
    /// in the stats. Runs on a worker thread, or on the caller's where there are none.
    fn create(&self, device: &ash::Device, kernel: KernelId, spec: &[u32], layout: vk::PipelineLayout) -> Result<vk::Pipeline> {
        let info = kernel.info();
        let words = ash::util::read_spv(&mut std::io::Cursor::new(info.spirv))
            .map_err(|e| Error::Internal(format!("kernel {}: embedded SPIR-V is malformed: {e}", info.name)))?;
        let specialized = self.specialized_words(info, &words, spec);
        let module_info = vk::ShaderModuleCreateInfo::default().code(specialized.as_deref().unwrap_or(&words));
        let started = Instant::now();
        // SAFETY: the SPIR-V was produced and validated at build time, or specialized
        // from it by SPIRV-Tools (a cached copy is checked against its hash first).
        let module = unsafe { device.create_shader_module(&module_info, None) }.vk("vkCreateShaderModule")?;
        let entries: Vec<vk::SpecializationMapEntry> = info
            .spec_constants
            .iter()
            .enumerate()
            .map(|(i, (id, _))| vk::SpecializationMapEntry { constant_id: *id, offset: (i * 4) as u32, size: 4 })
            .collect();
        let spec_data: Vec<u8> = spec.iter().flat_map(|v| v.to_le_bytes()).collect();
        let specialization = vk::SpecializationInfo::default().map_entries(&entries).data(&spec_data);
        let mut stage = vk::PipelineShaderStageCreateInfo::default().stage(vk::ShaderStageFlags::COMPUTE).module(module).name(c"main");
        if !entries.is_empty() && specialized.is_none() {
            stage = stage.specialization_info(&specialization);
        }
        let create_info = [vk::ComputePipelineCreateInfo::default().stage(stage).layout(layout)];
        // SAFETY: module and layout are live; the pipeline cache is internally
        // synchronised (created without EXTERNALLY_SYNCHRONIZED), so workers share it.
        let result = unsafe { device.create_compute_pipelines(self.cache, &create_info, None) };
        unsafe { device.destroy_shader_module(module, None) };
        let pipeline = result.map_err(|(_, r)| Error::Vulkan { call: "vkCreateComputePipelines", result: r })?[0];
        self.creation_ns.fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
        self.created.fetch_add(1, Ordering::Relaxed);
        self.dirty.store(true, Ordering::Relaxed);
        log::debug!("created pipeline {} in {:.1} ms", info.name, started.elapsed().as_secs_f64() * 1e3);
        Ok(pipeline)
    }

    /// Waits until every pipeline creation requested so far has finished, its job's
    /// hold on the context released.
    pub fn wait_for_creations(&self) {
        let (count, finished) = &*self.unfinished;
        let mut n = lock(count);
        while *n > 0 {
            n = finished.wait(n).unwrap_or_else(|poisoned| poisoned.into_inner());
        }
    }

    pub fn count_warm_up(&self) {
        self.warm_ups.fetch_add(1, Ordering::Relaxed);
    }

    /// `kernel`'s module specialized with `spec`, where this device specializes;
    /// `None` (the driver specializes) otherwise, or if SPIRV-Tools fails (logged).
    fn specialized_words(&self, kernel: &crate::kernels::KernelInfo, words: &[u32], spec: &[u32]) -> Option<Vec<u32>> {
        if !self.specialize || kernel.spec_constants.is_empty() {
            return None;
        }
        let started = Instant::now();
        let result = super::specialize::specialize(kernel, words, spec, self.cache_dir.as_deref());
        self.specialization_ns.fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
        log::debug!("specialized {} {spec:?} in {:.1} ms", kernel.name, started.elapsed().as_secs_f64() * 1e3);
        match result {
            Ok(s) => {
                self.specialized.fetch_add(1, Ordering::Relaxed);
                self.specialized_from_cache.fetch_add(usize::from(s.from_cache), Ordering::Relaxed);
                Some(s.words)
            }
            Err(e) => {
                log::warn!("cannot specialize kernel {} with {spec:?}; the driver will: {e}", kernel.name);
                None
            }
        }
    }

    fn set_layout(&self, device: &ash::Device, kinds: &[BindingKind]) -> Result<vk::DescriptorSetLayout> {
        let mut set_layouts = lock(&self.set_layouts);
        if let Some(l) = set_layouts.get(kinds) {
            return Ok(*l);
        }
        let bindings: Vec<vk::DescriptorSetLayoutBinding> = kinds
            .iter()
            .enumerate()
            .map(|(i, kind)| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(i as u32)
                    .descriptor_type(descriptor_type(*kind))
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let mut info = vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings);
        if self.push_descriptors {
            info = info.flags(vk::DescriptorSetLayoutCreateFlags::PUSH_DESCRIPTOR_KHR);
        }
        // SAFETY: valid create info on a live device.
        let layout = unsafe { device.create_descriptor_set_layout(&info, None) }.vk("vkCreateDescriptorSetLayout")?;
        set_layouts.insert(kinds.to_vec(), layout);
        Ok(layout)
    }

    fn layout(&self, device: &ash::Device, set_layout: vk::DescriptorSetLayout, key: LayoutKey) -> Result<vk::PipelineLayout> {
        let mut layouts = lock(&self.layouts);
        if let Some(l) = layouts.get(&key) {
            return Ok(*l);
        }
        let set_layouts = [set_layout];
        let ranges = [vk::PushConstantRange { stage_flags: vk::ShaderStageFlags::COMPUTE, offset: 0, size: key.1 }];
        let mut info = vk::PipelineLayoutCreateInfo::default().set_layouts(&set_layouts);
        if key.1 > 0 {
            info = info.push_constant_ranges(&ranges);
        }
        // SAFETY: valid create info on a live device.
        let layout = unsafe { device.create_pipeline_layout(&info, None) }.vk("vkCreatePipelineLayout")?;
        layouts.insert(key, layout);
        Ok(layout)
    }

    /// Writes the cache to disk (temporary file, then rename) if pipelines were added.
    pub fn save_cache(&self, device: &ash::Device) {
        let Some(file) = &self.cache_file else { return };
        if !self.dirty.load(Ordering::Relaxed) || self.cache == vk::PipelineCache::null() {
            return;
        }
        // SAFETY: the cache is live and no pipeline is being created (shutdown).
        let data = match unsafe { device.get_pipeline_cache_data(self.cache) } {
            Ok(d) => d,
            Err(e) => return log::warn!("reading the pipeline cache: {e}"),
        };
        if let Some(dir) = file.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        match crate::files::write_atomically(file, &data) {
            Ok(()) => log::debug!("saved {} bytes of pipeline cache to {}", data.len(), file.display()),
            Err(e) => log::warn!("cannot save the pipeline cache to {}: {e}", file.display()),
        }
    }

    /// # Safety
    /// The device must be idle and no pipeline in use.
    pub unsafe fn destroy(&self, device: &ash::Device) {
        unsafe {
            // Every creation has settled: each holds the context alive until it has.
            for p in lock(&self.pipelines).values().filter_map(|p| p.created()) {
                device.destroy_pipeline(p, None);
            }
            for l in lock(&self.layouts).values() {
                device.destroy_pipeline_layout(*l, None);
            }
            for l in lock(&self.set_layouts).values() {
                device.destroy_descriptor_set_layout(*l, None);
            }
            device.destroy_pipeline_cache(self.cache, None);
        }
    }
}

/// The pipeline of `kernel` specialized with `spec` (values in the order of the
/// kernel's specialization constants). A new one is created on a worker thread while
/// the caller goes on recording (the recorder waits for it at submit), and given its
/// warm-up there where warm-ups apply (warm_up.rs).
///
/// Why workers: on lavapipe `vkCreateComputePipelines` runs NIR over the module on every
/// start, 20-30 ms a conv pipeline on one thread; recording a network's first pass
/// waited for each in turn (`mvrefine bench convs --startup`, README).
pub(crate) fn request(shared: &Arc<Shared>, kernel: KernelId, spec: &[u32]) -> Result<Arc<Pipeline>> {
    let pipelines = &shared.pipelines;
    let key = (kernel, spec.to_vec());
    let mut known = lock(&pipelines.pipelines);
    if let Some(p) = known.get(&key) {
        return Ok(p.clone());
    }
    let info = kernel.info();
    if let Some(feature) = shared.info.missing_feature(info.capabilities) {
        return Err(Error::MissingFeature { kernel: info.name.into(), feature: feature.into(), device: shared.info.name.clone() });
    }
    let kinds: Vec<BindingKind> = info.bindings.iter().map(|b| b.kind).collect();
    let set_layout = pipelines.set_layout(&shared.device, &kinds)?;
    let layout = pipelines.layout(&shared.device, set_layout, (kinds, info.push_constant_size))?;
    let pipeline = Arc::new(Pipeline { layout, set_layout, creation: Mutex::new(Creation::Pending), settled: Condvar::new() });
    known.insert(key.clone(), pipeline.clone());
    drop(known);

    *lock(&pipelines.unfinished.0) += 1;
    let job = {
        let (shared, pipeline, unfinished) = (shared.clone(), pipeline.clone(), pipelines.unfinished.clone());
        move || {
            create_and_settle(&shared, key, &pipeline);
            drop((shared, pipeline));
            let (count, finished) = &*unfinished;
            *lock(count) -= 1;
            finished.notify_all();
        }
    };
    match &pipelines.workers {
        Some(workers) => workers.spawn_fifo(job),
        None => job(),
    }
    Ok(pipeline)
}

fn create_and_settle(shared: &Arc<Shared>, key: (KernelId, Vec<u32>), pipeline: &Pipeline) {
    let (kernel, spec) = &key;
    let result = shared.pipelines.create(&shared.device, *kernel, spec, pipeline.layout);
    match &result {
        Ok(handle) if super::warm_up::applies(shared) => {
            // Only a head start: the real dispatch compiles the pipeline anyway.
            if let Err(e) = super::warm_up::submit(shared, *kernel, *handle, pipeline.layout) {
                log::warn!("no warm-up for {}: {e}", kernel.info().name);
            }
        }
        Ok(_) => {}
        // Forgotten, so that a later request tries again; waiters get the error.
        Err(_) => {
            lock(&shared.pipelines.pipelines).remove(&key);
        }
    }
    pipeline.settle(&result);
}

fn worker_pool(threads: usize) -> Option<rayon_core::ThreadPool> {
    let built = rayon_core::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("mvrefine-pipelines-{i}")).build();
    built.map_err(|e| log::warn!("no pipeline worker threads ({e}); pipelines are created while recording")).ok()
}

pub(crate) fn descriptor_type(kind: BindingKind) -> vk::DescriptorType {
    match kind {
        BindingKind::StorageBuffer => vk::DescriptorType::STORAGE_BUFFER,
        BindingKind::UniformBuffer => vk::DescriptorType::UNIFORM_BUFFER,
        BindingKind::UniformTexelBuffer | BindingKind::UniformTexelBuffer4 => vk::DescriptorType::UNIFORM_TEXEL_BUFFER,
    }
}
