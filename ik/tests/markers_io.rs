//! Marker-trajectory readers (TRC, CSV, JSON), the TRC writer, and name mapping onto B3D-99.

use std::path::{Path, PathBuf};

use b3d_ik::markers::{
    self, map_b3d99, map_names, parse_csv, parse_json, parse_trc, read, write_trc, MarkerError, MarkerTrajectory,
    MatchKind, Units,
};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/markers").join(name)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-markers-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn close(a: [f64; 3], b: [f64; 3]) -> bool {
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12)
}

fn missing(p: [f64; 3]) -> bool {
    p.iter().all(|c| c.is_nan())
}

/// Read a malformed fixture and return the error and its message.
fn fails(name: &str) -> (MarkerError, String) {
    let err = read(&fixture(name), None).expect_err(name);
    let msg = err.to_string();
    assert!(msg.contains(name), "message should name the file: {msg}");
    (err, msg)
}

#[test]
fn trc_in_mm_with_gap_and_missing_marker() {
    let t = read(&fixture("walk_mm.trc"), None).unwrap();
    assert_eq!(t.names, ["lasis", "rasis", "lhee", "C7"]);
    assert_eq!(t.len(), 5);
    assert_eq!(t.rate, Some(100.0));
    assert!(t.times.iter().zip([0.0, 0.01, 0.02, 0.03, 0.04]).all(|(a, b)| (a - b).abs() < 1e-15));
    assert!(close(t.frames[0][0], [0.1, 0.95, -0.12]));
    assert!(close(t.frames[4][3], [-0.076, 1.404, 0.002]));
    // The gap (empty fields) and the row that stops early.
    assert!(missing(t.frames[1][2]) && missing(t.frames[2][2]));
    assert!(missing(t.frames[3][3]));
    assert!(close(t.frames[3][2], [-0.047, 0.0415, -0.0915]));
    assert_eq!(t.present_counts(), [5, 5, 3, 4]);
    assert!(!t.is_present(1, 2) && t.is_present(0, 2));
    t.validate().unwrap();
}

#[test]
fn trc_in_metres_with_spaces_crlf_and_nan() {
    let t = read(&fixture("static_m.trc"), None).unwrap();
    assert_eq!(t.names, ["S1:LKnee", "RKNEE"]);
    assert_eq!(t.times, [0.5, 0.6, 0.7]);
    assert_eq!(t.frames[0][0], [0.10, 0.45, 0.05]);
    assert!(missing(t.frames[1][0]));
    assert_eq!(t.frames[1][1], [-0.11, 0.47, 0.07]);
    assert!(missing(t.frames[2][1]));
}

#[test]
fn units_override_and_conversion() {
    let t = read(&fixture("static_m.trc"), Some(Units::Millimetres)).unwrap();
    assert!(close(t.frames[0][0], [0.0001, 0.00045, 0.00005]));
    let text = std::fs::read_to_string(fixture("walk_mm.trc")).unwrap().replace("\tmm\t", "\tcm\t");
    let t = parse_trc(&text, Path::new("walk_cm.trc"), None).unwrap();
    assert!(close(t.frames[0][0], [1.0, 9.5, -1.2]));
    assert_eq!(Units::parse("Millimetres"), Some(Units::Millimetres));
    assert_eq!("cm".parse::<Units>(), Ok(Units::Centimetres));
    assert!("inch".parse::<Units>().is_err());
}

