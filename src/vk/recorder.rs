//! The recorder: many dispatches for one submission, with the barriers that the
//! tracked per-buffer state calls for. Commands are kept on the host as they are
//! recorded and written into a command buffer at submit, once every pipeline they use
//! exists: new pipelines are created on worker threads meanwhile (pipelines.rs).
//! Results come back to the host only when a tensor is downloaded.

use super::buffer::{Access, AccessState, Buffer, Hazard, TexelFloats};
use super::context::{lock, Context, Shared};
use super::pipelines::{descriptor_type, Pipeline};
use crate::error::{mismatch, Error, Result, VkContext};
use crate::kernels::{BindingKind, KernelId, Specialization};
use crate::tensor::{DType, Tensor};
use ash::vk;
use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;

const QUERIES_PER_POOL: u32 = 1024;
const SETS_PER_POOL: u32 = 256;
/// Descriptors of each type a fallback pool holds (enough for SETS_PER_POOL sets of 8).
const DESCRIPTORS_PER_POOL: u32 = SETS_PER_POOL * 8;

/// Records commands for one submission. Only one recorder is open per context at a
/// time, because buffer state is tracked in recording order.
pub struct Recorder<'c> {
    shared: &'c Arc<Shared>,
    commands: Vec<Command>,
    /// Every buffer the commands use, kept alive until the submission finishes.
    keep: HashMap<u64, Arc<Buffer>>,
    descriptor_pools: Vec<vk::DescriptorPool>,
    query_pools: Vec<vk::QueryPool>,
    /// (kernel name, phase, index of its first timestamp) for profiled dispatches.
    spans: Vec<(&'static str, &'static str, u32)>,
    queries_used: u32,
    /// What the dispatches recorded now belong to, in the profile ([`Recorder::set_phase`]).
    phase: &'static str,
    /// Whether dispatches get timestamps (where the context profiles).
    timestamps: bool,
    dispatches: usize,
    /// The kernels recorded so far, each once, in order of first use.
    kernels: Vec<&'static str>,
    submitted: bool,
}

/// A command as recorded, written into the command buffer at submit.
enum Command {
    Barrier(Hazard),
    Dispatch { pipeline: Arc<Pipeline>, descriptors: Descriptors, push: Vec<u8>, groups: [u32; 3] },
    Copy { src: vk::Buffer, dst: vk::Buffer, bytes: u64 },
    ResetQueries(vk::QueryPool),
    Timestamp { pool: vk::QueryPool, index: u32 },
}

enum Descriptors {
    Push(DescriptorWrites),
    /// A set from the recorder's pools, written at record time.
    Set(vk::DescriptorSet),
}

/// A submitted command buffer and everything it uses.
pub(crate) struct Submission {
    fence: vk::Fence,
    cb: vk::CommandBuffer,
    keep: Vec<Arc<Buffer>>,
    descriptor_pools: Vec<vk::DescriptorPool>,
    query_pools: Vec<vk::QueryPool>,
    spans: Vec<(&'static str, &'static str, u32)>,
}

impl Context {
    /// Opens a recorder. Fails if another one is open.
    pub fn recorder(&self) -> Result<Recorder<'_>> {
        Recorder::new(&self.shared)
    }
}

impl<'c> Recorder<'c> {
    pub(crate) fn new(shared: &'c Arc<Shared>) -> Result<Recorder<'c>> {
        if shared.recording.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire).is_err() {
            return Err(Error::Internal("a Recorder is already open on this context; submit or drop it first".into()));
        }
        Ok(Recorder {
            shared,
            commands: Vec::new(),
            keep: HashMap::new(),
            descriptor_pools: Vec::new(),
            query_pools: Vec::new(),
            spans: Vec::new(),
            queries_used: 0,
            phase: "",
            timestamps: true,
            dispatches: 0,
            kernels: Vec::new(),
            submitted: false,
        })
    }

    pub fn device_info(&self) -> &super::DeviceInfo {
        &self.shared.info
    }

    pub(crate) fn shared(&self) -> &Arc<Shared> {
        self.shared
    }

    /// Number of dispatches recorded so far.
    pub fn dispatch_count(&self) -> usize {
        self.dispatches
    }

