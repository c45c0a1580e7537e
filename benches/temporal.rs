//! The sequence refinement (`fit --temporal`, ik/src/lm/temporal.rs) of a 10 s clip at 30 fps
//! (300 frames, one window) beside solving the frames one by one, in one run: the per-frame fit
//! on the CPU (each frame warm from the one before) and on the GPU (waves, ik/src/fit/waves.rs),
//! and the refinement of the CPU fit's answer (f64, CPU; and `refine_gpu_{n}`, its banded solves as
//! the batched f32 PCG on the adapter). The clip is the example's gait
//! (`b3d_ik::fit::example::synthetic`) with 15 mm marker noise and a 0.5 s marker gap;
//! `B3D_TEMPORAL_FRAMES` changes its length. The per-frame fits cost the same per frame at any
//! length, so they run on the clip's first `B3D_TEMPORAL_PER_FRAME` (default 30) frames to keep
//! the bench minutes long; compare them per frame (criterion's throughput). Schedules are the
//! light ones of benches/fit.rs. Each sample is one whole fit or refinement; the GPU one ends
//! with a device sync. On a software adapter `refine_gpu_300` takes minutes per sample: run
//! `-- 'per_frame|refine_cpu'` there, or shorten the clip with `B3D_TEMPORAL_FRAMES`.

mod common;

use std::time::{Duration, Instant};

use b3d_wgpu::ik::fit::{self, FitOptions, GpuFrameSolver};
use b3d_wgpu::ik::lm::temporal::TemporalOptions;
use b3d_wgpu::ik::lm::Config;
use common::open;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn bench_temporal(c: &mut Criterion) {
    let gpu = open();
    let n: usize = std::env::var("B3D_TEMPORAL_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(300);
    let traj = fit::example::synthetic(30.0, n, 0.015, 18, 60..75);
    let opts = FitOptions {
        cold: Config::cold().with_iterations(&[40, 60, 60]),
        warm: Config::warm().with_iterations(&[10, 20, 20]),
        scale_frames: 4,
        ..FitOptions::default()
    };
    let solver = GpuFrameSolver::new(&gpu);
    let per_frame = fit::fit_trajectory(&traj, &opts, |_, _| {}).expect("CPU fit");
    let k: usize = std::env::var("B3D_TEMPORAL_PER_FRAME").ok().and_then(|v| v.parse().ok()).unwrap_or(30).min(n);
    let mut short = traj.clone();
    short.frames.truncate(k);
    short.times.truncate(k);
    // Compiles the kernel outside the timings.
    let _ = pollster::block_on(fit::fit_trajectory_async(&short, &opts, &solver, |_, _| {})).expect("warm-up fit");
    let topts = TemporalOptions::default();
    let mut g = c.benchmark_group("temporal_30fps");
    g.sample_size(10).warm_up_time(Duration::from_millis(1)).measurement_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(k as u64));
    g.bench_function(format!("per_frame_cpu_{k}"), |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                let r = fit::fit_trajectory(&short, &opts, |_, _| {}).expect("CPU fit");
                assert_eq!(r.frames.len(), k);
            }
            start.elapsed()
        })
    });
    g.bench_function(format!("per_frame_gpu_{k}"), |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                let r =
                    pollster::block_on(fit::fit_trajectory_async(&short, &opts, &solver, |_, _| {})).expect("GPU fit");
                assert_eq!(r.frames.len(), k);
            }
            gpu.sync().expect("device sync");
            start.elapsed()
        })
    });
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function(format!("refine_cpu_{n}"), |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let mut r = per_frame.clone();
                let start = Instant::now();
                let s = fit::temporal::apply(&mut r, &traj, &opts, &topts).expect("refinement");
                total += start.elapsed();
                assert!(s.cost_after < s.cost_before);
            }
            total
        })
    });
    // The same refinement with each Gauss–Newton step's banded solves as the batched f32 PCG
    // on the adapter (ik/src/lm/band_pcg.rs); the linearisation and steps stay f64 on the CPU.
    let pcg = b3d_wgpu::ik::lm::band_pcg::BandPcg::new(&gpu).expect("band PCG kernels");
    g.bench_function(format!("refine_gpu_{n}"), |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let mut r = per_frame.clone();
                let start = Instant::now();
                let s = fit::temporal::apply_gpu(&pcg, &mut r, &traj, &opts, &topts).expect("GPU refinement");
                total += start.elapsed();
                assert!(s.cost_after < s.cost_before);
            }
            total
        })
    });
    g.finish();
}

criterion_group!(benches, bench_temporal);
criterion_main!(benches);
