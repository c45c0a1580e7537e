//! Coordinates the markers do not determine (docs/fit.md#undetermined-coordinates): a trial with
//! one head marker and no arm markers. The unobserved coordinates are held at neutral and
//! listed, the lumbar levels share the trunk rotation, no fitted coordinate ends on a limit
//! that the truth is not on, and the determined ones are as accurate as with every coordinate
//! free.

use b3d_ik::b3d99::B3d99;
use b3d_ik::fit::observe::Treatment;
use b3d_ik::fit::{self, example, opensim_angles, opensim_names, FitOptions, MotStyle};
use b3d_ik::markers::MarkerTrajectory;
use b3d_ik::mjcf::JointType;

/// The example walk without arm, hand and face markers, and with one head marker.
fn sparse_trial() -> MarkerTrajectory {
    let b = B3d99::get();
    let full = example::trajectory();
    let keep: Vec<usize> = (0..full.names.len())
        .filter(|&k| {
            let s = b.marker_sites[k];
            let body = b.model.bodies[b.model.sites[s].body].name.clone().unwrap_or_default();
            let arm = ["humerus", "ulna", "radius", "hand"].iter().any(|a| body.starts_with(a));
            let finger = ["thumb", "index", "middle", "ring", "little"].iter().any(|a| body.starts_with(a));
            !arm && !finger && (body != "head" || full.names[k] == "Head")
        })
        .collect();
    MarkerTrajectory {
        names: keep.iter().map(|&k| full.names[k].clone()).collect(),
        times: full.times.clone(),
        rate: full.rate,
        frames: full.frames.iter().map(|f| keep.iter().map(|&k| f[k]).collect()).collect(),
        meta: None,
    }
}

fn fit(traj: &MarkerTrajectory, hold: bool) -> fit::FitResult {
    let opts = FitOptions { hold_undetermined: hold, ..FitOptions::default() };
    fit::fit_trajectory(traj, &opts, |_, _| {}).unwrap()
}

/// Per frame, the hinge coordinates within `tol` (rad) of a limit, by name.
fn on_limits(qpos: &[f64], tol: f64) -> Vec<String> {
    let m = &B3d99::get().model;
    m.joints
        .iter()
        .filter(|j| j.kind == JointType::Hinge && j.limited)
        .filter(|j| {
            let q = qpos[j.qpos_adr];
            q < j.range[0] + tol || q > j.range[1] - tol
        })
        .map(|j| j.name.clone().unwrap_or_default())
        .collect()
}

