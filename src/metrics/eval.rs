//! The evaluation driver: match instants, pool bias offsets, score every trial and joint.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::angles::{bias_offset, cohort, mjae};
use super::io::{is_translation, read_recording, Recording};
use super::procrustes::{pa_mpjpe_frame, rigid_mpjpe_frame, Point};
use super::report::{EvalReport, JointRow, TrialRow, Waveform};
use super::series::{match_instants, DEFAULT_TIME_TOLERANCE};
use super::{MetricsError, Result};

/// The 19 joint centres common to every method in the paper (Appendix A.10), as body names.
pub const COMMON_19: [&str; 19] = [
    "pelvis",
    "femur_r",
    "femur_l",
    "tibia_r",
    "tibia_l",
    "talus_r",
    "talus_l",
    "calcn_r",
    "calcn_l",
    "toes_r",
    "toes_l",
    "humerus_r",
    "humerus_l",
    "ulna_r",
    "ulna_l",
    "radius_r",
    "radius_l",
    "hand_r",
    "hand_l",
];

/// One trial: a prediction and its reference.
#[derive(Debug, Clone)]
pub struct Trial {
    /// Name shown in tables (by default the prediction file's stem).
    pub name: String,
    /// Predicted series.
    pub pred: Recording,
    /// Reference series.
    pub reference: Recording,
}

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Method label; the bias offset is one per (method, joint).
    pub method: String,
    /// Joint angles to score; `None` scores every non-translation angle found in both sides.
    pub joints: Option<Vec<String>>,
    /// Time-matching tolerance in seconds.
    pub tolerance: f64,
    /// Joint centres the similarity is fitted on; `None` uses every centre both sides expose.
    pub centre_fit: Option<Vec<String>>,
    /// Joint centres PA-MPJPE is averaged over; `None` uses the paper's 19 where present.
    pub centre_eval: Option<Vec<String>>,
    /// Whether to write PNG plots next to the tables.
    pub plots: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            method: "pred".into(),
            joints: None,
            tolerance: DEFAULT_TIME_TOLERANCE,
            centre_fit: None,
            centre_eval: None,
            plots: true,
        }
    }
}

fn file(r: &Recording) -> String {
    r.source.display().to_string()
}

fn default_joints(trials: &[Trial]) -> Vec<String> {
    // Union of what each trial has on both sides, in first-seen order, so a joint missing from
    // one trial is reported instead of silently dropped everywhere.
    let mut seen = BTreeSet::new();
    let mut out = Vec::new();
    for t in trials {
        for (name, _) in &t.reference.angles {
            if !is_translation(name) && t.pred.angle(name).is_some() && seen.insert(name.clone()) {
                out.push(name.clone());
            }
        }
    }
    out
}

fn angle_of<'a>(t: &Trial, r: &'a Recording, joint: &str, side: &'static str) -> Result<&'a [f64]> {
    r.angle(joint).ok_or_else(|| MetricsError::MissingJoint {
        trial: t.name.clone(),
        joint: joint.into(),
        side,
        file: file(r),
    })
}

fn centre_of<'a>(t: &Trial, r: &'a Recording, joint: &str, side: &'static str) -> Result<&'a [Point]> {
    r.centre(joint).ok_or_else(|| MetricsError::MissingJoint {
        trial: t.name.clone(),
        joint: joint.into(),
        side,
        file: file(r),
    })
}

fn names_in_both(t: &Trial) -> Vec<String> {
    t.reference.centres.iter().map(|(n, _)| n.clone()).filter(|n| t.pred.centre(n).is_some()).collect()
}

