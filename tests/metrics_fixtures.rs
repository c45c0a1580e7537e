//! The metrics against NumPy/SciPy values from tools/fixtures/metrics.py (within 1e-9).

use std::cell::Cell;
use std::path::{Path, PathBuf};

use b3d_wgpu::metrics::{self, EvalOptions};
use serde_json::Value;

const TOL: f64 = 1e-9;

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/metrics")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(dir().join("expected.json")).expect("fixture expected.json");
    serde_json::from_str(&text).expect("valid fixture JSON")
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn pts(v: &Value) -> Vec<[f64; 3]> {
    v.as_array().unwrap().iter().map(|p| [f(&p[0]), f(&p[1]), f(&p[2])]).collect()
}

fn idx(v: &Value) -> Vec<usize> {
    v.as_array().unwrap().iter().map(|i| i.as_u64().unwrap() as usize).collect()
}

/// Tracks the largest deviation seen, so the test output reports it.
struct Dev(Cell<f64>, &'static str);

impl Dev {
    fn check(&self, what: &str, got: f64, want: f64) {
        let d = (got - want).abs();
        assert!(d <= TOL, "{}: {what}: got {got}, NumPy says {want} (|Δ| = {d:e})", self.1);
        self.0.set(self.0.get().max(d));
    }
}

impl Drop for Dev {
    fn drop(&mut self) {
        eprintln!("{}: max |Δ| vs NumPy/SciPy = {:e}", self.1, self.0.get());
    }
}

#[test]
fn quantiles_median_niqr_match_numpy() {
    let dev = Dev(Cell::new(0.0), "quantiles");
    for case in expected()["quantiles"].as_array().unwrap() {
        let x: Vec<f64> = case["values"].as_array().unwrap().iter().map(f).collect();
        dev.check("median", metrics::median(&x).unwrap(), f(&case["median"]));
        dev.check("q25", metrics::quantile(&x, 0.25).unwrap(), f(&case["q25"]));
        dev.check("q75", metrics::quantile(&x, 0.75).unwrap(), f(&case["q75"]));
        dev.check("q10", metrics::quantile(&x, 0.1).unwrap(), f(&case["q10"]));
        dev.check("nIQR", metrics::niqr(&x).unwrap(), f(&case["niqr"]));
    }
}

#[test]
fn procrustes_matches_umeyama_svd() {
    let dev = Dev(Cell::new(0.0), "procrustes");
    for (c, case) in expected()["procrustes"].as_array().unwrap().iter().enumerate() {
        let (p, r) = (pts(&case["pred"]), pts(&case["ref"]));
        let (fit, ev) = (idx(&case["fit"]), idx(&case["eval"]));
        let a: Vec<[f64; 3]> = fit.iter().map(|&i| p[i]).collect();
        let b: Vec<[f64; 3]> = fit.iter().map(|&i| r[i]).collect();
        let t = metrics::fit_similarity(&a, &b).unwrap();
        dev.check(&format!("case {c} scale"), t.scale, f(&case["scale"]));
        let rigid = metrics::fit_rigid(&a, &b).unwrap();
        for i in 0..3 {
            dev.check(&format!("case {c} t[{i}]"), t.translation[i], f(&case["translation"][i]));
            dev.check(&format!("case {c} rigid t[{i}]"), rigid.translation[i], f(&case["rigid_translation"][i]));
            for j in 0..3 {
                dev.check(&format!("case {c} R[{i}][{j}]"), t.rotation[i][j], f(&case["rotation"][i][j]));
                dev.check(
                    &format!("case {c} rigid R[{i}][{j}]"),
                    rigid.rotation[i][j],
                    f(&case["rigid_rotation"][i][j]),
                );
            }
        }
        dev.check(
            &format!("case {c} PA-MPJPE"),
            metrics::pa_mpjpe_frame(&p, &r, &fit, &ev).unwrap(),
            f(&case["pa_mpjpe"]),
        );
        dev.check(
            &format!("case {c} rigid MPJPE"),
            metrics::rigid_mpjpe_frame(&p, &r, &fit, &ev).unwrap(),
            f(&case["rigid_mpjpe"]),
        );
    }
}

fn check_report(report: &metrics::EvalReport, e: &Value, dev: &Dev) {
    let mut want_joints: Vec<&str> = e["joints"].as_array().unwrap().iter().map(|j| j.as_str().unwrap()).collect();
    let mut got_joints: Vec<&str> = report.joints.iter().map(|j| j.joint.as_str()).collect();
    want_joints.sort();
    got_joints.sort();
    assert_eq!(got_joints, want_joints);
    let joints: Vec<&str> = report.joints.iter().map(|j| j.joint.as_str()).collect();
    for (k, j) in report.joints.iter().enumerate() {
        let name = joints[k];
        dev.check(&format!("{name} bias"), j.bias, f(&e["bias"][name]));
        for (stat, key) in [(&j.raw, "cohort_raw"), (&j.corrected, "cohort_corr")] {
            dev.check(&format!("{name} {key} median"), stat.median, f(&e[key][name]["median"]));
            dev.check(&format!("{name} {key} nIQR"), stat.niqr, f(&e[key][name]["niqr"]));
            dev.check(&format!("{name} {key} mean"), stat.mean, f(&e[key][name]["mean"]));
        }
    }
    for (t, want) in report.trials.iter().zip(e["trials"].as_array().unwrap()) {
        assert_eq!(t.trial, want["name"].as_str().unwrap());
        assert_eq!(t.instants as u64, want["instants"].as_u64().unwrap(), "{}: scored instants", t.trial);
        for (k, name) in joints.iter().enumerate() {
            dev.check(&format!("{} {name} MJAE raw", t.trial), t.mjae_raw[k], f(&want["mjae_raw"][name]));
            dev.check(&format!("{} {name} MJAE corr", t.trial), t.mjae_corrected[k], f(&want["mjae_corr"][name]));
        }
        dev.check(&format!("{} PA-MPJPE", t.trial), t.pa_mpjpe.unwrap(), f(&want["pa_mpjpe"]));
        dev.check(&format!("{} rigid MPJPE", t.trial), t.rigid_mpjpe.unwrap(), f(&want["rigid_mpjpe"]));
    }
    for (stat, key) in [(report.pa_mpjpe.unwrap(), "pa_mpjpe"), (report.rigid_mpjpe.unwrap(), "rigid_mpjpe")] {
        dev.check(&format!("cohort {key} median"), stat.median, f(&e[key]["median"]));
        dev.check(&format!("cohort {key} nIQR"), stat.niqr, f(&e[key]["niqr"]));
        dev.check(&format!("cohort {key} mean"), stat.mean, f(&e[key]["mean"]));
    }
}

fn files(suffix_ref: &str) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let pred = (0..5).map(|k| dir().join(format!("trial{k}_pred.json"))).collect();
    let refs =
        (0..5).map(|k| dir().join(format!("trial{k}_ref.{}", if k == 0 { suffix_ref } else { "json" }))).collect();
    (pred, refs)
}

