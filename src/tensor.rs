//! Device tensors: a shape (NCHW for images, any rank up to 4), a dtype and a device
//! buffer. Upload and download check shape and dtype and go through staging buffers
//! where the device's memory is not host-visible.

use crate::error::{bad_argument, mismatch, Error, Result};
use crate::vk::buffer::Buffer;
use crate::vk::pool::Storage;
use crate::vk::context::{Context, Shared};
use crate::vk::Recorder;
use gpu_allocator::MemoryLocation;
use std::fmt;
use std::sync::Arc;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    F32,
    U32,
}

impl DType {
    pub fn size(self) -> usize {
        4
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DType::F32 => "f32",
            DType::U32 => "u32",
        })
    }
}

/// Dimensions, outermost first: `[N, C, H, W]` for images, `[n]` for vectors.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Shape(Vec<usize>);

impl Shape {
    /// Fails on an empty shape, more than 4 dimensions, or a zero dimension.
    pub fn new(dims: &[usize]) -> Result<Shape> {
        if dims.is_empty() || dims.len() > 4 || dims.contains(&0) {
            return Err(bad_argument("shape", "1 to 4 dimensions, none of them 0", dims));
        }
        dims.iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
            .filter(|&n| n <= u32::MAX as usize)
            .ok_or_else(|| bad_argument("shape", "at most 2^32 elements", dims))?;
        Ok(Shape(dims.to_vec()))
    }

    pub fn nchw(n: usize, c: usize, h: usize, w: usize) -> Result<Shape> {
        Shape::new(&[n, c, h, w])
    }

    pub fn dims(&self) -> &[usize] {
        &self.0
    }

    pub fn numel(&self) -> usize {
        self.0.iter().product()
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let dims: Vec<String> = self.0.iter().map(usize::to_string).collect();
        write!(f, "[{}]", dims.join(", "))
    }
}

/// A tensor on the device. Cloning shares the buffer; when the last clone is dropped,
/// the buffer returns to the context's pool for reuse.
#[derive(Clone)]
pub struct Tensor {
    storage: Arc<Storage>,
    shape: Shape,
    dtype: DType,
}

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Tensor({} {}, buffer {})", self.dtype, self.shape, self.buffer().id)
    }
}

impl Context {
    /// An uninitialised tensor.
    pub fn tensor(&self, dims: &[usize], dtype: DType) -> Result<Tensor> {
        Tensor::new(&self.shared, dims, dtype)
    }

    pub fn tensor_from_f32(&self, dims: &[usize], data: &[f32]) -> Result<Tensor> {
        let t = self.tensor(dims, DType::F32)?;
        t.upload_f32(data)?;
        Ok(t)
    }

    pub fn tensor_from_u32(&self, dims: &[usize], data: &[u32]) -> Result<Tensor> {
        let t = self.tensor(dims, DType::U32)?;
        t.upload_u32(data)?;
        Ok(t)
    }
}

impl Recorder<'_> {
    /// An uninitialised tensor, for outputs and scratch space of the ops being recorded.
    pub fn tensor(&self, dims: &[usize], dtype: DType) -> Result<Tensor> {
        Tensor::new(self.shared(), dims, dtype)
    }
}

