//! Writing a fitted trajectory: OpenSim `.mot` (degrees) and a JSON with everything the fit
//! produced, each written atomically (the root crate draws the waveform PNG).
//!
//! OpenSim gait-model coordinates. The `.mot` carries every coordinate of OpenSim's gait
//! models (gait2392/2354, Hamner 2010, Rajagopal 2015) that B3D-99 has, under its OpenSim name
//! and sign, so `b3d-wgpu eval` pairs a fit with an OpenSim IK result column by column
//! ([`opensim_names`]). Each was checked against the OpenSim joint definitions:
//!
//! | OpenSim coordinates | OpenSim definition | B3D-99 source | conversion |
//! |---|---|---|---|
//! | `pelvis_tx/ty/tz` | pelvis origin in ground | root translation | none |
//! | `pelvis_tilt/list/rotation` | ground→pelvis rotations about Z, X, Y (body-fixed) | Cardan Z→X→Y of the root in the marker file's lab frame | none: like OpenSim's, they are relative to the file's frame, so a Y-up (OpenSim) lab gives OpenSim's numbers; these replace [`angles`]' neutral-relative `pelvis_*` in the `.mot` |
//! | `hip_flexion/adduction/rotation_{r,l}` | Z, X, Y of the femur in the pelvis; left axes Z, −X, −Y | [`angles`] (left mirrored) | none |
//! | `knee_angle_{r,l}` | Rajagopal 2015: + flexion; gait2392/2354 and Hamner: − flexion (axis +Z) | hinge `knee_angle` (+ flexion) | negated with [`MotStyle::knee_flexion_negative`] |
//! | `ankle_angle_{r,l}`, `subtalar_angle_{r,l}` | oblique axes (+ dorsiflexion, + inversion) | the same hinges, same axes | none |
//! | `lumbar_extension/bending/rotation` | Z, X, Y of the torso in the pelvis | Cardan Z→X→Y of the thorax in the pelvis across the five lumbar levels | none (replaces [`angles`]' per-level sums, equal to first order) |
//! | `arm_flex/add/rot_{r,l}` | Z, X, Y of the humerus in the torso; left axes Z, −X, −Y | [`angles`] | none |
//! | `elbow_flex_{r,l}`, `pro_sup_{r,l}` | oblique axes, + flexion, + pronation from the supinated pose | the same hinges, same axes | none |
//! | `wrist_flex/dev_{r,l}` | Z (+ palmar flexion), X (+ ulnar deviation) | the same hinges | none |
//!
//! `mtp_angle_{r,l}` (+ toe extension in OpenSim) has no B3D-99 DOF: the toes are welded to the
//! foot. The `.mot` writes them as locked at 0, as an OpenSim model with the MTP joints locked
//! does, says so in a header line (free text before `endheader`, as OpenSim's own IK output has
//! its "Units are S.I. units" line; OpenSim's readers keep such lines as the description) and
//! lists them under `locked_columns` in the JSON.
//!
//! ## Layout ([`mot_columns`])
//!
//! By default ([`MotStyle::all_coordinates`] off) one column per coordinate a lab expects, in
//! the order of OpenSim's gait-model IK output:
//!
//! 1. `pelvis_tilt/list/rotation`, `pelvis_tx/ty/tz`;
//! 2. per side (`_r`, then `_l`): `hip_flexion/adduction/rotation`, `knee_angle`, `ankle_angle`,
//!    `subtalar_angle`, `mtp_angle` (locked 0);
//! 3. `lumbar_extension/bending/rotation` (the five B3D-99 lumbar levels summed as OpenSim's one
//!    lumbar joint);
//! 4. per side: `arm_flex/add/rot`, `elbow_flex`, `pro_sup`, `wrist_flex/dev` (Rajagopal 2015);
//! 5. B3D-99's own coordinates with no OpenSim gait-model name: `neck_extension/bending/rotation`,
//!    and a hand's finger hinges (`thumb_cmc_flex_r`, `index_pip_flex_r`, …, in model order) only
//!    when a marker the fit used sits on that finger: without one nothing moves them.
//!
//! Not written by default: the clinical-angle aliases (`knee_flexion_r` is `knee_angle_r`, or its
//! negative in the gait2392 sign; `ankle_dorsiflexion_*`, `elbow_flexion_*`, …), the ISB shoulder
//! angles (the same humerus pose as `arm_*`), the per-level lumbar hinges, and the locked DOFs
//! `knee_rotation_*`/`knee_adduction_*` (always 0). [`MotStyle::all_coordinates`]
//! (`fit --all-coordinates`) writes the raw B3D-99 set instead: the root translation, every hinge
//! as the MJCF names it, every clinical angle that is not a hinge, then the OpenSim names above
//! (no `mtp_angle_*`); the waveform plot reads that set.

