//! Recording many kernels into one command encoder and submitting them once.
//!
//! Kernel parameters go into a uniform arena (256-byte slots in pooled buffers) that is written
//! once at submit, so recording a dispatch allocates no device memory.

use std::sync::Arc;

use crate::error::{EngineError, Result};
use crate::gpu::Gpu;
use crate::pool::PooledBuffer;
use crate::tensor::Tensor;

const ARENA_BYTES: u64 = 64 * 1024;

struct Arena {
    buf: Arc<PooledBuffer>,
    data: Vec<u8>,
}

/// A recording of kernel dispatches, submitted with [`Batch::submit`].
pub struct Batch {
    gpu: Gpu,
    encoder: wgpu::CommandEncoder,
    arenas: Vec<Arena>,
    // Buffers bound by recorded work stay out of the pool until submit: otherwise a queue write
    // into a recycled buffer would land before the recorded reads of its old contents.
    keep: Vec<Arc<PooledBuffer>>,
    dispatches: usize,
    slot: u64,
}

impl Batch {
    /// Start a recording.
    pub fn new(gpu: &Gpu) -> Batch {
        let encoder = gpu.device().create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("b3d batch") });
        let slot = gpu.limits().min_uniform_buffer_offset_alignment.max(256) as u64;
        Batch { gpu: gpu.clone(), encoder, arenas: Vec::new(), keep: Vec::new(), dispatches: 0, slot }
    }

    /// The device this batch records for.
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// Dispatches recorded so far.
    pub fn len(&self) -> usize {
        self.dispatches
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.dispatches == 0
    }

    fn params_slot(&mut self, params: &[u8]) -> Result<(Arc<PooledBuffer>, u64)> {
        if params.len() as u64 > self.slot {
            return Err(EngineError::Invalid {
                op: "dispatch",
                detail: format!("kernel parameters of {} bytes exceed one {}-byte slot", params.len(), self.slot),
            });
        }
        let need_new = self.arenas.last().map(|a| a.data.len() as u64 + self.slot > ARENA_BYTES).unwrap_or(true);
        if need_new {
            let buf = self.gpu.pool().get(ARENA_BYTES, wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST);
            self.arenas.push(Arena { buf, data: Vec::with_capacity(ARENA_BYTES as usize) });
        }
        let slot = self.slot as usize;
        let a = self.arenas.last_mut().expect("an arena was just ensured");
        let off = a.data.len();
        a.data.extend_from_slice(params);
        a.data.resize(off + slot, 0);
        Ok((a.buf.clone(), off as u64))
    }

    /// Record one dispatch: `params` at binding 0 (uniform), `tensors` at bindings 1.. (storage),
    /// each bound over [`Tensor::bind_range`].
    pub fn dispatch(
        &mut self,
        pipeline: &wgpu::ComputePipeline,
        params: &[u8],
        tensors: &[(&str, &Tensor)],
        groups: [u32; 3],
    ) -> Result<()> {
        let max = self.gpu.limits().max_compute_workgroups_per_dimension;
        if groups.iter().any(|&g| g > max) {
            return Err(EngineError::Invalid {
                op: "dispatch",
                detail: format!("workgroup grid {groups:?} exceeds {max} per dimension"),
            });
        }
        if groups.contains(&0) {
            return Ok(());
        }
        let (ubuf, uoff) = self.params_slot(params)?;
        let mut entries = Vec::with_capacity(tensors.len() + 1);
        entries.push(wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: ubuf.buffer(),
                offset: uoff,
                size: wgpu::BufferSize::new(self.slot),
            }),
        });
        let mut ranges = Vec::with_capacity(tensors.len());
        for (what, t) in tensors {
            ranges.push(t.bind_range(what)?);
        }
        for (i, ((_, t), r)) in tensors.iter().zip(&ranges).enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: t.buffer(),
                    offset: r.byte_offset,
                    size: wgpu::BufferSize::new(r.byte_len),
                }),
            });
        }
        let layout = pipeline.get_bind_group_layout(0);
        let bind_group = self.gpu.device().create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &layout,
            entries: &entries,
        });
        {
            let mut pass =
                self.encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
        }
        self.keep.push(ubuf);
        for (_, t) in tensors {
            self.keep.push(t.pooled().clone());
        }
        self.dispatches += 1;
        Ok(())
    }

    /// Record a buffer-to-buffer copy of a whole view into another view of the same size.
    pub fn copy(&mut self, src: &Tensor, dst: &Tensor) -> Result<()> {
        if src.bytes() != dst.bytes() || src.dtype() != dst.dtype() {
            return Err(EngineError::Shape { op: "copy", detail: format!("{src:?} into {dst:?}") });
        }
        let w = |t: &Tensor| 4 * (t.offset() / t.dtype().per_word()) as u64;
        self.encoder.copy_buffer_to_buffer(src.buffer(), w(src), dst.buffer(), w(dst), src.bytes());
        self.keep.push(src.pooled().clone());
        self.keep.push(dst.pooled().clone());
        Ok(())
    }

    /// Write the parameters and submit everything recorded, once.
    pub fn submit(self) -> wgpu::SubmissionIndex {
        for a in &self.arenas {
            self.gpu.queue().write_buffer(a.buf.buffer(), 0, &a.data);
        }
        let idx = self.gpu.queue().submit([self.encoder.finish()]);
        drop(self.keep);
        idx
    }
}