/// Score `trials`: per-trial MJAE (raw and bias-corrected), cohort median/nIQR, PA- and rigid MPJPE.
pub fn evaluate(trials: &[Trial], opts: &EvalOptions) -> Result<EvalReport> {
    if trials.is_empty() {
        return Err(MetricsError::Empty("no trials given".into()));
    }
    let mut matches = Vec::with_capacity(trials.len());
    for t in trials {
        for (side, r) in [("prediction", &t.pred), ("reference", &t.reference)] {
            if r.time.is_empty() {
                return Err(MetricsError::Empty(format!(
                    "trial `{}`: the {side} ({}) has no samples",
                    t.name,
                    file(r)
                )));
            }
        }
        let m = match_instants(&t.pred.time, &t.reference.time, opts.tolerance).map_err(|e| match e {
            MetricsError::Shape(msg) => {
                MetricsError::Shape(format!("trial `{}` ({} vs {}): {msg}", t.name, file(&t.pred), file(&t.reference)))
            }
            MetricsError::NonFinite(msg) => MetricsError::NonFinite(format!("trial `{}`: {msg}", t.name)),
            other => other,
        })?;
        if m.is_empty() {
            let (p, r) = (&t.pred.time, &t.reference.time);
            return Err(MetricsError::NoCommonInstants {
                trial: t.name.clone(),
                pred_start: p[0],
                pred_end: p[p.len() - 1],
                pred_len: p.len(),
                ref_start: r[0],
                ref_end: r[r.len() - 1],
                ref_len: r.len(),
                tolerance: opts.tolerance,
            });
        }
        matches.push(m);
    }
    let joints = opts.joints.clone().unwrap_or_else(|| default_joints(trials));
    if joints.is_empty() {
        return Err(MetricsError::Empty(format!(
            "no joint angle is named the same in prediction `{}` and reference `{}`",
            file(&trials[0].pred),
            file(&trials[0].reference)
        )));
    }
    // matched[trial][joint] = (pred at matched instants, ref at matched instants)
    let mut matched: Vec<Vec<(Vec<f64>, Vec<f64>)>> = Vec::with_capacity(trials.len());
    for (t, m) in trials.iter().zip(&matches) {
        let mut per_joint = Vec::with_capacity(joints.len());
        for j in &joints {
            let (p, r) = (angle_of(t, &t.pred, j, "prediction")?, angle_of(t, &t.reference, j, "reference")?);
            if p.len() != t.pred.time.len() || r.len() != t.reference.time.len() {
                return Err(MetricsError::Shape(format!(
                    "trial `{}`: joint `{j}` and the time base differ in length",
                    t.name
                )));
            }
            let pm: Vec<f64> = m.iter().map(|&(i, _)| p[i]).collect();
            let rm: Vec<f64> = m.iter().map(|&(_, k)| r[k]).collect();
            // Name the trial, joint and instant here; deeper down only the numbers are known.
            for (side, vals, rec) in [("prediction", &pm, &t.pred), ("reference", &rm, &t.reference)] {
                if let Some(k) = vals.iter().position(|v| !v.is_finite()) {
                    return Err(MetricsError::NonFinite(format!(
                        "trial `{}`: joint `{j}` in the {side} ({}) is {} at t = {}",
                        t.name,
                        file(rec),
                        vals[k],
                        t.pred.time[m[k].0]
                    )));
                }
            }
            per_joint.push((pm, rm));
        }
        matched.push(per_joint);
    }
    let mut joint_rows = Vec::with_capacity(joints.len());
    let mut trial_raw = vec![Vec::with_capacity(joints.len()); trials.len()];
    let mut trial_corr = vec![Vec::with_capacity(joints.len()); trials.len()];
    let mut biases = Vec::with_capacity(joints.len());
    for (ji, j) in joints.iter().enumerate() {
        let bias = bias_offset(matched.iter().map(|t| (t[ji].0.as_slice(), t[ji].1.as_slice())))?;
        let mut raw = Vec::with_capacity(trials.len());
        let mut corr = Vec::with_capacity(trials.len());
        for (ti, t) in matched.iter().enumerate() {
            let (p, r) = &t[ji];
            let (a, b) = (mjae(p, r, 0.0)?, mjae(p, r, bias)?);
            raw.push(a);
            corr.push(b);
            trial_raw[ti].push(a);
            trial_corr[ti].push(b);
        }
        joint_rows.push(JointRow { joint: j.clone(), bias, raw: cohort(&raw)?, corrected: cohort(&corr)? });
        biases.push(bias);
    }
    let mut trial_rows = Vec::with_capacity(trials.len());
    let mut waveforms = Vec::with_capacity(trials.len());
    let mut centre_fit_used = Vec::new();
    let mut centre_eval_used = Vec::new();
    for (ti, (t, m)) in trials.iter().zip(&matches).enumerate() {
        let mut row = TrialRow {
            trial: t.name.clone(),
            pred_file: file(&t.pred),
            ref_file: file(&t.reference),
            pred_samples: t.pred.time.len(),
            ref_samples: t.reference.time.len(),
            instants: m.len(),
            mjae_raw: std::mem::take(&mut trial_raw[ti]),
            mjae_corrected: std::mem::take(&mut trial_corr[ti]),
            pa_mpjpe: None,
            rigid_mpjpe: None,
            centre_frames: 0,
        };
        let both = names_in_both(t);
        if !both.is_empty() {
            let fit = opts.centre_fit.clone().unwrap_or_else(|| both.clone());
            let eval = opts.centre_eval.clone().unwrap_or_else(|| {
                let c: Vec<String> = COMMON_19.iter().map(|s| s.to_string()).filter(|n| both.contains(n)).collect();
                if c.is_empty() {
                    both.clone()
                } else {
                    c
                }
            });
            // Index the union of the two sets once, so each frame is a single point list.
            let mut names: Vec<String> = fit.clone();
            names.extend(eval.iter().filter(|n| !fit.contains(n)).cloned());
            let mut pred_tracks = Vec::with_capacity(names.len());
            let mut ref_tracks = Vec::with_capacity(names.len());
            for n in &names {
                pred_tracks.push(centre_of(t, &t.pred, n, "prediction")?);
                ref_tracks.push(centre_of(t, &t.reference, n, "reference")?);
            }
            let fit_idx: Vec<usize> = (0..fit.len()).collect();
            let eval_idx: Vec<usize> = eval.iter().filter_map(|e| names.iter().position(|n| n == e)).collect();
            let all_idx: Vec<usize> = (0..names.len()).collect();
            let (mut pa, mut rigid) = (0.0, 0.0);
            for &(i, k) in m {
                let p: Vec<Point> = pred_tracks.iter().map(|tr| tr[i]).collect();
                let r: Vec<Point> = ref_tracks.iter().map(|tr| tr[k]).collect();
                pa += pa_mpjpe_frame(&p, &r, &fit_idx, &eval_idx)?;
                rigid += rigid_mpjpe_frame(&p, &r, &all_idx, &all_idx)?;
            }
            row.pa_mpjpe = Some(pa / m.len() as f64);
            row.rigid_mpjpe = Some(rigid / m.len() as f64);
            row.centre_frames = m.len();
            centre_fit_used = fit;
            centre_eval_used = eval;
        }
        waveforms.push(Waveform {
            trial: t.name.clone(),
            time: m.iter().map(|&(i, _)| t.pred.time[i]).collect(),
            pred: matched[ti].iter().map(|(p, _)| p.clone()).collect(),
            reference: matched[ti].iter().map(|(_, r)| r.clone()).collect(),
            ref_time: t.reference.time.clone(),
            ref_full: joints.iter().map(|j| t.reference.angle(j).map(<[f64]>::to_vec).unwrap_or_default()).collect(),
            bias: biases.clone(),
        });
        trial_rows.push(row);
    }
    let pa: Vec<f64> = trial_rows.iter().filter_map(|r| r.pa_mpjpe).collect();
    let rigid: Vec<f64> = trial_rows.iter().filter_map(|r| r.rigid_mpjpe).collect();
    let n = joint_rows.len() as f64;
    Ok(EvalReport {
        method: opts.method.clone(),
        tolerance: opts.tolerance,
        avg_raw: joint_rows.iter().map(|j| j.raw.median).sum::<f64>() / n,
        avg_corrected: joint_rows.iter().map(|j| j.corrected.median).sum::<f64>() / n,
        joints: joint_rows,
        trials: trial_rows,
        pa_mpjpe: if pa.is_empty() { None } else { Some(cohort(&pa)?) },
        rigid_mpjpe: if rigid.is_empty() { None } else { Some(cohort(&rigid)?) },
        centre_fit: centre_fit_used,
        centre_eval: centre_eval_used,
        waveforms,
    })
}

