//! Issue 18's acceptance test of `fit --temporal` (docs/fit.md, "Temporal refinement"): a known
//! motion of a scaled B3D-99 at 100 Hz, its markers from FK with 15 mm Gaussian noise per
//! marker and frame and a gap; the sequence refinement after the per-frame (shared-scale) fit
//! must lower the median joint-angle error against the truth by ≥ 30 %, lower no coordinate's
//! median error, and leave one scale for all frames.

use std::f64::consts::PI;

use b3d_ik::b3d99::B3d99;
use b3d_ik::engine::rng::Rng;
use b3d_ik::fit::{self, opensim_angles, opensim_names, FitOptions, MotStyle};
use b3d_ik::fk::{self, Params};
use b3d_ik::lm::temporal::TemporalOptions;
use b3d_ik::lm::Config;
use b3d_ik::markers::MarkerTrajectory;
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

const RATE: f64 = 100.0;
const FRAMES: usize = 100;
const NOISE: f64 = 0.015;

/// The shipped example's gait (1 Hz hip, knee, ankle, shoulder and elbow motion), sampled at
/// this test's rate, world frame (Z up).
fn truth() -> Vec<Vec<f64>> {
    (0..FRAMES).map(|f| b3d_ik::fit::example::pose(f as f64 / RATE)).collect()
}

/// World (Z up) to the OpenSim lab frame (Y up) the fit reads, for a point and for the pose.
fn lab(x: [f64; 3]) -> [f64; 3] {
    [x[0], x[2], -x[1]]
}

fn lab_pose(mut q: Vec<f64>) -> Vec<f64> {
    let r = axis_angle(&[1.0, 0.0, 0.0], -PI / 2.0);
    let (p, o) = ([q[0], q[1], q[2]], [q[3], q[4], q[5], q[6]]);
    q[..3].copy_from_slice(&lab(p));
    q[3..7].copy_from_slice(&quat_mul_wxyz(&r, &o));
    q
}

/// The trial: fixed non-zero scales, 15 mm noise, `rthigh` missing for 0.2 s.
fn trial(truth: &[Vec<f64>]) -> MarkerTrajectory {
    let b = B3d99::get();
    let mut delta = vec![0.0; 14];
    delta[0] = 0.02;
    delta[1] = 0.04;
    delta[2] = 0.04;
    delta[13] = -0.03;
    let scales = b.scale.body_scales(&delta).unwrap();
    let mut rng = Rng::new(18);
    let frames = truth
        .iter()
        .enumerate()
        .map(|(f, q)| {
            let out = fk::forward(&b.model, q, &Params { scales: Some(&scales), offsets: None }).unwrap();
            b.marker_sites
                .iter()
                .enumerate()
                .map(|(k, &s)| {
                    let n = rng.normal(3);
                    if b.marker_names[k] == "rthigh" && (40..60).contains(&f) {
                        return [f64::NAN; 3];
                    }
                    let x = out.site_xpos[s];
                    lab([0, 1, 2].map(|i| x[i] + NOISE * n[i] as f64))
                })
                .collect()
        })
        .collect();
    MarkerTrajectory {
        names: b.marker_names.clone(),
        times: (0..FRAMES).map(|f| f as f64 / RATE).collect(),
        rate: Some(RATE),
        frames,
        meta: None,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Per OpenSim angle coordinate (translations left out): |fit − truth| per frame, degrees.
fn errors(fit: &fit::FitResult, truth: &[Vec<f64>]) -> Vec<(String, Vec<f64>)> {
    let style = MotStyle::default();
    let names = opensim_names();
    let mut out: Vec<(String, Vec<f64>)> = names.iter().map(|n| (n.clone(), Vec::new())).collect();
    for (s, t) in fit.frames.iter().zip(truth) {
        let a = opensim_angles(&s.state.qpos, style).unwrap();
        let b = opensim_angles(&lab_pose(t.clone()), style).unwrap();
        for i in 0..names.len() {
            out[i].1.push((a[i] - b[i]).abs().to_degrees());
        }
    }
    out.retain(|(n, _)| !n.ends_with("_tx") && !n.ends_with("_ty") && !n.ends_with("_tz"));
    out
}

#[test]
fn temporal_refinement_lowers_joint_angle_errors_and_keeps_one_scale() {
    let truth = truth();
    let traj = trial(&truth);
    // Shorter warm schedules than the default 100 + 100 + 100 keep the test quick; the
    // per-frame error is the noise's either way (docs/fit.md).
    let opts = FitOptions { warm: Config::warm().with_iterations(&[10, 20, 20]), ..FitOptions::default() };
    let mut fitted = fit::fit_trajectory(&traj, &opts, |_, _| {}).unwrap();
    let before = errors(&fitted, &truth);
    let mut windowed = fitted.clone();
    let summary = fit::temporal::apply(&mut fitted, &traj, &opts, &TemporalOptions::default()).unwrap();
    let after = errors(&fitted, &truth);
    assert!(summary.cost_after < summary.cost_before, "{summary:?}");
    assert!(fitted.notes.iter().any(|n| n.starts_with("temporal refinement")), "{:?}", fitted.notes);
    let all = |e: &[(String, Vec<f64>)]| median(e.iter().flat_map(|(_, v)| v.iter().copied()).collect());
    let (mb, ma) = (all(&before), all(&after));
    eprintln!("median joint-angle error: per-frame {mb:.3}°, temporal {ma:.3}° ({summary:?})");
    for ((name, b), (_, a)) in before.iter().zip(&after) {
        let (b, a) = (median(b.clone()), median(a.clone()));
        eprintln!("{name:>20}: {b:7.3}° → {a:7.3}°");
    }
    assert!(ma <= 0.7 * mb, "median {mb:.3}° → {ma:.3}°: less than 30 % lower");
    for ((name, b), (_, a)) in before.iter().zip(&after) {
        let (b, a) = (median(b.clone()), median(a.clone()));
        assert!(a <= b + 1e-9, "{name}: median error rose from {b:.4}° to {a:.4}°");
    }
    // The same in two windows of 60 frames sharing 20 (docs/fit.md, "Windows"): the seam at
    // frames 40–60 must not cost the smoothing its gain (8 iterations per pass keep it quick).
    let w = TemporalOptions { window: 60, overlap: 20, iterations: 8, ..TemporalOptions::default() };
    fit::temporal::apply(&mut windowed, &traj, &opts, &w).unwrap();
    let mw = all(&errors(&windowed, &truth));
    eprintln!("windowed: median {mw:.3}°");
    assert!(mw <= 0.7 * mb, "windowed: median {mb:.3}° → {mw:.3}°");
    for f in &windowed.frames {
        assert_eq!(f.state.delta, windowed.shared.as_ref().unwrap().delta);
    }
    let shared = fitted.shared.as_ref().unwrap();
    for (f, s) in fitted.frames.iter().enumerate() {
        assert_eq!(s.state.delta, shared.delta, "frame {f}: its own scale");
        assert_eq!(s.state.offsets, shared.offsets, "frame {f}: its own offsets");
    }
}