    /// The kernels recorded so far (each once, in order of first use): which variant
    /// an op picked.
    pub fn kernel_names(&self) -> &[&'static str] {
        &self.kernels
    }

    /// Records `kernel` over `groups` workgroups with `bindings` (in binding order) and
    /// `push` as its push constants.
    pub fn dispatch(&mut self, kernel: KernelId, bindings: &[&Tensor], push: &[u8], groups: [u32; 3]) -> Result<()> {
        self.dispatch_specialized(kernel, &Specialization::default(), bindings, push, groups)
    }

    /// As [`dispatch`](Self::dispatch), with values for the kernel's specialization
    /// constants (made for it by name, [`KernelId::specialize`]).
    pub fn dispatch_specialized(
        &mut self,
        kernel: KernelId,
        spec: &Specialization,
        bindings: &[&Tensor],
        push: &[u8],
        groups: [u32; 3],
    ) -> Result<()> {
        let info = kernel.info();
        let limits = &self.shared.info;
        if bindings.len() != info.bindings.len() {
            return Err(mismatch(info.name, "number of bindings", info.bindings.len(), bindings.len()));
        }
        if push.len() != info.push_constant_size as usize {
            return Err(mismatch(info.name, "push-constant bytes", info.push_constant_size, push.len()));
        }
        if spec.values().len() != info.spec_constants.len() || spec.kernel().is_some_and(|k| k != kernel) {
            let made_for = spec.kernel().map_or("no kernel", |k| k.info().name);
            return Err(mismatch(info.name, "specialization constants", format!("{} made for it", info.spec_constants.len()), format!("{} made for {made_for}", spec.values().len())));
        }
        for (axis, (&g, &max)) in groups.iter().zip(&limits.max_workgroup_count).enumerate() {
            if g == 0 || g > max {
                return Err(mismatch(info.name, &format!("workgroup count on axis {axis}"), format!("1..={max}"), g));
            }
        }
        for (tensor, binding) in bindings.iter().zip(info.bindings) {
            let texel = TexelFloats::of(binding.kind);
            if texel.is_some() {
                tensor.expect_dtype(info.name, DType::F32)?;
            }
            // The bytes the binding covers against the device's limit for its kind (a
            // texel view covers the buffer's whole texels).
            let (covered, limit, range) = match (texel, binding.kind) {
                (Some(t), _) => (tensor.buffer().driver_bytes / t.bytes() * t.bytes(), t.bytes() * limits.max_texel_buffer_elements, "texel-buffer range"),
                (None, BindingKind::UniformBuffer) => (tensor.bytes(), limits.max_uniform_buffer_range, "uniform-buffer range"),
                (None, _) => (tensor.bytes(), limits.max_storage_buffer_range, "storage-buffer range"),
            };
            if covered > limit {
                return Err(Error::TooLargeForBinding { op: info.name.into(), bytes: tensor.bytes(), limit, range });
            }
        }
        let pipeline = super::pipelines::request(self.shared, kernel, spec.values())?;

        // One access per distinct buffer (a buffer bound twice is read and written).
        let mut accesses: Vec<(&Arc<Buffer>, Access)> = Vec::new();
        for (tensor, binding) in bindings.iter().zip(info.bindings) {
            let buffer = tensor.buffer();
            match accesses.iter_mut().find(|(b, _)| b.id == buffer.id) {
                Some((_, a)) => {
                    a.reads |= binding.reads;
                    a.writes |= binding.writes;
                }
                None => accesses.push((
                    buffer,
                    Access { stage: vk::PipelineStageFlags::COMPUTE_SHADER, reads: binding.reads, writes: binding.writes },
                )),
            }
        }
        self.barrier_for(&accesses);

        let buffers: Vec<(&Buffer, u64)> = bindings.iter().map(|t| (&**t.buffer(), t.bytes())).collect();
        let writes = DescriptorWrites::new(info.bindings, &buffers)?;
        let descriptors = if self.shared.push_descriptor.is_some() && self.shared.pipelines.push_descriptors() {
            Descriptors::Push(writes)
        } else {
            let set = self.allocate_set(pipeline.set_layout)?;
            let writes: Vec<_> = writes.writes().into_iter().map(|w| w.dst_set(set)).collect();
            // SAFETY: the set is new, from this recorder's pool; the buffers are live.
            unsafe { self.shared.device.update_descriptor_sets(&writes, &[]) };
            Descriptors::Set(set)
        };
        let timed = self.timestamp()?;
        self.commands.push(Command::Dispatch { pipeline, descriptors, push: push.to_vec(), groups });
        if let Some(first) = timed {
            self.timestamp()?;
            self.spans.push((info.name, self.phase, first));
        }
        for t in bindings {
            self.keep.entry(t.buffer().id).or_insert_with(|| t.buffer().clone());
        }
        self.dispatches += 1;
        if !self.kernels.contains(&info.name) {
            self.kernels.push(info.name);
        }
        Ok(())
    }