/// Split `n` workgroups into a 2-D grid that respects the per-dimension limit.
/// Kernels recover the linear index as `wid.x + wid.y * nwg.x` and skip indices ≥ `n`.
pub fn grid(gpu: &Gpu, n: u32) -> [u32; 3] {
    let max = gpu.limits().max_compute_workgroups_per_dimension.max(1);
    if n <= max {
        [n, 1, 1]
    } else {
        let y = n.div_ceil(max);
        [n.div_ceil(y), y, 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::elementwise::{add, cpu as ew, gelu, Binary};
    use crate::ops::matmul::{cpu as mm, linear, Epilogue, Layout};
    use crate::testing::{assert_close, gpu, Rng};
    use crate::GpuOptions;

    #[test]
    fn a_repeated_chain_of_ops_reuses_every_buffer() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(31);
        let x = Tensor::from_f32(&gpu, &[33, 16], &rng.vec(33 * 16, -1.0, 1.0)).unwrap();
        let w = Tensor::from_f32(&gpu, &[16, 16], &rng.vec(256, -1.0, 1.0)).unwrap();
        let run = || {
            let mut b = Batch::new(&gpu);
            let mut h = x.clone();
            for _ in 0..20 {
                let y = linear(&mut b, &h, &w, Epilogue::default()).unwrap();
                h = gelu(&mut b, &y).unwrap();
            }
            assert_eq!(b.len(), 40);
            b.submit();
            h.read_f32().unwrap()
        };
        let first = run();
        let before = gpu.pool().stats();
        let pipelines = gpu.pipelines_built();
        let second = run();
        let after = gpu.pool().stats();
        assert_eq!(first, second);
        assert_eq!(gpu.pipelines_built(), pipelines, "pipelines are cached by kernel and specialisation");
        assert_eq!(after.created, before.created, "the second pass created {} buffers", after.created - before.created);
        assert!(after.reused > before.reused);
    }

    #[test]
    fn grid_splits_large_counts_and_covers_them() {
        let (_g, gpu) = gpu();
        let max = gpu.limits().max_compute_workgroups_per_dimension;
        for n in [1u32, 7, max, max + 1, 3 * max + 5] {
            let g = grid(&gpu, n);
            assert!(g[0] <= max && g[1] <= max);
            assert!(g[0] * g[1] >= n && (g[0] * g[1] - n) < g[0]);
        }
    }

    #[test]
    fn operands_over_the_binding_limit_are_split_or_refused() {
        let _g = gpu();
        // A device that allows only 64 KiB per storage binding.
        let small = Gpu::new(GpuOptions { max_binding: Some(65536), ..GpuOptions::default().with_env() }).unwrap();
        assert_eq!(small.max_binding(), 65536);
        let mut rng = Rng::new(32);
        // A is 300 KiB: the matmul must run in row chunks, bit-compatible with one big run.
        let (m, k, n) = (1200usize, 64usize, 24usize);
        let a = rng.vec(m * k, -1.0, 1.0);
        let w = rng.vec(n * k, -1.0, 1.0);
        let res = rng.vec(m * n, -1.0, 1.0);
        let ta = Tensor::from_f32(&small, &[m, k], &a).unwrap();
        let tw = Tensor::from_f32(&small, &[n, k], &w).unwrap();
        let tr = Tensor::from_f32(&small, &[m, n], &res).unwrap();
        let mut b = Batch::new(&small);
        let c = linear(&mut b, &ta, &tw, Epilogue { residual: Some(&tr), ..Default::default() }).unwrap();
        assert!(b.len() > 1, "expected a split, got {} dispatches", b.len());
        b.submit();
        let want = mm::matmul(
            &a,
            &w,
            1,
            false,
            m,
            k,
            n,
            Layout::Bt,
            mm::Epilogue { residual: Some(&res), ..Default::default() },
        );
        assert_close("split matmul", &c.read_f32().unwrap(), &want, 1e-5, 1e-4);
        // An element-wise op cannot be split: it is refused, naming the operand and the limit.
        let big = Tensor::from_f32(&small, &[20000], &vec![1.0; 20000]).unwrap();
        let mut b = Batch::new(&small);
        let e = add(&mut b, &big, &big).unwrap_err().to_string();
        assert!(e.contains("80000") && e.contains("65536") && e.contains("storage binding"), "{e}");
        // A weight larger than one binding cannot be split along M either.
        let wbig = Tensor::from_f32(&small, &[300, 64], &vec![0.5; 300 * 64]).unwrap();
        let mut b = Batch::new(&small);
        let e = linear(&mut b, &ta, &wbig, Epilogue::default()).unwrap_err().to_string();
        assert!(e.contains("B [300, 64]"), "{e}");
        // Small ones still work on the same device.
        let t = Tensor::from_f32(&small, &[5], &[1.0, -2.0, 3.0, 0.5, 0.0]).unwrap();
        let mut b = Batch::new(&small);
        let o = add(&mut b, &t, &t).unwrap();
        b.submit();
        assert_close(
            "small add",
            &o.read_f32().unwrap(),
            &ew::binary(&[1.0, -2.0, 3.0, 0.5, 0.0], &[1.0, -2.0, 3.0, 0.5, 0.0], Binary::Add),
            0.0,
            0.0,
        );
    }
}
