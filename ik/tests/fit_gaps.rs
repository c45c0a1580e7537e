//! Gaps in marker data (issue 23): samples written as exactly (0, 0, 0), the exporters' "not
//! seen", are missing data in every reader and in the fit, never points at the lab origin; a
//! marker missing throughout is dropped with a note, partial gaps are reported with their
//! fraction, each frame says which markers it used, and frames far worse than the trial are
//! marked. The trials are the shipped example's first frames (`b3d_ik::fit::example`).

use std::path::Path;

use b3d_ik::fit::{self, example, opensim_angles, opensim_names, FitOptions, FitResult, MotStyle};
use b3d_ik::lm::{Config, Stage};
use b3d_ik::markers::{self, GapReport, MarkerTrajectory, Units};

/// Frames of the test trials (a third of a gait cycle at the example's 20 Hz is 7).
const FRAMES: usize = 16;

fn trial() -> MarkerTrajectory {
    let mut t = example::trajectory();
    t.times.truncate(FRAMES);
    t.frames.truncate(FRAMES);
    t
}

/// The trial without marker `name` (the column removed from the file).
fn without(t: &MarkerTrajectory, name: &str) -> MarkerTrajectory {
    let m = t.marker_index(name).unwrap();
    let mut out = t.clone();
    out.names.remove(m);
    for f in &mut out.frames {
        f.remove(m);
    }
    out
}

/// Marker `name` written as (0, 0, 0) in `frames`.
fn zero_filled(t: &MarkerTrajectory, name: &str, frames: std::ops::Range<usize>) -> MarkerTrajectory {
    let m = t.marker_index(name).unwrap();
    let mut out = t.clone();
    for f in frames {
        out.frames[f][m] = [0.0; 3];
    }
    out
}

/// The fit's schedule with fewer iterations, so a 16-frame fit takes a few seconds.
fn options() -> FitOptions {
    let few =
        |c: Config, n: usize| Config { stages: c.stages.iter().map(|s| Stage { iterations: n, ..*s }).collect(), ..c };
    FitOptions {
        cold: few(Config::cold(), 60),
        warm: few(Config::warm(), 40),
        scale_frames: 4,
        rounds: 1,
        ..Default::default()
    }
}

fn fit(t: &MarkerTrajectory) -> FitResult {
    fit::fit_trajectory(t, &options(), |_, _| {}).unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Largest difference (degrees) of any OpenSim coordinate over the two fits' frames.
fn max_angle_diff(a: &FitResult, b: &FitResult) -> (f64, String) {
    let names = opensim_names();
    let mut worst = (0.0, String::new());
    for (sa, sb) in a.frames.iter().zip(&b.frames) {
        let x = opensim_angles(&sa.state.qpos, MotStyle::default()).unwrap();
        let y = opensim_angles(&sb.state.qpos, MotStyle::default()).unwrap();
        for ((u, v), n) in x.iter().zip(&y).zip(&names) {
            let d = (u - v).abs().to_degrees();
            if d > worst.0 {
                worst = (d, n.clone());
            }
        }
    }
    worst
}

#[test]
fn a_marker_zero_filled_throughout_is_dropped_and_the_fit_is_unaffected() {
    let base = trial();
    let zeroed = zero_filled(&base, "rshin", 0..FRAMES);
    let with = fit(&zeroed);
    let reference = fit(&without(&base, "rshin"));
    let k = with.marker_names.iter().position(|n| n == "rshin").unwrap();
    // Dropped, and said so.
    assert!(
        with.notes.iter().any(|n| n.contains("`rshin`") && n.contains("all 16 frames") && n.contains("dropped")),
        "{:?}",
        with.notes
    );
    assert!(with.frames.iter().all(|s| s.residuals[k].is_nan() && !fit::used_markers(s).contains(&k)));
    // A normal fit: the example's noise is 2 mm per coordinate; a point at the origin gave 212 mm.
    let rms = median(with.frames.iter().map(|s| s.rms).collect());
    assert!(rms < 0.006, "median RMS {:.1} mm", 1e3 * rms);
    assert!(fit::rms_outliers(&with.frames).iter().all(|o| !o));
    let (d, n) = max_angle_diff(&with, &reference);
    assert!(d < 0.5, "{n} differs by {d:.3}° from the fit without the marker");
}

#[test]
fn partial_zero_gaps_are_reported_and_fitted_around_and_a_bad_frame_is_marked() {
    let base = trial();
    // rthigh is already missing in frames 10–14 (NaN); lthigh is zero-filled in 6 more.
    let mut t = zero_filled(&base, "lthigh", 2..8);
    // The last frame's markers scattered by ±4 cm: a frame far worse than the trial.
    let last = FRAMES - 1;
    for (m, p) in t.frames[last].iter_mut().enumerate() {
        for (c, v) in p.iter_mut().enumerate() {
            *v += if (m + c) % 2 == 0 { 0.04 } else { -0.04 };
        }
    }
    let r = fit(&t);
    let k = r.marker_names.iter().position(|n| n == "lthigh").unwrap();
    assert!(
        r.notes.iter().any(|n| n.contains("`lthigh`") && n.contains("6 of 16 frames (38%") && n.contains("(0,0,0)")),
        "{:?}",
        r.notes
    );
    assert!(r.notes.iter().any(|n| n.contains("`rthigh`") && n.contains("5 of 16 frames (31%")), "{:?}", r.notes);
    for (f, s) in r.frames.iter().enumerate() {
        assert_eq!(fit::used_markers(s).contains(&k), !(2..8).contains(&f), "frame {f}");
        if f != last {
            assert!(s.rms < 0.008, "frame {f}: RMS {:.1} mm", 1e3 * s.rms);
        }
    }
    let out = fit::rms_outliers(&r.frames);
    assert_eq!(out.iter().filter(|o| **o).count(), 1, "{:?}", r.frames.iter().map(|s| s.rms).collect::<Vec<_>>());
    assert!(out[last]);
    assert!(r.notes.iter().any(|n| n.contains("1 frame(s) fit far worse") && n.contains("t=0.750 s")), "{:?}", r.notes);
    // The JSON carries both per frame.
    let dir = std::env::temp_dir().join(format!("b3d-fit-gaps-{}", std::process::id()));
    fit::write_outputs(&r, &dir, "gaps").unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("gaps.json")).unwrap()).unwrap();
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames[last]["rms_outlier"], true);
    assert_eq!(frames[0]["rms_outlier"], false);
    let used: Vec<u64> =
        frames[3]["used_marker_indices"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert!(!used.contains(&(k as u64)) && used.len() == r.frames[3].used_markers);
}

