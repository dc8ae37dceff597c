//! Device buffers: a `VkBuffer` on memory suballocated by gpu-allocator, plus the
//! access state that the recorder derives barriers from.

use super::context::{lock, Shared};
use crate::error::{Error, Result, VkContext};
use crate::kernels::BindingKind;
use ash::vk;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use gpu_allocator::MemoryLocation;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

/// How the last commands touched a buffer, in recording order.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct AccessState {
    /// Stage and access of the last write not yet followed by another write.
    pub last_write: Option<(vk::PipelineStageFlags, vk::AccessFlags)>,
    /// Stages whose reads already see `last_write` (a barrier made it visible).
    pub visible_to: vk::PipelineStageFlags,
    /// Stages that read the buffer since `last_write`: a new write must wait for them.
    pub reads_since_write: vk::PipelineStageFlags,
}

/// What one command does to a buffer.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Access {
    pub stage: vk::PipelineStageFlags,
    pub reads: bool,
    pub writes: bool,
}

/// The barrier one access needs (merged across a command's buffers by the recorder).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Hazard {
    pub src_stage: vk::PipelineStageFlags,
    pub dst_stage: vk::PipelineStageFlags,
    pub src_access: vk::AccessFlags,
    pub dst_access: vk::AccessFlags,
}

impl Hazard {
    pub fn merge(&mut self, other: Hazard) {
        self.src_stage |= other.src_stage;
        self.dst_stage |= other.dst_stage;
        self.src_access |= other.src_access;
        self.dst_access |= other.dst_access;
    }

    pub fn is_empty(&self) -> bool {
        self.src_stage.is_empty()
    }
}

/// A shader's reads: storage and texel buffers (SHADER_READ) and uniform buffers
/// (UNIFORM_READ, which SHADER_READ does not cover).
fn read_access(stage: vk::PipelineStageFlags) -> vk::AccessFlags {
    if stage == vk::PipelineStageFlags::TRANSFER { vk::AccessFlags::TRANSFER_READ } else { vk::AccessFlags::SHADER_READ | vk::AccessFlags::UNIFORM_READ }
}

fn write_access(stage: vk::PipelineStageFlags) -> vk::AccessFlags {
    if stage == vk::PipelineStageFlags::TRANSFER { vk::AccessFlags::TRANSFER_WRITE } else { vk::AccessFlags::SHADER_WRITE }
}

impl AccessState {
    /// Updates the state for `access` and returns the barrier it needs first:
    /// read-after-write (make the write visible), write-after-read (wait for the
    /// reads), write-after-write (order the writes).
    pub fn access(&mut self, access: Access) -> Hazard {
        let mut hazard = Hazard::default();
        if access.reads {
            if let Some((stage, acc)) = self.last_write {
                if !self.visible_to.contains(access.stage) {
                    hazard.merge(Hazard { src_stage: stage, dst_stage: access.stage, src_access: acc, dst_access: read_access(access.stage) });
                }
            }
        }
        if access.writes {
            if !self.reads_since_write.is_empty() {
                // An execution dependency is enough for write-after-read.
                hazard.merge(Hazard {
                    src_stage: self.reads_since_write,
                    dst_stage: access.stage,
                    src_access: vk::AccessFlags::empty(),
                    dst_access: vk::AccessFlags::empty(),
                });
            }
            if let Some((stage, acc)) = self.last_write {
                hazard.merge(Hazard { src_stage: stage, dst_stage: access.stage, src_access: acc, dst_access: write_access(access.stage) });
            }
            *self = AccessState {
                last_write: Some((access.stage, write_access(access.stage))),
                visible_to: vk::PipelineStageFlags::empty(),
                reads_since_write: vk::PipelineStageFlags::empty(),
            };
        } else if access.reads {
            self.visible_to |= access.stage;
            self.reads_since_write |= access.stage;
        }
        hazard
    }
}

/// Floats a texel of a buffer view.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum TexelFloats {
    One,
    Four,
}

impl TexelFloats {
    pub const ALL: [TexelFloats; 2] = [TexelFloats::One, TexelFloats::Four];

