//! B3D-99 forward kinematics on the default adapter: batched GPU FK, site Jacobians and the
//! reverse-mode VJP at batches 1 … 65536, beside the f64 CPU reference (one core). The peer,
//! MuJoCo's C `mj_kinematics` loop, runs from tools/bench_mujoco_fk.py on the same machine.
//! Throughput is in poses ("elements") per second. Each iteration records, submits and waits.

mod common;

use std::time::Duration;

use b3d_engine::testing::Rng;
use b3d_engine::Tensor;
use b3d_wgpu::ik::b3d99::B3d99;
use b3d_wgpu::ik::fk::{self, gpu as fkg};
use common::{open, poses, timed};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn bench_fk(c: &mut Criterion) {
    let gpu = open();
    let b = B3d99::get();
    let m = &b.model;
    let gm = fkg::GpuModel::new(&gpu, m, &b.scale).expect("upload model");
    let mut rng = Rng::new(3);
    let max = 65536;
    let q_all = poses(m, max, &mut rng);
    let delta_all = rng.vec(max * 14, -0.1, 0.1);
    let mut g = c.benchmark_group("fk_b3d99");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for n in [1usize, 256, 4096, 65536] {
        let q = Tensor::from_f32(&gpu, &[n, m.nq], &q_all[..n * m.nq]).expect("upload");
        let d = Tensor::from_f32(&gpu, &[n, 14], &delta_all[..n * 14]).expect("upload");
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("gpu/{n}"), |bch| {
            bch.iter_custom(|it| {
                timed(&gpu, it, |bt| {
                    drop(fkg::forward(bt, &gm, &fkg::Inputs { qpos: &q, delta: Some(&d), offsets: None }).expect("fk"))
                })
            })
        });
    }
    // The f64 reference on one core, for scale.
    let q64: Vec<f64> = q_all[..256 * m.nq].iter().map(|&x| x as f64).collect();
    g.throughput(Throughput::Elements(256));
    g.bench_function("cpu_f64/256", |bch| {
        bch.iter(|| {
            for p in q64.chunks(m.nq) {
                std::hint::black_box(fk::forward(m, p, &Default::default()).expect("fk"));
            }
        })
    });
    g.finish();

    let mut g = c.benchmark_group("fk_b3d99_jacobian");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for n in [1usize, 256, 1024] {
        let q = Tensor::from_f32(&gpu, &[n, m.nq], &q_all[..n * m.nq]).expect("upload");
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("gpu/{n}"), |bch| {
            bch.iter_custom(|it| {
                timed(&gpu, it, |bt| {
                    drop(fkg::jacobian(bt, &gm, &fkg::Inputs { qpos: &q, delta: None, offsets: None }).expect("jac"))
                })
            })
        });
    }
    let q64: Vec<f64> = q_all[..64 * m.nq].iter().map(|&x| x as f64).collect();
    g.throughput(Throughput::Elements(64));
    g.bench_function("cpu_f64/64", |bch| {
        bch.iter(|| {
            for p in q64.chunks(m.nq) {
                let r = fk::forward(m, p, &Default::default()).expect("fk");
                for s in 0..m.sites.len() {
                    std::hint::black_box(fk::jac_site(m, &r, s));
                }
            }
        })
    });
    g.finish();

    let mut g = c.benchmark_group("fk_b3d99_vjp");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for n in [256usize, 4096] {
        let q = Tensor::from_f32(&gpu, &[n, m.nq], &q_all[..n * m.nq]).expect("upload");
        let d = Tensor::from_f32(&gpu, &[n, 14], &delta_all[..n * 14]).expect("upload");
        let gs =
            Tensor::from_f32(&gpu, &[n, m.sites.len(), 3], &rng.vec(n * m.sites.len() * 3, -1.0, 1.0)).expect("upload");
        let gx = Tensor::from_f32(&gpu, &[n, m.bodies.len(), 3], &vec![0.0; n * m.bodies.len() * 3]).expect("upload");
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("gpu/{n}"), |bch| {
            bch.iter_custom(|it| {
                timed(&gpu, it, |bt| {
                    drop(
                        fkg::vjp(bt, &gm, &fkg::Inputs { qpos: &q, delta: Some(&d), offsets: None }, &gs, &gx)
                            .expect("vjp"),
                    )
                })
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_fk);
criterion_main!(benches);
