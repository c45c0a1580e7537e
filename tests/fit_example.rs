//! `b3d-wgpu fit` on the shipped synthetic example: the fit recovers the generating angles, and
//! malformed input is reported by line (that the file is what the generator writes is checked
//! in `ik/tests/fit_example.rs`).

use std::path::{Path, PathBuf};
use std::process::Command;

use b3d_wgpu::fit::example;
use b3d_wgpu::ik::angles;
use b3d_wgpu::ik::b3d99::B3d99;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-fit-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn fit_on_the_example_recovers_the_generating_angles() {
    fit_recovers_the_generating_angles("cpu");
}

/// The batched GPU solver (all frames in one batch, each cold) behind the same command.
#[test]
fn gpu_fit_on_the_example_recovers_the_generating_angles() {
    fit_recovers_the_generating_angles("gpu");
}

fn fit_recovers_the_generating_angles(solver: &str) {
    let out = tmp(&format!("example-{solver}"));
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args([
            "fit",
            root().join("data/walk.trc").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--solver",
            solver,
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = b3d_wgpu::metrics::io::read_recording(&out.join("walk.mot")).unwrap();
    assert_eq!(rec.time.len(), example::FRAMES);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("walk.json")).unwrap()).unwrap();
    assert_eq!(json["frames"].as_array().unwrap().len(), example::FRAMES);
    assert!(json["shared"]["delta"].as_array().is_some_and(|d| d.len() == 14));
    let png = std::fs::read(out.join("walk.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let b = B3d99::get();
    let names = angles::names();
    let truth: Vec<Vec<f64>> = example::truth().iter().map(|s| angles::clinical_angles(b, &s.qpos).unwrap()).collect();
    // Clinical angle and the `.mot` column (OpenSim name, + flexion by default) that holds it.
    for (joint, column) in [
        ("hip_flexion", "hip_flexion"),
        ("knee_flexion", "knee_angle"),
        ("ankle_dorsiflexion", "ankle_angle"),
        ("elbow_flexion", "elbow_flex"),
    ] {
        for side in ["r", "l"] {
            let n = format!("{joint}_{side}");
            let i = names.iter().position(|x| *x == n).unwrap();
            let c = format!("{column}_{side}");
            let fit = rec.angle(&c).unwrap_or_else(|| panic!("{c} missing from the .mot"));
            let mut err: Vec<f64> = fit.iter().zip(&truth).map(|(f, t)| (f - t[i].to_degrees()).abs()).collect();
            err.sort_by(f64::total_cmp);
            let median = err[err.len() / 2];
            assert!(median < 2.0, "{solver} {n}: median error {median:.2}° (max {:.2}°)", err.last().unwrap());
        }
    }
    // The shared scale is the subject's: thighs longer, overall a bit smaller.
    let scales = &json["shared"]["body_scales"];
    let femur = scales["femur_r"].as_f64().unwrap();
    assert!((femur - 1.01).abs() < 0.03, "femur scale {femur}");
}

#[test]
fn malformed_trc_lines_are_reported_with_their_line_number() {
    let dir = tmp("bad");
    let text = std::fs::read_to_string(root().join("data/walk.trc")).unwrap();
    let mut lines: Vec<String> = text.lines().map(|l| l.to_string()).collect();
    lines[9] = lines[9].replacen('\t', "\tabc\t", 2);
    let bad = dir.join("bad.trc");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args(["fit", bad.to_str().unwrap(), "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("bad.trc:10"), "{err}");
}

/// A marker written as (0,0,0) throughout and a column with a terminal escape in its name: the
/// gap report and the notes say so (names sanitised), the marker is dropped, the fit is normal;
/// `--all-coordinates` writes the raw B3D-99 set.
#[test]
fn zero_filled_markers_are_reported_and_dropped_through_the_command_line() {
    use b3d_wgpu::markers::{self, Units};
    let dir = tmp("zeros");
    let mut traj = example::trajectory();
    traj.times.truncate(8);
    traj.frames.truncate(8);
    let m = traj.marker_index("rshin").unwrap();
    traj.names.push("X\u{1b}[2J".into());
    for f in &mut traj.frames {
        f[m] = [0.0; 3];
        f.push([0.0; 3]);
    }
    let trc = dir.join("zeros.trc");
    markers::write_trc(&trc, &traj, Units::Millimetres).unwrap();
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args(["fit", trc.to_str().unwrap(), "--out", out.to_str().unwrap(), "--no-plot", "--all-coordinates"])
        .args(["--scale-frames", "2", "--cold-iterations", "40,40,40", "--warm-iterations", "30,30,30"])
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("rshin: missing in 8 of 8 frames (100%), all written as (0,0,0)"), "{stderr}");
    assert!(stderr.contains("X\\u{1b}[2J: missing in 8 of 8 frames") && !stderr.contains('\u{1b}'), "{stderr}");
    assert!(
        stderr.contains("note: marker `rshin` is missing in all 8 frames") && stderr.contains("dropped"),
        "{stderr}"
    );
    assert!(!stdout.contains("warning:"), "{stdout}");
    let rec = b3d_wgpu::metrics::io::read_recording(&out.join("zeros.mot")).unwrap();
    assert!(rec.angle("knee_flexion_r").is_some() && rec.angle("knee_rotation_r").is_some());
    assert!(rec.angle("mtp_angle_r").is_none());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("zeros.json")).unwrap()).unwrap();
    for f in json["frames"].as_array().unwrap() {
        assert!(f["rms_m"].as_f64().unwrap() < 0.01, "{}", f["rms_m"]);
    }
}
