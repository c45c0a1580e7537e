//! Device tensors: a pooled buffer, an element offset, a shape and a dtype.
//!
//! Tensors are always contiguous row-major. Views (`reshape`, `narrow`) share the buffer and only
//! change offset and shape; kernels receive the element offset in their parameters, so a view
//! never needs a copy.

use std::sync::Arc;

use crate::error::{EngineError, Result};
use crate::gpu::Gpu;
use crate::pool::{PooledBuffer, STORAGE_USAGE};

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    /// 32-bit float.
    F32,
    /// IEEE half floats packed two per `u32` word (low half first), read with `unpack2x16float`
    /// so kernels need no `shader-f16`.
    F16Packed,
    /// 32-bit unsigned integer (indices).
    U32,
}

impl DType {
    /// Bytes taken by `n` elements, rounded up to whole 32-bit words.
    pub fn bytes(self, n: usize) -> u64 {
        match self {
            DType::F32 | DType::U32 => 4 * n as u64,
            DType::F16Packed => 4 * n.div_ceil(2) as u64,
        }
    }

    /// Elements per 32-bit word.
    pub fn per_word(self) -> usize {
        match self {
            DType::F16Packed => 2,
            _ => 1,
        }
    }
}

/// Shape helper: element count.
pub fn numel(shape: &[usize]) -> usize {
    shape.iter().product()
}

/// A tensor on the device.
#[derive(Clone)]
pub struct Tensor {
    gpu: Gpu,
    buf: Arc<PooledBuffer>,
    offset: usize,
    shape: Vec<usize>,
    dtype: DType,
}

impl std::fmt::Debug for Tensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Tensor({:?}, {:?}, offset {})", self.shape, self.dtype, self.offset)
    }
}

/// The part of a buffer one kernel binding covers, and where the tensor starts inside it.
#[derive(Clone, Copy, Debug)]
pub struct BindRange {
    /// Byte offset of the binding (a multiple of the device's storage offset alignment).
    pub byte_offset: u64,
    /// Byte length of the binding.
    pub byte_len: u64,
    /// Offset of the tensor's first 32-bit word inside the binding.
    pub word_offset: u32,
}

impl Tensor {
    /// An uninitialised tensor from the pool (contents are whatever the buffer held).
    pub fn empty(gpu: &Gpu, shape: &[usize], dtype: DType) -> Result<Tensor> {
        let bytes = dtype.bytes(numel(shape));
        let max = gpu.limits().max_buffer_size;
        if bytes > max {
            return Err(EngineError::TooLarge {
                what: format!("{shape:?} {dtype:?}"),
                bytes,
                limit: max,
                kind: "buffer",
            });
        }
        Ok(Tensor {
            gpu: gpu.clone(),
            buf: gpu.pool().get(bytes, STORAGE_USAGE),
            offset: 0,
            shape: shape.to_vec(),
            dtype,
        })
    }

    fn upload_words(gpu: &Gpu, shape: &[usize], dtype: DType, words: &[u32]) -> Result<Tensor> {
        let t = Tensor::empty(gpu, shape, dtype)?;
        if !words.is_empty() {
            gpu.queue().write_buffer(t.buf.buffer(), 0, bytemuck::cast_slice(words));
        }
        Ok(t)
    }

    fn check_len(what: &str, shape: &[usize], got: usize) -> Result<()> {
        if numel(shape) != got {
            return Err(EngineError::DataLength {
                what: what.to_string(),
                shape: shape.to_vec(),
                expected: numel(shape),
                got,
            });
        }
        Ok(())
    }

    /// Upload f32 data.
    pub fn from_f32(gpu: &Gpu, shape: &[usize], data: &[f32]) -> Result<Tensor> {
        Self::check_len("f32 data", shape, data.len())?;
        Self::upload_words(gpu, shape, DType::F32, bytemuck::cast_slice(data))
    }

