//! The batched GPU LM on the default adapter: frames/s for batches of 16, 256 and 1024 synthetic
//! B3D-99 problems (markers from random in-range poses and scales with 5 mm noise), cold (the
//! paper's 133 + 133 + 134 iterations from a trunk-fitted root) and warm (100 + 100 + 100 from
//! the truth perturbed by 10° on every joint). The peer, scipy `least_squares(method="lm")` on
//! MuJoCo FK and analytic Jacobians, runs from `tools/fixtures/lm_baseline.py --bench` on the
//! same machine. `B3D_LM_BATCHES=16,256` limits the batches (a cold 1024 runs minutes on
//! lavapipe). Each iteration solves the whole batch: upload, every LM iteration in one submit,
//! read-back. Batches above 16 are timed by a single solve (printed, not in criterion's report).
//!
//! First, a same-run comparison (`B3D_LM_RATIO_BATCH`, default 64; 0 skips it): one cold solve of
//! that batch with the table-driven FK, one with the FK unrolled per model (the kernel before the
//! compile-time work), and the f64 CPU solver, one core, on the first `B3D_LM_RATIO_CPU`
//! (default 8) of the same problems, half of them before the GPU solves and half after; frames/s and the mean final cost of the problems both solved,
//! so the ratio is at equal final cost. `B3D_LM_RATIO_UNROLLED=0` leaves out the unrolled-FK solve.
//!
//! Then the per-dispatch breakdown (`B3D_LM_PROFILE`, batches, default `16,1024`; empty skips
//! it): the first `B3D_LM_PROFILE_ITERS` (default 3) iterations of each cold stage, every
//! dispatch submitted alone and waited for, summed per step kind. At batch 16 (one workgroup)
//! the times are mostly fixed per-dispatch cost; at 1024 mostly per-problem work. Both problem
//! mappings are profiled (one invocation per problem; one workgroup per problem for the assembly
//! and the factorisation), the adapter's default marked.

mod common;

use std::time::{Duration, Instant};

use b3d_engine::testing::Rng;
use b3d_wgpu::ik::lm::gpu::{GpuSolver, ProblemMapping};
use b3d_wgpu::ik::lm::{Config, IkModel, State, Targets};
use common::{lm_problem, open};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

/// Batches above this are timed by one solve, not criterion's ten samples: on lavapipe a cold
/// batch of 256 takes about a minute.
const ONESHOT_ABOVE: usize = 16;

