//! Writing a fitted trajectory: OpenSim `.mot` (degrees), a JSON with everything the fit
//! produced, and a PNG of the main angle waveforms. Every file is written atomically.

use std::path::{Path, PathBuf};

use b3d_ik::angles;
use b3d_ik::b3d99::B3d99;
use b3d_ik::mjcf::JointType;

use super::{FitError, FitResult};
use crate::metrics::{plot, write_atomic};

/// Column names and per-frame values of the `.mot`: the root translation (m), every B3D-99
/// hinge coordinate as named in the MJCF (degrees), then the named clinical angles (degrees)
/// that are not already a coordinate. Ball and free rotations appear through their clinical
/// decompositions; the JSON carries their quaternions.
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
    let rows = fit
        .frames
        .iter()
        .map(|s| {
            let q = &s.state.qpos;
            let mut row = vec![q[0], q[1], q[2]];
            row.extend(hinges.iter().map(|(_, a)| q[*a].to_degrees()));
            let a = angles::clinical_angles(b, q).unwrap_or_else(|_| vec![f64::NAN; clinical.len()]);
            row.extend(extra.iter().map(|&i| a[i].to_degrees()));
            row
        })
        .collect();
    (names, rows)
}

fn mot_text(stem: &str, fit: &FitResult) -> String {
    let (names, rows) = mot_columns(fit);
    let mut s = format!("{stem}\nversion=1\nnRows={}\nnColumns={}\ninDegrees=yes\nendheader\ntime", rows.len(), names.len() + 1);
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
        "marker_names": b.marker_names,
        "site_of_marker": b.marker_sites,
        "markers_matched": fit.names.matched(),
        "unknown_markers": fit.names.unknown,
        "absent_markers": fit.names.absent,
        "shared": shared,
        "frames": frames,
    });
    serde_json::to_string_pretty(&v)
}

/// Write `<stem>.mot`, `<stem>.json` and (unless `plot` is false) `<stem>.png` into `dir`.
pub fn write_outputs(fit: &FitResult, dir: &Path, stem: &str, plot: bool) -> Result<Vec<PathBuf>, FitError> {
    let err = |file: &Path, msg: String| FitError::Write { file: file.to_path_buf(), msg };
    std::fs::create_dir_all(dir).map_err(|e| err(dir, e.to_string()))?;
    let mot = dir.join(format!("{stem}.mot"));
    write_atomic(&mot, mot_text(stem, fit).as_bytes()).map_err(|e| err(&mot, e.to_string()))?;
    let json = dir.join(format!("{stem}.json"));
    let text = json_text(fit).map_err(|e| err(&json, e.to_string()))?;
    write_atomic(&json, text.as_bytes()).map_err(|e| err(&json, e.to_string()))?;
    let mut out = vec![mot, json];
    if plot {
        let png = dir.join(format!("{stem}.png"));
        let (names, rows) = mot_columns(fit);
        let col = |n: &str| -> Vec<f64> {
            let i = names.iter().position(|x| x == n);
            rows.iter().map(|r| i.map_or(f64::NAN, |i| r[i])).collect()
        };
        let series: Vec<(String, Vec<f64>, Vec<f64>)> = ["hip_flexion", "hip_adduction", "knee_flexion", "ankle_dorsiflexion", "shoulder_elevation", "elbow_flexion"]
            .iter()
            .map(|n| (n.replace('_', " "), col(&format!("{n}_r")), col(&format!("{n}_l"))))
            .collect();
        let panels: Vec<(&str, &[f64], &[f64])> = series.iter().map(|(n, r, l)| (n.as_str(), r.as_slice(), l.as_slice())).collect();
        let img = plot::series_panels(&format!("{stem}: B3D-99 FIT, {} FRAMES", fit.frames.len()), &fit.times, &panels);
        let mut bytes = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).map_err(|e| err(&png, e.to_string()))?;
        write_atomic(&png, &bytes).map_err(|e| err(&png, e.to_string()))?;
        out.push(png);
    }
    Ok(out)
}
