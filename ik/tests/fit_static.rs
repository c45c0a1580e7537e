//! Static-trial placement (`fit --static`): a synthetic subject with non-trivial scales whose
//! skin markers sit 20–40 mm (random directions) from the marker set's locations and whose
//! bony-landmark markers (`fixed`) sit where the set says; a standing trial with a little sway
//! and noise, then a walking trial. The placement recovers the offsets, the dynamic fit with them
//! recovers the angles, and the same dynamic fit without the static trial does worse.

#[path = "../../tests/fixtures/markerset/pig.rs"]
mod pig;

use b3d_ik::engine::rng::Rng;
use b3d_ik::fit::placement::{self, Placement, StaticTrial};
use b3d_ik::fit::{self, example, opensim_angles, opensim_names, FitOptions, MotStyle};
use b3d_ik::lm::{Config, IkModel, State, Targets};
use b3d_ik::markers::MarkerTrajectory;
use b3d_ik::markerset::opensim::{self, ImportOptions};
use b3d_ik::markerset::MarkerSet;
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

/// Marker noise (m, per coordinate, roughly normal).
const NOISE: f64 = 0.001;
/// Frames of each trial.
const STATIC_FRAMES: usize = 12;
const DYNAMIC_FRAMES: usize = 24;

/// Bony landmarks of the Plug-in-Gait-style set: kept in place by the placement.
const FIXED: &[&str] = &[
    "ASI", "PSI", "KNE", "ANK", "HEE", "MT5", "TOE", "SHO", "ELB", "WRA", "WRB", "HND", "FHD", "BHD", "C7", "CLAV",
    "STRN",
];

fn is_fixed(name: &str) -> bool {
    FIXED.iter().any(|f| name == *f || (name.len() == f.len() + 1 && name.ends_with(f)))
}

fn marker_set() -> MarkerSet {
    let mut set =
        opensim::parse_markerset(&pig::osim_xml(pig::Form::V4), "pig.osim", ImportOptions::default()).unwrap().set;
    for n in set.names() {
        set.get_mut(&n).unwrap().fixed = is_fixed(&n);
    }
    set
}

/// The subject: scales a few % off in most groups, and the skin markers' true offsets.
fn subject(ik: &IkModel, set: &MarkerSet) -> (Vec<f64>, Vec<f64>) {
    let mut delta = vec![0.0; ik.scale.ngroups()];
    for (g, v) in [(0, 0.03), (1, 0.05), (2, 0.04), (3, -0.04), (4, -0.03), (5, 0.03), (6, 0.02), (7, -0.03)]
        .into_iter()
        .chain([(8, -0.02), (9, 0.04), (10, 0.03), (13, -0.02)])
    {
        delta[g] = v;
    }
    let mut rng = Rng::new(23);
    let mut offsets = vec![0.0; 3 * ik.model.sites.len()];
    for (m, &s) in set.markers().iter().zip(&ik.marker_sites) {
        if m.fixed {
            continue;
        }
        let d: Vec<f64> = rng.normal(3).iter().map(|v| *v as f64).collect();
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let len = rng.uniform_f64(0.020, 0.040);
        for k in 0..3 {
            offsets[3 * s + k] = len * d[k] / n;
        }
    }
    (delta, offsets)
}

fn trajectory(ik: &IkModel, set: &MarkerSet, states: &[State], seed: u64) -> MarkerTrajectory {
    let mut rng = Rng::new(seed);
    let frames = states.iter().map(|s| Targets::synthetic(ik, s, NOISE, &mut rng).unwrap().positions).collect();
    MarkerTrajectory {
        names: set.names(),
        times: (0..states.len()).map(|f| f as f64 / example::RATE).collect(),
        rate: Some(example::RATE),
        frames,
        meta: None,
    }
}

/// Standing: neutral with ±1° of sway at the ankles, hips and trunk and a few mm at the pelvis.
fn static_states(delta: &[f64], offsets: &[f64]) -> Vec<State> {
    let b = b3d_ik::b3d99::B3d99::get();
    (0..STATIC_FRAMES)
        .map(|f| {
            let ph = f as f64 * 0.5;
            let mut q = b.neutral();
            q[0] += 0.003 * ph.sin();
            q[1] += 0.002 * ph.cos();
            let sway = 1f64.to_radians() * ph.sin();
            for a in ["ankle_angle_r", "ankle_angle_l"] {
                q[b.qpos_of(a).unwrap()] = sway;
            }
            q[b.qpos_of("l3l4_extension").unwrap()] = -0.5 * sway;
            let hip = axis_angle(&[0.0, 0.0, 1.0], 0.5 * sway);
            for h in ["hip_r", "hip_l"] {
                let a = b.qpos_of(h).unwrap();
                q[a..a + 4].copy_from_slice(&hip);
            }
            let root = quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], 0.02), &[q[3], q[4], q[5], q[6]]);
            q[3..7].copy_from_slice(&root);
            to_lab(State { qpos: q, delta: delta.to_vec(), offsets: offsets.to_vec() })
        })
        .collect()
}

