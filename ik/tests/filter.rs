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
    let r = b3d_ik::filter::filter_markers(&mut traj, 4, 8.0, 0.0).unwrap();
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
    let e = b3d_ik::filter::filter_markers(&mut uneven, 4, 8.0, 0.0).unwrap_err().to_string();
    assert!(e.contains("not evenly spaced"), "{e}");
}

/// Deterministic noise in [-1, 1) (a linear congruential generator; no crate needed).
fn noise(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// Rotation angle (rad) between two unit quaternions (either sign).
fn qangle(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    2.0 * d.abs().min(1.0).acos()
}

/// The example's gait at `rate` Hz for `secs` seconds (B3D-99 qpos), with the joint layout.
fn gait(rate: f64, secs: f64) -> (Vec<f64>, Vec<Vec<f64>>) {
    let n = (rate * secs) as usize;
    let times: Vec<f64> = (0..n).map(|i| i as f64 / rate).collect();
    let q = times.iter().map(|&t| b3d_ik::fit::example::pose(t)).collect();
    (times, q)
}

/// Addresses of the rotations (ball joints, the free joint's rotation) and of the scalar
/// coordinates (hinges, slides) of B3D-99.
fn layout() -> (Vec<usize>, Vec<usize>) {
    use b3d_ik::mjcf::JointType;
    let m = &b3d_ik::b3d99::B3d99::get().model;
    let (mut rots, mut scalars) = (Vec::new(), Vec::new());
    for j in &m.joints {
        match j.kind {
            JointType::Ball => rots.push(j.qpos_adr),
            JointType::Free => rots.push(j.qpos_adr + 3),
            _ => scalars.push(j.qpos_adr),
        }
    }
    (rots, scalars)
}

#[test]
fn angle_filter_sees_through_quaternion_signs_and_leaves_still_coordinates_exact() {
    let m = &b3d_ik::b3d99::B3d99::get().model;
    let (rots, scalars) = layout();
    let (times, q) = gait(100.0, 1.5);
    let mut plain = q.clone();
    let mut flipped = q.clone();
    let mut seed = 7;
    for fr in &mut flipped {
        for &r in &rots {
            if noise(&mut seed) < 0.0 {
                fr[r..r + 4].iter_mut().for_each(|v| *v = -*v);
            }
        }
    }
    let a = b3d_ik::filter::filter_coordinates(m, &times, &mut plain, 4, 6.0, 0.0).unwrap();
    let b = b3d_ik::filter::filter_coordinates(m, &times, &mut flipped, 4, 6.0, 0.0).unwrap();
    assert_eq!(a, b);
    assert!(a.joints > 5, "{a:?}");
    for (f, (x, y)) in plain.iter().zip(&flipped).enumerate() {
        for &r in &rots {
            let n: f64 = y[r..r + 4].iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!((n - 1.0).abs() < 1e-12, "frame {f} rotation at {r}: norm {n}");
            // Up to sign (acos near 1 would not resolve 1e-9 rad).
            let d = |sg: f64| (0..4).map(|i| (x[r + i] - sg * y[r + i]).powi(2)).sum::<f64>().sqrt();
            let e = d(1.0).min(d(-1.0));
            assert!(e < 1e-9, "frame {f} rotation at {r}: {e} apart with flipped input signs");
        }
        for &s in &scalars {
            assert_eq!(x[s].to_bits(), y[s].to_bits(), "frame {f} coordinate {s}");
        }
    }
    // A coordinate the gait never moves comes back bit for bit.
    let still: Vec<usize> = scalars.iter().copied().filter(|&s| q.iter().all(|fr| fr[s] == q[0][s])).collect();
    assert!(!still.is_empty());
    for (fr, orig) in plain.iter().zip(&q) {
        for &s in &still {
            assert_eq!(fr[s].to_bits(), orig[s].to_bits());
        }
    }
}

#[test]
fn angle_filter_removes_most_of_the_noise_of_a_gait_and_keeps_unsolved_frames() {
    let m = &b3d_ik::b3d99::B3d99::get().model;
    let (rots, scalars) = layout();
    let (times, truth) = gait(100.0, 2.0);
    let mut seed = 11;
    let amp = 3f64.to_radians();
    let mut noisy = truth.clone();
    for fr in &mut noisy {
        for &s in &scalars[..] {
            if truth.iter().any(|t| t[s] != truth[0][s]) {
                fr[s] += amp * noise(&mut seed);
            }
        }
        for &r in &rots[1..] {
            // A small random rotation applied on the right: q ⊗ (1, ε/2).
            let e = [amp * noise(&mut seed) / 2.0, amp * noise(&mut seed) / 2.0, amp * noise(&mut seed) / 2.0];
            let (w, x, y, z) = (fr[r], fr[r + 1], fr[r + 2], fr[r + 3]);
            let p = [
                w - x * e[0] - y * e[1] - z * e[2],
                x + w * e[0] + y * e[2] - z * e[1],
                y + w * e[1] + z * e[0] - x * e[2],
                z + w * e[2] + x * e[1] - y * e[0],
            ];
            let n = p.iter().map(|v| v * v).sum::<f64>().sqrt();
            fr[r..r + 4].iter_mut().zip(p).for_each(|(v, pv)| *v = pv / n);
        }
    }
    let gap = 77;
    noisy[gap][scalars[3]] = f64::NAN;
    let mut filtered = noisy.clone();
    let r = b3d_ik::filter::filter_coordinates(m, &times, &mut filtered, 4, 6.0, 0.0).unwrap();
    assert_eq!(r.gaps, 1);
    assert!((r.rate_hz - 100.0).abs() < 1e-9, "{}", r.rate_hz);
    assert!(filtered[gap][scalars[3]].is_nan());
    let bits = |v: &[f64]| -> Vec<u64> { v.iter().map(|x| x.to_bits()).collect() };
    assert_eq!(bits(&filtered[gap]), bits(&noisy[gap]), "an unsolved frame is left as it was");
    let rms = |q: &[Vec<f64>]| {
        let (mut hs, mut rs, mut nh, mut nr) = (0.0, 0.0, 0, 0);
        for (f, (fr, t)) in q.iter().zip(&truth).enumerate() {
            if f == gap {
                continue;
            }
            for &s in &scalars {
                hs += (fr[s] - t[s]).powi(2);
                nh += 1;
            }
            for &rr in &rots[1..] {
                rs += qangle(&fr[rr..rr + 4], &t[rr..rr + 4]).powi(2);
                nr += 1;
            }
        }
        ((hs / nh as f64).sqrt(), (rs / nr as f64).sqrt())
    };
    let (h0, r0) = rms(&noisy);
    let (h1, r1) = rms(&filtered);
    assert!(h1 < 0.4 * h0, "hinges: RMS {h0} → {h1} rad");
    assert!(r1 < 0.4 * r0, "rotations: RMS {r0} → {r1} rad");
}

#[test]
fn short_gaps_are_bridged_for_the_filter_and_stay_gaps() {
    let f = Butterworth::lowpass(2, 5.0, 100.0).unwrap();
    let n = 90;
    let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.07).sin() + 0.3 * (i as f64 * 1.7).cos()).collect();
    let mut gappy = x.clone();
    for v in &mut gappy[40..43] {
        *v = f64::NAN;
    }
    // Not bridged: the two runs are filtered on their own.
    let bits = |v: &[f64]| -> Vec<u64> { v.iter().map(|x| x.to_bits()).collect() };
    let (split, _) = f.filter_bridged(&gappy, 2);
    assert_eq!(bits(&split), bits(&f.filter_gappy(&gappy).0));
    assert_eq!(&split[..40], &f.filtfilt(&gappy[..40]).unwrap()[..]);
    assert_eq!(&split[43..], &f.filtfilt(&gappy[43..]).unwrap()[..]);
    // Bridged: the filter of the linearly filled series, with the gap kept.
    let (joined, short) = f.filter_bridged(&gappy, 3);
    assert_eq!(short, 0);
    let mut filled = gappy.clone();
    for (k, v) in filled[40..43].iter_mut().enumerate() {
        *v = gappy[39] + (gappy[43] - gappy[39]) * (k + 1) as f64 / 4.0;
    }
    let want = f.filtfilt(&filled).unwrap();
    for i in 0..n {
        if (40..43).contains(&i) {
            assert!(joined[i].is_nan());
        } else {
            assert_eq!(joined[i], want[i], "sample {i}");
        }
    }
    assert_ne!(joined[39], split[39]);
    // A gap at the end is never bridged.
    let mut tail = x.clone();
    tail[n - 2..].iter_mut().for_each(|v| *v = f64::NAN);
    assert_eq!(bits(&f.filter_bridged(&tail, 10).0), bits(&f.filter_gappy(&tail).0));
}