#[test]
fn malformed_trc_names_line_and_problem() {
    let (e, m) = fails("bad_first_line.trc");
    assert!(matches!(e, MarkerError::Syntax { line: 1, .. }), "{m}");
    assert!(m.contains("PathFileType"), "{m}");

    let (e, m) = fails("bad_number.trc");
    assert!(matches!(e, MarkerError::NotANumber { line: 8, column: 4, .. }), "{m}");
    assert!(
        m.contains(":8:") && m.contains("column 4") && m.contains("marker `lasis` Y") && m.contains("`abc`"),
        "{m}"
    );

    let (e, m) = fails("bad_time.trc");
    assert!(matches!(e, MarkerError::NotANumber { line: 8, column: 2, .. }), "{m}");
    assert!(m.contains("(Time)"), "{m}");

    let (e, m) = fails("bad_fields_spaces.trc");
    assert!(matches!(e, MarkerError::FieldCount { line: 8, found: 6, .. }), "{m}");
    assert!(m.contains("whole trailing markers"), "{m}");

    let (e, m) = fails("bad_partial.trc");
    assert!(matches!(e, MarkerError::Syntax { line: 8, .. }), "{m}");
    assert!(m.contains("marker `rasis`") && m.contains("2 of its 3"), "{m}");

    let (e, m) = fails("bad_too_many.trc");
    assert!(matches!(e, MarkerError::FieldCount { line: 8, found: 9, .. }), "{m}");
    assert!(m.contains("= 8"), "{m}");

    let (e, m) = fails("bad_num_frames.trc");
    assert!(matches!(e, MarkerError::CountMismatch { line: 3, key: "NumFrames", .. }), "{m}");
    assert!(m.contains("NumFrames = 3") && m.contains("2 data rows (lines 7–8)"), "{m}");

    let (e, m) = fails("bad_num_markers.trc");
    assert!(matches!(e, MarkerError::CountMismatch { line: 4, key: "NumMarkers", .. }), "{m}");
    assert!(m.contains("NumMarkers = 3") && m.contains("names 2 markers"), "{m}");

    let (e, m) = fails("bad_units.trc");
    assert!(matches!(e, MarkerError::UnknownUnits { line: 3, .. }), "{m}");
    assert!(m.contains("`inch`") && m.contains("expected mm, cm or m"), "{m}");

    let (e, m) = fails("bad_time_order.trc");
    assert!(matches!(e, MarkerError::Syntax { line: 8, .. }), "{m}");
    assert!(m.contains("strictly increasing"), "{m}");

    let (e, m) = fails("bad_no_axes.trc");
    assert!(matches!(e, MarkerError::Syntax { line: 5, .. }), "{m}");
    assert!(m.contains("X1 Y1 Z1"), "{m}");
}

#[test]
fn truncated_and_headerless_trc() {
    let e = parse_trc("PathFileType\t4\t(X/Y/Z)\tx.trc\n", Path::new("x.trc"), None).unwrap_err();
    assert!(matches!(e, MarkerError::Syntax { line: 2, .. }), "{e}");
    assert!(e.to_string().contains("file ends before the header keys"), "{e}");
    let text = "PathFileType 4 (X/Y/Z) x.trc\nDataRate NumFrames Units\n100 1 mm\n";
    let e = parse_trc(text, Path::new("x.trc"), None).unwrap_err();
    assert!(matches!(e, MarkerError::Syntax { line: 2, .. }) && e.to_string().contains("`NumMarkers`"), "{e}");
    let text = "PathFileType 4 (X/Y/Z) x.trc\nDataRate NumFrames NumMarkers Units\n100 1 2\n";
    let e = parse_trc(text, Path::new("x.trc"), None).unwrap_err();
    assert!(matches!(e, MarkerError::FieldCount { line: 3, found: 3, .. }), "{e}");
}

#[test]
fn csv_with_frame_column_and_mixed_separators() {
    let t = read(&fixture("walk.csv"), None).unwrap();
    assert_eq!(t.names, ["lasis", "rasis", "LHEEL"]);
    assert_eq!(t.times, [0.0, 0.01, 0.02, 0.03]);
    assert_eq!(t.rate, None);
    assert_eq!(t.frames[0][2], [-0.05, 0.04, -0.09]);
    assert!(missing(t.frames[1][1]));
    assert!(missing(t.frames[2][2]));
    assert!(missing(t.frames[3][2]));
    assert_eq!(t.present_counts(), [4, 3, 2]);
    let mm = read(&fixture("walk.csv"), Some(Units::Millimetres)).unwrap();
    assert!(close(mm.frames[0][0], [0.0001, 0.00095, -0.00012]));
}

