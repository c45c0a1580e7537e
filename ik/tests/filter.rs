//! The zero-lag Butterworth low-pass against SciPy's `butter` + `filtfilt` (fixture from
//! tools/fixtures/butterworth.py; sizes, orders, cutoffs and rates come from the fixture).

use b3d_ik::filter::Butterworth;

#[test]
fn butterworth_filtfilt_matches_scipy() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/filter/butterworth.json"))
        .unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cases = doc["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    let v = |c: &serde_json::Value, k: &str| -> Vec<f64> {
        c[k].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
    };
    for c in cases {
        let (order, fc, fs) =
            (c["order"].as_u64().unwrap() as usize, c["cutoff_hz"].as_f64().unwrap(), c["rate_hz"].as_f64().unwrap());
        let f = Butterworth::lowpass(order, fc, fs).unwrap();
        for (got, want, what) in [(&f.b, v(c, "b"), "b"), (&f.a, v(c, "a"), "a")] {
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() <= 1e-12 * (1.0 + w.abs()), "order {order} {fc} Hz @ {fs}: {what} {g} vs {w}");
            }
            assert_eq!(got.len(), want.len());
        }
        let (x, want) = (v(c, "x"), v(c, "y"));
        let y = f.filtfilt(&x).unwrap();
        let worst = y.iter().zip(&want).map(|(g, w)| (g - w).abs()).fold(0.0, f64::max);
        assert!(worst <= 1e-9, "order {order} {fc} Hz @ {fs} Hz, {} samples: worst |Δ| {worst:e}", x.len());
    }
}

#[test]
fn marker_trajectories_are_filtered_run_by_run_at_their_rate() {
    use b3d_ik::markers::MarkerTrajectory;
    let n = 80;
    let times: Vec<f64> = (0..n).map(|i| i as f64 / 100.0).collect();
    let wave = |i: usize, k: f64| (i as f64 * 0.3 * k).sin() + 0.2 * (i as f64 * 2.9).sin();
    let mut frames: Vec<Vec<[f64; 3]>> =
        (0..n).map(|i| vec![[wave(i, 1.0), wave(i, 0.5), 1.0], [wave(i, 0.7), 0.0, wave(i, 0.2)]]).collect();
    for fr in &mut frames[30..34] {
        fr[1] = [f64::NAN; 3];
    }
    let before = frames.clone();
    let mut traj = MarkerTrajectory {
        names: vec!["a".into(), "b".into()],
        times: times.clone(),
        rate: Some(100.0),
        frames,
        meta: None,
    };
    let r = b3d_ik::filter::filter_markers(&mut traj, 4, 8.0).unwrap();
    assert!((r.rate_hz - 100.0).abs() < 1e-9 && r.unfiltered.is_empty());
    let f = Butterworth::lowpass(4, 8.0, 100.0).unwrap();
    let col = |fr: &[Vec<[f64; 3]>], m: usize, c: usize, range: std::ops::Range<usize>| -> Vec<f64> {
        fr[range].iter().map(|p| p[m][c]).collect()
    };
    assert_eq!(col(&traj.frames, 0, 0, 0..n), f.filtfilt(&col(&before, 0, 0, 0..n)).unwrap());
    // Marker b: the two runs around its gap, each on its own; the gap stays missing.
    assert_eq!(col(&traj.frames, 1, 0, 0..30), f.filtfilt(&col(&before, 1, 0, 0..30)).unwrap());
    assert_eq!(col(&traj.frames, 1, 2, 34..n), f.filtfilt(&col(&before, 1, 2, 34..n)).unwrap());
    assert!(traj.frames[30..34].iter().all(|fr| fr[1][0].is_nan()));
    // Uneven frames are refused.
    let mut uneven = MarkerTrajectory {
        times: times.iter().enumerate().map(|(i, t)| t + if i > 40 { 0.004 } else { 0.0 }).collect(),
        ..traj.clone()
    };
    let e = b3d_ik::filter::filter_markers(&mut uneven, 4, 8.0).unwrap_err().to_string();
    assert!(e.contains("not evenly spaced"), "{e}");
}
