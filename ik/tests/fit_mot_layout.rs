//! The `.mot` layout (issue 23): by default one column per coordinate under its OpenSim
//! gait-model name and sign, no sign-flipped aliases, no always-zero locked DOFs, `mtp_angle_*`
//! written as locked 0 with a header note, finger hinges only where a marker moves them;
//! `MotStyle::all_coordinates` keeps the raw B3D-99 set.

use b3d_ik::fit::{self, example, mot_columns, mot_columns_with, opensim_names, FitOptions, FitResult, MotStyle};
use b3d_ik::lm::{Config, Stage};

const FRAMES: usize = 12;

/// The example's first frames, the right hand's fingertip markers zero-filled (not seen).
fn fitted() -> FitResult {
    let mut t = example::trajectory();
    t.times.truncate(FRAMES);
    t.frames.truncate(FRAMES);
    for k in 1..=5 {
        let m = t.marker_index(&format!("r_tip{k}")).unwrap();
        t.frames.iter_mut().for_each(|f| f[m] = [0.0; 3]);
    }
    let few =
        |c: Config, n: usize| Config { stages: c.stages.iter().map(|s| Stage { iterations: n, ..*s }).collect(), ..c };
    let opts = FitOptions {
        cold: few(Config::cold(), 60),
        warm: few(Config::warm(), 40),
        scale_frames: 3,
        rounds: 1,
        ..Default::default()
    };
    fit::fit_trajectory(&t, &opts, |_, _| {}).unwrap()
}

fn column(rows: &[Vec<f64>], c: usize) -> Vec<f64> {
    rows.iter().map(|r| r[c]).collect()
}

#[test]
fn default_layout_is_one_column_per_coordinate_and_all_coordinates_keeps_the_raw_set() {
    let fit = fitted();
    let (names, rows) = mot_columns(&fit);
    assert!(rows.iter().all(|r| r.len() == names.len()));
    let has = |n: &str| names.iter().any(|x| x == n);
    // Every OpenSim gait-model coordinate B3D-99 has, the pelvis translations and mtp.
    for n in opensim_names().iter().map(String::as_str).chain(["pelvis_tx", "pelvis_ty", "pelvis_tz"]) {
        assert!(has(n), "{n} missing: {names:?}");
    }
    for n in ["mtp_angle_r", "mtp_angle_l", "neck_extension", "neck_rotation", "thumb_ip_flex_l", "little_dip_flex_l"] {
        assert!(has(n), "{n} missing: {names:?}");
    }
    // No clinical aliases, per-level lumbar hinges, ISB shoulder angles or locked knee DOFs; no
    // right finger hinges, since no marker the fit used is on a right finger.
    for n in ["knee_flexion_r", "ankle_dorsiflexion_l", "elbow_flexion_r", "shoulder_elevation_r", "l5s1_extension"] {
        assert!(!has(n), "{n} written");
    }
    for n in ["knee_rotation_r", "knee_adduction_l", "thumb_ip_flex_r", "index_mcp_flex_r", "little_dip_flex_r"] {
        assert!(!has(n), "{n} written");
    }
    let mut unique = names.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), names.len(), "a name repeats");
    // No column is always zero except mtp, and none equals or negates another over the trial.
    let locked = |n: &str| n.starts_with("mtp_angle_");
    for (c, n) in names.iter().enumerate() {
        let v = column(&rows, c);
        let peak = v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        if locked(n) {
            assert_eq!(peak, 0.0, "{n}");
        } else {
            assert!(peak > 1e-6, "{n} is always zero");
        }
    }
    for a in 0..names.len() {
        for b in a + 1..names.len() {
            if locked(&names[a]) && locked(&names[b]) {
                continue;
            }
            let (x, y) = (column(&rows, a), column(&rows, b));
            let same = x.iter().zip(&y).all(|(p, q)| (p - q).abs() < 1e-6);
            let negated = x.iter().zip(&y).all(|(p, q)| (p + q).abs() < 1e-6);
            assert!(!same && !negated, "{} and {} are {}", names[a], names[b], if same { "equal" } else { "negated" });
        }
    }
    // The default layout's values are the raw set's under the same names (OpenSim signs).
    let (all, all_rows) = mot_columns_with(&fit, MotStyle { all_coordinates: true, ..fit.mot });
    for n in ["hip_flexion_r", "knee_angle_l", "lumbar_extension", "neck_rotation", "pelvis_ty", "arm_flex_r"] {
        let (i, j) = (names.iter().position(|x| x == n).unwrap(), all.iter().position(|x| x == n).unwrap());
        assert_eq!(column(&rows, i), column(&all_rows, j), "{n}");
    }
    // The raw set: every hinge and clinical angle, the locked DOFs, no mtp.
    for n in ["knee_flexion_r", "knee_rotation_r", "l5s1_extension", "thumb_ip_flex_r", "shoulder_elevation_l"] {
        assert!(all.iter().any(|x| x == n), "{n} missing from the raw set");
    }
    assert!(!all.iter().any(|x| x.starts_with("mtp_angle")));
    // The gait2392 knee sign flips knee_angle only.
    let (neg, neg_rows) = mot_columns_with(&fit, MotStyle { knee_flexion_negative: true, ..fit.mot });
    assert_eq!(neg, names);
    let k = names.iter().position(|x| x == "knee_angle_r").unwrap();
    assert!(column(&rows, k).iter().zip(column(&neg_rows, k)).all(|(a, b)| *a == -b && *a > 0.0));
}