    /// Records a buffer-to-buffer copy of `bytes` bytes (staging transfers).
    pub(crate) fn copy_buffer(&mut self, src: &Arc<Buffer>, dst: &Arc<Buffer>, bytes: u64) {
        let transfer = vk::PipelineStageFlags::TRANSFER;
        self.barrier_for(&[(src, Access { stage: transfer, reads: true, writes: false }), (dst, Access { stage: transfer, reads: false, writes: true })]);
        self.commands.push(Command::Copy { src: src.raw, dst: dst.raw, bytes });
        for b in [src, dst] {
            self.keep.entry(b.id).or_insert_with(|| b.clone());
        }
    }

    /// Updates the tracked state of each buffer and records one barrier covering all
    /// the hazards found, or none if there are none.
    fn barrier_for(&mut self, accesses: &[(&Arc<Buffer>, Access)]) {
        let mut hazard = Hazard::default();
        for (buffer, access) in accesses {
            hazard.merge(lock(&buffer.state).access(*access));
        }
        if !hazard.is_empty() {
            self.commands.push(Command::Barrier(hazard));
        }
    }

    fn allocate_set(&mut self, layout: vk::DescriptorSetLayout) -> Result<vk::DescriptorSet> {
        let device = &self.shared.device;
        let layouts = [layout];
        if let Some(&pool) = self.descriptor_pools.last() {
            let info = vk::DescriptorSetAllocateInfo::default().descriptor_pool(pool).set_layouts(&layouts);
            // SAFETY: pool and layout are live; the pool is used by this recorder only.
            match unsafe { device.allocate_descriptor_sets(&info) } {
                Ok(sets) => return Ok(sets[0]),
                Err(vk::Result::ERROR_OUT_OF_POOL_MEMORY | vk::Result::ERROR_FRAGMENTED_POOL) => {}
                Err(result) => return Err(Error::Vulkan { call: "vkAllocateDescriptorSets", result }),
            }
        }
        let sizes = [
            vk::DescriptorPoolSize { ty: vk::DescriptorType::STORAGE_BUFFER, descriptor_count: DESCRIPTORS_PER_POOL },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::UNIFORM_BUFFER, descriptor_count: DESCRIPTORS_PER_POOL },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::UNIFORM_TEXEL_BUFFER, descriptor_count: DESCRIPTORS_PER_POOL },
        ];
        let info = vk::DescriptorPoolCreateInfo::default().max_sets(SETS_PER_POOL).pool_sizes(&sizes);
        let pool = unsafe { device.create_descriptor_pool(&info, None) }.vk("vkCreateDescriptorPool")?;
        self.descriptor_pools.push(pool);
        let info = vk::DescriptorSetAllocateInfo::default().descriptor_pool(pool).set_layouts(&layouts);
        Ok(unsafe { device.allocate_descriptor_sets(&info) }.vk("vkAllocateDescriptorSets")?[0])
    }

    /// Records a timestamp where profiling is on; returns its query index.
    /// Names the part of the work the next dispatches belong to (e.g. `encoder`): the
    /// profile adds their times up per phase as well as per kernel.
    pub fn set_phase(&mut self, phase: &'static str) {
        self.phase = phase;
    }

    /// Turns the timestamps around dispatches off (or on again) for this recorder, where
    /// the context profiles: timed runs of a benchmark leave them out.
    pub fn set_timestamps(&mut self, on: bool) {
        self.timestamps = on;
    }

    fn timestamp(&mut self) -> Result<Option<u32>> {
        if self.shared.profile.is_none() || !self.timestamps {
            return Ok(None);
        }
        if self.queries_used == self.query_pools.len() as u32 * QUERIES_PER_POOL {
            let info = vk::QueryPoolCreateInfo::default().query_type(vk::QueryType::TIMESTAMP).query_count(QUERIES_PER_POOL);
            // SAFETY: valid create info; the new pool is reset before its first use.
            let pool = unsafe { self.shared.device.create_query_pool(&info, None) }.vk("vkCreateQueryPool")?;
            self.commands.push(Command::ResetQueries(pool));
            self.query_pools.push(pool);
        }
        let index = self.queries_used;
        let pool = self.query_pools[(index / QUERIES_PER_POOL) as usize];
        self.commands.push(Command::Timestamp { pool, index: index % QUERIES_PER_POOL });
        self.queries_used += 1;
        Ok(Some(index))
    }

    /// Waits for the pipelines the commands use, writes the commands into a command
    /// buffer and submits it. Does not wait for the device: downloads do.
    pub fn submit(mut self) -> Result<()> {
        // Waited for before the command pool is locked: a worker takes that lock for its
        // pipeline's warm-up before the pipeline counts as created.
        let started = std::time::Instant::now();
        for command in &self.commands {
            if let Command::Dispatch { pipeline, .. } = command {
                pipeline.handle()?;
            }
        }
        log::debug!("submit: {} commands, {:.1} ms waiting for their pipelines", self.commands.len(), started.elapsed().as_secs_f64() * 1e3);
        let (fence, cb) = submit_commands(self.shared, |cb| self.write_commands(cb))?;
        self.submitted = true;
        let submission = Submission {
            fence,
            cb,
            keep: std::mem::take(&mut self.keep).into_values().collect(),
            descriptor_pools: std::mem::take(&mut self.descriptor_pools),
            query_pools: std::mem::take(&mut self.query_pools),
            spans: std::mem::take(&mut self.spans),
        };
        lock(&self.shared.in_flight).push(submission);
        // Release what earlier submissions held, if they are done.
        self.shared.retire(false)
    }

    /// Writes the recorded commands into `cb`, then a barrier that makes every write
    /// available to the host (downloads read straight from mapped memory).
    fn write_commands(&self, cb: vk::CommandBuffer) -> Result<()> {
        let device = &self.shared.device;
        // SAFETY: `cb` is recording; pipelines, layouts, sets, query pools and buffers
        // are live and kept alive (pipelines by the context, the rest by the
        // submission) until it finishes.
        unsafe {
            for command in &self.commands {
                match command {
                    Command::Barrier(h) => {
                        let barrier = [vk::MemoryBarrier::default().src_access_mask(h.src_access).dst_access_mask(h.dst_access)];
                        device.cmd_pipeline_barrier(cb, h.src_stage, h.dst_stage, vk::DependencyFlags::empty(), &barrier, &[], &[]);
                    }
                    Command::Dispatch { pipeline, descriptors, push, groups } => {
                        // Created already (submit waited): no wait here.
                        device.cmd_bind_pipeline(cb, vk::PipelineBindPoint::COMPUTE, pipeline.handle()?);
                        match (descriptors, &self.shared.push_descriptor) {
                            (Descriptors::Push(writes), Some(pd)) => {
                                pd.cmd_push_descriptor_set(cb, vk::PipelineBindPoint::COMPUTE, pipeline.layout, 0, &writes.writes());
                            }
                            (Descriptors::Set(set), _) => {
                                device.cmd_bind_descriptor_sets(cb, vk::PipelineBindPoint::COMPUTE, pipeline.layout, 0, &[*set], &[]);
                            }
                            (Descriptors::Push(_), None) => unreachable!("push descriptors are recorded only where the device has them"),
                        }
                        if !push.is_empty() {
                            device.cmd_push_constants(cb, pipeline.layout, vk::ShaderStageFlags::COMPUTE, 0, push);
                        }
                        device.cmd_dispatch(cb, groups[0], groups[1], groups[2]);
                    }
                    Command::Copy { src, dst, bytes } => {
                        let region = [vk::BufferCopy { src_offset: 0, dst_offset: 0, size: *bytes }];
                        device.cmd_copy_buffer(cb, *src, *dst, &region);
                    }
                    Command::ResetQueries(pool) => device.cmd_reset_query_pool(cb, *pool, 0, QUERIES_PER_POOL),
                    Command::Timestamp { pool, index } => {
                        device.cmd_write_timestamp(cb, vk::PipelineStageFlags::BOTTOM_OF_PIPE, *pool, *index);
                    }
                }
            }
            let to_host = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ)];
            device.cmd_pipeline_barrier(
                cb,
                vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &to_host,
                &[],
                &[],
            );
        }
        Ok(())
    }
}

