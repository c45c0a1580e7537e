//! C3D input (issue 19): the fixtures of tools/fixtures/c3d_markers.py, written by the `c3d`
//! package from PyPI (float and integer formats, `Walker:` prefixes, residual −1 gaps, first
//! frame 37 at 100 Hz, events, analog channels, a model-output point), read back exactly against
//! the TRC of the same decoded values; malformed files are errors naming the file and section;
//! `fit` on a C3D equals `fit` on its TRC.

use std::path::{Path, PathBuf};

use b3d_ik::fit::{self, FitOptions};
use b3d_ik::lm::{Config, Stage};
use b3d_ik::markers::{self, C3dSection, MarkerError, MarkerTrajectory, Units};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/c3d").join(name)
}

fn meta_json() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("walk_meta.json")).unwrap()).unwrap()
}

fn read(name: &str) -> MarkerTrajectory {
    markers::read(&fixture(name), None).unwrap_or_else(|e| panic!("{e}"))
}

/// Exactly equal points, NaN where either is missing (both must be).
fn assert_same_frames(a: &MarkerTrajectory, b: &MarkerTrajectory, what: &str) {
    assert_eq!(a.frames.len(), b.frames.len(), "{what}: frames");
    for (f, (x, y)) in a.frames.iter().zip(&b.frames).enumerate() {
        for (m, (p, q)) in x.iter().zip(y).enumerate() {
            if p[0].is_nan() || q[0].is_nan() {
                assert!(p[0].is_nan() && q[0].is_nan(), "{what}: frame {f} marker {m}: {p:?} vs {q:?}");
            } else {
                assert_eq!(p, q, "{what}: frame {f} marker {m}");
            }
        }
    }
}

#[test]
fn float_and_integer_files_read_back_exactly() {
    let meta = meta_json();
    let markers_: Vec<String> =
        meta["markers"].as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_string()).collect();
    let first = meta["first_frame"].as_u64().unwrap();
    let rate = meta["rate"].as_f64().unwrap();
    for fmt in ["float", "int"] {
        let c = read(&format!("walk_{fmt}.c3d"));
        let t = read(&format!("walk_{fmt}.trc"));
        // Labels with the `Walker:` prefix dropped, the model-output point left out.
        assert_eq!(c.names, markers_, "{fmt}");
        assert_eq!(c.names, t.names);
        assert_eq!(c.rate, Some(rate));
        assert_eq!(c.len(), meta["frames"].as_u64().unwrap() as usize);
        assert_eq!(c.times, t.times, "{fmt}: times");
        assert_eq!(c.times[0], (first - 1) as f64 / rate);
        assert_same_frames(&c, &t, fmt);
        // The generator's residual −1 samples are gaps; the residual-130 sample is not.
        for g in meta["gaps"].as_array().unwrap() {
            let m = g[0].as_u64().unwrap() as usize;
            for f in g[1].as_array().unwrap() {
                assert!(!c.is_present(f.as_u64().unwrap() as usize, m), "{fmt}: marker {m} frame {f}");
            }
        }
        assert!(c.is_present(10, 4));
        let (_, gaps_c) = markers::read_with_gaps(&fixture(&format!("walk_{fmt}.c3d")), None).unwrap();
        let (_, gaps_t) = markers::read_with_gaps(&fixture(&format!("walk_{fmt}.trc")), None).unwrap();
        assert_eq!(gaps_c, gaps_t);
        assert!(gaps_c.markers.iter().any(|g| g.missing > 0));

        let m = c.meta.as_deref().expect("C3D metadata");
        assert_eq!(m.first_frame, first);
        assert_eq!(m.format, if fmt == "float" { "float" } else { "integer" });
        assert_eq!(m.processor, "intel");
        assert_eq!(m.point_units, "mm");
        assert_eq!(m.prefixes, vec![meta["prefix"].as_str().unwrap().to_string()]);
        let skipped: Vec<String> = serde_json::from_value(meta["skipped_points"].clone()).unwrap();
        assert_eq!(m.skipped_points, skipped);
        let events = meta["events"].as_array().unwrap();
        assert_eq!(m.events.len(), events.len());
        for (e, want) in m.events.iter().zip(events) {
            assert_eq!(e.label, want["label"].as_str().unwrap());
            assert_eq!(e.context, want["context"].as_str().unwrap());
            assert_eq!(e.time_s, want["time_s"].as_f64().unwrap());
        }
        let a = m.analog.as_ref().expect("analog summary");
        assert_eq!(a.rate_hz, meta["analog_rate"].as_f64().unwrap());
        assert_eq!(a.samples_per_frame, meta["analog_samples_per_frame"].as_u64().unwrap() as usize);
        assert_eq!(a.samples, c.len() * a.samples_per_frame);
        let want = meta[format!("analog_{fmt}")].as_array().unwrap();
        assert_eq!(a.channels.len(), want.len());
        for (ch, w) in a.channels.iter().zip(want) {
            assert_eq!(ch.label, w["label"].as_str().unwrap());
            assert_eq!(ch.units, w["units"].as_str().unwrap());
            for (got, key) in [(ch.min, "min"), (ch.max, "max"), (ch.mean, "mean")] {
                let (g, w) = (got.unwrap(), w[key].as_f64().unwrap());
                assert!((g - w).abs() <= 1e-6 * w.abs().max(1e-3), "{fmt} {} {key}: {g} vs {w}", ch.label);
            }
        }
    }
    // The two formats hold the same data to within the integer format's 0.1 mm step.
    let (f, i) = (read("walk_float.c3d"), read("walk_int.c3d"));
    for (a, b) in f.frames.iter().flatten().zip(i.frames.iter().flatten()).filter(|(a, _)| a[0].is_finite()) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() <= 0.5e-4 + 1e-9, "{a:?} vs {b:?}");
        }
    }
    // Units override: the file's millimetres read as metres are 1000 times larger.
    let m = markers::read(&fixture("walk_float.c3d"), Some(Units::Metres)).unwrap();
    assert_eq!(m.frames[0][0][1], f.frames[0][0][1] * 1000.0);
}

