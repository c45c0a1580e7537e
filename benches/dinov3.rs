//! DINOv3 backbone forward latency and achieved GFLOP/s with random weights (f16 matrices, as
//! SAM-3D-Body runs it): ViT-S/16 at 224² under criterion, and ViT-H+/16 at 512² with a plain
//! loop (one forward takes minutes on a software rasteriser, below criterion's 10 samples).
//! Each timed forward includes its submissions and a final device sync; the first (pipeline
//! builds, buffer creation) is not timed.
//!
//! `B3D_BENCH_HPLUS_RUNS` (default 2) sets the timed ViT-H+ runs; 0 skips it.
//! `B3D_BENCH_HPLUS_BATCHES` (default `1`, e.g. `1,8,32` on a GPU) the image batches, and
//! `B3D_BENCH_HPLUS_SIZE` (default 512) the image side (benches/gpu.sh `--small` uses 224).

mod common;

use std::time::{Duration, Instant};

use b3d_engine::{Gpu, Tensor};
use b3d_model::dinov3::{Dinov3, Variant};
use common::{open, peak};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn images(gpu: &Gpu, b: usize, h: usize, w: usize) -> Tensor {
    let n = b * 3 * h * w;
    let px: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
    Tensor::from_f32(gpu, &[b, 3, h, w], &px).expect("upload")
}

fn forward(gpu: &Gpu, model: &Dinov3, x: &Tensor) {
    let out = model.forward(x).expect("forward");
    gpu.sync().expect("device sync");
    drop(out);
}

fn bench_small(c: &mut Criterion, gpu: &Gpu) {
    let cfg = Variant::S16.config();
    let model = Dinov3::random(gpu, &cfg, 1, true).expect("ViT-S/16");
    let x = images(gpu, 1, 224, 224);
    forward(gpu, &model, &x);
    let mut g = c.benchmark_group("dinov3");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    g.throughput(Throughput::Elements(cfg.flops(224, 224) as u64));
    g.bench_function("vits16_224_f16", |b| {
        b.iter_custom(|it| {
            let t = Instant::now();
            for _ in 0..it {
                forward(gpu, &model, &x);
            }
            t.elapsed()
        })
    });
    g.finish();
}

fn bench_hplus(gpu: &Gpu) {
    let runs: usize = std::env::var("B3D_BENCH_HPLUS_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    if runs == 0 {
        return;
    }
    let cfg = Variant::HPlus16.config();
    let t = Instant::now();
    let model = Dinov3::random(gpu, &cfg, 2, true).expect("ViT-H+/16");
    eprintln!("dinov3/vith16plus: random f16 weights uploaded in {:.1} s", t.elapsed().as_secs_f64());
    let side: usize = std::env::var("B3D_BENCH_HPLUS_SIZE").ok().and_then(|v| v.parse().ok()).unwrap_or(512);
    let batches: Vec<usize> = std::env::var("B3D_BENCH_HPLUS_BATCHES")
        .ok()
        .map(|v| v.split(',').filter_map(|s| s.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![1]);
    for b in batches {
        let x = images(gpu, b, side, side);
        let t = Instant::now();
        forward(gpu, &model, &x);
        eprintln!("dinov3/vith16plus_{side}_f16/batch_{b}: first (untimed) forward {:.1} s", t.elapsed().as_secs_f64());
        let mut times = Vec::new();
        for _ in 0..runs {
            let t = Instant::now();
            forward(gpu, &model, &x);
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let k = times.len();
        let median = if k % 2 == 1 { times[k / 2] } else { (times[k / 2 - 1] + times[k / 2]) / 2.0 };
        let flops = b as f64 * cfg.flops(side, side);
        let stats = gpu.pool().stats();
        println!(
            "dinov3/vith16plus_{side}_f16/batch_{b}: runs {:?} s, median {median:.2} s, {:.1} GFLOP per forward, {:.2} GFLOP/s; device buffers created {} ({:.2} GiB, weights included)",
            times.iter().map(|t| (t * 100.0).round() / 100.0).collect::<Vec<_>>(),
            flops / 1e9,
            flops / median / 1e9,
            stats.created,
            stats.created_bytes as f64 / (1u64 << 30) as f64
        );
    }
}

fn benches(c: &mut Criterion) {
    let gpu = open();
    let s = Variant::S16.config();
    println!("FMA peak before: {:.1} GFLOP/s", peak(&gpu));
    println!("ViT-S/16 at 224²: {:.2} GFLOP per forward", s.flops(224, 224) / 1e9);
    bench_small(c, &gpu);
    println!("FMA peak between: {:.1} GFLOP/s", peak(&gpu));
    bench_hplus(&gpu);
    println!("FMA peak after: {:.1} GFLOP/s", peak(&gpu));
}

criterion_group!(dinov3, benches);
criterion_main!(dinov3);