use std::path::{Path, PathBuf};

use crate::angles;
use crate::b3d99::B3d99;
use crate::fk;
use crate::mjcf::orient::quat_mul_wxyz;
use crate::mjcf::JointType;

use super::{FitError, FitResult};
use crate::io::OutputSet;

/// Layout and sign conventions of the `.mot` columns (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotStyle {
    /// Write `knee_angle_*` negative in flexion, as gait2392/2354 and Hamner 2010 define it
    /// (default: positive, as Rajagopal 2015 and B3D-99).
    pub knee_flexion_negative: bool,
    /// Write the raw B3D-99 set (every hinge, every clinical angle, then the OpenSim names)
    /// instead of one column per coordinate (`fit --all-coordinates`).
    pub all_coordinates: bool,
}

/// Coordinates written as locked at 0 in the default layout, with the reason.
pub const LOCKED_COLUMNS: [(&str, &str); 2] = [
    ("mtp_angle_r", "B3D-99's toes are welded to the foot (no toe coordinate)"),
    ("mtp_angle_l", "B3D-99's toes are welded to the foot (no toe coordinate)"),
];

/// The `.mot` header line about [`LOCKED_COLUMNS`] (free text: no `=`, not starting with a digit).
pub const LOCKED_NOTE: &str =
    "mtp_angle_r and mtp_angle_l are locked at 0 (B3D-99's toes are welded to the foot: it has no toe coordinate)";

/// The OpenSim gait-model coordinate names the `.mot` carries, in the order of
/// [`opensim_angles`].
pub fn opensim_names() -> Vec<String> {
    let mut v: Vec<String> = ["pelvis_tilt", "pelvis_list", "pelvis_rotation"].iter().map(|s| s.to_string()).collect();
    for side in ["r", "l"] {
        for n in [
            "hip_flexion",
            "hip_adduction",
            "hip_rotation",
            "knee_angle",
            "ankle_angle",
            "subtalar_angle",
            "arm_flex",
            "arm_add",
            "arm_rot",
            "elbow_flex",
            "pro_sup",
            "wrist_flex",
            "wrist_dev",
        ] {
            v.push(format!("{n}_{side}"));
        }
    }
    v.extend(["lumbar_extension", "lumbar_bending", "lumbar_rotation"].iter().map(|s| s.to_string()));
    v
}