#[test]
fn csv_errors_name_line_and_column() {
    let (e, m) = fails("bad_header.csv");
    assert!(matches!(e, MarkerError::Syntax { line: 1, .. }), "{m}");
    assert!(m.contains("column 5") && m.contains("`rasis`"), "{m}");
    let f = Path::new("x.csv");
    let e = parse_csv("time,a_x,a_y\n0,1,2\n", f, None).unwrap_err();
    assert!(e.to_string().contains("marker `a` has no z column"), "{e}");
    let e = parse_csv("t,a_x,a_y,a_z\n0,1,2,3\n0.1,1,two,3\n", f, None).unwrap_err();
    assert!(matches!(e, MarkerError::NotANumber { line: 3, column: 3, .. }), "{e}");
    assert!(e.to_string().contains("marker `a` y"), "{e}");
    let e = parse_csv("time,a_x,a_y,a_z\n0,1,2,3,4\n", f, None).unwrap_err();
    assert!(matches!(e, MarkerError::FieldCount { line: 2, found: 5, .. }), "{e}");
    let e = parse_csv("time,a_x,a_y,a_z\n0,1,,3\n", f, None).unwrap_err();
    assert!(matches!(e, MarkerError::Syntax { line: 2, .. }) && e.to_string().contains("2 of its 3"), "{e}");
    let e = parse_csv("time,a_x,a_y,a_x\n", f, None).unwrap_err();
    assert!(e.to_string().contains("column 4: `a_x` repeats column 2"), "{e}");
    // Tab-separated with quoted headers reads too.
    let t = parse_csv("\"time\"\t\"a.X\"\t\"a.Y\"\t\"a.Z\"\n0\t1\t2\t3\n", f, None).unwrap();
    assert_eq!(t.frames[0][0], [1.0, 2.0, 3.0]);
}

