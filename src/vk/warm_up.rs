//! Having lavapipe compile a new pipeline while the host goes on recording.
//!
//! Why: lavapipe (Mesa 22.3) compiles a compute pipeline with LLVM at its first
//! dispatch, on the queue's thread, not in `vkCreateComputePipelines`. Recorded into one
//! submission, a network's first forward would have the queue thread compile every
//! pipeline only after the submit. A dispatch of zero workgroups of each new pipeline,
//! submitted at once in its own command buffer by the worker that created it
//! (pipelines.rs), starts the compile on the queue thread while the others are still
//! being created and the host records (`mvrefine bench convs --startup`, README).
//!
//! The warm-up binds a small scratch buffer for every binding: the compiled variant
//! depends on the texel views' formats (the same as the real dispatch's) and on their
//! sizes (every buffer's is one that compiles alike: `driver_bytes` in buffer.rs), so
//! the real dispatch finds the warm-up's variant compiled.

use super::buffer::Buffer;
use super::context::{lock, Shared};
use super::recorder::{submit_commands, DescriptorWrites, Submission};
use crate::error::Result;
use crate::kernels::KernelId;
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

/// Submits a zero-workgroup dispatch of `pipeline` (the kernel `kernel`'s, with
/// `layout`) on its own; it is retired with the other submissions.
pub(crate) fn submit(shared: &Arc<Shared>, kernel: KernelId, pipeline: vk::Pipeline, layout: vk::PipelineLayout) -> Result<()> {
    let info = kernel.info();
    let Some(push_descriptor) = &shared.push_descriptor else { return Ok(()) };
    let scratch = Buffer::new(shared, SCRATCH_BYTES, MemoryLocation::GpuOnly, "pipeline warm-up")?;
    let buffers = vec![(&*scratch, SCRATCH_BYTES); info.bindings.len()];
    let descriptors = DescriptorWrites::new(info.bindings, &buffers)?;
    let push = vec![0u8; info.push_constant_size as usize];

    let device = &shared.device;
    // SAFETY: the pipeline, its layout and the scratch buffer stay alive until the
    // submission is retired.
    let (fence, cb) = submit_commands(shared, |cb| unsafe {
        device.cmd_bind_pipeline(cb, vk::PipelineBindPoint::COMPUTE, pipeline);
        push_descriptor.cmd_push_descriptor_set(cb, vk::PipelineBindPoint::COMPUTE, layout, 0, &descriptors.writes());
        if !push.is_empty() {
            device.cmd_push_constants(cb, layout, vk::ShaderStageFlags::COMPUTE, 0, &push);
        }
        device.cmd_dispatch(cb, 0, 0, 0);
        Ok(())
    })?;
    lock(&shared.in_flight).push(Submission::of_warm_up(fence, cb, scratch));
    shared.pipelines.count_warm_up();
    Ok(())
}