    /// Upload u32 data (indices).
    pub fn from_u32(gpu: &Gpu, shape: &[usize], data: &[u32]) -> Result<Tensor> {
        Self::check_len("u32 data", shape, data.len())?;
        Self::upload_words(gpu, shape, DType::U32, data)
    }

    /// Upload IEEE half data, stored packed (no `shader-f16` needed to read it).
    pub fn from_f16(gpu: &Gpu, shape: &[usize], data: &[half::f16]) -> Result<Tensor> {
        Self::check_len("f16 data", shape, data.len())?;
        Self::upload_words(gpu, shape, DType::F16Packed, &pack_f16(data))
    }

    /// Upload bfloat16 data, widened to f32 on the host (bf16 has no packed kernel path).
    pub fn from_bf16(gpu: &Gpu, shape: &[usize], data: &[half::bf16]) -> Result<Tensor> {
        let wide: Vec<f32> = data.iter().map(|v| v.to_f32()).collect();
        Self::from_f32(gpu, shape, &wide)
    }

    /// Upload f32 data rounded to IEEE half (packed).
    pub fn from_f32_as_f16(gpu: &Gpu, shape: &[usize], data: &[f32]) -> Result<Tensor> {
        let mut h = Vec::with_capacity(data.len());
        for (i, &v) in data.iter().enumerate() {
            let x = half::f16::from_f32(v);
            // A finite f32 beyond ±65504 would silently become ±inf and poison every output.
            if v.is_finite() && !x.is_finite() {
                return Err(EngineError::Invalid {
                    op: "f16 upload",
                    detail: format!("element {i} = {v:e} of a {shape:?} tensor does not fit in f16 (largest 65504)"),
                });
            }
            h.push(x);
        }
        Self::from_f16(gpu, shape, &h)
    }

    /// The device this tensor lives on.
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// Shape (row-major).
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Element type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Element count.
    pub fn numel(&self) -> usize {
        numel(&self.shape)
    }

    /// Size of the view in bytes.
    pub fn bytes(&self) -> u64 {
        self.dtype.bytes(self.numel())
    }

    /// Element offset of the view inside its buffer.
    pub fn offset(&self) -> usize {
        self.offset
    }

    /// Size of axis `i` (negative counts from the end).
    pub fn dim(&self, i: isize) -> usize {
        let i = if i < 0 { self.shape.len() as isize + i } else { i } as usize;
        self.shape[i]
    }

    /// Same data, another shape with the same element count (no copy).
    pub fn reshape(&self, shape: &[usize]) -> Result<Tensor> {
        if numel(shape) != self.numel() {
            return Err(EngineError::Shape {
                op: "reshape",
                detail: format!(
                    "{:?} ({} elements) cannot become {:?} ({} elements)",
                    self.shape,
                    self.numel(),
                    shape,
                    numel(shape)
                ),
            });
        }
        Ok(Tensor { shape: shape.to_vec(), ..self.clone() })
    }

    /// Rows `start..start+len` of axis 0 (no copy).
    pub fn narrow(&self, start: usize, len: usize) -> Result<Tensor> {
        let rows =
            *self.shape.first().ok_or_else(|| EngineError::Shape { op: "narrow", detail: "scalar tensor".into() })?;
        if start + len > rows {
            return Err(EngineError::Shape {
                op: "narrow",
                detail: format!("rows {start}..{} of {:?}", start + len, self.shape),
            });
        }
        let row = numel(&self.shape[1..]);
        let off = self.offset + start * row;
        if !off.is_multiple_of(self.dtype.per_word()) {
            return Err(EngineError::Shape {
                op: "narrow",
                detail: "packed f16 views must start on an even element".into(),
            });
        }
        let mut shape = self.shape.clone();
        shape[0] = len;
        Ok(Tensor { offset: off, shape, ..self.clone() })
    }

    /// The pooled buffer behind the tensor.
    pub fn pooled(&self) -> &Arc<PooledBuffer> {
        &self.buf
    }