    /// The view a binding of this kind reads through, if it is a texel buffer.
    pub fn of(kind: BindingKind) -> Option<TexelFloats> {
        match kind {
            BindingKind::UniformTexelBuffer => Some(TexelFloats::One),
            BindingKind::UniformTexelBuffer4 => Some(TexelFloats::Four),
            BindingKind::StorageBuffer | BindingKind::UniformBuffer => None,
        }
    }

    pub fn bytes(self) -> u64 {
        match self {
            TexelFloats::One => 4,
            TexelFloats::Four => 16,
        }
    }

    fn format(self) -> vk::Format {
        match self {
            TexelFloats::One => vk::Format::R32_SFLOAT,
            TexelFloats::Four => vk::Format::R32G32B32A32_SFLOAT,
        }
    }
}

/// The size the driver is told: `bytes`, or a little more where lavapipe would compile
/// a kernel differently for it. llvmpipe keys a compiled kernel on each texel-read
/// buffer's size being a power of two (`pot_width`) and on bits 8..15 of its view's byte
/// range being zero (`level_zero_only`, read from a union that the range shares), so
/// one kernel could compile up to four times as the sizes it meets vary, and a warm-up
/// (warm_up.rs) could compile a variant that the real dispatch does not use. Every
/// buffer and texel view here has a size with neither: one variant a kernel.
fn driver_bytes(bytes: u64) -> u64 {
    let mut size = bytes;
    while !(compiles_alike(size) && TexelFloats::ALL.iter().all(|t| compiles_alike(size / t.bytes() * t.bytes()))) {
        size += 16;
    }
    size
}

/// Whether lavapipe compiles a kernel reading `bytes` through a texel view as it does
/// for any other such size (see `driver_bytes`).
fn compiles_alike(bytes: u64) -> bool {
    !bytes.is_power_of_two() && (bytes >> 8) & 0xff != 0
}

pub(crate) struct Buffer {
    pub shared: Arc<Shared>,
    pub raw: vk::Buffer,
    pub bytes: u64,
    /// What the driver was told (`driver_bytes`): texel views cover all of it.
    pub driver_bytes: u64,
    /// Unique per context; identifies the buffer in recorders.
    pub id: u64,
    allocation: Mutex<Option<Allocation>>,
    pub state: Mutex<AccessState>,
    /// The R32_SFLOAT and R32G32B32A32_SFLOAT views of the whole buffer, each made on
    /// its first binding as a uniform texel buffer of that kind and kept while the
    /// buffer lives (pooled buffers keep theirs).
    texel_views: Mutex<[Option<vk::BufferView>; 2]>,
}

impl Buffer {
    pub fn new(shared: &Arc<Shared>, bytes: u64, location: MemoryLocation, name: &str) -> Result<Arc<Buffer>> {
        if bytes == 0 {
            return Err(Error::Internal(format!("{name}: a buffer of 0 bytes cannot be created")));
        }
        let usage = vk::BufferUsageFlags::STORAGE_BUFFER
            | vk::BufferUsageFlags::UNIFORM_BUFFER
            | vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER
            | vk::BufferUsageFlags::TRANSFER_SRC
            | vk::BufferUsageFlags::TRANSFER_DST;
        let info = vk::BufferCreateInfo::default().size(driver_bytes(bytes)).usage(usage).sharing_mode(vk::SharingMode::EXCLUSIVE);
        let device = &shared.device;
        reserve_memory(shared, info.size, name)?;
        let unreserve = || shared.memory_in_use.fetch_sub(info.size, Ordering::Relaxed);
        // SAFETY: valid create info on a live device.
        let raw = match unsafe { device.create_buffer(&info, None) } {
            Ok(raw) => raw,
            Err(result) => {
                unreserve();
                return Err(out_of_memory(shared, result, info.size, name).unwrap_or(Error::Vulkan { call: "vkCreateBuffer", result }));
            }
        };
        let requirements = unsafe { device.get_buffer_memory_requirements(raw) };
        let allocated = lock(&shared.allocator).allocate(&AllocationCreateDesc {
            name,
            requirements,
            location,
            linear: true,
            allocation_scheme: AllocationScheme::GpuAllocatorManaged,
        });
        let allocation = match allocated {
            Ok(a) => a,
            Err(e) => {
                unsafe { device.destroy_buffer(raw, None) };
                unreserve();
                return Err(match e {
                    gpu_allocator::AllocationError::OutOfMemory => out_of_memory(shared, vk::Result::ERROR_OUT_OF_DEVICE_MEMORY, info.size, name).unwrap_or(e.into()),
                    e => e.into(),
                });
            }
        };
        // SAFETY: the allocation satisfies the buffer's requirements and lives as long as it.
        if let Err(result) = unsafe { device.bind_buffer_memory(raw, allocation.memory(), allocation.offset()) } {
            let _ = lock(&shared.allocator).free(allocation);
            unsafe { device.destroy_buffer(raw, None) };
            unreserve();
            return Err(Error::Vulkan { call: "vkBindBufferMemory", result });
        }
        Ok(Arc::new(Buffer {
            shared: shared.clone(),
            raw,
            bytes,
            driver_bytes: info.size,
            id: shared.new_buffer_id(),
            allocation: Mutex::new(Some(allocation)),
            state: Mutex::new(AccessState::default()),
            texel_views: Mutex::new([None; 2]),
        }))
    }

