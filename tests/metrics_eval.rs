//! Bias-correction properties, error messages and the `b3d-wgpu eval` command end to end.

use std::path::{Path, PathBuf};

use b3d_wgpu::metrics::{self, evaluate, EvalOptions, MetricsError, Recording, Trial};

fn rec(name: &str, time: Vec<f64>, angles: Vec<(&str, Vec<f64>)>) -> Recording {
    Recording {
        source: PathBuf::from(name),
        time,
        angles: angles.into_iter().map(|(n, v)| (n.to_string(), v)).collect(),
        centres: Vec::new(),
    }
}

fn wave(n: usize) -> (Vec<f64>, Vec<f64>) {
    let t: Vec<f64> = (0..n).map(|i| i as f64 * 0.01).collect();
    let v = t.iter().map(|t| 40.0 * (6.0 * t).sin() + 5.0).collect();
    (t, v)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-metrics-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn bias_correction_zeroes_a_pure_constant_offset() {
    let (t, r) = wave(200);
    let trials: Vec<Trial> = (0..3)
        .map(|k| {
            let p: Vec<f64> = r.iter().map(|v| v + 7.25).collect();
            Trial {
                name: format!("t{k}"),
                pred: rec("p", t.clone(), vec![("knee", p)]),
                reference: rec("r", t.clone(), vec![("knee", r.clone())]),
            }
        })
        .collect();
    let rep = evaluate(&trials, &EvalOptions::default()).unwrap();
    let j = &rep.joints[0];
    assert!((j.bias - 7.25).abs() < 1e-12);
    assert!((j.raw.median - 7.25).abs() < 1e-12);
    assert!(j.corrected.median.abs() < 1e-12, "corrected MJAE of a pure offset = {}", j.corrected.median);
    assert!(rep.trials.iter().all(|t| t.mjae_corrected[0].abs() < 1e-12 && t.instants == 200));
}

#[test]
fn bias_correction_leaves_zero_mean_noise_alone() {
    let (t, r) = wave(401);
    // Antisymmetric noise: the pooled median signed error is exactly 0, so nothing may change.
    let noise: Vec<f64> = (0..401)
        .map(|i| if i == 200 { 0.0 } else { ((i as f64) * 1.7).sin() * 3.0 * if i < 200 { 1.0 } else { -1.0 } })
        .collect();
    let mut noise = noise;
    for i in 0..200 {
        noise[400 - i] = -noise[i];
    }
    let p: Vec<f64> = r.iter().zip(&noise).map(|(a, b)| a + b).collect();
    let trials = vec![Trial {
        name: "n".into(),
        pred: rec("p", t.clone(), vec![("hip", p)]),
        reference: rec("r", t.clone(), vec![("hip", r.clone())]),
    }];
    let rep = evaluate(&trials, &EvalOptions::default()).unwrap();
    assert!(rep.joints[0].bias.abs() < 1e-12);
    assert!((rep.trials[0].mjae_corrected[0] - rep.trials[0].mjae_raw[0]).abs() < 1e-12);

    // General zero-mean noise: the offset is its median, and the MJAE moves by at most that much.
    let p: Vec<f64> = r.iter().enumerate().map(|(i, a)| a + ((i as f64) * 2.3).sin() * 2.0 + 0.01).collect();
    let e = metrics::signed_errors(&p, &r, 0.0).unwrap();
    let b = metrics::bias_offset([(p.as_slice(), r.as_slice())]).unwrap();
    assert_eq!(b, metrics::median(&e).unwrap());
    let (raw, corr) = (metrics::mjae(&p, &r, 0.0).unwrap(), metrics::mjae(&p, &r, b).unwrap());
    assert!((corr - raw).abs() <= b.abs() + 1e-12, "raw {raw}, corrected {corr}, bias {b}");
}

#[test]
fn no_common_instants_is_named() {
    let (t, r) = wave(50);
    let shifted: Vec<f64> = t.iter().map(|x| x + 100.0).collect();
    let trials = vec![Trial {
        name: "walk1".into(),
        pred: rec("p.json", shifted, vec![("knee", r.clone())]),
        reference: rec("r.mot", t, vec![("knee", r)]),
    }];
    let err = evaluate(&trials, &EvalOptions::default()).unwrap_err();
    assert!(matches!(err, MetricsError::NoCommonInstants { .. }));
    let msg = err.to_string();
    assert!(msg.contains("walk1") && msg.contains("no common instants") && msg.contains("100.0000"), "{msg}");
}

#[test]
fn missing_joint_and_empty_trial_are_named() {
    let (t, r) = wave(20);
    let trials = vec![Trial {
        name: "run3".into(),
        pred: rec("p.json", t.clone(), vec![("knee", r.clone())]),
        reference: rec("r.mot", t.clone(), vec![("knee", r.clone())]),
    }];
    let opts = EvalOptions { joints: Some(vec!["knee".into(), "elbow".into()]), ..Default::default() };
    let msg = evaluate(&trials, &opts).unwrap_err().to_string();
    assert!(
        msg.contains("run3") && msg.contains("`elbow`") && msg.contains("prediction") && msg.contains("p.json"),
        "{msg}"
    );

    let two = vec![
        trials[0].clone(),
        Trial {
            name: "run4".into(),
            pred: rec("p4.json", t.clone(), vec![("knee", r.clone()), ("hip", r.clone())]),
            reference: rec("r4.mot", t.clone(), vec![("knee", r.clone()), ("hip", r.clone())]),
        },
    ];
    let msg = evaluate(&two, &EvalOptions::default()).unwrap_err().to_string();
    assert!(
        msg.contains("run3") && msg.contains("`hip`"),
        "a joint missing from one trial must not be dropped silently: {msg}"
    );

    let empty = vec![Trial {
        name: "e".into(),
        pred: rec("p.json", vec![], vec![("knee", vec![])]),
        reference: rec("r.mot", t, vec![("knee", r)]),
    }];
    let msg = evaluate(&empty, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("`e`") && msg.contains("no samples") && msg.contains("p.json"), "{msg}");
    assert!(evaluate(&[], &EvalOptions::default()).unwrap_err().to_string().contains("no trials"));
}

#[test]
fn nan_and_unordered_time_are_named() {
    let (t, r) = wave(20);
    let mut p = r.clone();
    p[7] = f64::NAN;
    let trials = vec![Trial {
        name: "hop2".into(),
        pred: rec("p.json", t.clone(), vec![("knee", p)]),
        reference: rec("r.mot", t.clone(), vec![("knee", r.clone())]),
    }];
    let msg = evaluate(&trials, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("hop2") && msg.contains("`knee`") && msg.contains("NaN") && msg.contains("t = 0.07"), "{msg}");
    let mut back = t.clone();
    back.swap(3, 4);
    let trials = vec![Trial {
        name: "hop3".into(),
        pred: rec("p.json", back, vec![("knee", r.clone())]),
        reference: rec("r.mot", t, vec![("knee", r)]),
    }];
    let msg = evaluate(&trials, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("hop3") && msg.contains("p.json") && msg.contains("increase"), "{msg}");
}

#[test]
fn unreadable_files_name_file_and_line() {
    let d = tmp("bad");
    let mot = d.join("bad.mot");
    std::fs::write(&mot, "x\nendheader\ntime\tknee\n0.0\t1.0\n0.1\tnan\n").unwrap();
    let msg = metrics::read_recording(&mot).unwrap_err().to_string();
    assert!(msg.contains("bad.mot:5") && msg.contains("knee") && msg.contains("non-finite"), "{msg}");
    std::fs::write(&mot, "x\nendheader\ntime\tknee\n0.0\t1.0\t3\n").unwrap();
    assert!(metrics::read_recording(&mot).unwrap_err().to_string().contains("bad.mot:4"));
    std::fs::write(&mot, "time\tknee\n0.0\t1.0\n").unwrap();
    assert!(metrics::read_recording(&mot).unwrap_err().to_string().contains("endheader"));

    let js = d.join("bad.json");
    std::fs::write(&js, "{\"time\": [0, 1],\n \"angles\": {\"knee\": [1, null]}}").unwrap();
    let msg = metrics::read_recording(&js).unwrap_err().to_string();
    assert!(msg.contains("bad.json") && msg.contains("knee") && msg.contains("sample 1"), "{msg}");
    std::fs::write(&js, "{\"time\": [0, 1],\n \"angles\": {\"knee\": [1, 2,]}}").unwrap();
    assert!(metrics::read_recording(&js).unwrap_err().to_string().contains("bad.json:2"));
    let missing = d.join("nope.mot");
    assert!(metrics::read_recording(&missing).unwrap_err().to_string().contains("nope.mot"));
    let _ = std::fs::remove_dir_all(&d);
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/metrics").join(name)
}

#[test]
fn eval_command_prints_table_and_writes_outputs() {
    let out = tmp("cli");
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"));
    cmd.arg("eval").arg("--pred");
    for k in 0..3 {
        cmd.arg(fixture(&format!("trial{k}_pred.json")));
    }
    cmd.arg("--ref").arg(fixture("trial0_ref.mot")).arg(fixture("trial1_ref.json")).arg(fixture("trial2_ref.json"));
    cmd.arg("--out").arg(&out).arg("--method").arg("synth");
    let o = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("instants scored") && stdout.contains("knee_angle_r") && stdout.contains("PA-MPJPE"),
        "{stdout}"
    );
    assert!(
        stdout.lines().any(|l| l.starts_with("trial1_pred") && l.split_whitespace().nth(1) == Some("10")),
        "{stdout}"
    );
    for f in [
        "joints.csv",
        "trials.csv",
        "report.md",
        "plots/mjae_boxplot.png",
        "plots/mjae_boxplot.svg",
        "plots/waveforms_trial0_pred.png",
        "plots/waveforms_trial0_pred.svg",
    ] {
        let p = out.join(f);
        assert!(p.metadata().map(|m| m.len() > 0).unwrap_or(false), "{} missing", p.display());
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| trial2_pred | 10 |"), "{md}");
    // Atomic writes leave no temp files behind.
    assert!(std::fs::read_dir(&out).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().starts_with('.')));

    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args(["eval", "--pred"])
        .arg(fixture("trial0_pred.json"))
        .arg("--ref")
        .arg(out.join("missing.mot"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("missing.mot"));
    let _ = std::fs::remove_dir_all(&out);
}