/// Records a primary command buffer from the context's pool with `record`, submits it
/// with a new fence and returns both; the pool stays locked while recording, since
/// pipeline workers submit warm-ups from other threads. On failure nothing is left.
pub(crate) fn submit_commands(shared: &Shared, record: impl FnOnce(vk::CommandBuffer) -> Result<()>) -> Result<(vk::Fence, vk::CommandBuffer)> {
    let device = &shared.device;
    let pool = lock(&shared.command_pool);
    let info = vk::CommandBufferAllocateInfo::default().command_pool(*pool).level(vk::CommandBufferLevel::PRIMARY).command_buffer_count(1);
    // SAFETY: the pool is externally synchronised by its lock, held until the command
    // buffer is ended (or freed).
    let cb = unsafe { device.allocate_command_buffers(&info) }.vk("vkAllocateCommandBuffers")?[0];
    let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
    let recorded = unsafe { device.begin_command_buffer(cb, &begin) }
        .vk("vkBeginCommandBuffer")
        .and_then(|()| record(cb))
        .and_then(|()| unsafe { device.end_command_buffer(cb) }.vk("vkEndCommandBuffer"));
    let fence = recorded.and_then(|()| {
        // SAFETY: valid create info on a live device.
        unsafe { device.create_fence(&vk::FenceCreateInfo::default(), None) }.vk("vkCreateFence")
    });
    let submitted = fence.and_then(|fence| {
        let cbs = [cb];
        let submit = [vk::SubmitInfo::default().command_buffers(&cbs)];
        let queue = lock(&shared.queue);
        // SAFETY: the command buffer is complete and the queue is externally synchronised by its lock.
        match unsafe { device.queue_submit(*queue, &submit, fence) } {
            Ok(()) => Ok(fence),
            Err(result) => {
                unsafe { device.destroy_fence(fence, None) };
                Err(Error::Vulkan { call: "vkQueueSubmit", result })
            }
        }
    });
    match submitted {
        Ok(fence) => Ok((fence, cb)),
        Err(e) => {
            // SAFETY: never submitted, so the device never saw it.
            unsafe { device.free_command_buffers(*pool, &[cb]) };
            Err(e)
        }
    }
}

