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

use super::buffer::Buffer;
use super::context::{lock, Shared};
use super::pipelines::Pipeline;
use super::recorder::{begin_command_buffer, submit_with_fence, DescriptorWrites, Submission};
use crate::error::{Result, VkContext};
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
    let buffers = vec![(&*scratch, SCRATCH_BYTES); info.bindings.len()];
    let descriptors = DescriptorWrites::new(info.bindings, &buffers)?;
    let push = vec![0u8; info.push_constant_size as usize];

    let device = &shared.device;
    let cb = begin_command_buffer(shared)?;
    // SAFETY: a fresh command buffer recorded here only; the pipeline, its layout and
    // the scratch buffer stay alive until the submission is retired.
    let recorded = unsafe {
        device.cmd_bind_pipeline(cb, vk::PipelineBindPoint::COMPUTE, pipeline.pipeline);
        push_descriptor.cmd_push_descriptor_set(cb, vk::PipelineBindPoint::COMPUTE, pipeline.layout, 0, &descriptors.writes());
        if !push.is_empty() {
            device.cmd_push_constants(cb, pipeline.layout, vk::ShaderStageFlags::COMPUTE, 0, &push);
        }
        device.cmd_dispatch(cb, 0, 0, 0);
        device.end_command_buffer(cb).vk("vkEndCommandBuffer")
    };
    let fence = match recorded.and_then(|()| submit_with_fence(shared, cb)) {
        Ok(fence) => fence,
        Err(e) => {
            // SAFETY: never submitted, so the device never saw it.
            unsafe { device.free_command_buffers(*lock(&shared.command_pool), &[cb]) };
            return Err(e);
        }
    };
    lock(&shared.in_flight).push(Submission::of_warm_up(fence, cb, scratch));
    shared.pipelines.count_warm_up();
    Ok(())
}