/// Header fields of the fixture: (parameter section start, its end, data start, data bytes).
fn layout(b: &[u8]) -> (usize, usize, usize, usize) {
    let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]) as usize;
    let p0 = 512 * (b[0] as usize - 1);
    let p_end = p0 + 512 * b[p0 + 2] as usize;
    let d0 = 512 * (u16_at(16) - 1);
    let float = f32::from_le_bytes([b[12], b[13], b[14], b[15]]) < 0.0;
    let frames = u16_at(8) - u16_at(6) + 1;
    let per_frame = (u16_at(2) * 4 + u16_at(4)) * if float { 4 } else { 2 };
    (p0, p_end, d0, frames * per_frame)
}

/// Offset of the data of parameter `group:name` in the fixture (names as the writer wrote them).
fn param_data(b: &[u8], group: &str, name: &str) -> usize {
    let find = |len: usize, id: u8, text: &str| {
        let mut pat = vec![len as u8, id];
        pat.extend(text.as_bytes());
        b.windows(pat.len()).position(|w| w == pat.as_slice())
    };
    let gid = (1..=127u8).find(|&g| find(group.len(), (-(g as i8)) as u8, group).is_some()).unwrap();
    let at = find(name.len(), gid, name).unwrap_or_else(|| panic!("{group}:{name}"));
    let dims = b[at + 2 + name.len() + 3] as usize;
    at + 2 + name.len() + 4 + dims
}

fn error(bytes: &[u8], name: &str) -> (C3dSection, String) {
    let file = Path::new("/lab/trial/").join(name);
    match markers::parse_bytes_with_gaps(bytes, &file, None) {
        Ok(_) => panic!("{name}: read without an error"),
        Err(e @ MarkerError::C3d { section, .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(&format!("/lab/trial/{name}")), "{msg}");
            assert!(msg.contains(&section.to_string()), "{msg}");
            (section, msg)
        }
        Err(e) => panic!("{name}: not a C3D error: {e}"),
    }
}