fn dynamic_states(delta: &[f64], offsets: &[f64]) -> Vec<State> {
    example::truth()
        .into_iter()
        .take(DYNAMIC_FRAMES)
        .map(|s| to_lab(State { delta: delta.to_vec(), offsets: offsets.to_vec(), ..s }))
        .collect()
}

fn short(cfg: Config, n: usize) -> Config {
    cfg.with_iterations(&[n; 3])
}

/// A state moved into an OpenSim lab frame (X forward, Y up, Z right), where the pelvis
/// coordinates mean what OpenSim's do.
fn to_lab(mut s: State) -> State {
    let r = axis_angle(&[1.0, 0.0, 0.0], -std::f64::consts::FRAC_PI_2);
    let q = &mut s.qpos;
    let (p, o) = ([q[0], q[1], q[2]], [q[3], q[4], q[5], q[6]]);
    q[..3].copy_from_slice(&[p[0], p[2], -p[1]]);
    q[3..7].copy_from_slice(&quat_mul_wxyz(&r, &o));
    s
}

/// Per OpenSim coordinate: the RMS and the largest |fit − truth| over the frames (degrees).
fn angle_errors(fit: &fit::FitResult, truth: &[State]) -> Vec<(String, f64, f64)> {
    let style = MotStyle::default();
    let names = opensim_names();
    let mut worst = vec![0.0f64; names.len()];
    let mut sq = vec![0.0f64; names.len()];
    for (s, t) in fit.frames.iter().zip(truth) {
        let a = opensim_angles(&s.state.qpos, style).unwrap();
        let b = opensim_angles(&t.qpos, style).unwrap();
        for i in 0..names.len() {
            let d = (a[i] - b[i]).abs().to_degrees();
            worst[i] = worst[i].max(d);
            sq[i] += d * d;
        }
    }
    let n = truth.len() as f64;
    names.into_iter().zip(sq).zip(worst).map(|((c, s), w)| (c, (s / n).sqrt(), w)).collect()
}

/// The coordinates the Plug-in-Gait-style set determines with its landmarks (no hand DOFs
/// beyond the wrist; the arms' axial rotations hang on one placed marker each).
const CHECKED: &[&str] = &[
    "pelvis_tilt",
    "pelvis_list",
    "pelvis_rotation",
    "hip_flexion_r",
    "hip_adduction_r",
    "hip_rotation_r",
    "knee_angle_r",
    "ankle_angle_r",
    "subtalar_angle_r",
    "hip_flexion_l",
    "hip_adduction_l",
    "hip_rotation_l",
    "knee_angle_l",
    "ankle_angle_l",
    "subtalar_angle_l",
    "lumbar_extension",
    "lumbar_bending",
    "lumbar_rotation",
    "arm_flex_r",
    "arm_add_r",
    "elbow_flex_r",
    "arm_flex_l",
    "arm_add_l",
    "elbow_flex_l",
];

/// The checked coordinate with the largest RMS error, and the mean RMS over the checked ones.
fn worst_checked(errs: &[(String, f64, f64)]) -> (String, f64, f64) {
    let checked: Vec<_> = errs.iter().filter(|(n, _, _)| CHECKED.contains(&n.as_str())).collect();
    let mean = checked.iter().map(|e| e.1).sum::<f64>() / checked.len() as f64;
    let (n, w) = checked.iter().fold((String::new(), 0.0), |w, (n, e, _)| if *e > w.1 { (n.clone(), *e) } else { w });
    (n, w, mean)
}

fn show(errs: &[(String, f64, f64)]) -> String {
    errs.iter().map(|(n, r, m)| format!("{n} {r:.2}/{m:.2}°")).collect::<Vec<_>>().join(", ")
}

