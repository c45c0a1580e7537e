//! The batched GPU LM on the default adapter: frames/s for batches of 16, 256 and 1024 synthetic
//! B3D-99 problems (markers from random in-range poses and scales with 5 mm noise), cold (the
//! paper's 133 + 133 + 134 iterations from a trunk-fitted root) and warm (100 + 100 + 100 from
//! the truth perturbed by 10° on every joint). The peer, scipy `least_squares(method="lm")` on
//! MuJoCo FK and analytic Jacobians, runs from `tools/fixtures/lm_baseline.py --bench` on the
//! same machine. `B3D_LM_BATCHES=16,256` limits the batches (a cold 1024 runs minutes on
//! lavapipe). Each iteration solves the whole batch: upload, every LM iteration in one submit,
//! read-back. Batches above 16 are timed by a single solve (printed, not in criterion's report).

use std::time::{Duration, Instant};

use b3d_engine::testing::Rng;
use b3d_engine::{Gpu, GpuOptions};
use b3d_wgpu::ik::b3d99::B3d99;
use b3d_wgpu::ik::fk::{self, Params};
use b3d_wgpu::ik::lm::{gpu::GpuSolver, Config, IkModel, State, Targets};
use b3d_wgpu::ik::mjcf::orient::{axis_angle, quat_mul};
use b3d_wgpu::ik::mjcf::JointType;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn open() -> Gpu {
    let gpu = Gpu::new(GpuOptions::default().with_env()).expect("benches need a GPU adapter");
    eprintln!("bench device: {}", gpu.info());
    gpu
}

fn random_rotation(rng: &mut Rng, angle: f64) -> [f64; 4] {
    let n = rng.normal(3);
    let l = n.iter().map(|x| (x * x) as f64).sum::<f64>().sqrt().max(1e-9);
    axis_angle(&[n[0] as f64 / l, n[1] as f64 / l, n[2] as f64 / l], angle)
}

/// A problem from a random pose (hinges uniform within their range, balls within 35°, any
/// heading) and scale; the cold start (root at the truth's, as a trunk fit gives, the rest
/// neutral) and the warm start (every joint 10° off the truth).
fn problem(ik: &IkModel, rng: &mut Rng) -> (Targets, State, State) {
    let b = B3d99::get();
    let m = &b.model;
    let mut q = b.neutral();
    for j in &m.joints {
        let a = j.qpos_adr;
        match j.kind {
            JointType::Free => {
                let r = quat_mul(
                    &axis_angle(&[0.0, 0.0, 1.0], rng.uniform(-3.0, 3.0) as f64),
                    &[q[a + 3], q[a + 4], q[a + 5], q[a + 6]],
                );
                q[a + 3..a + 7].copy_from_slice(&r);
            }
            JointType::Ball => {
                let angle = rng.uniform(0.0, 0.6) as f64;
                q[a..a + 4].copy_from_slice(&random_rotation(rng, angle));
            }
            _ if j.limited && !ik.locked_dofs.contains(&j.dof_adr) => {
                q[a] = rng.uniform(j.range[0] as f32, j.range[1] as f32) as f64
            }
            _ => {}
        }
    }
    let delta: Vec<f64> = rng.vec(b.scale.ngroups(), -0.05, 0.05).into_iter().map(f64::from).collect();
    let scales = b.scale.body_scales(&delta).expect("small deltas");
    let out = fk::forward(m, &q, &Params { scales: Some(&scales), offsets: None }).expect("finite pose");
    let positions = b
        .marker_sites
        .iter()
        .map(|&s| {
            let n = rng.normal(3);
            let x = out.site_xpos[s];
            [x[0] + 0.005 * n[0] as f64, x[1] + 0.005 * n[1] as f64, x[2] + 0.005 * n[2] as f64]
        })
        .collect();
    let targets = Targets { positions, weights: vec![1.0; b.marker_sites.len()] };
    let mut cold = ik.neutral();
    cold.qpos[..7].copy_from_slice(&q[..7]);
    let mut warm = ik.neutral();
    warm.qpos.clone_from(&q);
    let ten = 10f64.to_radians();
    for j in &m.joints {
        let a = j.qpos_adr;
        match j.kind {
            JointType::Hinge if !ik.locked_dofs.contains(&j.dof_adr) => {
                warm.qpos[a] += if rng.uniform(0.0, 1.0) < 0.5 { -ten } else { ten }
            }
            JointType::Ball | JointType::Free => {
                let o = if j.kind == JointType::Free { a + 3 } else { a };
                let r = quat_mul(
                    &[warm.qpos[o], warm.qpos[o + 1], warm.qpos[o + 2], warm.qpos[o + 3]],
                    &random_rotation(rng, ten),
                );
                warm.qpos[o..o + 4].copy_from_slice(&r);
            }
            _ => {}
        }
    }
    (targets, cold, warm)
}

/// Batches above this are timed by one solve, not criterion's ten samples: on lavapipe a cold
/// batch of 256 takes about a minute.
const ONESHOT_ABOVE: usize = 16;

fn batches() -> Vec<usize> {
    std::env::var("B3D_LM_BATCHES")
        .ok()
        .map(|v| v.split(',').filter_map(|s| s.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![16, 256, 1024])
}

fn bench_lm(c: &mut Criterion) {
    let gpu = open();
    let ik = IkModel::b3d99();
    let mut rng = Rng::new(5);
    let max = batches().into_iter().max().unwrap_or(16);
    let all: Vec<(Targets, State, State)> = (0..max).map(|_| problem(&ik, &mut rng)).collect();
    for (name, cfg) in [("cold", Config::cold()), ("warm", Config::warm())] {
        let solver = GpuSolver::new(&gpu, &ik, &cfg).expect("solver");
        // Compile the kernel outside the timings.
        let _ = solver.solve(&gpu, &[(all[0].0.clone(), all[0].1.clone())]).expect("warm-up solve");
        let mut g = c.benchmark_group(format!("lm_gpu_{name}"));
        g.sample_size(10).warm_up_time(Duration::from_millis(1)).measurement_time(Duration::from_secs(1));
        for n in batches() {
            let problems: Vec<(Targets, State)> = all[..n]
                .iter()
                .map(|(t, c0, w0)| (t.clone(), if name == "cold" { c0.clone() } else { w0.clone() }))
                .collect();
            if n > ONESHOT_ABOVE {
                let t0 = Instant::now();
                let sols = solver.solve(&gpu, &problems).expect("solve");
                let dt = t0.elapsed().as_secs_f64();
                let rms = sols.iter().map(|s| s.rms).fold(0.0, f64::max);
                eprintln!(
                    "lm_gpu_{name}/batch_{n}: one solve {dt:.1} s, {:.2} frames/s (worst marker RMS {:.1} mm)",
                    n as f64 / dt,
                    rms * 1e3
                );
                continue;
            }
            g.throughput(Throughput::Elements(n as u64));
            g.bench_function(format!("batch_{n}"), |b| {
                b.iter_custom(|iters| {
                    let start = Instant::now();
                    for _ in 0..iters {
                        let sols = solver.solve(&gpu, &problems).expect("solve");
                        assert_eq!(sols.len(), n);
                    }
                    start.elapsed()
                })
            });
        }
        g.finish();
    }
}

criterion_group!(benches, bench_lm);
criterion_main!(benches);