    /// The buffer's texel view of one or four f32 a texel (`uniform textureBuffer`
    /// bindings), created once; the recorder checks the size against
    /// `maxTexelBufferElements` first.
    pub fn texel_view(&self, texel: TexelFloats) -> Result<vk::BufferView> {
        let mut views = lock(&self.texel_views);
        let slot = texel as usize;
        if let Some(v) = views[slot] {
            return Ok(v);
        }
        let range = self.driver_bytes / texel.bytes() * texel.bytes();
        let info = vk::BufferViewCreateInfo::default().buffer(self.raw).format(texel.format()).offset(0).range(range);
        // SAFETY: live buffer created with UNIFORM_TEXEL_BUFFER usage; R32_SFLOAT and
        // R32G32B32A32_SFLOAT uniform texel buffers are required by the specification.
        let v = unsafe { self.shared.device.create_buffer_view(&info, None) }.vk("vkCreateBufferView")?;
        views[slot] = Some(v);
        Ok(v)
    }

    /// Host-visible, coherent memory can be read and written without staging.
    pub fn host_coherent(&self) -> bool {
        lock(&self.allocation).as_ref().is_some_and(|a| {
            a.mapped_ptr().is_some()
                && a.memory_properties().contains(vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT)
        })
    }

    /// Writes `data` at the start of the mapped memory. The caller makes sure the
    /// device is not using the buffer.
    pub fn write_mapped(&self, data: &[u8]) -> Result<()> {
        let mut guard = lock(&self.allocation);
        let slice = guard.as_mut().and_then(|a| a.mapped_slice_mut()).ok_or_else(|| Error::Internal("buffer is not host-visible".into()))?;
        if data.len() > slice.len() {
            return Err(Error::Internal(format!("writing {} bytes into a buffer of {}", data.len(), slice.len())));
        }
        slice[..data.len()].copy_from_slice(data);
        // Host writes before the next submission need no barrier: submission makes them visible.
        *lock(&self.state) = AccessState::default();
        Ok(())
    }

    /// Reads `len` bytes from the start of the mapped memory; the device must be done with it.
    pub fn read_mapped(&self, len: usize) -> Result<Vec<u8>> {
        let guard = lock(&self.allocation);
        let slice = guard.as_ref().and_then(|a| a.mapped_slice()).ok_or_else(|| Error::Internal("buffer is not host-visible".into()))?;
        slice.get(..len).map(<[u8]>::to_vec).ok_or_else(|| Error::Internal(format!("reading {len} bytes from a buffer of {}", slice.len())))
    }
}

/// Counts `bytes` against the device memory limit (`Shared::memory_limit`), first
/// freeing the pool of released buffers if they are what stands in the way; an
/// [`Error::OutOfDeviceMemory`] naming `name` if it does not fit.
fn reserve_memory(shared: &Shared, bytes: u64, name: &str) -> Result<()> {
    let limit = shared.memory_limit.0;
    let fits = || {
        let before = shared.memory_in_use.fetch_add(bytes, Ordering::Relaxed);
        if before.saturating_add(bytes) <= limit {
            return true;
        }
        shared.memory_in_use.fetch_sub(bytes, Ordering::Relaxed);
        false
    };
    if fits() {
        return Ok(());
    }
    shared.pool.clear();
    if fits() {
        return Ok(());
    }
    Err(shared.out_of_memory(name, bytes, shared.memory_in_use.load(Ordering::Relaxed), None))
}

