//! Hostile `.mot`/`.sto` and JSON recordings for the metrics reader (issue 22): repeated
//! column labels, header counts that disagree with the table, values that overflow in the
//! unit conversion, and control characters in labels. Each was read silently before.

use std::path::Path;

use b3d_wgpu::metrics::io::{parse_json, parse_mot};

fn mot(header: &str, labels: &str, rows: &[&str]) -> String {
    format!("trial\nversion=1\n{header}inDegrees=yes\nendheader\n{labels}\n{}\n", rows.join("\n"))
}

#[test]
fn a_repeated_column_label_is_an_error_naming_both_columns() {
    let text = mot("", "time\tknee\thip\tknee", &["0\t1\t2\t3", "0.1\t1\t2\t3"]);
    let msg = parse_mot(&text, Path::new("dup.mot")).unwrap_err().to_string();
    assert!(msg.starts_with("dup.mot:5:") && msg.contains("`knee` appears twice (columns 2 and 4)"), "{msg}");
    let msg = parse_mot(&mot("", "time\ttime", &["0\t1"]), Path::new("dup.sto")).unwrap_err().to_string();
    assert!(msg.contains("`time` appears twice (columns 1 and 2)"), "{msg}");
}

#[test]
fn header_counts_must_match_the_table() {
    let rows = ["0\t1", "0.1\t2"];
    assert!(parse_mot(&mot("nRows=2\nnColumns=2\n", "time\tknee", &rows), Path::new("ok.mot")).is_ok());
    for header in ["nRows=18446744073709551615\n", "nRows=1000000000000\n", "nRows=3\n"] {
        let msg = parse_mot(&mot(header, "time\tknee", &rows), Path::new("n.mot")).unwrap_err().to_string();
        assert!(msg.starts_with("n.mot:3:") && msg.contains("nRows=") && msg.contains("2 data rows"), "{msg}");
    }
    let msg = parse_mot(&mot("nColumns=3\n", "time\tknee", &rows), Path::new("n.mot")).unwrap_err().to_string();
    assert!(msg.starts_with("n.mot:3:") && msg.contains("nColumns=3") && msg.contains("2 columns"), "{msg}");
    let msg = parse_mot(&mot("nRows=-1\n", "time\tknee", &rows), Path::new("n.mot")).unwrap_err().to_string();
    assert!(msg.contains("nRows=-1") && msg.contains("whole number"), "{msg}");
}

#[test]
fn values_that_overflow_in_the_conversion_are_errors() {
    let text = "t\ninDegrees=no\nendheader\ntime\tknee\tpelvis_tx\n0\t1e307\t1e307\n";
    let msg = parse_mot(text, Path::new("rad.mot")).unwrap_err().to_string();
    assert!(msg.starts_with("rad.mot:5:") && msg.contains("`knee`") && msg.contains("non-finite"), "{msg}");
    let json = "{\"time\": [0], \"in_degrees\": false, \"angles\": {\"knee\": [1e307]}}";
    let msg = parse_json(json, Path::new("rad.json")).unwrap_err().to_string();
    assert!(msg.contains("rad.json") && msg.contains("`knee`") && msg.contains("overflows"), "{msg}");
    let json = "{\"time\": [0], \"joint_centres\": {\"femur_r\": [[1e306, 0, 0]]}}";
    let msg = parse_json(json, Path::new("c.json")).unwrap_err().to_string();
    assert!(msg.contains("c.json") && msg.contains("`femur_r`") && msg.contains("sample 0"), "{msg}");
}

#[test]
fn a_repeated_json_series_is_an_error() {
    let json = "{\"time\": [0], \"angles\": {\"knee\": [1], \"knee\": [2]}}";
    let msg = parse_json(json, Path::new("d.json")).unwrap_err().to_string();
    assert!(msg.contains("d.json") && msg.contains("`knee` appears twice"), "{msg}");
}

#[test]
fn labels_in_messages_are_sanitised() {
    let text = mot("", "time\tk\u{1b}[2J\tk\u{1b}[2J", &["0\t1\t2"]);
    let msg = parse_mot(&text, Path::new("e.mot")).unwrap_err().to_string();
    assert!(!msg.chars().any(char::is_control) && msg.contains("k\\u{1b}[2J"), "{msg:?}");
}