fn batches() -> Vec<usize> {
    std::env::var("B3D_LM_BATCHES")
        .ok()
        .map(|v| v.split(',').filter_map(|s| s.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![16, 256, 1024])
}

/// Frames/s and final costs: GPU (table FK), GPU (unrolled FK), CPU f64, on the same problems.
fn ratio(gpu: &b3d_engine::Gpu, ik: &IkModel, all: &[(Targets, State, State)]) {
    let n = common::env_count("B3D_LM_RATIO_BATCH", 64).min(all.len());
    let ncpu = common::env_count("B3D_LM_RATIO_CPU", 8).min(n);
    if n == 0 {
        return;
    }
    let cfg = Config::cold();
    let problems: Vec<(Targets, State)> = all[..n].iter().map(|(t, c0, _)| (t.clone(), c0.clone())).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    // The CPU solves half its problems before the GPU solves and half after, so that a drift
    // of the shared machine's speed over the minutes between them falls on both sides.
    let half = ncpu / 2;
    let cpu_solve = |range: std::ops::Range<usize>| -> (Vec<f64>, f64) {
        let t0 = Instant::now();
        let c =
            problems[range].iter().map(|(t, s)| b3d_wgpu::ik::lm::solve(ik, &cfg, t, s).expect("cpu").cost).collect();
        (c, t0.elapsed().as_secs_f64())
    };
    let (mut cpu, dt_before) = cpu_solve(0..half);
    let mut gpu_costs = Vec::new();
    // B3D_LM_RATIO_UNROLLED=0 skips the unrolled-FK solve (its cold compile is minutes on llvmpipe).
    let variants: &[bool] = if common::env_count("B3D_LM_RATIO_UNROLLED", 1) == 0 { &[false] } else { &[false, true] };
    for &unrolled in variants {
        let solver = GpuSolver::new(gpu, ik, &cfg).expect("solver").with_unrolled_fk(unrolled);
        let _ = solver.solve(gpu, &problems[..1]).expect("warm-up solve");
        let t0 = Instant::now();
        let sols = solver.solve(gpu, &problems).expect("solve");
        let dt = t0.elapsed().as_secs_f64();
        let costs: Vec<f64> = sols.iter().map(|s| s.cost).collect();
        eprintln!(
            "lm_ratio/gpu_{}/batch_{n}: {dt:.1} s, {:.2} frames/s, mean cost of the first {ncpu} {:.4e}",
            if unrolled { "unrolled_fk" } else { "table_fk" },
            n as f64 / dt,
            mean(&costs[..ncpu])
        );
        gpu_costs.push((n as f64 / dt, mean(&costs[..ncpu])));
    }
    let (after, dt_after) = cpu_solve(half..ncpu);
    cpu.extend(after);
    let dt = dt_before + dt_after;
    let cpu_fps = ncpu as f64 / dt;
    eprintln!("lm_ratio/cpu_f64/{ncpu}: {dt:.1} s, {cpu_fps:.2} frames/s, mean cost {:.4e}", mean(&cpu));
    eprintln!(
        "lm_ratio: GPU (table FK) / CPU = {:.2}x; cost GPU/CPU {:.3}",
        gpu_costs[0].0 / cpu_fps,
        gpu_costs[0].1 / mean(&cpu)
    );
    if let Some(u) = gpu_costs.get(1) {
        eprintln!(
            "lm_ratio: GPU (unrolled FK) / CPU = {:.2}x, table / unrolled = {:.2}x",
            u.0 / cpu_fps,
            gpu_costs[0].0 / u.0
        );
    }
}

/// Where an iteration's time goes, per step kind, at each batch of `B3D_LM_PROFILE`.
fn profile(gpu: &b3d_engine::Gpu, ik: &IkModel, all: &[(Targets, State, State)]) {
    let list = std::env::var("B3D_LM_PROFILE").unwrap_or_else(|_| "16,1024".into());
    let iters = common::env_count("B3D_LM_PROFILE_ITERS", 3);
    for (mapping, name) in [(ProblemMapping::Invocation, "invocation"), (ProblemMapping::Workgroup, "workgroup")] {
        let solver = GpuSolver::new(gpu, ik, &Config::cold()).expect("solver").with_mapping(mapping);
        let default = if mapping == GpuSolver::new(gpu, ik, &Config::cold()).expect("solver").mapping() {
            " (this adapter's default)"
        } else {
            ""
        };
        for n in list.split(',').filter_map(|s| s.trim().parse::<usize>().ok()) {
            let n = n.min(all.len());
            let problems: Vec<(Targets, State)> = all[..n].iter().map(|(t, c0, _)| (t.clone(), c0.clone())).collect();
            let rows = solver.profile(gpu, &problems, iters).expect("profile");
            let total: f64 = rows.iter().map(|r| r.time.as_secs_f64()).sum();
            let iterations: usize = Config::cold().stages.iter().map(|s| s.iterations.min(iters)).sum();
            eprintln!(
            "lm_profile/{name}{default}/batch_{n}: {iterations} iterations, {:.1} ms per iteration, {:.2} dispatches per iteration",
            1e3 * total / iterations as f64,
            rows.iter().map(|r| r.dispatches).sum::<usize>() as f64 / iterations as f64
        );
            for r in &rows {
                let t = r.time.as_secs_f64();
                eprintln!(
                "lm_profile/{name}/batch_{n}/{:<12} {:>3} dispatches  {:>9.2} ms/iteration  {:>8.3} ms/dispatch  {:>8.2} us/problem/iteration  {:>5.1} %",
                r.step.name(),
                r.dispatches,
                1e3 * t / iterations as f64,
                1e3 * t / r.dispatches.max(1) as f64,
                1e6 * t / (iterations * n) as f64,
                100.0 * t / total.max(1e-12)
            );
            }
        }
    }
}

fn bench_lm(c: &mut Criterion) {
    let gpu = open();
    let ik = IkModel::b3d99();
    let mut rng = Rng::new(5);
    let profiled = std::env::var("B3D_LM_PROFILE").unwrap_or_else(|_| "16,1024".into());
    let max = batches()
        .into_iter()
        .chain(profiled.split(',').filter_map(|s| s.trim().parse().ok()))
        .max()
        .unwrap_or(16)
        .max(common::env_count("B3D_LM_RATIO_BATCH", 64));
    let all: Vec<(Targets, State, State)> = (0..max).map(|_| lm_problem(&ik, &mut rng)).collect();
    ratio(&gpu, &ik, &all);
    profile(&gpu, &ik, &all);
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
