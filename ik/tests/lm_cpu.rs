//! The f64 staged LM reference on synthetic B3D-99 markers from a known pose and scale.

use b3d_engine::testing::Rng;
use b3d_ik::angles;
use b3d_ik::b3d99::B3d99;

use b3d_ik::lm::{self, Config, IkModel, State, Targets};
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

fn truth() -> State {
    let b = B3d99::get();
    let mut q = b.neutral();
    let set = |q: &mut Vec<f64>, j: &str, v: f64| q[b.qpos_of(j).unwrap()] = v;
    // Root: 40° yaw about world Z, moved 0.3 m, on top of the model's own +90° about X.
    let yaw = axis_angle(&[0.0, 0.0, 1.0], 0.7);
    let r = quat_mul_wxyz(&yaw, &[q[3], q[4], q[5], q[6]]);
    q[0] = 0.3;
    q[1] = -0.2;
    q[3..7].copy_from_slice(&r);
    let hip = |a: f64, b_: f64, c: f64| {
        quat_mul_wxyz(
            &quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], a), &axis_angle(&[1.0, 0.0, 0.0], b_)),
            &axis_angle(&[0.0, 1.0, 0.0], c),
        )
    };
    let h = b.qpos_of("hip_r").unwrap();
    q[h..h + 4].copy_from_slice(&hip(0.5, 0.1, 0.15));
    let h = b.qpos_of("hip_l").unwrap();
    q[h..h + 4].copy_from_slice(&angles::mirror(&hip(-0.2, 0.05, -0.1)));
    let s = b.qpos_of("shoulder_r").unwrap();
    q[s..s + 4]
        .copy_from_slice(&quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], 0.6), &axis_angle(&[1.0, 0.0, 0.0], -0.3)));
    set(&mut q, "knee_angle_r", 0.8);
    set(&mut q, "knee_angle_l", 0.3);
    set(&mut q, "ankle_angle_r", 0.2);
    set(&mut q, "ankle_angle_l", -0.3);
    set(&mut q, "elbow_flex_r", 1.0);
    set(&mut q, "elbow_flex_l", 0.4);
    set(&mut q, "l3l4_extension", -0.1);
    set(&mut q, "neck_rotation", 0.3);
    let mut rng = Rng::new(11);
    let delta: Vec<f64> = rng.vec(14, -0.05, 0.05).into_iter().map(f64::from).collect();
    State { qpos: q, delta, offsets: vec![0.0; 3 * 102] }
}

fn markers(st: &State, noise: f64, seed: u64) -> Targets {
    Targets::synthetic(&IkModel::b3d99(), st, noise, &mut Rng::new(seed)).unwrap()
}

fn deg(v: f64) -> f64 {
    v.to_degrees()
}

fn flexion_errors(fit: &State, truth: &State) -> Vec<(String, f64)> {
    let b = B3d99::get();
    let names = angles::names();
    let (a, t) = (angles::clinical_angles(b, &fit.qpos).unwrap(), angles::clinical_angles(b, &truth.qpos).unwrap());
    ["hip_flexion", "knee_flexion", "ankle_dorsiflexion", "elbow_flexion"]
        .iter()
        .flat_map(|n| ["r", "l"].map(|s| format!("{n}_{s}")))
        .map(|n| {
            let i = names.iter().position(|x| *x == n).unwrap();
            (n, deg((a[i] - t[i]).abs()))
        })
        .collect()
}

#[test]
fn cold_fit_recovers_the_clinical_angles_from_noisy_markers() {
    let ik = IkModel::b3d99();
    let truth = truth();
    let targets = markers(&truth, 0.005, 5);
    let sol = lm::solve(&ik, &Config::cold(), &targets, &ik.neutral()).unwrap();
    assert!(sol.flag.is_none());
    assert_eq!(sol.used_markers, 102);
    let errs = flexion_errors(&sol.state, &truth);
    let mut e: Vec<f64> = errs.iter().map(|x| x.1).collect();
    e.sort_by(f64::total_cmp);
    let median = (e[3] + e[4]) / 2.0;
    assert!(median < 2.0, "median flexion error {median:.2}° ({errs:?})");
    // 5 mm isotropic noise: the best fit leaves about 5 mm rms per marker.
    assert!(sol.rms < 0.008, "rms {:.4} m, stages accepted {:?}", sol.rms, sol.accepted);
    // The cost at the truth is an upper bound for a converged fit (up to the priors).
    let at_truth = lm::solve(&ik, &Config { stages: vec![], ..Config::cold() }, &targets, &truth).unwrap();
    assert!(
        sol.marker_cost <= at_truth.marker_cost * 1.05,
        "fit {} vs truth {}",
        sol.marker_cost,
        at_truth.marker_cost
    );
}