#[test]
fn the_mot_header_and_the_json_say_mtp_is_locked() {
    let fit = fitted();
    let dir = std::env::temp_dir().join(format!("b3d-mot-layout-{}", std::process::id()));
    fit::write_outputs(&fit, &dir, "layout").unwrap();
    let mot = std::fs::read_to_string(dir.join("layout.mot")).unwrap();
    let (header, body) = mot.split_once("endheader\n").unwrap();
    let note = header.lines().find(|l| l.contains("mtp_angle_r")).expect("a header line about mtp");
    // Free text for OpenSim's readers: no key=value, not a data line.
    assert!(!note.contains('=') && !note.starts_with(|c: char| c.is_ascii_digit()), "{note}");
    assert!(note.contains("locked") && note.contains("welded"), "{note}");
    let labels: Vec<&str> = body.lines().next().unwrap().split('\t').collect();
    let (names, _) = mot_columns(&fit);
    assert_eq!(labels[1..], names.iter().map(String::as_str).collect::<Vec<_>>()[..]);
    assert!(header.contains(&format!("nColumns={}\n", names.len() + 1)));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("layout.json")).unwrap()).unwrap();
    assert_eq!(json["locked_columns"]["mtp_angle_l"]["value"], 0.0);
    assert!(json["locked_columns"]["mtp_angle_r"]["reason"].as_str().unwrap().contains("welded"));
    assert_eq!(json["mot_columns"].as_array().unwrap().len(), names.len());
    // The raw layout has no locked column and no note.
    let mut raw = fit.clone();
    raw.mot.all_coordinates = true;
    fit::write_outputs(&raw, &dir, "raw").unwrap();
    let mot = std::fs::read_to_string(dir.join("raw.mot")).unwrap();
    assert!(!mot.split_once("endheader").unwrap().0.contains("mtp"));
}

/// Reads a `.mot` the way OpenSim's `Storage` does: header lines up to `endheader` (with
/// `nRows=`, `nColumns=`, `inDegrees=`), then the column labels split on spaces and tabs, then
/// `nRows` rows of `nColumns` numbers read with C++ stream semantics (plain decimal numbers only:
/// no `NaN`, no `inf`). Returns (labels, rows, in degrees).
fn read_like_opensim(text: &str) -> (Vec<String>, Vec<Vec<f64>>, bool) {
    let mut lines = text.lines();
    let (mut nr, mut nc, mut deg) = (None, None, false);
    for l in lines.by_ref() {
        if l.trim() == "endheader" {
            break;
        }
        if let Some(v) = l.strip_prefix("nRows=") {
            nr = Some(v.trim().parse::<usize>().unwrap());
        } else if let Some(v) = l.strip_prefix("nColumns=") {
            nc = Some(v.trim().parse::<usize>().unwrap());
        } else if let Some(v) = l.strip_prefix("inDegrees=") {
            deg = v.trim() == "yes";
        }
        // Any other header line must not look like a key=value OpenSim would misread.
        assert!(
            l.starts_with("nRows=")
                || l.starts_with("nColumns=")
                || l.starts_with("inDegrees=")
                || l.starts_with("version=")
                || !l.contains('='),
            "header line {l:?}"
        );
    }
    let (nr, nc) = (nr.expect("nRows"), nc.expect("nColumns"));
    let labels: Vec<String> =
        lines.next().unwrap().split([' ', '\t']).filter(|t| !t.is_empty()).map(String::from).collect();
    assert_eq!(labels.len(), nc, "labels vs nColumns");
    let plain = |t: &str| t.chars().all(|c| c.is_ascii_digit() || matches!(c, '-' | '+' | '.' | 'e' | 'E'));
    let tokens: Vec<&str> = lines.flat_map(|l| l.split_whitespace()).collect();
    assert_eq!(tokens.len(), nr * nc, "nRows × nColumns numbers");
    assert!(tokens.iter().all(|t| plain(t)), "a token C++ streams would not read as a number");
    let rows = tokens.chunks(nc).map(|r| r.iter().map(|t| t.parse().unwrap()).collect()).collect();
    (labels, rows, deg)
}

#[test]
fn the_mot_reads_as_opensim_storage_reads_it_even_with_an_unsolved_frame() {
    let mut fit = fitted();
    let dir = std::env::temp_dir().join(format!("b3d-mot-storage-{}", std::process::id()));
    fit::write_outputs(&fit, &dir, "trial").unwrap();
    let text = std::fs::read_to_string(dir.join("trial.mot")).unwrap();
    let (labels, rows, deg) = read_like_opensim(&text);
    assert!(deg);
    assert_eq!(labels[0], "time");
    assert_eq!(rows.len(), FRAMES);
    // The coordinates gait2392 and Rajagopal share with B3D-99 are there under their names.
    for n in [
        "pelvis_tilt",
        "pelvis_tx",
        "hip_flexion_r",
        "hip_adduction_l",
        "knee_angle_r",
        "ankle_angle_l",
        "lumbar_extension",
    ] {
        assert!(labels.iter().any(|l| l == n), "{n} missing: {labels:?}");
    }
    let t: Vec<f64> = rows.iter().map(|r| r[0]).collect();
    assert!(t.windows(2).all(|w| w[1] > w[0]), "time increases: {t:?}");
    // A frame the fit could not solve: no NaN in the file, the row left out and said so.
    fit.frames[4].state.qpos[10] = f64::NAN;
    fit::write_outputs(&fit, &dir, "unsolved").unwrap();
    let text = std::fs::read_to_string(dir.join("unsolved.mot")).unwrap();
    assert!(!text.to_ascii_lowercase().contains("nan"), "{text}");
    let (_, rows, _) = read_like_opensim(&text);
    assert_eq!(rows.len(), FRAMES - 1);
    assert!(text.contains("1 frame(s) the fit could not solve are left out"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}
