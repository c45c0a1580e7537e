//! Shared by the benches: the adapter, a timed batch loop with one device sync, and the
//! synthetic problem generators (B3D-99 poses, LM problems) the benches and their Python peers
//! agree on. Each bench includes it with `mod common;`; not every bench uses every item.
#![allow(dead_code)]

use std::time::{Duration, Instant};

use b3d_engine::ops::peak::fma_peak;
use b3d_engine::testing::Rng;
use b3d_engine::{Batch, Gpu, GpuOptions, Tensor};
use b3d_wgpu::ik::b3d99::B3d99;

use b3d_wgpu::ik::lm::{IkModel, State, Targets};
use b3d_wgpu::ik::mjcf::orient::{axis_angle, quat_mul_wxyz};
use b3d_wgpu::ik::mjcf::{JointType, Model};

/// The default adapter (honouring `B3D_ADAPTER`, `B3D_LIMITS`, `WGPU_BACKEND`), named on stderr.
pub fn open() -> Gpu {
    let gpu = Gpu::new(GpuOptions::default().with_env()).expect("benches need a GPU adapter");
    eprintln!("bench device: {}", gpu.info());
    gpu
}

/// Time `iters` runs of `f`, each recorded into its own batch, with one device sync at the end.
pub fn timed(gpu: &Gpu, iters: u64, mut f: impl FnMut(&mut Batch)) -> Duration {
    let start = Instant::now();
    for _ in 0..iters {
        let mut b = Batch::new(gpu);
        f(&mut b);
        b.submit();
    }
    gpu.sync().expect("device sync");
    start.elapsed()
}

/// The FMA-peak microkernel (16 vec4 accumulators, as in benches/kernels.rs), best of three, in
/// GFLOP/s: the machine's speed drifts, so achieved rates are quoted against a peak from the
/// same run.
pub fn peak(gpu: &Gpu) -> f64 {
    let n = 16 * 1024;
    let x = Tensor::from_f32(gpu, &[n], &vec![0.25; n]).expect("upload");
    let (nacc, iters) = (16u32, 2048u32);
    let flops = 8.0 * nacc as f64 * iters as f64 * n as f64;
    let mut best = 0.0f64;
    for _ in 0..3 {
        let t = Instant::now();
        let mut b = Batch::new(gpu);
        let y = fma_peak(&mut b, &x, nacc, iters).expect("fma_peak");
        b.submit();
        gpu.sync().expect("device sync");
        drop(y);
        best = best.max(flops / t.elapsed().as_secs_f64() / 1e9);
    }
    best
}

/// A count from environment variable `name`, `default` when unset or unparsable.
pub fn env_count(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.trim().parse().ok()).unwrap_or(default)
}

/// Wall-clock seconds of each of `runs` calls of `f` (each must end with its own device sync or
/// read-back), after one untimed call that builds the pipelines.
pub fn hand_timed(runs: usize, mut f: impl FnMut()) -> Vec<f64> {
    f();
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect()
}

/// The median of `v` (NaN when empty).
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        k if k % 2 == 1 => s[k / 2],
        k => (s[k / 2 - 1] + s[k / 2]) / 2.0,
    }
}

/// tools/bench_mujoco_fk.py draws angles up to 3.14, not π: the same bound keeps both sides on
/// one distribution.
#[allow(clippy::approx_constant)]
const PEER_PI: f32 = 3.14;

fn random_quat(rng: &mut Rng, p: &mut [f32], max: f32) {
    let axis = rng.normal(3);
    let len = axis.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
    let h = 0.5 * rng.uniform(0.0, max);
    p[0] = h.cos();
    for k in 0..3 {
        p[1 + k] = h.sin() * axis[k] / len;
    }
}

/// Random in-range poses (hinges uniform in their range, balls within 60°, free root near the
/// origin), the same distribution as tools/bench_mujoco_fk.py.
pub fn poses(m: &Model, n: usize, rng: &mut Rng) -> Vec<f32> {
    let mut q = Vec::with_capacity(n * m.nq);
    for _ in 0..n {
        let mut p = vec![0.0f32; m.nq];
        for j in &m.joints {
            let a = j.qpos_adr;
            match j.kind {
                JointType::Free => {
                    p[a] = rng.uniform(-0.5, 0.5);
                    p[a + 1] = rng.uniform(-0.5, 0.5);
                    p[a + 2] = rng.uniform(0.8, 1.2);
                    random_quat(rng, &mut p[a + 3..a + 7], PEER_PI);
                }
                JointType::Ball => random_quat(rng, &mut p[a..a + 4], 1.05),
                _ => {
                    p[a] = if j.limited {
                        rng.uniform(j.range[0] as f32, j.range[1] as f32)
                    } else {
                        rng.uniform(-PEER_PI, PEER_PI)
                    }
                }
            }
        }
        q.extend(p);
    }
    q
}

fn random_rotation(rng: &mut Rng, angle: f64) -> [f64; 4] {
    let n = rng.normal(3);
    let l = n.iter().map(|x| (x * x) as f64).sum::<f64>().sqrt().max(1e-9);
    axis_angle(&[n[0] as f64 / l, n[1] as f64 / l, n[2] as f64 / l], angle)
}

/// A problem from a random pose (hinges uniform within their range, balls within 35°, any
/// heading) and scale; the cold start (root at the truth's, as a trunk fit gives, the rest
/// neutral) and the warm start (every joint 10° off the truth).
pub fn lm_problem(ik: &IkModel, rng: &mut Rng) -> (Targets, State, State) {
    let b = B3d99::get();
    let m = &b.model;
    let mut q = b.neutral();
    for j in &m.joints {
        let a = j.qpos_adr;
        match j.kind {
            JointType::Free => {
                let r = quat_mul_wxyz(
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
    let truth = State { qpos: q.clone(), delta, offsets: Vec::new() };
    let targets = Targets::synthetic(ik, &truth, 0.005, rng).expect("a finite in-range pose");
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
                let r = quat_mul_wxyz(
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