fn trial_name(p: &Path, used: &mut BTreeSet<String>) -> String {
    let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| p.display().to_string());
    let mut name = stem.clone();
    let mut k = 2;
    // Same stems in different folders must stay distinguishable in the tables.
    while !used.insert(name.clone()) {
        name = format!("{stem}#{k}");
        k += 1;
    }
    name
}

/// Read paired files (the i-th prediction against the i-th reference), evaluate, and write
/// `joints.csv`, `trials.csv`, `report.md` (and plots under `plots/`) into `out`.
pub fn run_eval(pred: &[PathBuf], reference: &[PathBuf], out: &Path, opts: &EvalOptions) -> Result<EvalReport> {
    if pred.len() != reference.len() {
        return Err(MetricsError::Shape(format!(
            "{} prediction files but {} reference files; they are paired in order",
            pred.len(),
            reference.len()
        )));
    }
    // The report folder is checked before the recordings are read and scored.
    let mut set = b3d_ik::io::OutputSet::begin(out)?;
    let mut used = BTreeSet::new();
    let trials = pred
        .iter()
        .zip(reference)
        .map(|(p, r)| {
            Ok(Trial { name: trial_name(p, &mut used), pred: read_recording(p)?, reference: read_recording(r)? })
        })
        .collect::<Result<Vec<_>>>()?;
    let report = evaluate(&trials, opts)?;
    report.stage(&mut set, opts.plots)?;
    set.publish()?;
    Ok(report)
}