fn conj(q: &[f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// The OpenSim gait-model coordinates (radians) of a B3D-99 pose, in the order of
/// [`opensim_names`]; `qpos` is in the marker file's lab frame.
pub fn opensim_angles(qpos: &[f64], style: MotStyle) -> Result<Vec<f64>, fk::FkError> {
    let b = B3d99::get();
    let clinical = angles::clinical_angles(b, qpos)?;
    let cnames = angles::names();
    let out_fk = fk::forward(&b.model, qpos, &Default::default())?;
    let body = |n: &str| b.model.body_id(n).map_or([1.0, 0.0, 0.0, 0.0], |i| out_fk.xquat[i]);
    let root = b.qpos_of("root").unwrap_or(0) + 3;
    let pelvis = angles::cardan_zxy(&[qpos[root], qpos[root + 1], qpos[root + 2], qpos[root + 3]]);
    let lumbar = angles::cardan_zxy(&quat_mul_wxyz(&conj(&body("pelvis")), &body("thorax")));
    let hinge = |n: &str| b.qpos_of(n).map_or(f64::NAN, |a| qpos[a]);
    let clin = |n: &str| cnames.iter().position(|c| c == n).map_or(f64::NAN, |i| clinical[i]);
    let knee_sign = if style.knee_flexion_negative { -1.0 } else { 1.0 };
    let mut v = pelvis.to_vec();
    for side in ["r", "l"] {
        for n in ["hip_flexion", "hip_adduction", "hip_rotation"] {
            v.push(clin(&format!("{n}_{side}")));
        }
        v.push(knee_sign * hinge(&format!("knee_angle_{side}")));
        v.push(hinge(&format!("ankle_angle_{side}")));
        v.push(hinge(&format!("subtalar_angle_{side}")));
        for n in ["arm_flex", "arm_add", "arm_rot"] {
            v.push(clin(&format!("{n}_{side}")));
        }
        for n in ["elbow_flex", "pro_sup", "wrist_flex", "wrist_dev"] {
            v.push(hinge(&format!("{n}_{side}")));
        }
    }
    v.extend(lumbar);
    Ok(v)
}

/// Column names and per-frame values of the `.mot` in the fit's layout ([`FitResult::mot`]):
/// by default one column per coordinate under its OpenSim gait-model name and sign, then
/// B3D-99's own (module docs, "Layout"); translations in metres, angles in degrees.
pub fn mot_columns(fit: &FitResult) -> (Vec<String>, Vec<Vec<f64>>) {
    mot_columns_with(fit, fit.mot)
}

/// [`mot_columns`] in the layout and signs of `style` rather than the fit's own.
pub fn mot_columns_with(fit: &FitResult, style: MotStyle) -> (Vec<String>, Vec<Vec<f64>>) {
    if style.all_coordinates {
        all_columns(fit, style)
    } else {
        lab_columns(fit, style)
    }
}

/// Where a default-layout column's value comes from.
enum Source {
    /// Root translation component (m).
    Root(usize),
    /// Index into [`opensim_angles`] (degrees).
    OpenSim(usize),
    /// A hinge's qpos address (degrees).
    Hinge(usize),
    /// Locked at 0.
    Locked,
}

/// The default layout: one column per coordinate (module docs, "Layout").
fn lab_columns(fit: &FitResult, style: MotStyle) -> (Vec<String>, Vec<Vec<f64>>) {
    let b = B3d99::get();
    let m = &b.model;
    let os_names = opensim_names();
    let mut cols: Vec<(String, Source)> = Vec::new();
    let os = |cols: &mut Vec<(String, Source)>, n: &str| {
        if let Some(i) = os_names.iter().position(|x| x == n) {
            cols.push((n.to_string(), Source::OpenSim(i)));
        }
    };
    for n in ["pelvis_tilt", "pelvis_list", "pelvis_rotation"] {
        os(&mut cols, n);
    }
    for (i, n) in ["pelvis_tx", "pelvis_ty", "pelvis_tz"].iter().enumerate() {
        cols.push((n.to_string(), Source::Root(i)));
    }
    for side in ["r", "l"] {
        for n in ["hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle", "subtalar_angle"] {
            os(&mut cols, &format!("{n}_{side}"));
        }
        cols.push((format!("mtp_angle_{side}"), Source::Locked));
    }
    for n in ["lumbar_extension", "lumbar_bending", "lumbar_rotation"] {
        os(&mut cols, n);
    }
    for side in ["r", "l"] {
        for n in ["arm_flex", "arm_add", "arm_rot", "elbow_flex", "pro_sup", "wrist_flex", "wrist_dev"] {
            os(&mut cols, &format!("{n}_{side}"));
        }
    }
    // B3D-99's own coordinates only where the markers determined something.
    for n in
        ["neck_extension", "neck_bending", "neck_rotation"].into_iter().filter(|n| !fit.observability.column_held(n))
    {
        if let Some(j) = m.joints.iter().find(|j| j.name.as_deref() == Some(n)) {
            cols.push((n.to_string(), Source::Hinge(j.qpos_adr)));
        }
    }
    // Finger hinges: those below a hand body that a marker the fit used rides on or beyond.
    let used: Vec<usize> = (0..fit.marker_bodies.len())
        .filter(|&k| fit.frames.iter().any(|s| s.residuals.get(k).is_some_and(|r| r.is_finite())))
        .map(|k| fit.marker_bodies[k])
        .collect();
    let hands: Vec<usize> = ["hand_r", "hand_l"].iter().filter_map(|h| m.body_id(h)).collect();
    for j in m.joints.iter().filter(|j| j.kind == JointType::Hinge) {
        let finger = hands.iter().any(|&h| h != j.body && crate::fk::cpu::is_ancestor(m, h, j.body));
        if finger && used.iter().any(|&body| crate::fk::cpu::is_ancestor(m, j.body, body)) {
            cols.push((j.name.clone().unwrap_or_default(), Source::Hinge(j.qpos_adr)));
        }
    }
    let rows = fit
        .frames
        .iter()
        .map(|s| {
            let q = &s.state.qpos;
            let a = opensim_angles(q, style).unwrap_or_else(|_| vec![f64::NAN; os_names.len()]);
            cols.iter()
                .map(|(_, src)| match *src {
                    Source::Root(i) => q[i],
                    Source::OpenSim(i) => a[i].to_degrees(),
                    Source::Hinge(adr) => q[adr].to_degrees(),
                    Source::Locked => 0.0,
                })
                .collect()
        })
        .collect();
    (cols.into_iter().map(|(n, _)| n).collect(), rows)
}

/// The raw B3D-99 layout ([`MotStyle::all_coordinates`]): the root translation (m), every
/// B3D-99 hinge coordinate as named in the MJCF (degrees), then the named clinical angles
/// (degrees) that are not already a coordinate, then any OpenSim gait-model coordinate not yet
/// present. Where an OpenSim coordinate shares a name with a hinge or clinical angle
/// (`knee_angle_*`, `pelvis_*`, `lumbar_*`, …) the column holds the OpenSim definition
/// ([`opensim_angles`]). Ball and free rotations appear through their decompositions; the JSON
/// carries their quaternions.
fn all_columns(fit: &FitResult, style: MotStyle) -> (Vec<String>, Vec<Vec<f64>>) {
    let b = B3d99::get();
    let m = &b.model;
    let mut names: Vec<String> = vec!["pelvis_tx".into(), "pelvis_ty".into(), "pelvis_tz".into()];
    let hinges: Vec<(String, usize)> = m
        .joints
        .iter()
        .filter(|j| j.kind == JointType::Hinge)
        .map(|j| (j.name.clone().unwrap_or_default(), j.qpos_adr))
        .collect();
    names.extend(hinges.iter().map(|(n, _)| n.clone()));
    let clinical = angles::names();
    let extra: Vec<usize> = (0..clinical.len()).filter(|&i| !hinges.iter().any(|(n, _)| *n == clinical[i])).collect();
    names.extend(extra.iter().map(|&i| clinical[i].clone()));
    let os_names = opensim_names();
    for n in &os_names {
        if !names.contains(n) {
            names.push(n.clone());
        }
    }
    let os_cols: Vec<usize> = os_names.iter().map(|n| names.iter().position(|x| x == n).unwrap_or(0)).collect();
    let rows = fit
        .frames
        .iter()
        .map(|s| {
            let q = &s.state.qpos;
            let mut row = vec![q[0], q[1], q[2]];
            row.extend(hinges.iter().map(|(_, a)| q[*a].to_degrees()));
            let a = angles::clinical_angles(b, q).unwrap_or_else(|_| vec![f64::NAN; clinical.len()]);
            row.extend(extra.iter().map(|&i| a[i].to_degrees()));
            row.resize(names.len(), f64::NAN);
            let os = opensim_angles(q, style).unwrap_or_else(|_| vec![f64::NAN; os_names.len()]);
            for (&c, v) in os_cols.iter().zip(os) {
                row[c] = v.to_degrees();
            }
            row
        })
        .collect();
    (names, rows)
}

/// The default layout's columns written as locked, with the reason (none in the raw layout).
fn locked_columns(names: &[String]) -> Vec<(&'static str, &'static str)> {
    LOCKED_COLUMNS.iter().copied().filter(|(n, _)| names.iter().any(|x| x == n)).collect()
}

/// The columns that show only coordinates held at neutral ([`super::observe`]).
fn held_columns<'a>(fit: &FitResult, names: &'a [String]) -> Vec<&'a str> {
    names.iter().map(String::as_str).filter(|n| fit.observability.column_held(n)).collect()
}