    /// The wgpu buffer behind the tensor.
    pub fn buffer(&self) -> &wgpu::Buffer {
        self.buf.buffer()
    }

    /// The binding that covers this view, refusing views larger than one storage binding.
    pub fn bind_range(&self, what: &str) -> Result<BindRange> {
        let align = self.gpu.limits().min_storage_buffer_offset_alignment.max(4) as u64;
        let start = self.dtype.bytes(self.offset - self.offset % self.dtype.per_word());
        let byte_offset = start / align * align;
        let end = start + self.bytes().max(4);
        let byte_len = end - byte_offset;
        let limit = self.gpu.max_binding();
        if byte_len > limit {
            return Err(EngineError::TooLarge {
                what: format!("{what} {:?}", self.shape),
                bytes: byte_len,
                limit,
                kind: "storage binding",
            });
        }
        Ok(BindRange { byte_offset, byte_len, word_offset: ((start - byte_offset) / 4) as u32 })
    }

    /// Check the shape, naming the operand on mismatch.
    pub fn expect_shape(&self, op: &'static str, what: &str, shape: &[usize]) -> Result<()> {
        if self.shape != shape {
            return Err(EngineError::Shape {
                op,
                detail: format!("{what} has shape {:?}, expected {:?}", self.shape, shape),
            });
        }
        Ok(())
    }

    /// Check the dtype.
    pub fn expect_dtype(&self, op: &'static str, what: &'static str, dtype: DType) -> Result<()> {
        if self.dtype != dtype {
            return Err(EngineError::DType { op, what, got: self.dtype, expected: dtype_name(dtype) });
        }
        Ok(())
    }

    /// Copy the raw 32-bit words of the view back to the host (async core).
    pub async fn read_words_async(&self) -> Result<Vec<u32>> {
        let first_word = self.offset / self.dtype.per_word();
        let n_words = (self.bytes() / 4) as usize;
        if n_words == 0 {
            return Ok(Vec::new());
        }
        let bytes = 4 * n_words as u64;
        let staging = self.gpu.pool().get(bytes, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
        let mut enc =
            self.gpu.device().create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
        enc.copy_buffer_to_buffer(self.buf.buffer(), 4 * first_word as u64, staging.buffer(), 0, bytes);
        self.gpu.queue().submit([enc.finish()]);
        let slice = staging.buffer().slice(0..bytes);
        let (tx, rx) = futures_channel::oneshot::channel();
        // The callback only fires once the copy is done; on native someone has to poll for it.
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        #[cfg(not(target_arch = "wasm32"))]
        self.gpu.sync()?;
        rx.await
            .map_err(|_| EngineError::Readback("the device dropped the map request (device lost?)".into()))?
            .map_err(|e| EngineError::Readback(e.to_string()))?;
        let words = {
            let view = slice.get_mapped_range().map_err(|e| EngineError::Readback(e.to_string()))?;
            bytemuck::cast_slice::<u8, u32>(&view[..]).to_vec()
        };
        staging.buffer().unmap();
        Ok(words)
    }

    /// Read the view back as f32 (packed f16 is widened), async core.
    pub async fn read_f32_async(&self) -> Result<Vec<f32>> {
        let words = self.read_words_async().await?;
        Ok(match self.dtype {
            DType::F32 => bytemuck::cast_slice(&words).to_vec(),
            DType::U32 => words.iter().map(|&w| w as f32).collect(),
            DType::F16Packed => {
                let skip = self.offset % 2;
                unpack_f16(&words).into_iter().skip(skip).take(self.numel()).map(|h| h.to_f32()).collect()
            }
        })
    }

    /// Read the view back as f32, blocking.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn read_f32(&self) -> Result<Vec<f32>> {
        pollster::block_on(self.read_f32_async())
    }

    /// Read a U32 view back, blocking.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn read_u32(&self) -> Result<Vec<u32>> {
        self.expect_dtype("read_u32", "tensor", DType::U32)?;
        pollster::block_on(self.read_words_async())
    }
}

