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
//! `mtp_angle_*` has no B3D-99 DOF (the toes are welded) and is not written.

use std::path::{Path, PathBuf};

use crate::angles;
use crate::b3d99::B3d99;
use crate::fk;
use crate::mjcf::orient::quat_mul_wxyz;
use crate::mjcf::JointType;

use super::{FitError, FitResult};
use crate::io::write_atomic;

/// Sign conventions of the OpenSim-named `.mot` columns (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotStyle {
    /// Write `knee_angle_*` negative in flexion, as gait2392/2354 and Hamner 2010 define it
    /// (default: positive, as Rajagopal 2015 and B3D-99).
    pub knee_flexion_negative: bool,
}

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

/// Column names and per-frame values of the `.mot`: the root translation (m), every B3D-99
/// hinge coordinate as named in the MJCF (degrees), then the named clinical angles (degrees)
/// that are not already a coordinate, then any OpenSim gait-model coordinate not yet present.
/// Where an OpenSim coordinate shares a name with a hinge or clinical angle (`knee_angle_*`,
/// `pelvis_*`, `lumbar_*`, …) the column holds the OpenSim definition ([`opensim_angles`]).
/// Ball and free rotations appear through their decompositions; the JSON carries their
/// quaternions.
pub fn mot_columns(fit: &FitResult) -> (Vec<String>, Vec<Vec<f64>>) {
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
            let os = opensim_angles(q, fit.mot).unwrap_or_else(|_| vec![f64::NAN; os_names.len()]);
            for (&c, v) in os_cols.iter().zip(os) {
                row[c] = v.to_degrees();
            }
            row
        })
        .collect();
    (names, rows)
}

fn mot_text(stem: &str, fit: &FitResult) -> String {
    let (names, rows) = mot_columns(fit);
    let mut s = format!(
        "{stem}\nversion=1\nnRows={}\nnColumns={}\ninDegrees=yes\nendheader\ntime",
        rows.len(),
        names.len() + 1
    );
    for n in &names {
        s.push('\t');
        s.push_str(n);
    }
    s.push('\n');
    for (t, row) in fit.times.iter().zip(&rows) {
        s.push_str(&format!("{t:.6}"));
        for v in row {
            s.push_str(&format!("\t{v:.6}"));
        }
        s.push('\n');
    }
    s
}

fn json_text(fit: &FitResult) -> Result<String, serde_json::Error> {
    let b = B3d99::get();
    let finite = |v: &[f64]| -> Vec<Option<f64>> { v.iter().map(|x| x.is_finite().then_some(*x)).collect() };
    let frames: Vec<serde_json::Value> = fit
        .frames
        .iter()
        .zip(&fit.times)
        .map(|(s, t)| {
            let mut f = serde_json::json!({
                "time": t,
                "qpos": finite(&s.state.qpos),
                "rms_m": s.rms.is_finite().then_some(s.rms),
                "cost": s.cost.is_finite().then_some(s.cost),
                "used_markers": s.used_markers,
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
        "frames": frames,
    });
    serde_json::to_string_pretty(&v)
}

/// Write `<stem>.mot` and `<stem>.json` into `dir` (created if absent), each atomically; the
/// root crate's `fit_plot` adds the waveform PNG.
pub fn write_outputs(fit: &FitResult, dir: &Path, stem: &str) -> Result<Vec<PathBuf>, FitError> {
    let err = |file: &Path, msg: String| FitError::Write { file: file.to_path_buf(), msg };
    std::fs::create_dir_all(dir).map_err(|e| err(dir, e.to_string()))?;
    let mot = dir.join(format!("{stem}.mot"));
    write_atomic(&mot, mot_text(stem, fit).as_bytes()).map_err(|e| err(&mot, e.to_string()))?;
    let json = dir.join(format!("{stem}.json"));
    let text = json_text(fit).map_err(|e| err(&json, e.to_string()))?;
    write_atomic(&json, text.as_bytes()).map_err(|e| err(&json, e.to_string()))?;
    Ok(vec![mot, json])
}