/// The dynamic trial fitted through `set` with the static trial `stat`, and without it.
fn fit_with_and_without(
    set: &MarkerSet,
    stat: MarkerTrajectory,
    dynamic: &MarkerTrajectory,
) -> (fit::FitResult, fit::FitResult) {
    let base = FitOptions {
        markerset: set.clone(),
        cold: short(Config::cold(), 80),
        warm: short(Config::warm(), 50),
        scale_frames: 6,
        ..FitOptions::default()
    };
    let with = FitOptions { placement: Some(Placement::new(StaticTrial::Trajectory(stat))), ..base.clone() };
    (fit::fit_trajectory(dynamic, &with, |_, _| {}).unwrap(), fit::fit_trajectory(dynamic, &base, |_, _| {}).unwrap())
}

#[test]
fn a_static_trial_places_the_markers_and_the_dynamic_fit_recovers_the_angles() {
    let set = marker_set();
    let ik = set.ik_model().unwrap();
    let (delta, offsets) = subject(&ik, &set);
    let stat = trajectory(&ik, &set, &static_states(&delta, &offsets), 5);
    let truth = dynamic_states(&delta, &offsets);
    let dynamic = trajectory(&ik, &set, &truth, 6);

    let (placed, without) = fit_with_and_without(&set, stat, &dynamic);

    // Offsets: every marker's fitted offset against the truth (fixed ones: 0).
    let p = placed.placement.as_ref().expect("placement");
    let mut off_err = Vec::new();
    for (m, &s) in p.markers.iter().zip(&ik.marker_sites) {
        let e: f64 = (0..3).map(|k| (m.offset[k] - offsets[3 * s + k]).powi(2)).sum::<f64>().sqrt();
        off_err.push((
            m.name.clone(),
            m.fixed,
            1e3 * e,
            1e3 * (0..3).map(|k| offsets[3 * s + k].powi(2)).sum::<f64>().sqrt(),
        ));
    }
    let worst_off = off_err.iter().fold(0.0f64, |w, e| w.max(e.2));
    let placed_only: Vec<f64> = off_err.iter().filter(|e| !e.1).map(|e| e.2).collect();
    eprintln!(
        "offset errors (mm, truth in brackets): {}",
        off_err
            .iter()
            .map(|(n, f, e, t)| format!("{n}{} {e:.1} [{t:.0}]", if *f { "*" } else { "" }))
            .collect::<Vec<_>>()
            .join(", ")
    );
    eprintln!(
        "offsets: worst {worst_off:.2} mm, placed markers mean {:.2} mm; scale deltas fitted {:?} true {:?}",
        placed_only.iter().sum::<f64>() / placed_only.len() as f64,
        p.shared.delta.iter().map(|d| format!("{d:.3}")).collect::<Vec<_>>(),
        delta
    );
    for n in &placed.notes {
        eprintln!("note: {n}");
    }
    assert!(worst_off < 5.0, "an offset is {worst_off:.2} mm off");

    let e_with = angle_errors(&placed, &truth);
    let e_without = angle_errors(&without, &truth);
    eprintln!("angle errors (RMS/max over frames) with the static trial: {}", show(&e_with));
    eprintln!("angle errors (RMS/max over frames) without it:            {}", show(&e_without));
    let (wn, w, wm) = worst_checked(&e_with);
    let (on, o, om) = worst_checked(&e_without);
    eprintln!(
        "checked coordinates, worst RMS: with {wn} {w:.2}° (mean {wm:.2}°), without {on} {o:.2}° (mean {om:.2}°)"
    );
    assert!(w < 1.0, "with the static trial, {wn} is {w:.2}° RMS off");
    assert!(
        o > w && om > wm,
        "the static trial should matter: without it {on} {o:.2}° (mean {om:.2}°), with it {wn} {w:.2}° (mean {wm:.2}°)"
    );
    // The placement's scales and offsets are the ones the dynamic trial used, frozen.
    for s in &placed.frames {
        assert_eq!(s.state.delta, p.shared.delta);
        assert_eq!(s.state.offsets, p.shared.offsets);
    }

    // The placed set, written as an OpenSim marker set, reads back as the same set.
    let dir = std::env::temp_dir().join(format!("b3d-fitstatic-{}", std::process::id()));
    let mut set = b3d_ik::io::OutputSet::begin(&dir).unwrap();
    let path = placement::stage_markerset(&placed, &mut set, "static").unwrap().unwrap();
    set.publish().unwrap();
    let back = opensim::read_markerset(&path, ImportOptions::default()).unwrap().set;
    assert_eq!(back.names(), p.set.names());
    for (a, b) in back.markers().iter().zip(p.set.markers()) {
        assert_eq!((&a.body, a.fixed, &a.opensim_body), (&b.body, b.fixed, &b.opensim_body), "{}", a.name);
        for k in 0..3 {
            assert!((a.location[k] - b.location[k]).abs() < 1e-8, "{}: {:?} vs {:?}", a.name, a.location, b.location);
        }
    }
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("/bodyset/torso") && text.contains("/bodyset/patella_r"), "{text}");
}

