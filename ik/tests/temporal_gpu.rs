//! The GPU path of the sequence refinement (`fit::temporal::apply_gpu`, f32 PCG per
//! Gauss–Newton step, ik/src/lm/temporal_gpu.rs) against the f64 CPU path on a short B3D-99
//! trial (the example gait at 100 Hz, 15 mm noise, a gap; as ik/tests/temporal.rs): the same
//! final objective within 1e-3 (relative) and the same median joint-angle error against the
//! truth within 0.05°. `B3D_TEMPORAL_GPU_FRAMES` and `B3D_TEMPORAL_GPU_K` (a list) change the
//! length and the PCG iterations per step, to measure them (docs/fit.md, "GPU path").

use std::f64::consts::PI;

use b3d_engine::testing::gpu;
use b3d_ik::fit::{self, opensim_angles, opensim_names, FitOptions, MotStyle};
use b3d_ik::lm::band_pcg::BandPcg;
use b3d_ik::lm::temporal::TemporalOptions;
use b3d_ik::lm::Config;
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

const RATE: f64 = 100.0;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The truth's pose in the OpenSim lab frame (Y up) the fit reads (world Z up → lab).
fn lab_pose(mut q: Vec<f64>) -> Vec<f64> {
    let r = axis_angle(&[1.0, 0.0, 0.0], -PI / 2.0);
    let (p, o) = ([q[0], q[1], q[2]], [q[3], q[4], q[5], q[6]]);
    q[..3].copy_from_slice(&[p[0], p[2], -p[1]]);
    q[3..7].copy_from_slice(&quat_mul_wxyz(&r, &o));
    q
}

/// Median over frames and angle coordinates (translations left out) of |a − b| in degrees.
fn median_diff(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let names = opensim_names();
    let keep: Vec<usize> =
        (0..names.len()).filter(|&i| !["_tx", "_ty", "_tz"].iter().any(|s| names[i].ends_with(s))).collect();
    let mut d = Vec::new();
    for (x, y) in a.iter().zip(b) {
        let ax = opensim_angles(x, MotStyle::default()).unwrap();
        let ay = opensim_angles(y, MotStyle::default()).unwrap();
        d.extend(keep.iter().map(|&i| (ax[i] - ay[i]).abs().to_degrees()));
    }
    median(d)
}

fn poses(r: &fit::FitResult) -> Vec<Vec<f64>> {
    r.frames.iter().map(|f| f.state.qpos.clone()).collect()
}

#[test]
fn gpu_refinement_matches_the_cpu_refinement_on_b3d99() {
    let (_g, gpu) = gpu();
    let pcg = BandPcg::new(&gpu).unwrap();
    let frames: usize = std::env::var("B3D_TEMPORAL_GPU_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(10);
    let traj = fit::example::synthetic(RATE, frames, 0.015, 18, 8..12);
    let opts = FitOptions { warm: Config::warm().with_iterations(&[10, 20, 20]), ..FitOptions::default() };
    let fitted = fit::fit_trajectory(&traj, &opts, |_, _| {}).unwrap();
    let topts = TemporalOptions::default();
    let truth: Vec<Vec<f64>> = (0..frames).map(|f| lab_pose(fit::example::pose(f as f64 / RATE))).collect();
    let mut cpu = fitted.clone();
    let t0 = std::time::Instant::now();
    let sc = fit::temporal::apply(&mut cpu, &traj, &opts, &topts).unwrap();
    let tc = t0.elapsed().as_secs_f64();
    let ks: Vec<usize> = std::env::var("B3D_TEMPORAL_GPU_K")
        .ok()
        .map(|v| v.split(',').filter_map(|k| k.parse().ok()).collect())
        .unwrap_or_else(|| vec![topts.pcg_iterations]);
    let mut out = Vec::new();
    for k in ks {
        let mut g = fitted.clone();
        let t0 = std::time::Instant::now();
        let sg = fit::temporal::apply_gpu(
            &pcg,
            &mut g,
            &traj,
            &opts,
            &TemporalOptions { pcg_iterations: k, ..topts.clone() },
        )
        .unwrap();
        let tg = t0.elapsed().as_secs_f64();
        let rel = (sg.cost_after - sc.cost_after) / sc.cost_after;
        let (ec, eg) = (median_diff(&poses(&cpu), &truth), median_diff(&poses(&g), &truth));
        let dang = (eg - ec).abs();
        eprintln!(
            "K {k}: CPU {:.6e} ({} steps, {tc:.1} s), GPU {:.6e} ({} steps, {tg:.1} s), rel {rel:.2e}; median error vs truth CPU {ec:.3}°, GPU {eg:.3}°; median |GPU − CPU| {:.4}°",
            sc.cost_after, sc.accepted, sg.cost_after, sg.accepted, median_diff(&poses(&g), &poses(&cpu))
        );
        assert!(sg.cost_after < sg.cost_before);
        assert_eq!(g.shared.as_ref().unwrap().delta, g.frames[0].state.delta);
        out.push((k, rel, dang));
    }
    for (k, rel, dang) in out {
        assert!(rel.abs() < 1e-3, "K {k}: GPU objective {rel:e} (relative) off the CPU's");
        assert!(dang < 0.05, "K {k}: median joint-angle error {dang}° off the CPU path's");
    }
}
