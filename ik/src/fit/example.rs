//! The synthetic example trajectory shipped as `data/walk.trc`: two seconds of a gait-like
//! motion of a scaled B3D-99, its markers from FK with 2 mm noise and a marker gap, in an
//! OpenSim lab frame (Y up) — so `fit` can be tried, and tested, on a fresh checkout.

use crate::angles::mirror;
use crate::b3d99::B3d99;
use crate::fk::{self, Params};
use crate::lm::State;
use crate::mjcf::orient::{axis_angle, quat_mul_wxyz};
use b3d_engine::rng::Rng;

use crate::markers::MarkerTrajectory;

/// Frame rate of the example (Hz).
pub const RATE: f64 = 20.0;
/// Number of frames (two gait cycles of one second).
pub const FRAMES: usize = 40;

fn zxy(a: f64, b: f64, c: f64) -> [f64; 4] {
    quat_mul_wxyz(
        &quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], a), &axis_angle(&[1.0, 0.0, 0.0], b)),
        &axis_angle(&[0.0, 1.0, 0.0], c),
    )
}

/// The true states of the example, frame by frame (one subject: constant scale deltas).
pub fn truth() -> Vec<State> {
    let mut delta = vec![0.0; 14];
    delta[0] = 0.02; // trunk
    delta[1] = 0.04; // thighs
    delta[2] = 0.04;
    delta[13] = -0.03; // overall
    (0..FRAMES)
        .map(|f| State { qpos: pose(f as f64 / RATE), delta: delta.clone(), offsets: vec![0.0; 3 * 102] })
        .collect()
}

/// The example's gait pose at time `t` (s): B3D-99 qpos in the world frame (Z up), walking
/// along +X at 1.1 m/s with one gait cycle per second. Also the known motion of other tests.
pub fn pose(t: f64) -> Vec<f64> {
    let b = B3d99::get();
    let at = |j: &str| b.qpos_of(j).unwrap_or(0);
    let ph = 2.0 * std::f64::consts::PI * t;
    let mut q = b.neutral();
    // Walk along world +X at 1.1 m/s with a little vertical bounce and pelvis rotation.
    q[0] = 1.1 * t;
    q[2] += 0.02 * (2.0 * ph).cos();
    let rot = quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], 0.08 * ph.sin()), &[q[3], q[4], q[5], q[6]]);
    q[3..7].copy_from_slice(&rot);
    let (r, l) = (ph, ph + std::f64::consts::PI);
    let hip =
        |p: f64| zxy((12.0 + 22.0 * p.sin()).to_radians(), 3f64.to_radians() * p.cos(), 4f64.to_radians() * p.sin());
    q[at("hip_r")..at("hip_r") + 4].copy_from_slice(&hip(r));
    q[at("hip_l")..at("hip_l") + 4].copy_from_slice(&mirror(&hip(l)));
    let knee = |p: f64| (30.0 + 28.0 * (p - 1.2).sin()).to_radians();
    q[at("knee_angle_r")] = knee(r);
    q[at("knee_angle_l")] = knee(l);
    let ankle = |p: f64| (12.0 * (p - 2.0).sin()).to_radians();
    q[at("ankle_angle_r")] = ankle(r);
    q[at("ankle_angle_l")] = ankle(l);
    // Arms swing opposite to the legs.
    let arm = |p: f64| {
        quat_mul_wxyz(
            &axis_angle(&[0.0, 0.0, 1.0], -(15f64.to_radians()) * p.sin()),
            &axis_angle(&[1.0, 0.0, 0.0], -0.12),
        )
    };
    q[at("shoulder_r")..at("shoulder_r") + 4].copy_from_slice(&arm(r));
    q[at("shoulder_l")..at("shoulder_l") + 4].copy_from_slice(&mirror(&arm(l)));
    q[at("elbow_flex_r")] = (30.0 + 12.0 * r.sin()).to_radians();
    q[at("elbow_flex_l")] = (30.0 + 12.0 * l.sin()).to_radians();
    q[at("l3l4_rotation")] = -0.03 * ph.sin();
    q
}

/// The example's marker trajectory (metres, OpenSim lab frame: X forward, Y up, Z right).
pub fn trajectory() -> MarkerTrajectory {
    // rthigh is hidden for a quarter second: fits must cope with gaps.
    synthetic(RATE, FRAMES, 0.002, 2026, 10..15)
}

/// A trial of the example's subject and gait of any length: `frames` frames of [`pose`] at
/// `rate` Hz (the subject's scales of [`truth`]), markers from FK with Gaussian noise of
/// `noise_m` per coordinate (seeded by `seed`), `rthigh` missing over the frames in `gap`, in
/// the OpenSim lab frame of [`trajectory`] (which is this generator at its own settings).
pub fn synthetic(rate: f64, frames: usize, noise_m: f64, seed: u64, gap: std::ops::Range<usize>) -> MarkerTrajectory {
    let b = B3d99::get();
    let mut rng = Rng::new(seed);
    let delta = truth().swap_remove(0).delta;
    let scales = b.scale.body_scales(&delta).unwrap_or_else(|_| vec![1.0; b.model.bodies.len()]);
    let frames_out = (0..frames)
        .map(|f| {
            let q = pose(f as f64 / rate);
            let out = fk::forward(&b.model, &q, &Params { scales: Some(&scales), offsets: None });
            let out = out.unwrap_or_else(|e| unreachable!("the example's own poses are valid: {e}"));
            b.marker_sites
                .iter()
                .enumerate()
                .map(|(k, &s)| {
                    let n = rng.normal(3);
                    if b.marker_names[k] == "rthigh" && gap.contains(&f) {
                        return [f64::NAN; 3];
                    }
                    let x = out.site_xpos[s];
                    let w = [x[0] + noise_m * n[0] as f64, x[1] + noise_m * n[1] as f64, x[2] + noise_m * n[2] as f64];
                    // World (Z up, subject's right at −Y) to the OpenSim lab (Y up, Z right).
                    [w[0], w[2], -w[1]]
                })
                .collect()
        })
        .collect();
    MarkerTrajectory {
        names: b.marker_names.clone(),
        times: (0..frames).map(|f| f as f64 / rate).collect(),
        rate: Some(rate),
        frames: frames_out,
        meta: None,
    }
}