#[test]
fn unobserved_coordinates_are_held_listed_and_never_on_a_limit() {
    let b = B3d99::get();
    let traj = sparse_trial();
    let truth = example::truth();
    let held = fit(&traj, true);
    let obs = &held.observability;
    // What a lab would be told.
    for name in ["neck_rotation", "neck_bending", "elbow_flex_r", "pro_sup_l", "wrist_flex_r", "shoulder_r.x"] {
        assert_eq!(obs.get(name).map(|c| c.treatment), Some(Treatment::Held), "{name}");
    }
    for name in ["knee_angle_r", "ankle_angle_l", "hip_r.z"] {
        assert_eq!(obs.get(name).map(|c| c.treatment), Some(Treatment::Fitted), "{name}");
    }
    for level in b3d_ik::b3d99::table::LUMBAR_LEVELS {
        let t = obs.get(&format!("{level}_extension")).map(|c| c.treatment);
        assert!(matches!(t, Some(Treatment::Coupled | Treatment::CoupledPrior)), "{level}: {t:?}");
    }
    assert!(
        held.notes.iter().any(|n| n.contains("held at neutral") && n.contains("neck_rotation")),
        "{:?}",
        held.notes
    );
    let neck = b.qpos_of("neck_rotation").unwrap();
    let lumbar: Vec<usize> =
        b3d_ik::b3d99::table::LUMBAR_LEVELS.iter().map(|l| b.qpos_of(&format!("{l}_extension")).unwrap()).collect();
    for (f, (s, t)) in held.frames.iter().zip(&truth).enumerate() {
        assert_eq!(s.state.qpos[neck], 0.0, "frame {f}: a held coordinate moved");
        // Nothing ends on a limit the truth is not near.
        let truth_on = on_limits(&t.qpos, 1f64.to_radians());
        let fitted_on: Vec<String> =
            on_limits(&s.state.qpos, 0.5f64.to_radians()).into_iter().filter(|n| !truth_on.contains(n)).collect();
        assert!(fitted_on.is_empty(), "frame {f}: on a limit: {fitted_on:?}");
        // Coupled levels: equal shares.
        let e: Vec<f64> = lumbar.iter().map(|&a| s.state.qpos[a]).collect();
        let mean = e.iter().sum::<f64>() / e.len() as f64;
        assert!(e.iter().all(|v| (v - mean).abs() < 0.2f64.to_radians()), "frame {f}: lumbar levels {e:?}");
    }
    // Determined coordinates: as close to the truth as with everything free, and close to it.
    let free = fit(&traj, false);
    let names = opensim_names();
    let legs: Vec<usize> = names
        .iter()
        .enumerate()
        .filter(|(_, n)| ["pelvis_", "hip_", "knee_angle", "ankle_angle"].iter().any(|p| n.starts_with(p)))
        .map(|(i, _)| i)
        .collect();
    let mut worst = (0.0f64, 0.0f64);
    let mut free_limits = 0;
    for ((h, fr), t) in held.frames.iter().zip(&free.frames).zip(&truth) {
        let style = MotStyle::default();
        let (a, c, w) = (
            opensim_angles(&h.state.qpos, style).unwrap(),
            opensim_angles(&fr.state.qpos, style).unwrap(),
            opensim_angles(&t.qpos, style).unwrap(),
        );
        // The truth is in world axes (Z up), the fits in the file's OpenSim lab (Y up): the
        // pelvis angles differ by the lab's rotation, so compare joint angles only.
        for &i in legs.iter().filter(|&&i| !names[i].starts_with("pelvis_")) {
            worst.0 = worst.0.max((a[i] - w[i]).abs().to_degrees());
            worst.1 = worst.1.max((c[i] - w[i]).abs().to_degrees());
        }
        free_limits += on_limits(&fr.state.qpos, 0.5f64.to_radians()).len();
    }
    eprintln!(
        "leg angles vs truth, max error: held {:.2}°, all free {:.2}°; coordinate-frames on a limit with all free: {free_limits}",
        worst.0, worst.1
    );
    assert!(worst.0 < 3.0, "held fit: leg angles {:.2}° off the truth", worst.0);
    assert!(worst.0 < worst.1 + 0.5, "holding the unobserved coordinates cost accuracy: {worst:?}");
}

/// The acceptance trial of docs/fit.md: one head marker, no arm markers, and a marker that is
/// (0, 0, 0) in every frame. It is dropped with a note, and the fit is the fit of the same
/// trial without that column.
#[test]
fn a_zero_filled_marker_in_a_sparse_trial_is_dropped_and_changes_nothing() {
    let sparse = sparse_trial();
    let k = sparse.marker_index("rshin").unwrap();
    let mut zeroed = sparse.clone();
    for f in &mut zeroed.frames {
        f[k] = [0.0; 3];
    }
    let mut without = sparse.clone();
    without.names.remove(k);
    for f in &mut without.frames {
        f.remove(k);
    }
    let (a, b) = (fit(&zeroed, true), fit(&without, true));
    assert!(a.notes.iter().any(|n| n.contains("rshin") && n.contains("dropped")), "{:?}", a.notes);
    assert_eq!(a.observability, b.observability);
    let style = MotStyle::default();
    let mut worst = 0.0f64;
    for ((x, y), t) in a.frames.iter().zip(&b.frames).zip(example::truth()) {
        assert!(x.rms < 0.006, "rms {} m", x.rms);
        let (p, q) = (opensim_angles(&x.state.qpos, style).unwrap(), opensim_angles(&y.state.qpos, style).unwrap());
        worst = p.iter().zip(&q).map(|(u, v)| (u - v).abs().to_degrees()).fold(worst, f64::max);
        let truth_on = on_limits(&t.qpos, 1f64.to_radians());
        let on: Vec<String> =
            on_limits(&x.state.qpos, 0.5f64.to_radians()).into_iter().filter(|n| !truth_on.contains(n)).collect();
        assert!(on.is_empty(), "on a limit: {on:?}");
    }
    assert!(worst < 0.5, "a dropped zero marker moved the angles by {worst:.3}°");
}