#[test]
fn warm_start_from_a_perturbed_pose_converges_in_the_warm_budget() {
    let ik = IkModel::b3d99();
    let truth = truth();
    let targets = markers(&truth, 0.005, 6);
    let mut start = truth.clone();
    let mut rng = Rng::new(3);
    // 10° on every unlocked hinge, and the balls turned by 10° about random axes.
    let m = &ik.model;
    for j in &m.joints {
        let a = j.qpos_adr;
        match j.kind {
            b3d_ik::mjcf::JointType::Hinge if !ik.locked_dofs.contains(&j.dof_adr) => {
                start.qpos[a] += if rng.uniform(0.0, 1.0) < 0.5 { -0.1745 } else { 0.1745 }
            }
            b3d_ik::mjcf::JointType::Ball => {
                let n = rng.normal(3);
                let l = (n.iter().map(|x| (x * x) as f64).sum::<f64>()).sqrt();
                let axis = [n[0] as f64 / l, n[1] as f64 / l, n[2] as f64 / l];
                let q = quat_mul_wxyz(
                    &[start.qpos[a], start.qpos[a + 1], start.qpos[a + 2], start.qpos[a + 3]],
                    &axis_angle(&axis, 0.1745),
                );
                start.qpos[a..a + 4].copy_from_slice(&q);
            }
            _ => {}
        }
    }
    let sol = lm::solve(&ik, &Config::warm(), &targets, &start).unwrap();
    let errs = flexion_errors(&sol.state, &truth);
    assert!(errs.iter().all(|e| e.1 < 3.0), "{errs:?}");
    assert!(sol.rms < 0.008, "rms {}", sol.rms);
}

#[test]
fn missing_and_unweighted_markers_are_masked_and_an_empty_problem_is_flagged() {
    let ik = IkModel::b3d99();
    let truth = truth();
    let mut targets = markers(&truth, 0.0, 7);
    // A third of the markers missing (NaN) or unweighted: the rest still pin the pose.
    for k in (0..102).step_by(3) {
        targets.positions[k] = [f64::NAN; 3];
    }
    for k in (1..102).step_by(7) {
        targets.weights[k] = 0.0;
    }
    let cfg = Config {
        stages: Config::cold().stages.iter().map(|s| lm::Stage { iterations: 60, ..*s }).collect(),
        ..Config::cold()
    };
    let sol = lm::solve(&ik, &cfg, &targets, &ik.neutral()).unwrap();
    assert!(sol.cost.is_finite() && sol.state.qpos.iter().all(|v| v.is_finite()));
    assert!(sol.residuals[0].is_nan() && sol.residuals[2].is_finite());
    assert!(sol.rms < 0.003, "noise-free fit with masked markers: rms {}", sol.rms);
    let empty = Targets { positions: vec![[f64::NAN; 3]; 102], weights: vec![1.0; 102] };
    let sol = lm::solve(&ik, &cfg, &empty, &ik.neutral()).unwrap();
    assert!(sol.flag.as_deref().is_some_and(|f| f.contains("no usable markers")));
    let same = sol.state.qpos.iter().zip(&ik.neutral().qpos).all(|(a, b)| (a - b).abs() < 1e-12);
    assert!(same && sol.accepted.is_empty(), "an empty problem is returned unchanged");
    let e = lm::solve(&ik, &cfg, &Targets { positions: vec![[0.0; 3]; 5], weights: vec![1.0; 5] }, &ik.neutral())
        .unwrap_err();
    assert!(e.to_string().contains("target positions"), "{e}");
}

#[test]
fn shared_subject_mode_recovers_one_scale_from_several_frames() {
    let ik = IkModel::b3d99();
    let b = B3d99::get();
    let base = truth();
    // Four frames of one subject (same δ), different knee/elbow/hip angles.
    let mut frames = Vec::new();
    for (i, knee) in [0.2, 0.6, 1.0, 1.4].iter().enumerate() {
        let mut st = base.clone();
        st.qpos[b.qpos_of("knee_angle_r").unwrap()] = *knee;
        st.qpos[b.qpos_of("elbow_flex_l").unwrap()] = 0.3 * i as f64;
        frames.push((st.clone(), markers(&st, 0.003, 20 + i as u64)));
    }
    // Start every frame at the truth's root but a neutral body, unscaled.
    let starts: Vec<(State, &Targets)> = frames
        .iter()
        .map(|(st, t)| {
            let mut s = ik.neutral();
            s.qpos[..7].copy_from_slice(&st.qpos[..7]);
            (s, t)
        })
        .collect();
    let (shared, sols) = lm::shared::fit_subject(&ik, &Config::cold(), &starts, 2).unwrap();
    // Segment scales: compare the per-body scales of the big segments with the truth's.
    let want = b.scale.body_scales(&base.delta).unwrap();
    let got = b.scale.body_scales(&shared.delta).unwrap();
    for body in ["femur_r", "tibia_r", "humerus_l", "thorax"] {
        let i = b.model.body_id(body).unwrap();
        assert!((want[i] - got[i]).abs() < 0.03, "{body}: scale {} vs truth {}", got[i], want[i]);
    }
    for (sol, (st, _)) in sols.iter().zip(&frames) {
        // 3 mm per axis is 5.2 mm rms per marker; shared offsets absorb less of it than
        // per-frame ones would.
        assert!(sol.rms < 0.0075, "rms {}", sol.rms);
        let e = flexion_errors(&sol.state, st);
        let mut v: Vec<f64> = e.iter().map(|x| x.1).collect();
        v.sort_by(f64::total_cmp);
        // Shared offsets cannot absorb per-frame noise, so a frame's angles carry a little
        // more of it than a per-frame fit's (which the other tests hold to 2°).
        assert!((v[3] + v[4]) / 2.0 < 2.5 && v[7] < 6.0, "{e:?}");
    }
}
