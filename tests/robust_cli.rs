//! Whole commands on valid but extreme data finish (issue 22): times around 1e16 s with 2 s
//! steps hung `fit` and `eval` in the plotter, whose tick step was below the float spacing.

use std::path::PathBuf;
use std::process::Command;
use std::sync::mpsc;
use std::time::Duration;

use b3d_wgpu::fit::example;
use b3d_wgpu::markers::{format_trc, Units};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-robust-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run `b3d-wgpu args…` under a watchdog (a generous bound, not a timing): a hang fails the test
/// instead of stalling the suite.
fn run(args: Vec<String>) -> std::process::Output {
    let (tx, rx) = mpsc::channel();
    let mut child = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let id = child.id();
    std::thread::spawn(move || {
        if rx.recv_timeout(Duration::from_secs(120)).is_err() {
            let _ = Command::new("kill").args(["-9", &id.to_string()]).status();
        }
    });
    let stdout = child.stdout.take().unwrap();
    let stderr = child.stderr.take().unwrap();
    let err = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap());
    let out = std::io::read_to_string(stdout).unwrap();
    let status = child.wait().unwrap();
    let _ = tx.send(());
    std::process::Output { status, stdout: out.into_bytes(), stderr: err.join().unwrap().into_bytes() }
}

#[test]
fn fit_finishes_and_plots_a_trial_timed_around_1e16_s() {
    let d = tmp("fit");
    let mut t = example::trajectory();
    t.frames.truncate(2);
    t.times = vec![1e16, 1e16 + 2.0];
    t.rate = Some(0.5);
    let trc = d.join("late.trc");
    std::fs::write(&trc, format_trc(&t, Units::Millimetres, "late.trc").unwrap()).unwrap();
    let out = d.join("out");
    let o = run(vec![
        "fit".into(),
        trc.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--cold-iterations".into(),
        "5,5,5".into(),
        "--warm-iterations".into(),
        "3,3,3".into(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("late.png").exists());
}

#[test]
fn eval_finishes_and_plots_series_timed_around_1e16_s() {
    let d = tmp("eval");
    let mot = |name: &str, a: f64| {
        let p = d.join(name);
        let text = format!(
            "{name}\nversion=1\nnRows=2\nnColumns=2\ninDegrees=yes\nendheader\ntime\tknee_angle_r\n1e16\t{a}\n10000000000000002\t{}\n",
            a + 5.0
        );
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let (pred, reference) = (mot("pred.mot", 10.0), mot("ref.mot", 12.0));
    let out = d.join("report");
    let o = run(vec![
        "eval".into(),
        "--pred".into(),
        pred,
        "--ref".into(),
        reference,
        "--out".into(),
        out.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("plots/mjae_boxplot.png").exists() && out.join("report.md").exists());
}