fn dtype_name(d: DType) -> &'static str {
    match d {
        DType::F32 => "F32",
        DType::F16Packed => "F16Packed",
        DType::U32 => "U32",
    }
}

/// Pack halves two per word, low half first (the layout `unpack2x16float` reads).
pub fn pack_f16(data: &[half::f16]) -> Vec<u32> {
    data.chunks(2).map(|c| c[0].to_bits() as u32 | (c.get(1).map(|h| h.to_bits()).unwrap_or(0) as u32) << 16).collect()
}

/// Inverse of [`pack_f16`] (returns an even number of halves).
pub fn unpack_f16(words: &[u32]) -> Vec<half::f16> {
    words.iter().flat_map(|&w| [half::f16::from_bits(w as u16), half::f16::from_bits((w >> 16) as u16)]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::gpu;

    #[test]
    fn uploads_round_trip_in_every_dtype() {
        let (_g, gpu) = gpu();
        let x: Vec<f32> = (0..7).map(|i| i as f32 * 0.25 - 1.0).collect();
        assert_eq!(Tensor::from_f32(&gpu, &[7], &x).unwrap().read_f32().unwrap(), x);
        let h: Vec<half::f16> = x.iter().map(|&v| half::f16::from_f32(v)).collect();
        let th = Tensor::from_f16(&gpu, &[7], &h).unwrap();
        assert_eq!(th.bytes(), 16);
        assert_eq!(th.read_f32().unwrap(), x);
        let bf: Vec<half::bf16> = x.iter().map(|&v| half::bf16::from_f32(v)).collect();
        assert_eq!(Tensor::from_bf16(&gpu, &[7], &bf).unwrap().read_f32().unwrap(), x);
        let idx = [3u32, 0, u32::MAX];
        assert_eq!(Tensor::from_u32(&gpu, &[3], &idx).unwrap().read_u32().unwrap(), idx);
    }

    #[test]
    fn views_share_the_buffer_and_read_their_own_part() {
        let (_g, gpu) = gpu();
        let x: Vec<f32> = (0..24).map(|i| i as f32).collect();
        let t = Tensor::from_f32(&gpu, &[6, 4], &x).unwrap();
        let v = t.narrow(2, 3).unwrap();
        assert_eq!(v.shape(), &[3, 4]);
        assert_eq!(v.read_f32().unwrap(), x[8..20]);
        assert!(std::sync::Arc::ptr_eq(v.pooled(), t.pooled()));
        let r = v.reshape(&[12]).unwrap();
        assert_eq!(r.read_f32().unwrap(), x[8..20]);
        let h: Vec<half::f16> = x.iter().map(|&v| half::f16::from_f32(v)).collect();
        let th = Tensor::from_f16(&gpu, &[12, 2], &h).unwrap();
        assert_eq!(th.narrow(3, 2).unwrap().read_f32().unwrap(), x[6..10]);
        let odd = Tensor::from_f16(&gpu, &[24], &h).unwrap();
        assert!(odd.narrow(3, 2).is_err(), "packed halves cannot start mid-word");
    }

    #[test]
    fn bad_shapes_and_lengths_are_named() {
        let (_g, gpu) = gpu();
        let e = Tensor::from_f32(&gpu, &[2, 3], &[0.0; 5]).unwrap_err().to_string();
        assert!(e.contains("[2, 3]") && e.contains("6") && e.contains("5"), "{e}");
        let t = Tensor::from_f32(&gpu, &[2, 3], &[0.0; 6]).unwrap();
        let e = t.reshape(&[4, 2]).unwrap_err().to_string();
        assert!(e.contains("[4, 2]"), "{e}");
        assert!(t.narrow(1, 2).is_err());
        let e = Tensor::empty(&gpu, &[1 << 20, 1 << 20], DType::F32).unwrap_err();
        assert!(matches!(e, EngineError::TooLarge { kind: "buffer", .. }), "{e}");
    }
}