/// One dispatch's descriptors: each binding's buffer, whole as a storage buffer or
/// through its texel view, as `vk::WriteDescriptorSet`s for a push or a set update.
pub(crate) struct DescriptorWrites {
    bindings: &'static [crate::kernels::BindingInfo],
    buffer_infos: Vec<[vk::DescriptorBufferInfo; 1]>,
    texel_views: Vec<[vk::BufferView; 1]>,
}

impl DescriptorWrites {
    /// `buffers`: each binding's buffer and the bytes of it a storage binding covers.
    pub fn new(bindings: &'static [crate::kernels::BindingInfo], buffers: &[(&Buffer, u64)]) -> Result<DescriptorWrites> {
        let buffer_infos = buffers.iter().map(|&(b, range)| [vk::DescriptorBufferInfo { buffer: b.raw, offset: 0, range }]).collect();
        let texel_views = buffers
            .iter()
            .zip(bindings)
            .map(|(&(b, _), binding)| Ok([match TexelFloats::of(binding.kind) {
                Some(texel) => b.texel_view(texel)?,
                None => vk::BufferView::null(),
            }]))
            .collect::<Result<_>>()?;
        Ok(DescriptorWrites { bindings, buffer_infos, texel_views })
    }

    pub fn writes(&self) -> Vec<vk::WriteDescriptorSet<'_>> {
        self.buffer_infos
            .iter()
            .zip(&self.texel_views)
            .zip(self.bindings)
            .map(|((bi, view), b)| {
                let write = vk::WriteDescriptorSet::default().dst_binding(b.binding).descriptor_type(descriptor_type(b.kind));
                if TexelFloats::of(b.kind).is_some() { write.texel_buffer_view(view) } else { write.buffer_info(bi) }
            })
            .collect()
    }
}

