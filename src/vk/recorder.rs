//! The recorder: many dispatches in one command buffer, with the barriers that the
//! tracked per-buffer state calls for, submitted once. Results come back to the host
//! only when a tensor is downloaded.

use super::buffer::{Access, AccessState, Buffer, Hazard, TexelFloats};
use super::context::{lock, Context, Shared};
use super::pipelines::descriptor_type;
use crate::error::{mismatch, Error, Result, VkContext};
use crate::kernels::KernelId;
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
    cb: vk::CommandBuffer,
    /// Every buffer the commands use, kept alive until the submission finishes.
    keep: HashMap<u64, Arc<Buffer>>,
    descriptor_pools: Vec<vk::DescriptorPool>,
    query_pools: Vec<vk::QueryPool>,
    /// (kernel name, index of its first timestamp) for profiled dispatches.
    spans: Vec<(&'static str, u32)>,
    queries_used: u32,
    dispatches: usize,
    /// The kernels recorded so far, each once, in order of first use.
    kernels: Vec<&'static str>,
    submitted: bool,
}

/// A submitted command buffer and everything it uses.
pub(crate) struct Submission {
    fence: vk::Fence,
    cb: vk::CommandBuffer,
    keep: Vec<Arc<Buffer>>,
    descriptor_pools: Vec<vk::DescriptorPool>,
    query_pools: Vec<vk::QueryPool>,
    spans: Vec<(&'static str, u32)>,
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
            return Err(Error::Invalid("a Recorder is already open on this context; submit or drop it first".into()));
        }
        match begin_command_buffer(shared) {
            Ok(cb) => Ok(Recorder {
                shared,
                cb,
                keep: HashMap::new(),
                descriptor_pools: Vec::new(),
                query_pools: Vec::new(),
                spans: Vec::new(),
                queries_used: 0,
                dispatches: 0,
                kernels: Vec::new(),
                submitted: false,
            }),
            Err(e) => {
                shared.recording.store(false, Ordering::Release);
                Err(e)
            }
        }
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
        self.dispatch_specialized(kernel, &[], bindings, push, groups)
    }

    /// As [`dispatch`](Self::dispatch), with values for the kernel's specialization
    /// constants (in the order of `KernelInfo::spec_constants`).
    pub fn dispatch_specialized(
        &mut self,
        kernel: KernelId,
        spec: &[u32],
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
        if spec.len() != info.spec_constants.len() {
            return Err(mismatch(info.name, "specialization constants", info.spec_constants.len(), spec.len()));
        }
        for (axis, (&g, &max)) in groups.iter().zip(&limits.max_workgroup_count).enumerate() {
            if g == 0 || g > max {
                return Err(mismatch(info.name, &format!("workgroup count on axis {axis}"), format!("1..={max}"), g));
            }
        }
        for (tensor, binding) in bindings.iter().zip(info.bindings) {
            if let Some(texel) = TexelFloats::of(binding.kind) {
                tensor.expect_dtype(info.name, DType::F32)?;
                if tensor.buffer().driver_bytes / texel.bytes() > limits.max_texel_buffer_elements {
                    let limit = texel.bytes() * limits.max_texel_buffer_elements;
                    return Err(Error::TooLargeForBinding { op: info.name.into(), bytes: tensor.bytes(), limit });
                }
            } else if tensor.bytes() > limits.max_storage_buffer_range {
                return Err(Error::TooLargeForBinding { op: info.name.into(), bytes: tensor.bytes(), limit: limits.max_storage_buffer_range });
            }
        }
        let (pipeline, created) = self.shared.pipelines.get(&self.shared.device, &self.shared.info, kernel, spec)?;
        if created && super::warm_up::applies(self.shared) {
            // Only a head start: the real dispatch compiles the pipeline anyway.
            if let Err(e) = super::warm_up::submit(self.shared, kernel, &pipeline) {
                log::warn!("no warm-up for {}: {e}", info.name);
            }
        }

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

        let device = &self.shared.device;
        let buffers: Vec<(&Buffer, u64)> = bindings.iter().map(|t| (&**t.buffer(), t.bytes())).collect();
        let descriptors = DescriptorWrites::new(info.bindings, &buffers)?;
        let writes = descriptors.writes();
        // SAFETY: the command buffer is recording; pipeline, layout and buffers are live
        // and kept alive (pipelines by the context, buffers by `keep`) until it finishes.
        unsafe {
            device.cmd_bind_pipeline(self.cb, vk::PipelineBindPoint::COMPUTE, pipeline.pipeline);
            match &self.shared.push_descriptor {
                Some(pd) if self.shared.pipelines.push_descriptors() => {
                    pd.cmd_push_descriptor_set(self.cb, vk::PipelineBindPoint::COMPUTE, pipeline.layout, 0, &writes);
                }
                _ => {
                    let set = self.allocate_set(pipeline.set_layout)?;
                    let writes: Vec<_> = writes.into_iter().map(|w| w.dst_set(set)).collect();
                    device.update_descriptor_sets(&writes, &[]);
                    device.cmd_bind_descriptor_sets(self.cb, vk::PipelineBindPoint::COMPUTE, pipeline.layout, 0, &[set], &[]);
                }
            }
            if !push.is_empty() {
                device.cmd_push_constants(self.cb, pipeline.layout, vk::ShaderStageFlags::COMPUTE, 0, push);
            }
            let timed = self.timestamp()?;
            device.cmd_dispatch(self.cb, groups[0], groups[1], groups[2]);
            if let Some(first) = timed {
                self.timestamp()?;
                self.spans.push((info.name, first));
            }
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
        let region = [vk::BufferCopy { src_offset: 0, dst_offset: 0, size: bytes }];
        // SAFETY: recording command buffer; both buffers are kept alive below.
        unsafe { self.shared.device.cmd_copy_buffer(self.cb, src.raw, dst.raw, &region) };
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
        if hazard.is_empty() {
            return;
        }
        let barrier = [vk::MemoryBarrier::default().src_access_mask(hazard.src_access).dst_access_mask(hazard.dst_access)];
        // SAFETY: recording command buffer.
        unsafe {
            self.shared.device.cmd_pipeline_barrier(
                self.cb,
                hazard.src_stage,
                hazard.dst_stage,
                vk::DependencyFlags::empty(),
                &barrier,
                &[],
                &[],
            )
        };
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

    /// Writes a timestamp where profiling is on; returns its query index.
    fn timestamp(&mut self) -> Result<Option<u32>> {
        if self.shared.profile.is_none() {
            return Ok(None);
        }
        let device = &self.shared.device;
        if self.queries_used == self.query_pools.len() as u32 * QUERIES_PER_POOL {
            let info = vk::QueryPoolCreateInfo::default().query_type(vk::QueryType::TIMESTAMP).query_count(QUERIES_PER_POOL);
            // SAFETY: valid create info; the new pool is reset before its first use.
            let pool = unsafe { device.create_query_pool(&info, None) }.vk("vkCreateQueryPool")?;
            unsafe { device.cmd_reset_query_pool(self.cb, pool, 0, QUERIES_PER_POOL) };
            self.query_pools.push(pool);
        }
        let index = self.queries_used;
        let pool = self.query_pools[(index / QUERIES_PER_POOL) as usize];
        unsafe { device.cmd_write_timestamp(self.cb, vk::PipelineStageFlags::BOTTOM_OF_PIPE, pool, index % QUERIES_PER_POOL) };
        self.queries_used += 1;
        Ok(Some(index))
    }

    /// Ends the command buffer and submits it. Does not wait: downloads do.
    pub fn submit(mut self) -> Result<()> {
        let device = &self.shared.device;
        // Make every write of this submission available to the host, for downloads
        // straight from mapped memory.
        let to_host = [vk::MemoryBarrier::default()
            .src_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::TRANSFER_WRITE)
            .dst_access_mask(vk::AccessFlags::HOST_READ)];
        unsafe {
            device.cmd_pipeline_barrier(
                self.cb,
                vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &to_host,
                &[],
                &[],
            );
            device.end_command_buffer(self.cb).vk("vkEndCommandBuffer")?;
        };
        let fence = submit_with_fence(self.shared, self.cb)?;
        self.submitted = true;
        let submission = Submission {
            fence,
            cb: self.cb,
            keep: std::mem::take(&mut self.keep).into_values().collect(),
            descriptor_pools: std::mem::take(&mut self.descriptor_pools),
            query_pools: std::mem::take(&mut self.query_pools),
            spans: std::mem::take(&mut self.spans),
        };
        lock(&self.shared.in_flight).push(submission);
        // Release what earlier submissions held, if they are done.
        self.shared.retire(false)
    }
}

