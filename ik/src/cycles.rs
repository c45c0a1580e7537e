//! Gait cycles (`fit --cycles`, docs/plots.md#gait-cycles): heel strikes per side, from the
//! marker file's own events (a C3D's `Foot Strike` / `Heel Strike` events with their `Left` /
//! `Right` context) or, without them, detected from the fitted heel's speed; and any series cut
//! at the strikes into cycles resampled to 0–100 % (101 points) for mean ± SD curves.
//!
//! Detection from the heel's speed: the speed of the fitted calcaneus origin (forward kinematics
//! of every frame, central differences) rises to its swing peak once per cycle and falls while
//! the foot is loaded. A strike is the instant the speed falls through
//! `min + 0.25 · (peak − min)` after having risen above `min + 0.6 · (peak − min)` (swing), with
//! `min` and `peak` the 5th and 95th percentiles over the trial; the crossing is interpolated
//! between frames, and strikes closer than 0.4 s to the previous one on that side are dropped.
//! Using the fitted model rather than a named heel marker makes it work for any marker protocol.

use crate::fk::{self, Params};
use crate::lm::{IkModel, State};
use crate::markers::C3dMeta;

/// Samples of a cycle resampled to 0, 1, …, 100 %.
pub const POINTS: usize = 101;

/// Where the strikes came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventSource {
    /// The marker file's events.
    File,
    /// Detected from the fitted heel's speed.
    HeelSpeed,
}

/// Heel strikes of both sides (seconds, increasing).
#[derive(Debug, Clone, PartialEq)]
pub struct Strikes {
    /// Right heel strikes.
    pub right: Vec<f64>,
    /// Left heel strikes.
    pub left: Vec<f64>,
    /// Where they came from.
    pub source: EventSource,
}

/// The strikes of a C3D's events: labels containing "strike" (any case: `Foot Strike`,
/// `Heel Strike`), context `Right` or `Left`; `None` unless both sides have one.
pub fn from_c3d(meta: &C3dMeta) -> Option<Strikes> {
    let side = |s: &str| {
        let mut v: Vec<f64> = meta
            .events
            .iter()
            .filter(|e| e.label.to_ascii_lowercase().contains("strike") && e.context.eq_ignore_ascii_case(s))
            .map(|e| e.time_s)
            .filter(|t| t.is_finite())
            .collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    };
    let (right, left) = (side("right"), side("left"));
    (!right.is_empty() && !left.is_empty()).then_some(Strikes { right, left, source: EventSource::File })
}

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    s[((s.len() - 1) as f64 * p).round() as usize]
}

/// Strikes in one speed series (see the module doc).
fn strikes_of(times: &[f64], speed: &[f64]) -> Vec<f64> {
    let (lo, hi) = (percentile(speed, 0.05), percentile(speed, 0.95));
    if hi.is_nan() || lo.is_nan() || hi <= lo {
        return Vec::new();
    }
    let (swing, strike) = (lo + 0.6 * (hi - lo), lo + 0.25 * (hi - lo));
    let mut out: Vec<f64> = Vec::new();
    let mut in_swing = false;
    for i in 1..speed.len() {
        let (a, b) = (speed[i - 1], speed[i]);
        if !(a.is_finite() && b.is_finite()) {
            in_swing = false;
            continue;
        }
        if b > swing {
            in_swing = true;
        }
        if in_swing && a >= strike && b < strike {
            let t = times[i - 1] + (times[i] - times[i - 1]) * (a - strike) / (a - b);
            if out.last().is_none_or(|&p| t - p >= 0.4) {
                out.push(t);
            }
            in_swing = false;
        }
    }
    out
}

/// Heel strikes detected from the speed of the fitted calcaneus bodies (`calcn_r`, `calcn_l`)
/// of `states` (one per frame at `times`, each with its own scales and offsets); frames with
/// non-finite coordinates are gaps.
pub fn from_heel_speed(ik: &IkModel, times: &[f64], states: &[State]) -> Result<Strikes, String> {
    let m = &ik.model;
    let body = |n: &str| {
        m.bodies.iter().position(|b| b.name.as_deref() == Some(n)).ok_or_else(|| format!("the model has no body `{n}`"))
    };
    let (br, bl) = (body("calcn_r")?, body("calcn_l")?);
    if times.len() != states.len() {
        return Err(format!("{} frame times for {} states", times.len(), states.len()));
    }
    let pos: Vec<Option<([f64; 3], [f64; 3])>> = states
        .iter()
        .map(|s| {
            let scales = ik.scale.body_scales(&s.delta).ok()?;
            if !s.qpos.iter().all(|v| v.is_finite()) {
                return None;
            }
            let out = fk::forward(m, &s.qpos, &Params { scales: Some(&scales), offsets: None }).ok()?;
            Some((out.xpos[br], out.xpos[bl]))
        })
        .collect();
    // Per frame the right and left heel positions (None: an unsolved frame).
    type Heels = ([f64; 3], [f64; 3]);
    let speed = |pick: fn(&Heels) -> [f64; 3]| -> Vec<f64> {
        (0..times.len())
            .map(|i| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(times.len() - 1));
                match (&pos[a], &pos[b]) {
                    (Some(pa), Some(pb)) if b > a && times[b] > times[a] => {
                        let (x, y) = (pick(pa), pick(pb));
                        ((0..3).map(|k| (y[k] - x[k]).powi(2)).sum::<f64>()).sqrt() / (times[b] - times[a])
                    }
                    _ => f64::NAN,
                }
            })
            .collect()
    };
    let right = strikes_of(times, &speed(|p| p.0));
    let left = strikes_of(times, &speed(|p| p.1));
    Ok(Strikes { right, left, source: EventSource::HeelSpeed })
}

/// `values` (at `times`) cut at consecutive `strikes` into cycles resampled to [`POINTS`]
/// samples by linear interpolation; a cycle that reaches past the data or holds a non-finite
/// sample is left out.
pub fn normalise(times: &[f64], values: &[f64], strikes: &[f64]) -> Vec<[f64; POINTS]> {
    let at = |t: f64| -> f64 {
        let i = times.partition_point(|&x| x <= t);
        if i == 0 || i >= times.len() {
            return if i > 0 && (times[i - 1] - t).abs() < 1e-12 { values[i - 1] } else { f64::NAN };
        }
        let (t0, t1) = (times[i - 1], times[i]);
        values[i - 1] + (values[i] - values[i - 1]) * (t - t0) / (t1 - t0)
    };
    strikes
        .windows(2)
        .filter_map(|w| {
            let mut c = [0.0; POINTS];
            for (k, v) in c.iter_mut().enumerate() {
                *v = at(w[0] + (w[1] - w[0]) * k as f64 / (POINTS - 1) as f64);
            }
            c.iter().all(|v| v.is_finite()).then_some(c)
        })
        .collect()
}

/// Mean and (sample) standard deviation over cycles at each percent; NaN without cycles, SD 0
/// with one.
pub fn mean_sd(cycles: &[[f64; POINTS]]) -> ([f64; POINTS], [f64; POINTS]) {
    let n = cycles.len() as f64;
    let mut mean = [f64::NAN; POINTS];
    let mut sd = [f64::NAN; POINTS];
    if cycles.is_empty() {
        return (mean, sd);
    }
    for k in 0..POINTS {
        let m = cycles.iter().map(|c| c[k]).sum::<f64>() / n;
        let v = if cycles.len() > 1 { cycles.iter().map(|c| (c[k] - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
        mean[k] = m;
        sd[k] = v.sqrt();
    }
    (mean, sd)
}
