//! Having lavapipe compile a new pipeline while the host goes on recording.
//!
//! Why: lavapipe (Mesa 22.3) compiles a compute pipeline with LLVM at its first
//! dispatch, on the queue's thread, not in `vkCreateComputePipelines`. Recorded into one
//! submission, a network's first forward specializes and creates every pipeline on the
//! host thread and only then has the queue thread compile them all, one core idle at a
//! time. A dispatch of zero workgroups of each new pipeline, submitted at once in its
//! own command buffer, starts the compile on the queue thread while the host
//! specializes and creates the next ones (`mvrefine bench convs --startup`, README).
//!
//! The warm-up binds a small scratch buffer for every binding: the compiled variant
//! depends on the texel views' formats (the same as the real dispatch's) and on their
//! sizes (every buffer's is one that compiles alike: `driver_bytes` in buffer.rs), so
//! the real dispatch finds the warm-up's variant compiled.

use super::buffer::{Buffer, TexelFloats};
use super::context::{lock, Shared};
use super::pipelines::{descriptor_type, Pipeline};
use super::recorder::Submission;
use crate::error::{Error, Result, VkContext};
use crate::kernels::{BindingKind, KernelId};
use ash::vk;
use gpu_allocator::MemoryLocation;
use std::sync::Arc;

/// Bytes of the scratch buffer a warm-up binds (nothing reads it: no workgroup runs).
const SCRATCH_BYTES: u64 = 256;

/// Whether new pipelines get a warm-up on this device: CPU devices with push
/// descriptors (lavapipe), unless `MVREFINE_WARM_UP` says otherwise.
pub(crate) fn applies(shared: &Shared) -> bool {
    let wanted = shared.options.warm_up.unwrap_or(shared.info.device_type == vk::PhysicalDeviceType::CPU);
    wanted && shared.push_descriptor.is_some() && shared.pipelines.push_descriptors()
}

/// Submits a zero-workgroup dispatch of `pipeline` (the kernel `kernel`'s) on its own;
/// it is retired with the other submissions.
pub(crate) fn submit(shared: &Arc<Shared>, kernel: KernelId, pipeline: &Pipeline) -> Result<()> {
    let info = kernel.info();
    let Some(push_descriptor) = &shared.push_descriptor else { return Ok(()) };
    if info.bindings.iter().any(|b| b.kind == BindingKind::UniformBuffer) {
        return Ok(());
    }
    let scratch = Buffer::new(shared, SCRATCH_BYTES, MemoryLocation::GpuOnly, "pipeline warm-up")?;
    let buffer_info = [vk::DescriptorBufferInfo { buffer: scratch.raw, offset: 0, range: SCRATCH_BYTES }];
    let views: Vec<[vk::BufferView; 1]> = info
        .bindings
        .iter()
        .map(|b| Ok([match TexelFloats::of(b.kind) {
            Some(texel) => scratch.texel_view(texel)?,
            None => vk::BufferView::null(),
        }]))
        .collect::<Result<_>>()?;
    let writes: Vec<vk::WriteDescriptorSet> = info
        .bindings
        .iter()
        .zip(&views)
        .map(|(b, view)| {
            let write = vk::WriteDescriptorSet::default().dst_binding(b.binding).descriptor_type(descriptor_type(b.kind));
            if TexelFloats::of(b.kind).is_some() { write.texel_buffer_view(view) } else { write.buffer_info(&buffer_info) }
        })
        .collect();
    let push = vec![0u8; info.push_constant_size as usize];

    let device = &shared.device;
    let allocate = vk::CommandBufferAllocateInfo::default()
        .command_pool(*lock(&shared.command_pool))
        .level(vk::CommandBufferLevel::PRIMARY)
        .command_buffer_count(1);
    let pool = lock(&shared.command_pool);
    // SAFETY: the pool is externally synchronised by its lock.
    let cb = unsafe { device.allocate_command_buffers(&allocate) }.vk("vkAllocateCommandBuffers")?[0];
    drop(pool);
    // SAFETY: a fresh command buffer recorded here only; the pipeline, its layout and
    // the scratch buffer stay alive until the submission is retired.
    let fence = unsafe {
        let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        device.begin_command_buffer(cb, &begin).vk("vkBeginCommandBuffer")?;
        device.cmd_bind_pipeline(cb, vk::PipelineBindPoint::COMPUTE, pipeline.pipeline);
        push_descriptor.cmd_push_descriptor_set(cb, vk::PipelineBindPoint::COMPUTE, pipeline.layout, 0, &writes);
        if !push.is_empty() {
            device.cmd_push_constants(cb, pipeline.layout, vk::ShaderStageFlags::COMPUTE, 0, &push);
        }
        device.cmd_dispatch(cb, 0, 0, 0);
        device.end_command_buffer(cb).vk("vkEndCommandBuffer")?;
        device.create_fence(&vk::FenceCreateInfo::default(), None).vk("vkCreateFence")?
    };
    let cbs = [cb];
    let submit = [vk::SubmitInfo::default().command_buffers(&cbs)];
    let queue = lock(&shared.queue);
    // SAFETY: the command buffer is complete and the queue is externally synchronised by its lock.
    let submitted = unsafe { device.queue_submit(*queue, &submit, fence) };
    drop(queue);
    if let Err(result) = submitted {
        // SAFETY: never submitted, so the device never saw them.
        unsafe {
            device.destroy_fence(fence, None);
            device.free_command_buffers(*lock(&shared.command_pool), &[cb]);
        }
        return Err(Error::Vulkan { call: "vkQueueSubmit", result });
    }
    lock(&shared.in_flight).push(Submission::of_warm_up(fence, cb, scratch));
    shared.pipelines.count_warm_up();
    Ok(())
}