/// The `.mot` text `fit` writes as `<stem>.mot` (the browser offers it as a download).
pub fn mot_text(stem: &str, fit: &FitResult) -> String {
    let (names, rows) = mot_columns(fit);
    // OpenSim's Storage reads numbers with C++ streams, which take no NaN: a frame the fit could
    // not solve is left out (OpenSim interpolates between the rows it has) and the header says so.
    let keep: Vec<bool> = rows.iter().map(|r| r.iter().all(|v| v.is_finite())).collect();
    let kept = keep.iter().filter(|&&k| k).count();
    let mut s = format!("{stem}\nversion=1\nnRows={kept}\nnColumns={}\ninDegrees=yes\n", names.len() + 1);
    if kept < rows.len() {
        let times: Vec<String> =
            fit.times.iter().zip(&keep).filter(|(_, &k)| !k).take(8).map(|(t, _)| format!("{t:.6}")).collect();
        s.push_str(&format!(
            "{} frame(s) the fit could not solve are left out, at time {}{}\n",
            rows.len() - kept,
            times.join(" "),
            if rows.len() - kept > 8 { " …" } else { "" }
        ));
    }
    if !locked_columns(&names).is_empty() {
        s.push_str(LOCKED_NOTE);
        s.push('\n');
    }
    let held = held_columns(fit, &names);
    if !held.is_empty() {
        // Free text without '=' (OpenSim keeps such header lines as the description).
        s.push_str(&format!(
            "not fitted, held at neutral because the markers do not determine them: {}\n",
            held.join(" ")
        ));
    }
    s.push_str("endheader\ntime");
    for n in &names {
        s.push('\t');
        s.push_str(n);
    }
    s.push('\n');
    for ((t, row), _) in fit.times.iter().zip(&rows).zip(&keep).filter(|(_, &k)| k) {
        s.push_str(&format!("{t:.6}"));
        for v in row {
            s.push_str(&format!("\t{v:.6}"));
        }
        s.push('\n');
    }
    s
}