#[test]
fn static_frames_of_the_trial_itself_and_their_errors() {
    let set = marker_set();
    let ik = set.ik_model().unwrap();
    let (delta, offsets) = subject(&ik, &set);
    // A trial that starts standing and then walks.
    let mut states = static_states(&delta, &offsets);
    states.truncate(4);
    states.extend(dynamic_states(&delta, &offsets).into_iter().take(2));
    let traj = trajectory(&ik, &set, &states, 8);
    let opts = |r: std::ops::Range<usize>| FitOptions {
        markerset: set.clone(),
        cold: short(Config::cold(), 40),
        warm: short(Config::warm(), 30),
        placement: Some(Placement { rounds: 2, ..Placement::new(StaticTrial::Frames(r)) }),
        ..FitOptions::default()
    };
    let fit = fit::fit_trajectory(&traj, &opts(0..4), |_, _| {}).unwrap();
    let p = fit.placement.as_ref().unwrap();
    assert!(p.frames.iter().all(|&f| f < 4), "{:?}", p.frames);
    let json = placement::json(&fit);
    assert_eq!(json["markers"].as_array().unwrap().len(), set.len());
    assert!(json["markers"][0]["moved_mm"].is_number());
    for bad in [3..3, 4..99] {
        let e = fit::fit_trajectory(&traj, &opts(bad.clone()), |_, _| {}).unwrap_err().to_string();
        assert!(e.contains("static") && e.contains(&format!("{}..{}", bad.start, bad.end)), "{e}");
    }
}

/// A set with no `<fixed>` marker (OpenSim's own generic sets) is placed as OpenSim's marker
/// placer does it: pose and scales from the generic locations, then every marker moved to where
/// the static trial saw it. The skin markers' offsets come back roughly (the pose they were
/// solved in is pulled by their own misplacement) and the dynamic angles improve.
#[test]
fn a_set_without_fixed_markers_is_placed_as_opensim_does() {
    let truth_set = marker_set();
    let ik = truth_set.ik_model().unwrap();
    let (delta, offsets) = subject(&ik, &truth_set);
    let stat = trajectory(&ik, &truth_set, &static_states(&delta, &offsets), 5);
    let truth = dynamic_states(&delta, &offsets);
    let dynamic = trajectory(&ik, &truth_set, &truth, 6);
    let mut set = truth_set.clone();
    for n in set.names() {
        set.get_mut(&n).unwrap().fixed = false;
    }
    let (placed, without) = fit_with_and_without(&set, stat, &dynamic);
    assert!(placed.notes.iter().any(|n| n.contains("OpenSim's marker placer")), "{:?}", placed.notes);
    let p = placed.placement.as_ref().unwrap();
    let mut skin = Vec::new();
    for ((m, t), &s) in p.markers.iter().zip(truth_set.markers()).zip(&ik.marker_sites) {
        if !t.fixed {
            let e: f64 = (0..3).map(|k| (m.offset[k] - offsets[3 * s + k]).powi(2)).sum::<f64>().sqrt();
            skin.push((m.moved_mm, 1e3 * e));
        }
    }
    skin.sort_by(|a, b| a.1.total_cmp(&b.1));
    let median_err = skin[skin.len() / 2].1;
    let median_moved = {
        let mut v: Vec<f64> = skin.iter().map(|s| s.0).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    eprintln!(
        "skin markers: moved median {median_moved:.1} mm (truth 20–40 mm), offset error median {median_err:.1} mm"
    );
    assert!(median_moved > 15.0, "the skin markers were hardly placed: median {median_moved:.1} mm");
    assert!(median_err < 15.0, "skin offsets off by a median {median_err:.1} mm");
    let (_, w, wm) = worst_checked(&angle_errors(&placed, &truth));
    let (_, o, om) = worst_checked(&angle_errors(&without, &truth));
    eprintln!("checked coordinates, worst/mean RMS: placed {w:.2}°/{wm:.2}°, without {o:.2}°/{om:.2}°");
    assert!(wm < om, "placing every marker should help: {wm:.2}° vs {om:.2}° mean RMS");
}
