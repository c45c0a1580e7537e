//! `fit` of a whole trial with each solver, in one run: time per frame of the CPU fit (each
//! frame warm from the one before) and of the GPU fit (key frames cold, waves warm from solved
//! neighbours, the f64 polish; ik/src/fit/waves.rs) on the same frames and the same schedules.
//! The trial is the first `B3D_FIT_FRAMES` (default 16) frames of `data/walk.trc`, shared
//! subject scale from 4 frames; the schedules are the light ones of ik/tests/fit_gpu.rs (which
//! shows they reach the default CPU fit's answer), so a sample stays seconds on lavapipe. Each
//! sample is one whole fit; the GPU one ends with its read-backs and a device sync.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use b3d_wgpu::ik::fit::{self, FitOptions, GpuFrameSolver};
use b3d_wgpu::ik::lm::Config;
use b3d_wgpu::ik::markers;
use common::open;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn options() -> FitOptions {
    FitOptions {
        cold: Config::cold().with_iterations(&[40, 60, 60]),
        warm: Config::warm().with_iterations(&[10, 20, 20]),
        scale_frames: 4,
        ..FitOptions::default()
    }
}

fn bench_fit(c: &mut Criterion) {
    let gpu = open();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/walk.trc");
    let mut traj = markers::read(&path, None).expect("data/walk.trc");
    let n: usize = std::env::var("B3D_FIT_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(16);
    traj.frames.truncate(n);
    traj.times.truncate(n);
    let n = traj.len();
    let opts = options();
    let solver = GpuFrameSolver::new(&gpu);
    // Compiles the kernel outside the timings.
    let _ = pollster::block_on(fit::fit_trajectory_async(&traj, &opts, &solver, |_, _| {})).expect("warm-up fit");
    let mut g = c.benchmark_group("fit_walk");
    g.sample_size(10).warm_up_time(Duration::from_millis(1)).measurement_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function(format!("cpu_{n}_frames"), |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                let r = fit::fit_trajectory(&traj, &opts, |_, _| {}).expect("CPU fit");
                assert_eq!(r.frames.len(), n);
            }
            start.elapsed()
        })
    });
    // With the default f64 polish of each answer, and without (its CPU share).
    let unpolished = GpuFrameSolver::new(&gpu).with_polish(0);
    for (name, solver) in [("gpu", &solver), ("gpu_unpolished", &unpolished)] {
        g.bench_function(format!("{name}_{n}_frames"), |b| {
            b.iter_custom(|iters| {
                let start = Instant::now();
                for _ in 0..iters {
                    let r = pollster::block_on(fit::fit_trajectory_async(&traj, &opts, solver, |_, _| {}))
                        .expect("GPU fit");
                    assert_eq!(r.frames.len(), n);
                }
                gpu.sync().expect("device sync");
                start.elapsed()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_fit);
criterion_main!(benches);