/// The JSON text `fit` writes as `<stem>.json`.
pub fn json_text(fit: &FitResult) -> Result<String, serde_json::Error> {
    let b = B3d99::get();
    let finite = |v: &[f64]| -> Vec<Option<f64>> { v.iter().map(|x| x.is_finite().then_some(*x)).collect() };
    let outliers = super::gaps::rms_outliers(&fit.frames);
    let frames: Vec<serde_json::Value> = fit
        .frames
        .iter()
        .zip(&fit.times)
        .zip(&outliers)
        .map(|((s, t), outlier)| {
            let mut f = serde_json::json!({
                "time": t,
                "qpos": finite(&s.state.qpos),
                "rms_m": s.rms.is_finite().then_some(s.rms),
                "cost": s.cost.is_finite().then_some(s.cost),
                "used_markers": s.used_markers,
                "used_marker_indices": super::gaps::used_markers(s),
                "rms_outlier": outlier,
                "marker_residuals_m": finite(&s.residuals),
                "flag": s.flag,
            });
            if fit.shared.is_none() {
                f["delta"] = serde_json::json!(s.state.delta);
                f["offsets"] = serde_json::json!(s.state.offsets);
            }
            f
        })
        .collect();
    let shared = fit.shared.as_ref().map(|s| {
        let scales = b.scale.body_scales(&s.delta).unwrap_or_default();
        serde_json::json!({
            "delta": s.delta,
            "groups": b.scale.names(),
            "body_scales": b.model.bodies.iter().zip(&scales).map(|(body, s)| (body.name.clone().unwrap_or_default(), *s)).collect::<std::collections::BTreeMap<_, _>>(),
            "offsets": s.offsets,
        })
    });
    let (mot_names, _) = mot_columns(fit);
    let v = serde_json::json!({
        "model": "B3D-99",
        "qpos_names": b.model.joints.iter().map(|j| (j.name.clone(), j.qpos_adr, j.nq())).collect::<Vec<_>>(),
        "marker_names": fit.marker_names,
        "site_of_marker": fit.marker_sites,
        "markers_matched": fit.names.matched(),
        "unknown_markers": fit.names.unknown,
        "absent_markers": fit.names.absent,
        "shared": shared,
        "notes": fit.notes,
        "coordinates": fit.observability.coordinates,
        "placement": super::placement::json(fit),
        "held_columns": held_columns(fit, &mot_names),
        "mot_columns": mot_names,
        "locked_columns": locked_columns(&mot_names).iter().map(|(n, why)| (n.to_string(), serde_json::json!({"value": 0.0, "reason": why}))).collect::<serde_json::Map<_, _>>(),
        "frames": frames,
    });
    let mut v = v;
    if let Some(meta) = &fit.meta {
        // A C3D's events and analog summary, passed through (markers::c3d).
        v["c3d"] = serde_json::to_value(meta)?;
    }
    serde_json::to_string_pretty(&v)
}

