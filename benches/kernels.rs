//! Kernel benches on the default adapter: matmul and attention at DINOv3 shapes, LayerNorm, and
//! the FMA-peak microkernel they are quoted against. Throughput is reported as FLOP/s
//! (criterion's "elements" are FLOPs here). Each iteration records, submits and waits.

mod common;

use std::time::Duration;

use b3d_engine::ops::attention::{attention_with, Plan};
use b3d_engine::ops::matmul::{matmul_with, Epilogue, Layout, Tile};
use b3d_engine::ops::norm::layer_norm;
use b3d_engine::ops::peak::fma_peak;
use b3d_engine::ops::rope::HeadView;
use b3d_engine::testing::Rng;
use b3d_engine::{Gpu, Tensor};
use common::{open, timed};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

/// The peak is measured at the start and again at the end: the machine's speed drifts, and a
/// ratio is only meaningful against a peak taken in the same run.
fn bench_peak(c: &mut Criterion, gpu: &Gpu, group: &str) {
    let n = 16 * 1024;
    let x = Tensor::from_f32(gpu, &[n], &Rng::new(1).vec(n, -0.5, 0.5)).expect("upload");
    let iters = 2048u32;
    let mut g = c.benchmark_group(group);
    for nacc in [4u32, 8, 16] {
        g.throughput(Throughput::Elements(8 * nacc as u64 * iters as u64 * n as u64));
        g.bench_function(format!("vec4x{nacc}"), |b| {
            b.iter_custom(|it| timed(gpu, it, |bt| drop(fma_peak(bt, &x, nacc, iters).expect("fma_peak"))))
        });
    }
    g.finish();
}

fn bench_matmul(c: &mut Criterion, gpu: &Gpu) {
    let mut rng = Rng::new(2);
    let shapes: &[(&str, usize, usize, usize)] = &[
        ("qkv_1029x1280x3840", 1029, 1280, 3840),
        ("fc1_1029x1280x5120", 1029, 1280, 5120),
        ("fc2_1029x5120x1280", 1029, 5120, 1280),
        ("square_1024", 1024, 1024, 1024),
    ];
    let mut tiles = vec![
        ("portable_8x8", Tile::PORTABLE),
        ("reg_4x4_wg16", Tile { tm: 4, tn: 4, wgx: 16, wgy: 16, subgroup: false }),
    ];
    let best = Tile::best(gpu);
    if best.subgroup {
        tiles.push(("subgroup_16x8", best));
        tiles.push(("subgroup_16x4", Tile { tm: 16, tn: 4, wgx: 8, wgy: 8, subgroup: true }));
        tiles.push(("subgroup_8x8", Tile { tm: 8, tn: 8, wgx: 8, wgy: 8, subgroup: true }));
        // B3D_BENCH_EXPLORE=1 adds the other subgroup tiles that were tried for Tile::best.
        if std::env::var("B3D_BENCH_EXPLORE").is_ok() {
            for (tm, tn, wgy) in [
                (32u32, 4u32, 8u32),
                (24, 4, 8),
                (24, 8, 8),
                (32, 8, 8),
                (16, 12, 8),
                (16, 8, 4),
                (16, 8, 16),
                (40, 4, 8),
            ] {
                let name: &'static str = Box::leak(format!("subgroup_{tm}x{tn}_wgy{wgy}").into_boxed_str());
                tiles.push((name, Tile { tm, tn, wgx: 8, wgy, subgroup: true }));
            }
        }
    }
    let filter: Option<String> = std::env::var("B3D_BENCH_TILES").ok();
    let mut g = c.benchmark_group("matmul");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(8));
    for &(name, m, k, n) in shapes {
        let a = Tensor::from_f32(gpu, &[m, k], &rng.vec(m * k, -1.0, 1.0)).expect("upload");
        let w = Tensor::from_f32(gpu, &[n, k], &rng.vec(n * k, -1.0, 1.0)).expect("upload");
        g.throughput(Throughput::Elements(2 * (m * k * n) as u64));
        for (tname, tile) in &tiles {
            if filter.as_ref().is_some_and(|f| !f.split(',').any(|x| x == *tname)) {
                continue;
            }
            g.bench_function(format!("{name}/{tname}"), |b| {
                b.iter_custom(|it| {
                    timed(gpu, it, |bt| {
                        drop(matmul_with(bt, &a, &w, Layout::Bt, Epilogue::default(), Some(*tile)).expect("matmul"))
                    })
                })
            });
        }
    }
    g.finish();
}

