//! The engine under artificially low device limits (lavapipe with a small storage binding, few
//! storage buffers per stage, a small largest buffer): every op either splits its work and
//! still matches the CPU reference, or refuses with a typed error naming the tensor (or the
//! kernel) and the limit. A wgpu validation panic fails these tests.

use b3d_engine::ops::attention::cpu as att_cpu;
use b3d_engine::ops::matmul::{cpu as mm, linear, Epilogue, Layout};
use b3d_engine::ops::{add, attention, HeadView};
use b3d_engine::registry::bindings;
use b3d_engine::testing::{assert_close, gpu, Rng};
use b3d_engine::{Batch, DType, EngineError, Gpu, GpuOptions, Tensor};

fn small(opts: GpuOptions) -> Gpu {
    Gpu::new(opts.with_env()).unwrap()
}

#[test]
fn every_kernel_declares_bindings_the_explicit_layout_reads_and_fits_webgpu_defaults() {
    // The pipelines are built with layouts read from the kernel text (registry::bindings);
    // check that reading against naga's view of every build, and that no kernel needs more
    // storage buffers than a browser guarantees (8 per stage).
    let defaults = b3d_engine::wgpu::Limits::default();
    let mut most = 0;
    for c in b3d_engine::ops::contracts() {
        for d in &c.builds {
            let text = b3d_engine::registry::kernel_text(&c.kernel, d, false).unwrap();
            let ours = bindings(c.kernel.name, &text, c.entries[0]).unwrap();
            let module = naga::front::wgsl::parse_str(&text).unwrap();
            let mut theirs: Vec<(u32, bool)> = module
                .global_variables
                .iter()
                .filter_map(|(_, g)| {
                    let b = g.binding.as_ref()?;
                    let storage = matches!(g.space, naga::AddressSpace::Storage { .. });
                    Some((b.binding, storage))
                })
                .collect();
            theirs.sort();
            let ours_pairs: Vec<(u32, bool)> = ours.iter().map(|b| (b.index, b.is_storage())).collect();
            assert_eq!(ours_pairs, theirs, "kernel {} build {d:?}", c.kernel.name);
            let n = ours.iter().filter(|b| b.is_storage()).count() as u32;
            assert!(n <= defaults.max_storage_buffers_per_shader_stage, "kernel {} uses {n}", c.kernel.name);
            most = most.max(n);
        }
    }
    eprintln!("most storage buffers one engine kernel uses: {most}");
}

#[test]
fn matmul_and_attention_split_or_refuse_under_a_64_kib_binding() {
    let _g = gpu();
    let g = small(GpuOptions { max_binding: Some(64 * 1024), ..GpuOptions::default() });
    let mut rng = Rng::new(7);
    // A is 128 KiB: two binding's worth of rows, so the matmul must split along M.
    let (m, k, n) = (512usize, 64usize, 8usize);
    let a = rng.vec(m * k, -1.0, 1.0);
    let w = rng.vec(n * k, -1.0, 1.0);
    let ta = Tensor::from_f32(&g, &[m, k], &a).unwrap();
    let tw = Tensor::from_f32(&g, &[n, k], &w).unwrap();
    let mut b = Batch::new(&g);
    let c = linear(&mut b, &ta, &tw, Epilogue::default()).unwrap();
    assert!(b.len() > 1, "expected a split, got {} dispatch(es)", b.len());
    b.submit();
    let want = mm::matmul(&a, &w, 1, false, m, k, n, Layout::Bt, mm::Epilogue::default());
    assert_close("split matmul", &c.read_f32().unwrap(), &want, 1e-5, 1e-4);

    // Attention over q/k/v of 96 KiB each (more than one binding): refused by name and limit.
    let (bt, tokens, heads, dh) = (1usize, 384usize, 2usize, 32usize);
    let view = HeadView::contiguous(bt, tokens, heads, dh);
    let x = rng.vec(bt * tokens * heads * dh, -1.0, 1.0);
    let tx = Tensor::from_f32(&g, &[bt, tokens, heads * dh], &x).unwrap();
    let mut b = Batch::new(&g);
    match attention(&mut b, (&tx, view), (&tx, view), (&tx, view), 0.25) {
        Ok(out) => {
            b.submit();
            let want = att_cpu::attention((&x, &view), (&x, &view), (&x, &view), 0.25);
            assert_close("split attention", &out.read_f32().unwrap(), &want, 1e-4, 1e-3);
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(matches!(e, EngineError::TooLarge { .. }), "{msg}");
            assert!(msg.contains("98304") && msg.contains("65536") && msg.contains("storage binding"), "{msg}");
        }
    }
    // A small attention on the same device still matches the reference.
    let (tokens, heads, dh) = (20usize, 2usize, 8usize);
    let view = HeadView::contiguous(1, tokens, heads, dh);
    let x = rng.vec(tokens * heads * dh, -1.0, 1.0);
    let tx = Tensor::from_f32(&g, &[1, tokens, heads * dh], &x).unwrap();
    let mut b = Batch::new(&g);
    let out = attention(&mut b, (&tx, view), (&tx, view), (&tx, view), 0.3).unwrap();
    b.submit();
    let want = att_cpu::attention((&x, &view), (&x, &view), (&x, &view), 0.3);
    assert_close("small attention", &out.read_f32().unwrap(), &want, 1e-4, 1e-3);
}