#[test]
fn truncated_files_are_errors_naming_the_section() {
    for fmt in ["float", "int"] {
        let b = std::fs::read(fixture(&format!("walk_{fmt}.c3d"))).unwrap();
        let (p0, p_end, d0, need) = layout(&b);
        assert!(p0 == 512 && p_end <= d0 && d0 + need <= b.len(), "fixture layout");
        for (cut, want) in [
            (0, C3dSection::Header),
            (100, C3dSection::Header),
            (511, C3dSection::Header),
            (512, C3dSection::Parameters),
            (515, C3dSection::Parameters),
            (p_end - 1, C3dSection::Parameters),
            (d0, C3dSection::Data),
            (d0 + 17, C3dSection::Data),
            (d0 + need / 2, C3dSection::Data),
            (d0 + need - 1, C3dSection::Data),
        ] {
            let (section, msg) = error(&b[..cut], "cut.c3d");
            assert_eq!(section, want, "{fmt}, cut at {cut}: {msg}");
        }
        // Every other length reads or fails, never panics.
        for cut in (0..b.len()).step_by(61) {
            let _ = markers::parse_bytes_with_gaps(&b[..cut], Path::new("cut.c3d"), None);
        }
        assert!(markers::parse_bytes_with_gaps(&b[..d0 + need], Path::new("whole.c3d"), None).is_ok());
    }
}

#[test]
fn wrong_pointers_and_absurd_counts_are_errors_naming_the_section() {
    let b = std::fs::read(fixture("walk_float.c3d")).unwrap();
    let (p0, _, _, _) = layout(&b);
    let with = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut c = b.clone();
        f(&mut c);
        c
    };
    let cases: Vec<(&str, Vec<u8>, C3dSection, &str)> = vec![
        ("parameter pointer past the end", with(&|c| c[0] = 200), C3dSection::Parameters, "block 200"),
        ("parameter pointer at the data", with(&|c| c[0] = 3), C3dSection::Parameters, "processor type"),
        ("parameter pointer 0", with(&|c| c[0] = 0), C3dSection::Header, "block 0"),
        ("not a C3D", with(&|c| c[1] = 0), C3dSection::Header, "not a C3D"),
        // The first record is a group: id -128 (whose negation overflows an i8) orphans its parameters.
        ("group id -128", with(&|c| c[p0 + 5] = 0x80), C3dSection::Parameters, "C3D parameter section"),
        ("parameter blocks past the end", with(&|c| c[p0 + 2] = 250), C3dSection::Parameters, "250 blocks"),
        (
            "data pointer past the end",
            with(&|c| c[16..18].copy_from_slice(&400u16.to_le_bytes())),
            C3dSection::Data,
            "truncated",
        ),
        (
            "data pointer inside the parameters",
            with(&|c| c[16..18].copy_from_slice(&2u16.to_le_bytes())),
            C3dSection::Header,
            "inside the parameter",
        ),
        (
            "frames beyond the file",
            with(&|c| {
                let at = param_data(c, "TRIAL", "ACTUAL_END_FIELD");
                c[at..at + 4].copy_from_slice(&[0xff; 4]);
            }),
            C3dSection::Data,
            "frames",
        ),
        (
            "points beyond the labels",
            with(&|c| {
                c[2..4].copy_from_slice(&60000u16.to_le_bytes());
                let at = param_data(c, "POINT", "USED");
                c[at..at + 2].copy_from_slice(&60000u16.to_le_bytes());
            }),
            C3dSection::Parameters,
            "POINT:LABELS",
        ),
        (
            "huge label count",
            with(&|c| {
                let at = param_data(c, "POINT", "LABELS");
                c[at - 1] = 255; // dims [width, 255]
                c[at - 2] = 255;
            }),
            C3dSection::Parameters,
            "beyond the end of the section",
        ),
        (
            "event count beyond the times",
            with(&|c| {
                let at = param_data(c, "EVENT", "USED");
                c[at..at + 2].copy_from_slice(&30000u16.to_le_bytes());
            }),
            C3dSection::Parameters,
            "EVENT:USED",
        ),
        (
            "header point count disagrees",
            with(&|c| c[2..4].copy_from_slice(&60000u16.to_le_bytes())),
            C3dSection::Parameters,
            "POINT:USED",
        ),
        (
            "rate 0",
            with(&|c| {
                let at = param_data(c, "POINT", "RATE");
                c[at..at + 4].copy_from_slice(&0f32.to_le_bytes());
            }),
            C3dSection::Parameters,
            "rate",
        ),
        (
            "units",
            with(&|c| {
                let at = param_data(c, "POINT", "UNITS");
                c[at..at + 2].copy_from_slice(b"ft");
            }),
            C3dSection::Parameters,
            "POINT:UNITS",
        ),
        (
            "coordinate beyond a lab",
            with(&|c| {
                let (_, _, d0, _) = layout(c);
                c[d0..d0 + 4].copy_from_slice(&1e30f32.to_le_bytes());
            }),
            C3dSection::Data,
            "beyond",
        ),
    ];
    for (what, bytes, want, phrase) in cases {
        let (section, msg) = error(&bytes, "bad.c3d");
        assert_eq!(section, want, "{what}: {msg}");
        assert!(msg.contains(phrase), "{what}: `{phrase}` not in {msg}");
    }
}

