//! B3D-99 forward kinematics on the default adapter: batched GPU FK, site Jacobians and the
//! reverse-mode VJP at batches 1 … 65536, beside the f64 CPU reference (one core). The peer,
//! MuJoCo's C `mj_kinematics` loop, runs from tools/bench_mujoco_fk.py in the same run (with
//! `B3D_MUJOCO_PYTHON`, default `tools/.venv/bin/python`; skipped with a note when absent), and
//! the bench prints our poses/s over MuJoCo's at batch 4096 for the full and the sites-only FK
//! (each the median of `B3D_FK_RATIO_RUNS`, default 15, hand-timed runs).
//! Throughput is in poses ("elements") per second. Each iteration records, submits and waits.

mod common;

use std::time::Duration;

use b3d_engine::testing::Rng;
use b3d_engine::Tensor;
use b3d_wgpu::ik::b3d99::B3d99;
use b3d_wgpu::ik::fk::{self, gpu as fkg};
use common::{env_count, hand_timed, median, open, poses, timed};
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
    g.finish();
    let mut g = c.benchmark_group("fk_b3d99_sites");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for n in [1usize, 256, 4096, 65536] {
        let q = Tensor::from_f32(&gpu, &[n, m.nq], &q_all[..n * m.nq]).expect("upload");
        let d = Tensor::from_f32(&gpu, &[n, 14], &delta_all[..n * 14]).expect("upload");
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("gpu/{n}"), |bch| {
            bch.iter_custom(|it| {
                timed(&gpu, it, |bt| {
                    drop(
                        fkg::forward_sites(bt, &gm, &fkg::Inputs { qpos: &q, delta: Some(&d), offsets: None })
                            .expect("fk"),
                    )
                })
            })
        });
    }
    g.finish();
    let mut g = c.benchmark_group("fk_b3d99");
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

/// Our FK (full and sites-only) at batch 4096 against MuJoCo's C loop, timed back to back.
fn ratio_to_mujoco(_c: &mut Criterion) {
    let gpu = open();
    let b = B3d99::get();
    let m = &b.model;
    let gm = fkg::GpuModel::new(&gpu, m, &b.scale).expect("upload model");
    let mut rng = Rng::new(3);
    let n = 4096;
    let q = Tensor::from_f32(&gpu, &[n, m.nq], &poses(m, n, &mut rng)).expect("upload");
    let d = Tensor::from_f32(&gpu, &[n, 14], &rng.vec(n * 14, -0.1, 0.1)).expect("upload");
    let runs = env_count("B3D_FK_RATIO_RUNS", 15);
    let inp = fkg::Inputs { qpos: &q, delta: Some(&d), offsets: None };
    let full = median(&hand_timed(runs, || {
        timed(&gpu, 1, |bt| drop(fkg::forward(bt, &gm, &inp).expect("fk")));
    }));
    let sites = median(&hand_timed(runs, || {
        timed(&gpu, 1, |bt| drop(fkg::forward_sites(bt, &gm, &inp).expect("fk")));
    }));
    let python = std::env::var("B3D_MUJOCO_PYTHON").unwrap_or_else(|_| "tools/.venv/bin/python".into());
    let peer = std::process::Command::new(&python)
        .args(["tools/bench_mujoco_fk.py", "--poses", "20000", "--jac-poses", "10"])
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output();
    let mujoco = match peer {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout).to_string();
            text.lines()
                .find(|l| l.contains("\"fk_poses_per_s\""))
                .and_then(|l| l.split(':').nth(1))
                .and_then(|v| v.trim().trim_end_matches(',').parse::<f64>().ok())
        }
        _ => None,
    };
    let ours = |t: f64| n as f64 / t;
    eprintln!("fk ratio (batch {n}, device {}):", gpu.info());
    eprintln!("  ours full FK   {:.0} poses/s ({:.2} ms)", ours(full), full * 1e3);
    eprintln!("  ours sites-only {:.0} poses/s ({:.2} ms)", ours(sites), sites * 1e3);
    match mujoco {
        Some(mj) => {
            eprintln!("  MuJoCo C loop   {mj:.0} poses/s (same run)");
            eprintln!("  ratio full {:.2}x, sites-only {:.2}x", ours(full) / mj, ours(sites) / mj);
        }
        None => eprintln!("  MuJoCo peer not run ({python} tools/bench_mujoco_fk.py failed or is absent)"),
    }
}

criterion_group!(benches, bench_fk, ratio_to_mujoco);
criterion_main!(benches);