#[test]
fn synthetic_trials_match_numpy() {
    let e = expected();
    let out = std::env::temp_dir().join(format!("b3d-metrics-fixture-{}", std::process::id()));
    let (pred, refs) = files("json");
    let report = metrics::run_eval(&pred, &refs, &out, &EvalOptions { plots: false, ..Default::default() }).unwrap();
    let dev = Dev(Cell::new(0.0), "synthetic trials (JSON)");
    check_report(&report, &e, &dev);
    // The matched pairs themselves: nothing before the reference starts, in its gap or after it ends.
    for (w, want) in report.waveforms.iter().zip(e["trials"].as_array().unwrap()) {
        assert_eq!(w.time.len(), want["pairs"].as_array().unwrap().len());
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn mot_reference_in_radians_gives_the_same_numbers() {
    let e = expected();
    let out = std::env::temp_dir().join(format!("b3d-metrics-fixture-mot-{}", std::process::id()));
    let (pred, refs) = files("mot");
    let report = metrics::run_eval(&pred, &refs, &out, &EvalOptions { plots: false, ..Default::default() }).unwrap();
    // The .mot carries no joint centres, so only the other four trials have position metrics.
    assert!(report.trials[0].pa_mpjpe.is_none());
    assert_eq!(report.trials.iter().filter(|t| t.pa_mpjpe.is_some()).count(), 4);
    let dev = Dev(Cell::new(0.0), "synthetic trials (.mot reference)");
    let joints: Vec<&str> = report.joints.iter().map(|j| j.joint.as_str()).collect();
    // pelvis_tx is a translation: never scored as an angle.
    assert_eq!(report.joints.len(), e["joints"].as_array().unwrap().len());
    assert!(!joints.contains(&"pelvis_tx"));
    for (k, j) in report.joints.iter().enumerate() {
        dev.check(&format!("{} bias", joints[k]), j.bias, f(&e["bias"][joints[k]]));
        dev.check(&format!("{} corr median", joints[k]), j.corrected.median, f(&e["cohort_corr"][joints[k]]["median"]));
        dev.check(&format!("{} corr nIQR", joints[k]), j.corrected.niqr, f(&e["cohort_corr"][joints[k]]["niqr"]));
    }
    let _ = std::fs::remove_dir_all(&out);
}