/// A driver's or the allocator's out-of-memory result as an [`Error::OutOfDeviceMemory`].
fn out_of_memory(shared: &Shared, result: vk::Result, bytes: u64, name: &str) -> Option<Error> {
    matches!(result, vk::Result::ERROR_OUT_OF_DEVICE_MEMORY | vk::Result::ERROR_OUT_OF_HOST_MEMORY)
        .then(|| shared.out_of_memory(name, bytes, shared.memory_in_use.load(Ordering::Relaxed), Some(result)))
}

impl Drop for Buffer {
    fn drop(&mut self) {
        self.shared.memory_in_use.fetch_sub(self.driver_bytes, Ordering::Relaxed);
        // Submissions hold an Arc to each buffer they use, so the device is done with it.
        if let Some(allocation) = lock(&self.allocation).take() {
            if let Err(e) = lock(&self.shared.allocator).free(allocation) {
                log::error!("freeing device memory: {e}");
            }
        }
        // SAFETY: no submission in flight refers to this buffer or its view (see above).
        unsafe {
            for view in lock(&self.texel_views).iter_mut().filter_map(Option::take) {
                self.shared.device.destroy_buffer_view(view, None);
            }
            self.shared.device.destroy_buffer(self.raw, None)
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn driver_sizes_are_never_powers_of_two_nor_zero_in_bits_8_to_15() {
        let neutral = compiles_alike;
        let sizes = (3..=20).flat_map(|k| [(1u64 << k) - 4, 1 << k, (1 << k) + 4]).chain((4..200_000).step_by(4 * 37)).chain([65536 * 3, 1 << 30]);
        for bytes in sizes {
            let size = driver_bytes(bytes);
            assert!(size >= bytes && size < bytes + 512, "{bytes} -> {size}");
            assert!(neutral(size) && neutral(size / 4 * 4) && neutral(size / 16 * 16), "{bytes} -> {size}");
            if neutral(bytes) && neutral(bytes / 16 * 16) {
                assert_eq!(size, bytes, "a size lavapipe treats alike stays");
            }
        }
    }

    const C: vk::PipelineStageFlags = vk::PipelineStageFlags::COMPUTE_SHADER;
    const T: vk::PipelineStageFlags = vk::PipelineStageFlags::TRANSFER;
    fn read(stage: vk::PipelineStageFlags) -> Access {
        Access { stage, reads: true, writes: false }
    }
    fn write(stage: vk::PipelineStageFlags) -> Access {
        Access { stage, reads: false, writes: true }
    }

    #[test]
    fn read_after_write_needs_one_barrier_for_many_reads() {
        let mut s = AccessState::default();
        assert!(s.access(write(C)).is_empty(), "a first write needs nothing");
        let h = s.access(read(C));
        assert_eq!((h.src_access, h.dst_access), (vk::AccessFlags::SHADER_WRITE, vk::AccessFlags::SHADER_READ | vk::AccessFlags::UNIFORM_READ));
        assert!(s.access(read(C)).is_empty(), "the write is already visible to compute reads");
        let h = s.access(read(T));
        assert_eq!((h.src_stage, h.dst_stage, h.dst_access), (C, T, vk::AccessFlags::TRANSFER_READ));
    }

    #[test]
    fn write_after_read_waits_for_the_readers_and_write_after_write_orders_writes() {
        let mut s = AccessState::default();
        assert!(s.access(read(C)).is_empty(), "reading fresh data needs nothing");
        let h = s.access(write(T));
        assert_eq!((h.src_stage, h.dst_stage), (C, T));
        assert!(h.src_access.is_empty(), "WAR is an execution dependency");
        let h = s.access(write(C));
        assert_eq!((h.src_access, h.dst_access), (vk::AccessFlags::TRANSFER_WRITE, vk::AccessFlags::SHADER_WRITE));
    }

    #[test]
    fn read_write_access_sees_the_previous_write() {
        let mut s = AccessState::default();
        s.access(write(C));
        let h = s.access(Access { stage: C, reads: true, writes: true });
        assert!(h.src_access.contains(vk::AccessFlags::SHADER_WRITE));
        assert!(h.dst_access.contains(vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE));
    }
}
