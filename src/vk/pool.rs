//! Reuse of tensor memory. When the last handle on a tensor is dropped, its buffer
//! goes back to a pool keyed by byte size, and the next tensor of that size takes it —
//! even inside the same recording, or while an earlier submission still uses it: the
//! per-buffer access state makes the recorder put the barriers that reuse needs
//! (write-after-read, write-after-write). So a training step that allocates the same
//! activations every step keeps device memory flat.

use super::buffer::Buffer;
use super::context::lock;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

#[derive(Default)]
pub(crate) struct BufferPool {
    free: Mutex<HashMap<u64, Vec<Arc<Buffer>>>>,
    /// Set when the context is dropped: buffers released after that are freed, not pooled
    /// (the pool's buffers hold the context alive, so it must empty for good).
    closed: AtomicBool,
}

impl BufferPool {
    pub fn take(&self, bytes: u64) -> Option<Arc<Buffer>> {
        lock(&self.free).get_mut(&bytes).and_then(Vec::pop)
    }

    pub fn give(&self, buffer: Arc<Buffer>) {
        if !self.closed.load(Ordering::Acquire) {
            lock(&self.free).entry(buffer.bytes).or_default().push(buffer);
        }
    }

    /// Frees every pooled buffer (after waiting for the device, by the caller).
    pub fn clear(&self) {
        let drained: Vec<Arc<Buffer>> = lock(&self.free).drain().flat_map(|(_, v)| v).collect();
        drop(drained);
    }

    pub fn close(&self) {
        self.closed.store(true, Ordering::Release);
        self.clear();
    }

    /// Bytes held by pooled buffers.
    pub fn pooled_bytes(&self) -> u64 {
        lock(&self.free).iter().map(|(bytes, v)| bytes * v.len() as u64).sum()
    }
}

/// A tensor's claim on a buffer: dropping the last one returns the buffer to the pool.
pub(crate) struct Storage {
    buffer: Option<Arc<Buffer>>,
}

impl Storage {
    pub fn new(buffer: Arc<Buffer>) -> Storage {
        Storage { buffer: Some(buffer) }
    }

    pub fn buffer(&self) -> &Arc<Buffer> {
        // Only `drop` takes it out.
        self.buffer.as_ref().unwrap_or_else(|| unreachable!("storage used after drop"))
    }
}

impl Drop for Storage {
    fn drop(&mut self) {
        if let Some(buffer) = self.buffer.take() {
            let shared = buffer.shared.clone();
            shared.pool.give(buffer);
        }
    }
}