#[test]
fn corrupted_bytes_never_panic() {
    let b = std::fs::read(fixture("walk_int.c3d")).unwrap();
    let (_, p_end, _, _) = layout(&b);
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for _ in 0..400 {
        let mut c = b.clone();
        for _ in 0..1 + next() % 4 {
            // Mostly the header and parameters, where the counts and pointers are.
            let at = (next() as usize) % (p_end + 64);
            c[at] = next() as u8;
        }
        if let Err(e) = markers::parse_bytes_with_gaps(&c, Path::new("fuzz.c3d"), None) {
            assert!(e.to_string().starts_with("fuzz.c3d"), "{e}");
        }
    }
}

#[test]
fn fit_on_the_c3d_equals_fit_on_its_trc() {
    let few =
        |c: Config, n: usize| Config { stages: c.stages.iter().map(|s| Stage { iterations: n, ..*s }).collect(), ..c };
    let opts = FitOptions { cold: few(Config::cold(), 40), warm: few(Config::warm(), 20), ..Default::default() };
    let first = |mut t: MarkerTrajectory| {
        t.times.truncate(3);
        t.frames.truncate(3);
        t
    };
    for fmt in ["float", "int"] {
        let c = first(read(&format!("walk_{fmt}.c3d")));
        let t = first(read(&format!("walk_{fmt}.trc")));
        let fc = fit::fit_trajectory(&c, &opts, |_, _| {}).unwrap();
        let ft = fit::fit_trajectory(&t, &opts, |_, _| {}).unwrap();
        assert_eq!(fc.times, ft.times);
        assert_eq!(fc.frames.len(), 3);
        for (f, (a, b)) in fc.frames.iter().zip(&ft.frames).enumerate() {
            assert_eq!(a.state.qpos, b.state.qpos, "{fmt}: frame {f}");
            assert_eq!(a.residuals.len(), b.residuals.len());
        }
        assert_eq!(fc.notes, ft.notes);
        // The JSON carries the C3D's metadata; the TRC's has none.
        let dir = std::env::temp_dir().join(format!("b3d-c3d-fit-{fmt}-{}", std::process::id()));
        fit::write_outputs(&fc, &dir, "c").unwrap();
        fit::write_outputs(&ft, &dir, "t").unwrap();
        let json = |n: &str| -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(dir.join(n)).unwrap()).unwrap()
        };
        let (jc, jt) = (json("c.json"), json("t.json"));
        assert_eq!(jc["c3d"]["first_frame"], 37);
        assert_eq!(jc["c3d"]["events"][0]["label"], "Foot Strike");
        assert_eq!(jc["c3d"]["analog"]["channels"].as_array().unwrap().len(), 3);
        assert!(jt.get("c3d").is_none());
        assert_eq!(jc["frames"], jt["frames"]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