/// Stage only `<stem>.mot` in a run's output set (`infer` over frames writes its own JSON per
/// image); returns its final path.
pub fn stage_mot(fit: &FitResult, set: &mut OutputSet, stem: &str) -> Result<PathBuf, FitError> {
    Ok(set.add(&format!("{stem}.mot"), mot_text(stem, fit).as_bytes())?)
}

/// Stage `<stem>.mot` and `<stem>.json` in a run's output set (published with the run's other
/// files, docs/robustness.md#output-sets); returns their final paths.
pub fn stage_outputs(fit: &FitResult, set: &mut OutputSet, stem: &str) -> Result<Vec<PathBuf>, FitError> {
    let mot = set.add(&format!("{stem}.mot"), mot_text(stem, fit).as_bytes())?;
    let json_name = format!("{stem}.json");
    let text = json_text(fit).map_err(|e| FitError::Write { file: set.path(&json_name), msg: e.to_string() })?;
    let json = set.add(&json_name, text.as_bytes())?;
    Ok(vec![mot, json])
}

/// Write `<stem>.mot` and `<stem>.json` into `dir` (created if absent) as one output set; the
/// CLI stages the placed marker set and the waveform PNG in the same set.
pub fn write_outputs(fit: &FitResult, dir: &Path, stem: &str) -> Result<Vec<PathBuf>, FitError> {
    let mut set = OutputSet::begin(dir)?;
    stage_outputs(fit, &mut set, stem)?;
    Ok(set.publish()?)
}