#[test]
fn a_kernel_with_more_storage_buffers_than_the_device_allows_is_refused_by_name() {
    let _g = gpu();
    // 3 storage buffers per stage: element-wise add (a, b, out) fits, a matmul with bias and
    // residual (a, w, out, bias, residual, …) does not.
    let g = small(GpuOptions { max_storage_buffers: Some(3), ..GpuOptions::default() });
    assert_eq!(g.limits().max_storage_buffers_per_shader_stage, 3);
    let t = Tensor::from_f32(&g, &[4], &[1.0, 2.0, 3.0, 4.0]).unwrap();
    let mut b = Batch::new(&g);
    let s = add(&mut b, &t, &t).unwrap();
    b.submit();
    assert_eq!(s.read_f32().unwrap(), [2.0, 4.0, 6.0, 8.0]);
    let w = Tensor::from_f32(&g, &[2, 4], &[0.5; 8]).unwrap();
    let x = Tensor::from_f32(&g, &[1, 4], &[1.0; 4]).unwrap();
    let bias = Tensor::from_f32(&g, &[2], &[1.0, 2.0]).unwrap();
    let res = Tensor::from_f32(&g, &[1, 2], &[1.0, 2.0]).unwrap();
    let mut b = Batch::new(&g);
    let e = linear(&mut b, &x, &w, Epilogue { bias: Some(&bias), residual: Some(&res), ..Default::default() })
        .expect_err("a 3-buffer device cannot run a matmul with bias and residual");
    let msg = e.to_string();
    assert!(matches!(e, EngineError::KernelLimit { limit: 3, .. }), "{msg}");
    assert!(msg.contains("matmul") && msg.contains("max_storage_buffers_per_shader_stage"), "{msg}");
}

#[test]
fn tensors_beyond_the_largest_buffer_are_refused_before_allocation() {
    let _g = gpu();
    let g = small(GpuOptions { max_buffer_size: Some(1 << 20), ..GpuOptions::default() });
    assert!(g.limits().max_buffer_size <= 1 << 20 && g.max_binding() <= 1 << 20);
    let e = Tensor::empty(&g, &[512, 1024], DType::F32).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("[512, 1024]") && msg.contains("2097152") && msg.contains("1048576"), "{msg}");
    let e = Tensor::from_f32(&g, &[300, 1000], &vec![0.0; 300_000]).unwrap_err().to_string();
    assert!(e.contains("[300, 1000]") && e.contains("buffer"), "{e}");
}

#[test]
fn f16_uploads_refuse_values_beyond_the_half_range() {
    let (_g, g) = gpu();
    let e = Tensor::from_f32_as_f16(&g, &[3], &[1.0, 7.0e4, 2.0]).unwrap_err().to_string();
    assert!(e.contains("element 1") && e.contains("f16"), "{e}");
    assert!(Tensor::from_f32_as_f16(&g, &[2], &[1.0, -65504.0]).is_ok());
}