fn bench_attention(c: &mut Criterion, gpu: &Gpu) {
    let mut rng = Rng::new(4);
    let (n, heads, dh) = (1029usize, 20usize, 64usize);
    let qkv = Tensor::from_f32(gpu, &[1, n, 3 * heads * dh], &rng.vec(n * 3 * heads * dh, -1.0, 1.0)).expect("upload");
    let view = |w| (&qkv, HeadView::qkv(1, n, heads, dh, w));
    let mut plans =
        vec![("best", Plan::best(gpu)), ("best_plain", Plan::best_plain(gpu)), ("portable", Plan::PORTABLE)];
    plans.dedup_by(|a, b| a.1 == b.1);
    let mut g = c.benchmark_group("attention");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(6));
    g.throughput(Throughput::Elements(4 * (n * n * dh * heads) as u64));
    for (name, plan) in plans {
        g.bench_function(format!("h20_n1029_d64/{name}"), |b| {
            b.iter_custom(|it| {
                timed(gpu, it, |bt| {
                    drop(attention_with(bt, view(0), view(1), view(2), 0.125, Some(plan)).expect("attention"))
                })
            })
        });
    }
    g.finish();
}

fn bench_layer_norm(c: &mut Criterion, gpu: &Gpu) {
    let mut rng = Rng::new(3);
    let (rows, cols) = (1029usize, 1280usize);
    let x = Tensor::from_f32(gpu, &[rows, cols], &rng.vec(rows * cols, -1.0, 1.0)).expect("upload");
    let g = Tensor::from_f32(gpu, &[cols], &rng.vec(cols, 0.5, 1.5)).expect("upload");
    let bt = Tensor::from_f32(gpu, &[cols], &rng.vec(cols, -0.5, 0.5)).expect("upload");
    let mut grp = c.benchmark_group("layer_norm");
    grp.sample_size(20).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    // Bytes moved: read x twice, write y once.
    grp.throughput(Throughput::Bytes(3 * 4 * (rows * cols) as u64));
    grp.bench_function("1029x1280", |b| {
        b.iter_custom(|it| timed(gpu, it, |bb| drop(layer_norm(bb, &x, &g, &bt, 1e-5).expect("layer_norm"))))
    });
    grp.finish();
}

/// The acceptance ratios, measured adjacently: this machine's speed drifts by tens of percent
/// over minutes, so each round times the FMA peak right before the kernels it is compared with.
fn bench_paired(c: &mut Criterion, gpu: &Gpu) {
    let mut rng = Rng::new(5);
    let n = 16 * 1024;
    let x = Tensor::from_f32(gpu, &[n], &rng.vec(n, -0.5, 0.5)).expect("upload");
    let iters = 2048u32;
    let (m, k, nn) = (1029usize, 1280usize, 5120usize);
    let a = Tensor::from_f32(gpu, &[m, k], &rng.vec(m * k, -1.0, 1.0)).expect("upload");
    let w = Tensor::from_f32(gpu, &[nn, k], &rng.vec(nn * k, -1.0, 1.0)).expect("upload");
    let (t, heads, dh) = (1029usize, 20usize, 64usize);
    let qkv = Tensor::from_f32(gpu, &[1, t, 3 * heads * dh], &rng.vec(t * 3 * heads * dh, -1.0, 1.0)).expect("upload");
    let view = |wh| (&qkv, HeadView::qkv(1, t, heads, dh, wh));
    let tile = Tile::best(gpu);
    let plan = Plan::best(gpu);
    let mut g = c.benchmark_group("paired");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for round in 0..3 {
        for nacc in [8u32, 16] {
            g.throughput(Throughput::Elements(8 * nacc as u64 * iters as u64 * n as u64));
            g.bench_function(format!("r{round}/fma_peak_vec4x{nacc}"), |b| {
                b.iter_custom(|it| timed(gpu, it, |bt| drop(fma_peak(bt, &x, nacc, iters).expect("fma_peak"))))
            });
        }
        g.throughput(Throughput::Elements(2 * (m * k * nn) as u64));
        g.bench_function(format!("r{round}/matmul_fc1_1029x1280x5120"), |b| {
            b.iter_custom(|it| {
                timed(gpu, it, |bt| {
                    drop(matmul_with(bt, &a, &w, Layout::Bt, Epilogue::default(), Some(tile)).expect("matmul"))
                })
            })
        });
        g.throughput(Throughput::Elements(4 * (t * t * dh * heads) as u64));
        g.bench_function(format!("r{round}/attention_h20_n1029_d64"), |b| {
            b.iter_custom(|it| {
                timed(gpu, it, |bt| {
                    drop(attention_with(bt, view(0), view(1), view(2), 0.125, Some(plan)).expect("attention"))
                })
            })
        });
    }
    g.finish();
}

fn all(c: &mut Criterion) {
    let gpu = open();
    bench_paired(c, &gpu);
    bench_peak(c, &gpu, "fma_peak");
    bench_matmul(c, &gpu);
    bench_attention(c, &gpu);
    bench_layer_norm(c, &gpu);
    bench_peak(c, &gpu, "fma_peak_end");
}

criterion_group!(benches, all);
criterion_main!(benches);