#[test]
fn every_reader_turns_zero_filled_samples_into_gaps_and_counts_them() {
    let mut t = trial();
    t.frames.truncate(3);
    t.times.truncate(3);
    let (a, b) = (t.marker_index("lasis").unwrap(), t.marker_index("Head").unwrap());
    t.frames[0][a] = [0.0; 3];
    t.frames[1][a] = [0.0; 3];
    t.frames[2][b] = [0.0; 3];
    // A real point with a zero coordinate stays a point.
    t.frames[2][a][1] = 0.0;
    let check = |got: MarkerTrajectory, report: &GapReport, what: &str| {
        assert!(got.frames[0][a][0].is_nan() && got.frames[1][a][2].is_nan() && got.frames[2][b][1].is_nan(), "{what}");
        assert_eq!(got.frames[2][a][1], 0.0, "{what}");
        assert!(got.frames[2][a][0].is_finite(), "{what}");
        let g = &report.markers[a];
        assert_eq!((g.name.as_str(), g.missing, g.zero_filled, g.longest), ("lasis", 2, 2, 2), "{what}");
        assert_eq!((report.markers[b].missing, report.markers[b].zero_filled), (1, 1), "{what}");
        assert_eq!(report.with_gaps().count(), 2, "{what}");
    };
    let dir = std::env::temp_dir().join(format!("b3d-fit-gaps-readers-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // .trc, through the writer (which writes the zeros as numbers) and the file reader.
    let trc = dir.join("z.trc");
    markers::write_trc(&trc, &t, Units::Millimetres).unwrap();
    assert!(std::fs::read_to_string(&trc).unwrap().contains("\t0\t0\t0"));
    let (got, report) = markers::read_with_gaps(&trc, None).unwrap();
    check(got, &report, "trc");
    check(markers::read(&trc, None).unwrap(), &report, "trc via read");
    // .csv and .json, written here by hand.
    let mut csv = String::from("time");
    for n in &t.names {
        csv += &format!(",{n}_x,{n}_y,{n}_z");
    }
    csv.push('\n');
    let mut json_markers = Vec::new();
    for (f, frame) in t.frames.iter().enumerate() {
        csv += &format!("{}", t.times[f]);
        for p in frame {
            csv += &format!(",{},{},{}", p[0], p[1], p[2]);
        }
        csv.push('\n');
    }
    for (m, n) in t.names.iter().enumerate() {
        let s: Vec<String> = t.frames.iter().map(|fr| format!("[{},{},{}]", fr[m][0], fr[m][1], fr[m][2])).collect();
        json_markers.push(format!("\"{n}\": [{}]", s.join(",")));
    }
    let json = format!("{{\"rate\": 20, \"markers\": {{{}}}}}", json_markers.join(","));
    let (got, report) = markers::parse_with_gaps(&csv, Path::new("z.csv"), None).unwrap();
    check(got, &report, "csv");
    check(markers::parse_csv(&csv, Path::new("z.csv"), None).unwrap(), &report, "parse_csv");
    let (got, report) = markers::parse_with_gaps(&json, Path::new("z.json"), None).unwrap();
    check(got, &report, "json");
    check(markers::parse_json(&json, Path::new("z.json"), None).unwrap(), &report, "parse_json");
    assert!(markers::parse_with_gaps(&csv, Path::new("z.c3d"), None).is_err());
}