impl Tensor {
    fn new(shared: &Arc<Shared>, dims: &[usize], dtype: DType) -> Result<Tensor> {
        let shape = Shape::new(dims)?;
        // Whole 16-byte texels, so that every tensor has a four-float texel view.
        let bytes = ((shape.numel() * dtype.size()) as u64).next_multiple_of(16);
        let buffer = match shared.pool.take(bytes) {
            Some(b) => b,
            None => Buffer::new(shared, bytes, MemoryLocation::GpuOnly, "tensor").map_err(|e| match e {
                Error::OutOfDeviceMemory { bytes, in_use, limit, limit_source, .. } => {
                    Error::OutOfDeviceMemory { what: format!("a {dtype:?} tensor of shape {dims:?}"), bytes, in_use, limit, limit_source }
                }
                e => e,
            })?,
        };
        Ok(Tensor { storage: Arc::new(Storage::new(buffer)), shape, dtype })
    }

    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    pub fn dims(&self) -> &[usize] {
        self.shape.dims()
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    pub fn numel(&self) -> usize {
        self.shape.numel()
    }

    pub fn bytes(&self) -> u64 {
        (self.numel() * self.dtype.size()) as u64
    }

    pub(crate) fn buffer(&self) -> &Arc<Buffer> {
        self.storage.buffer()
    }

    /// The same data under another shape with as many elements.
    pub fn reshape(&self, dims: &[usize]) -> Result<Tensor> {
        let shape = Shape::new(dims)?;
        if shape.numel() != self.numel() {
            return Err(mismatch("reshape", "number of elements", self.numel(), format!("{} (shape {shape})", shape.numel())));
        }
        Ok(Tensor { storage: self.storage.clone(), shape, dtype: self.dtype })
    }

    /// The same buffer and shape read as another dtype, bits unchanged (every dtype is
    /// 32-bit, so f32 ↔ u32 always fits). The network reads the occlusion mask's 1.0 /
    /// 0.0 floats as the softmax's non-zero / zero u32 mask this way, without a kernel;
    /// note that −0.0 reads as non-zero.
    pub fn bitcast(&self, dtype: DType) -> Tensor {
        Tensor { storage: self.storage.clone(), shape: self.shape.clone(), dtype }
    }

    /// Fails unless the tensor has `dtype`.
    pub fn expect_dtype(&self, op: &str, dtype: DType) -> Result<()> {
        if self.dtype != dtype {
            return Err(mismatch(op, "dtype", dtype, self.dtype));
        }
        Ok(())
    }

    /// Fails unless `other` has the same shape and dtype.
    pub fn expect_same(&self, op: &str, other: &Tensor) -> Result<()> {
        if self.shape != other.shape {
            return Err(mismatch(op, "shape", &self.shape, &other.shape));
        }
        if self.dtype != other.dtype {
            return Err(mismatch(op, "dtype", self.dtype, other.dtype));
        }
        Ok(())
    }

    pub fn upload_f32(&self, data: &[f32]) -> Result<()> {
        self.upload(DType::F32, data.len(), bytemuck::cast_slice(data))
    }

    pub fn upload_u32(&self, data: &[u32]) -> Result<()> {
        self.upload(DType::U32, data.len(), bytemuck::cast_slice(data))
    }

    pub fn download_f32(&self) -> Result<Vec<f32>> {
        self.expect_dtype("download_f32", DType::F32)?;
        Ok(bytemuck::pod_collect_to_vec(&self.download_bytes()?))
    }

    pub fn download_u32(&self) -> Result<Vec<u32>> {
        self.expect_dtype("download_u32", DType::U32)?;
        Ok(bytemuck::pod_collect_to_vec(&self.download_bytes()?))
    }

    fn upload(&self, dtype: DType, len: usize, bytes: &[u8]) -> Result<()> {
        self.expect_dtype("upload", dtype)?;
        if len != self.numel() {
            return Err(mismatch("upload", &format!("number of elements for shape {}", self.shape), self.numel(), len));
        }
        let shared = &self.buffer().shared;
        if shared.recording.load(std::sync::atomic::Ordering::Acquire) {
            return Err(Error::Internal("upload while a Recorder is open: submit it first, so commands see data in order".into()));
        }
        // The device may still read the old contents.
        shared.retire(true)?;
        if self.buffer().host_coherent() && !shared.options.force_staging {
            return self.buffer().write_mapped(bytes);
        }
        let staging = Buffer::new(shared, self.bytes(), MemoryLocation::CpuToGpu, "upload staging")?;
        staging.write_mapped(bytes)?;
        let mut rec = Recorder::new(shared)?;
        rec.copy_buffer(&staging, self.buffer(), self.bytes());
        rec.submit()
    }

    /// Waits for the device and reads the tensor back: the only host round trip.
    fn download_bytes(&self) -> Result<Vec<u8>> {
        let shared = &self.buffer().shared;
        if shared.recording.load(std::sync::atomic::Ordering::Acquire) {
            return Err(Error::Internal("download while a Recorder is open: submit it first".into()));
        }
        let len = self.bytes() as usize;
        if self.buffer().host_coherent() && !shared.options.force_staging {
            shared.retire(true)?;
            return self.buffer().read_mapped(len);
        }
        let staging = Buffer::new(shared, self.bytes(), MemoryLocation::GpuToCpu, "download staging")?;
        let mut rec = Recorder::new(shared)?;
        rec.copy_buffer(self.buffer(), &staging, self.bytes());
        rec.submit()?;
        shared.retire(true)?;
        staging.read_mapped(len)
    }
}
