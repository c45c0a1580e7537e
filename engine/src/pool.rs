//! A size-classed pool of device buffers, so a repeated forward pass allocates nothing.
//!
//! Buffers come back to the pool when the last tensor (or batch) holding them is dropped.
//! Reusing a buffer while earlier commands still read it is safe: wgpu orders all work on one
//! queue, so a later write cannot overtake an earlier read.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};

/// Usage flags every pooled storage buffer gets, so any tensor can be read back or written.
pub const STORAGE_USAGE: wgpu::BufferUsages =
    wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

type Key = (u64, u32);

struct PoolShared {
    free: Mutex<HashMap<Key, Vec<wgpu::Buffer>>>,
    created: AtomicU64,
    created_bytes: AtomicU64,
    reused: AtomicU64,
}

/// Pool of reusable device buffers, keyed by size class and usage.
pub struct BufferPool {
    device: wgpu::Device,
    shared: Arc<PoolShared>,
}

/// Counters of the pool (for tests and benches).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Buffers created on the device.
    pub created: u64,
    /// Bytes of all buffers created.
    pub created_bytes: u64,
    /// Requests served from the free list.
    pub reused: u64,
}

/// A device buffer that returns to its pool on drop.
pub struct PooledBuffer {
    buffer: Option<wgpu::Buffer>,
    key: Key,
    pool: Weak<PoolShared>,
}

impl PooledBuffer {
    /// The underlying wgpu buffer.
    pub fn buffer(&self) -> &wgpu::Buffer {
        self.buffer.as_ref().expect("buffer is present until drop")
    }

    /// Size in bytes of the underlying buffer (the size class, not the request).
    pub fn size(&self) -> u64 {
        self.key.0
    }
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        if let (Some(buf), Some(pool)) = (self.buffer.take(), self.pool.upgrade()) {
            if let Ok(mut free) = pool.free.lock() {
                free.entry(self.key).or_default().push(buf);
            }
        }
    }
}

/// Round a request up to its size class: multiples of 256 bytes up to 64 KiB, then eight
/// classes per power of two (at most 12.5% waste).
pub fn size_class(bytes: u64) -> u64 {
    let b = bytes.max(4);
    if b <= 65536 {
        return b.div_ceil(256) * 256;
    }
    let top = 63 - b.leading_zeros() as u64; // 2^top <= b < 2^(top+1)
    let step = 1u64 << (top - 3);
    b.div_ceil(step) * step
}

impl BufferPool {
    pub(crate) fn new(device: wgpu::Device) -> Self {
        Self {
            device,
            shared: Arc::new(PoolShared {
                free: Mutex::new(HashMap::new()),
                created: AtomicU64::new(0),
                created_bytes: AtomicU64::new(0),
                reused: AtomicU64::new(0),
            }),
        }
    }

    /// A buffer of at least `bytes` bytes with `usage`, reused when one is free.
    pub fn get(&self, bytes: u64, usage: wgpu::BufferUsages) -> Arc<PooledBuffer> {
        let key = (size_class(bytes), usage.bits());
        let reused = self.shared.free.lock().ok().and_then(|mut f| f.get_mut(&key).and_then(|v| v.pop()));
        let buffer = match reused {
            Some(b) => {
                self.shared.reused.fetch_add(1, Ordering::Relaxed);
                b
            }
            None => {
                self.shared.created.fetch_add(1, Ordering::Relaxed);
                self.shared.created_bytes.fetch_add(key.0, Ordering::Relaxed);
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("b3d pooled"),
                    size: key.0,
                    usage,
                    mapped_at_creation: false,
                })
            }
        };
        Arc::new(PooledBuffer { buffer: Some(buffer), key, pool: Arc::downgrade(&self.shared) })
    }

    /// Counters since the device was opened.
    pub fn stats(&self) -> PoolStats {
        PoolStats {
            created: self.shared.created.load(Ordering::Relaxed),
            created_bytes: self.shared.created_bytes.load(Ordering::Relaxed),
            reused: self.shared.reused.load(Ordering::Relaxed),
        }
    }

    /// Drop every free buffer (frees device memory between jobs).
    pub fn trim(&self) {
        if let Ok(mut f) = self.shared.free.lock() {
            f.clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::size_class;

    #[test]
    fn size_classes_cover_the_request_with_bounded_waste() {
        for b in [1u64, 4, 255, 256, 257, 65536, 65537, 1 << 20, (1 << 20) + 1, 26_214_400, 123_456_789] {
            let c = size_class(b);
            assert!(c >= b, "{b} -> {c}");
            assert!(c.is_multiple_of(4));
            if b > 65536 {
                assert!((c - b) as f64 <= b as f64 * 0.125, "{b} -> {c}");
            }
        }
        assert_eq!(size_class(257), 512);
    }
}