#[test]
fn json_keeps_marker_order_and_reads_nan_and_null() {
    let t = read(&fixture("walk.json"), None).unwrap();
    assert_eq!(t.names, ["rasis", "lasis", "thor"]);
    assert_eq!(t.rate, Some(100.0));
    assert!(close(t.frames[0][0], [0.102, 0.951, 0.12]));
    assert!(missing(t.frames[2][0]));
    assert!(missing(t.frames[1][1]));
    assert!(close(t.frames[2][2], [0.002, 1.402, 0.001]));
    let m = read(&fixture("walk.json"), Some(Units::Metres)).unwrap();
    assert_eq!(m.frames[0][0], [102.0, 951.0, 120.0]);
    // Without `time`, the rate gives the time base.
    let t = parse_json(r#"{"rate": 50, "markers": {"a": [[1,2,3],[4,5,6]]}}"#, Path::new("r.json"), None).unwrap();
    assert_eq!(t.times, [0.0, 0.02]);
}

#[test]
fn json_errors_name_line_and_marker() {
    let (e, m) = fails("bad_length.json");
    assert!(matches!(e, MarkerError::Json { line: 6, .. }), "{m}");
    assert!(m.contains("marker `rasis` has 2 samples but there are 3 time stamps"), "{m}");
    let (e, m) = fails("bad_point.json");
    assert!(matches!(e, MarkerError::Json { line: 4, .. }), "{m}");
    assert!(m.contains("marker `lasis`") && m.contains("length 3"), "{m}");
    assert_eq!(m.matches("at line").count(), 0, "position is given once, as file:line:column: {m}");
    let f = Path::new("u.json");
    let e = parse_json("{\n\"units\": \"furlong\", \"time\": [], \"markers\": {}}", f, None).unwrap_err();
    assert!(matches!(e, MarkerError::UnknownUnits { line: 2, .. }), "{e}");
    let e = parse_json(r#"{"markers": {"a": [], "a": []}}"#, f, None).unwrap_err();
    assert!(e.to_string().contains("marker `a` appears twice"), "{e}");
    let e = parse_json(r#"{"markers": {"a": [[1,2,3]]}}"#, f, None).unwrap_err();
    assert!(e.to_string().contains("no `time` array and no `rate`"), "{e}");
}

#[test]
fn unknown_extension_and_missing_file() {
    let e = read(Path::new("walk.c3x"), None).unwrap_err();
    assert!(matches!(e, MarkerError::Extension { .. }) && e.to_string().contains("walk.c3x"), "{e}");
    let e = read(&fixture("no_such_file.trc"), None).unwrap_err();
    assert!(matches!(e, MarkerError::Io { .. }) && e.to_string().contains("no_such_file.trc"), "{e}");
}

fn sample() -> MarkerTrajectory {
    let names: Vec<String> = ["lasis", "rasis", "Head"].iter().map(|s| s.to_string()).collect();
    let times: Vec<f64> = (0..6).map(|i| 1.25 + i as f64 / 120.0).collect();
    let frames = (0..6)
        .map(|f| {
            (0..3)
                .map(|m| {
                    if (m == 1 && (2..4).contains(&f)) || (m == 2 && f == 5) {
                        [f64::NAN; 3]
                    } else {
                        let s = (f * 3 + m) as f64;
                        [0.1 * s.sin(), 0.9 + 0.013 * s, -0.2 + 1.0 / (s + 3.0)]
                    }
                })
                .collect()
        })
        .collect();
    MarkerTrajectory { names, times, rate: Some(120.0), frames, meta: None }
}

#[test]
fn trc_round_trip_in_metres_is_exact_and_in_mm_close() {
    let dir = tmp("round");
    let t = sample();
    let path = dir.join("rt.trc");
    write_trc(&path, &t, Units::Metres).unwrap();
    let back = read(&path, None).unwrap();
    assert_eq!(back.names, t.names);
    assert_eq!(back.times, t.times);
    assert_eq!(back.rate, t.rate);
    for (a, b) in back.frames.iter().flatten().zip(t.frames.iter().flatten()) {
        assert!(a == b || (missing(*a) && missing(*b)), "{a:?} vs {b:?}");
    }
    write_trc(&path, &t, Units::Millimetres).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.lines().nth(2).unwrap().contains("\tmm\t"));
    let back = read(&path, None).unwrap();
    for (a, b) in back.frames.iter().flatten().zip(t.frames.iter().flatten()) {
        assert!(close(*a, *b) || (missing(*a) && missing(*b)), "{a:?} vs {b:?}");
    }
    // No temporary file is left beside the output.
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left.len(), 1, "{left:?}");
}

#[test]
fn writer_estimates_a_missing_rate_and_refuses_invalid_trajectories() {
    let dir = tmp("writer");
    let mut t = sample();
    t.rate = None;
    write_trc(&dir.join("a.trc"), &t, Units::Metres).unwrap();
    let back = read(&dir.join("a.trc"), None).unwrap();
    assert!((back.rate.unwrap() - 120.0).abs() < 1e-9);

    let mut bad = sample();
    bad.frames[1][0] = [0.0, f64::NAN, 0.0];
    let e = write_trc(&dir.join("b.trc"), &bad, Units::Metres).unwrap_err();
    assert!(e.to_string().contains("marker `lasis`"), "{e}");
    let mut bad = sample();
    bad.names[2] = "lasis".into();
    assert!(bad.validate().unwrap_err().contains("appears twice"));
    let mut bad = sample();
    bad.times[3] = bad.times[2];
    assert!(bad.validate().unwrap_err().contains("strictly increasing"));
    assert!(!dir.join("b.trc").exists());
}

#[test]
fn names_map_onto_b3d99() {
    let t = read(&fixture("walk_mm.trc"), None).unwrap();
    let map = map_b3d99(&t.names);
    assert_eq!(map.n_targets, 102);
    let b3d = &b3d_ik::b3d99::B3d99::get().marker_names;
    let at = |n: &str| b3d.iter().position(|m| m == n).unwrap();
    // `C7` is the lab spelling of `backneck` (C7 spinous process; ik/src/markerset/aliases.rs).
    assert_eq!(map.index, [Some(at("lasis")), Some(at("rasis")), Some(at("LHeel")), Some(at("backneck"))]);
    assert_eq!(map.kind[2], Some(MatchKind::Alias));
    assert_eq!(map.kind[3], Some(MatchKind::Alias));
    assert!(map.unknown.is_empty());
    assert_eq!(map.absent.len(), 98);
    assert!(!map.absent.iter().any(|n| n == "lasis" || n == "LHeel"));
    assert!(map.absent.iter().any(|n| n == "r_tip3"));
    let frames = map.reorder_all(&t);
    assert_eq!(frames[0].len(), 102);
    assert_eq!(frames[0][at("lasis")], t.frames[0][0]);
    assert!(missing(frames[1][at("LHeel")]) && missing(frames[0][at("nose")]));
    assert_eq!(map.sources()[at("rasis")], Some(1));
    let s = map.summary();
    assert!(s.starts_with("4 of 102 markers matched") && !s.contains("unknown"), "{s}");

    let m = map_b3d99(&read(&fixture("static_m.trc"), None).unwrap().names);
    assert_eq!(m.index, [Some(at("LKnee")), Some(at("RKnee"))]);
    assert_eq!(m.kind, [Some(MatchKind::Prefixed), Some(MatchKind::CaseInsensitive)]);
    let m = map_b3d99(&read(&fixture("walk.json"), None).unwrap().names);
    assert_eq!(m.index[2], Some(at("Neck")));
}

#[test]
fn exact_names_win_over_aliases_and_duplicates_are_reported() {
    let targets: Vec<String> = ["LHeel", "Head", "lasis"].iter().map(|s| s.to_string()).collect();
    let file: Vec<String> =
        ["lhee", "LHeel", "LASIS", "lasis", "V:Head", "junk"].iter().map(|s| s.to_string()).collect();
    let m = map_names(&file, &targets);
    assert_eq!(m.index, [None, Some(0), None, Some(2), Some(1), None]);
    assert_eq!(m.duplicates, [("lhee".to_string(), "LHeel".to_string()), ("LASIS".to_string(), "lasis".to_string())]);
    assert_eq!(m.unknown, ["junk"]);
    assert!(m.absent.is_empty());
    assert_eq!(
        m.reorder(&[[1.0; 3], [2.0; 3], [3.0; 3], [4.0; 3], [5.0; 3], [6.0; 3]]),
        [[2.0; 3], [5.0; 3], [4.0; 3]]
    );
}

#[test]
fn b3d99_marker_list_has_the_spec_extras() {
    let b3d = &b3d_ik::b3d99::B3d99::get().marker_names;
    assert_eq!(b3d.len(), 102);
    let extras: Vec<&str> = b3d[87..].iter().map(String::as_str).collect();
    let want: Vec<String> = (1..=5)
        .map(|k| format!("r_tip{k}"))
        .chain((1..=5).map(|k| format!("l_tip{k}")))
        .chain(["nose", "l_eye", "r_eye", "l_ear", "r_ear"].iter().map(|s| s.to_string()))
        .collect();
    assert_eq!(extras, want);
    // Every spec name maps onto itself, exactly.
    let m = markers::map_b3d99(b3d);
    assert!(m.unknown.is_empty() && m.absent.is_empty() && m.kind.iter().all(|k| *k == Some(MatchKind::Exact)));
}

#[test]
fn bom_and_latin1_bytes_do_not_fail_a_file() {
    let dir = tmp("bytes");
    let path = dir.join("b.csv");
    let mut bytes = b"\xef\xbb\xbftime,a_x,a_y,a_z,M\xfcller_x,M\xfcller_y,M\xfcller_z\n0,1,2,3,4,5,6\n".to_vec();
    bytes.extend_from_slice(b"0.5,1,2,3,,,\n");
    std::fs::write(&path, bytes).unwrap();
    let t = read(&path, None).unwrap();
    assert_eq!(t.names[0], "a");
    assert_eq!(t.names[1], "M\u{fffd}ller");
    assert!(missing(t.frames[1][1]));
}

#[test]
fn trc_text_has_the_opensim_layout() {
    let text = markers::format_trc(&sample(), Units::Millimetres, "s.trc").unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "PathFileType\t4\t(X/Y/Z)\ts.trc");
    assert!(lines[1].starts_with("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits"));
    assert_eq!(lines[2], "120\t120\t6\t3\tmm\t120\t1\t6");
    assert_eq!(lines[3], "Frame#\tTime\tlasis\t\t\trasis\t\t\tHead\t\t");
    assert_eq!(lines[4], "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\tX3\tY3\tZ3");
    assert_eq!(lines[5], "");
    assert!(
        lines[8].starts_with("3\t") && lines[8].contains("\t\t\t\t"),
        "a missing marker is three empty fields: {:?}",
        lines[8]
    );
    assert_eq!(lines.len(), 12);
}
