//! The GPU path of the sequence refinement (`fit::temporal::apply_gpu`, f32 PCG per
//! Gauss–Newton step, ik/src/lm/temporal_gpu.rs) against the f64 CPU path on a short B3D-99
//! trial: the same final objective within a small relative tolerance and the same median
//! joint-angle error against the truth within 0.05°.

use b3d_engine::testing::gpu;
use b3d_ik::fit::{self, opensim_angles, opensim_names, FitOptions, MotStyle};
use b3d_ik::lm::band_pcg::BandPcg;
use b3d_ik::lm::temporal::TemporalOptions;
use b3d_ik::lm::Config;

const RATE: f64 = 100.0;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median over frames and angle coordinates of |a − b| in degrees.
fn median_diff(a: &fit::FitResult, b: &fit::FitResult) -> f64 {
    let names = opensim_names();
    let keep: Vec<usize> = (0..names.len()).filter(|&i| !names[i].ends_with("_tx") && !names[i].ends_with("_ty") && !names[i].ends_with("_tz")).collect();
    let mut d = Vec::new();
    for (x, y) in a.frames.iter().zip(&b.frames) {
        let ax = opensim_angles(&x.state.qpos, MotStyle::default()).unwrap();
        let ay = opensim_angles(&y.state.qpos, MotStyle::default()).unwrap();
        d.extend(keep.iter().map(|&i| (ax[i] - ay[i]).abs().to_degrees()));
    }
    median(d)
}

#[test]
fn gpu_refinement_matches_the_cpu_refinement_on_b3d99() {
    let (_g, gpu) = gpu();
    let pcg = BandPcg::new(&gpu).unwrap();
    let frames: usize = std::env::var("B3D_TEMPORAL_GPU_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(20);
    let traj = fit::example::synthetic(RATE, frames, 0.015, 18, 8..12);
    let opts = FitOptions { warm: Config::warm().with_iterations(&[10, 20, 20]), ..FitOptions::default() };
    let fitted = fit::fit_trajectory(&traj, &opts, |_, _| {}).unwrap();
    let topts = TemporalOptions::default();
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
        let sg = fit::temporal::apply_gpu(&pcg, &mut g, &traj, &opts, &TemporalOptions { pcg_iterations: k, ..topts.clone() }).unwrap();
        let tg = t0.elapsed().as_secs_f64();
        let rel = (sg.cost_after - sc.cost_after) / sc.cost_after;
        let dang = median_diff(&g, &cpu);
        eprintln!(
            "K {k}: CPU {:.6e} ({} steps, {tc:.1} s), GPU {:.6e} ({} steps, {tg:.1} s), rel {rel:.2e}, median |Δangle| {dang:.4}°",
            sc.cost_after, sc.accepted, sg.cost_after, sg.accepted
        );
        assert!(sg.cost_after < sg.cost_before);
        assert_eq!(g.shared.as_ref().unwrap().delta, g.frames[0].state.delta);
        out.push((k, rel, dang));
    }
    for (k, rel, dang) in out {
        assert!(rel.abs() < 1e-3, "K {k}: GPU objective {rel:e} (relative) off the CPU's");
        assert!(dang < 0.05, "K {k}: median angle difference {dang}°");
    }
}