/// A primary command buffer from the context's pool, begun for one submission.
pub(crate) fn begin_command_buffer(shared: &Shared) -> Result<vk::CommandBuffer> {
    let pool = lock(&shared.command_pool);
    let info = vk::CommandBufferAllocateInfo::default().command_pool(*pool).level(vk::CommandBufferLevel::PRIMARY).command_buffer_count(1);
    // SAFETY: the pool is externally synchronised by its lock.
    let cb = unsafe { shared.device.allocate_command_buffers(&info) }.vk("vkAllocateCommandBuffers")?[0];
    let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
    // SAFETY: a fresh command buffer; on failure it goes back to the pool still locked.
    if let Err(result) = unsafe { shared.device.begin_command_buffer(cb, &begin) } {
        unsafe { shared.device.free_command_buffers(*pool, &[cb]) };
        return Err(Error::Vulkan { call: "vkBeginCommandBuffer", result });
    }
    Ok(cb)
}

/// Submits the ended command buffer `cb` with a new fence, returned; the caller keeps
/// `cb` (and frees it itself if this fails).
pub(crate) fn submit_with_fence(shared: &Shared, cb: vk::CommandBuffer) -> Result<vk::Fence> {
    let device = &shared.device;
    // SAFETY: valid create info on a live device.
    let fence = unsafe { device.create_fence(&vk::FenceCreateInfo::default(), None) }.vk("vkCreateFence")?;
    let cbs = [cb];
    let submit = [vk::SubmitInfo::default().command_buffers(&cbs)];
    let queue = lock(&shared.queue);
    // SAFETY: the command buffer is complete and the queue is externally synchronised by its lock.
    let submitted = unsafe { device.queue_submit(*queue, &submit, fence) };
    drop(queue);
    if let Err(result) = submitted {
        unsafe { device.destroy_fence(fence, None) };
        return Err(Error::Vulkan { call: "vkQueueSubmit", result });
    }
    Ok(fence)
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
                let pool = lock(&self.shared.command_pool);
                device.free_command_buffers(*pool, &[self.cb]);
                drop(pool);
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
            let used = self.spans.last().map_or(0, |s| s.1 + 2);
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
            for (name, first) in &self.spans {
                let (a, b) = (ticks[*first as usize] & mask, ticks[*first as usize + 1] & mask);
                table.add(name, b.wrapping_sub(a) as f64 * f64::from(period));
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