impl Drop for Recorder<'_> {
    fn drop(&mut self) {
        if !self.submitted {
            // Abandoned: the tracked state of the buffers it touched describes commands
            // that never ran, so make their next use wait for everything.
            for buffer in self.keep.values() {
                *lock(&buffer.state) = AccessState {
                    last_write: Some((vk::PipelineStageFlags::ALL_COMMANDS, vk::AccessFlags::MEMORY_WRITE)),
                    visible_to: vk::PipelineStageFlags::empty(),
                    reads_since_write: vk::PipelineStageFlags::ALL_COMMANDS,
                };
            }
            let device = &self.shared.device;
            // SAFETY: nothing was submitted, so the device never saw these objects.
            unsafe {
                for p in self.descriptor_pools.drain(..) {
                    device.destroy_descriptor_pool(p, None);
                }
                for q in self.query_pools.drain(..) {
                    device.destroy_query_pool(q, None);
                }
            }
        }
        self.shared.recording.store(false, Ordering::Release);
    }
}

impl Submission {
    /// A warm-up's submission (warm_up.rs): its command buffer and scratch buffer.
    pub(crate) fn of_warm_up(fence: vk::Fence, cb: vk::CommandBuffer, scratch: Arc<Buffer>) -> Submission {
        Submission { fence, cb, keep: vec![scratch], descriptor_pools: Vec::new(), query_pools: Vec::new(), spans: Vec::new() }
    }

    /// Finishes the submission if it is done (or, with `wait`, once it is): adds its
    /// timestamps to the profile and frees what it held. Returns it back if still running.
    pub(crate) fn finish(self, shared: &Shared, wait: bool) -> Result<Option<Submission>> {
        let device = &shared.device;
        // SAFETY: the fence belongs to this device.
        unsafe {
            if !wait && !device.get_fence_status(self.fence).vk("vkGetFenceStatus")? {
                return Ok(Some(self));
            }
            device.wait_for_fences(&[self.fence], true, u64::MAX).vk("vkWaitForFences")?;
        }
        if let (Some(profile), Some(period)) = (&shared.profile, shared.info.timestamp_period_ns) {
            let mask = if shared.info.timestamp_valid_bits >= 64 { u64::MAX } else { (1u64 << shared.info.timestamp_valid_bits) - 1 };
            let used = self.spans.last().map_or(0, |s| s.2 + 2);
            let mut ticks = vec![0u64; used as usize];
            for (p, pool) in self.query_pools.iter().enumerate() {
                let start = p as u32 * QUERIES_PER_POOL;
                let count = used.saturating_sub(start).min(QUERIES_PER_POOL);
                if count > 0 {
                    let out = &mut ticks[start as usize..(start + count) as usize];
                    // SAFETY: these queries were written by the finished command buffer.
                    unsafe { device.get_query_pool_results(*pool, 0, out, vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT) }
                        .vk("vkGetQueryPoolResults")?;
                }
            }
            let mut table = lock(profile);
            for (name, phase, first) in &self.spans {
                let (a, b) = (ticks[*first as usize] & mask, ticks[*first as usize + 1] & mask);
                table.add(name, phase, b.wrapping_sub(a) as f64 * f64::from(period));
            }
        }
        // SAFETY: the device has finished with all of these.
        unsafe {
            device.destroy_fence(self.fence, None);
            let pool = lock(&shared.command_pool);
            device.free_command_buffers(*pool, &[self.cb]);
            drop(pool);
            for p in &self.descriptor_pools {
                device.destroy_descriptor_pool(*p, None);
            }
            for q in &self.query_pools {
                device.destroy_query_pool(*q, None);
            }
        }
        drop(self.keep);
        Ok(None)
    }
}
