//! Gait cycles (docs/plots.md#gait-cycles): heel strikes found from the fitted heel's speed on
//! the example's gait (one cycle per second, the left half a cycle after the right), C3D
//! events taken as they are, and cycles resampled to 0–100 %.

use b3d_ik::cycles::{self, EventSource, POINTS};
use b3d_ik::lm::{IkModel, State};
use b3d_ik::markers::{C3dEvent, C3dMeta};

fn gait(rate: f64, secs: f64) -> (Vec<f64>, Vec<State>) {
    let delta = b3d_ik::fit::example::truth().swap_remove(0).delta;
    let n = (rate * secs) as usize;
    let times: Vec<f64> = (0..n).map(|i| i as f64 / rate).collect();
    let states = times
        .iter()
        .map(|&t| State { qpos: b3d_ik::fit::example::pose(t), delta: delta.clone(), offsets: vec![0.0; 3 * 102] })
        .collect();
    (times, states)
}

#[test]
fn heel_speed_finds_one_strike_per_cycle_and_cycles_repeat() {
    let (times, mut states) = gait(100.0, 4.6);
    // An unsolved frame is a gap, not a spurious event.
    states[123].qpos[0] = f64::NAN;
    let s = cycles::from_heel_speed(&IkModel::b3d99(), &times, &states).unwrap();
    assert_eq!(s.source, EventSource::HeelSpeed);
    for (side, v) in [("right", &s.right), ("left", &s.left)] {
        assert!(v.len() >= 4, "{side}: {v:?}");
        for w in v.windows(2) {
            assert!((w[1] - w[0] - 1.0).abs() < 0.02, "{side}: strikes {v:?} are not one gait period apart");
        }
    }
    // The left leg runs half a cycle behind the right.
    let phase = (s.left[0] - s.right[0]).rem_euclid(1.0);
    assert!((phase - 0.5).abs() < 0.03, "left − right = {phase} cycles");
    // The knee over those cycles: the same curve every cycle, starting where the knee is at the strike.
    let knee = b3d_ik::b3d99::B3d99::get().qpos_of("knee_angle_r").unwrap();
    let q: Vec<f64> = states.iter().map(|st| st.qpos[knee]).collect();
    let cyc = cycles::normalise(&times, &q, &s.right);
    assert!(cyc.len() >= 2, "{}", cyc.len());
    let (mean, sd) = cycles::mean_sd(&cyc);
    let worst_sd = sd.iter().copied().fold(0.0, f64::max);
    assert!(worst_sd < 0.01, "knee SD over cycles up to {worst_sd} rad");
    let at_strike = b3d_ik::fit::example::pose(s.right[1])[knee];
    assert!((mean[0] - at_strike).abs() < 0.01, "{} vs {at_strike}", mean[0]);
    assert_eq!(mean.len(), POINTS);
}

#[test]
fn c3d_events_are_taken_as_they_are_and_need_both_sides() {
    let ev = |label: &str, context: &str, t: f64| C3dEvent {
        label: label.into(),
        context: context.into(),
        time_s: t,
        ..Default::default()
    };
    let mut meta = C3dMeta {
        events: vec![
            ev("Foot Strike", "Right", 1.2),
            ev("Foot Off", "Right", 1.8),
            ev("Foot Strike", "Right", 0.1),
            ev("Heel Strike", "left", 0.7),
        ],
        ..Default::default()
    };
    let s = cycles::from_c3d(&meta).unwrap();
    assert_eq!((s.right.clone(), s.left.clone(), s.source), (vec![0.1, 1.2], vec![0.7], EventSource::File));
    meta.events.retain(|e| e.context != "left");
    assert!(cycles::from_c3d(&meta).is_none());
}

#[test]
fn cycles_past_the_data_or_with_holes_are_left_out() {
    let times: Vec<f64> = (0..=300).map(|i| i as f64 / 100.0).collect();
    let mut v: Vec<f64> = times.iter().map(|t| t * 10.0).collect();
    let c = cycles::normalise(&times, &v, &[0.0, 1.0, 2.0, 3.5]);
    assert_eq!(c.len(), 2, "the cycle reaching 3.5 s is past the data");
    assert!((c[1][50] - 15.0).abs() < 1e-9 && (c[0][0] - 0.0).abs() < 1e-12 && (c[0][100] - 10.0).abs() < 1e-9);
    v[150] = f64::NAN;
    assert_eq!(cycles::normalise(&times, &v, &[0.0, 1.0, 2.0]).len(), 1);
    let (m, sd) = cycles::mean_sd(&cycles::normalise(&times, &v, &[0.0, 1.0]));
    assert_eq!(sd[7], 0.0);
    assert!((m[100] - 10.0).abs() < 1e-9);
}
