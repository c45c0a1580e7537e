//! Missing data and suspicious frames of a fit, and the notes a lab reads about them.
//!
//! - Zero-filled samples ((0, 0, 0), the exporters' "not seen") are missing data, never a point
//!   at the lab origin. The readers already mask them ([`crate::markers::gaps`]); a trajectory
//!   built by hand is masked here, so every caller of the fit gets the same answer.
//! - A set marker matched to a file column missing in every frame is dropped (weight 0) with a
//!   note; markers missing in [`PARTIAL_NOTE`] of the frames or more get a note each, rarer gaps
//!   one summary note. Each frame's JSON lists the markers it used ([`used_markers`]).
//! - After the fit, a frame whose marker RMS is more than [`OUTLIER_RATIO`] times the trial's
//!   median **and** more than [`OUTLIER_MARGIN_M`] above it is an RMS outlier
//!   ([`rms_outliers`]): noted, marked in the JSON, warned about by the command line. The ratio
//!   alone would flag noise on a very clean trial (0.5 mm median), the margin alone a noisy one.

use std::borrow::Cow;

use crate::lm::Solution;
use crate::markers::gaps::{mask_zero_filled, GapReport};
use crate::markers::names::NameMap;
use crate::markers::MarkerTrajectory;
use crate::text::sanitize;

use super::FitError;

/// A marker missing in at least this fraction of the frames (but not all) gets its own note.
pub const PARTIAL_NOTE: f64 = 0.1;
/// An RMS outlier is more than this many times the trial's median RMS …
pub const OUTLIER_RATIO: f64 = 3.0;
/// … and more than this far above it (metres).
pub const OUTLIER_MARGIN_M: f64 = 0.010;
/// At most this many frames are named in one note.
const LIST: usize = 8;

/// The trajectory the fit solves (zero-filled samples masked), the set markers it drops, and
/// the notes about its gaps.
pub(crate) struct Prepared<'a> {
    /// The trajectory with every zero-filled sample as `[NaN; 3]`.
    pub traj: Cow<'a, MarkerTrajectory>,
    /// Set markers (indices in marker-set order) matched to a column missing in every frame.
    pub dropped: Vec<usize>,
    /// One sentence per thing a lab should know.
    pub notes: Vec<String>,
}

/// Mask `traj`'s zero-filled samples and note its gaps against the set's markers (`map`,
/// `set_names`); fails when every matched marker is missing in every frame.
pub(crate) fn prepare<'a>(
    traj: &'a MarkerTrajectory,
    map: &NameMap,
    set_names: &[String],
) -> Result<Prepared<'a>, FitError> {
    let mut notes = Vec::new();
    let zero = traj.frames.iter().flatten().any(crate::markers::gaps::is_zero_filled);
    let (traj, report) = if zero {
        let mut t = traj.clone();
        let zeros = mask_zero_filled(&mut t);
        let report = GapReport::with_zero_filled(&t, &zeros);
        (Cow::Owned(t), report)
    } else {
        (Cow::Borrowed(traj), GapReport::of(traj))
    };
    let n = traj.len();
    let dt = match traj.times.as_slice() {
        [a, .., b] if n > 1 => (b - a) / (n - 1) as f64,
        _ => f64::NAN,
    };
    let mut dropped = Vec::new();
    // Dropped markers first: they change what the fit can see.
    let mut partial = Vec::new();
    let mut short = Vec::new();
    for (k, src) in map.sources().iter().enumerate() {
        let Some(g) = src.and_then(|i| report.markers.get(i)) else { continue };
        let name = match set_names.get(k) {
            Some(s) if *s != g.name => format!("`{}` (set marker `{}`)", sanitize(&g.name), sanitize(s)),
            _ => format!("`{}`", sanitize(&g.name)),
        };
        let zeros = match g.zero_filled {
            0 => String::new(),
            z if z == g.missing => ", written as (0,0,0) throughout".to_string(),
            z => format!(", {z} of them written as (0,0,0)"),
        };
        if g.never_seen() {
            dropped.push(k);
            notes.push(format!("marker {name} is missing in all {n} frames{zeros}: dropped from the fit"));
        } else if g.fraction() >= PARTIAL_NOTE {
            let longest = if dt.is_finite() {
                format!("longest gap {} frames ({:.2} s)", g.longest, g.longest as f64 * dt)
            } else {
                format!("longest gap {} frames", g.longest)
            };
            partial.push(format!(
                "marker {name} is missing in {} of {n} frames ({:.0}%; {longest}{zeros}): those frames are fitted without it",
                g.missing,
                100.0 * g.fraction()
            ));
        } else if g.missing > 0 {
            short.push(format!("{} {:.0}%", sanitize(&g.name), (100.0 * g.fraction()).max(1.0)));
        }
    }
    notes.extend(partial);
    if !short.is_empty() {
        notes.push(format!(
            "{} marker(s) have short gaps (under {:.0}% of the frames each, fitted without them there): {}",
            short.len(),
            100.0 * PARTIAL_NOTE,
            short.join(", ")
        ));
    }
    if !dropped.is_empty() && dropped.len() == map.matched() {
        let names: Vec<String> = report.markers.iter().map(|g| sanitize(&g.name)).collect();
        return Err(FitError::NoData(names.join(", ")));
    }
    Ok(Prepared { traj, dropped, notes })
}

/// The markers (indices in marker-set order) that entered a frame's fit: those with a residual.
pub fn used_markers(sol: &Solution) -> Vec<usize> {
    sol.residuals.iter().enumerate().filter(|(_, r)| r.is_finite()).map(|(k, _)| k).collect()
}

/// The median of the frames' finite marker RMS (metres); NaN when no frame has one.
pub fn median_rms(frames: &[Solution]) -> f64 {
    let mut rms: Vec<f64> = frames.iter().map(|s| s.rms).filter(|v| v.is_finite()).collect();
    rms.sort_by(f64::total_cmp);
    rms.get(rms.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Per frame, whether its RMS is far above the trial's median: more than [`OUTLIER_RATIO`] ×
/// the median and more than [`OUTLIER_MARGIN_M`] above it.
pub fn rms_outliers(frames: &[Solution]) -> Vec<bool> {
    let m = median_rms(frames);
    frames.iter().map(|s| s.rms.is_finite() && s.rms > OUTLIER_RATIO * m && s.rms > m + OUTLIER_MARGIN_M).collect()
}

/// The note about the RMS outliers of a fit, if it has any.
pub(crate) fn outlier_note(frames: &[Solution], times: &[f64]) -> Option<String> {
    let out: Vec<String> = rms_outliers(frames)
        .iter()
        .zip(frames.iter().zip(times))
        .filter(|(o, _)| **o)
        .map(|(_, (s, t))| format!("t={t:.3} s ({:.1} mm)", 1e3 * s.rms))
        .collect();
    if out.is_empty() {
        return None;
    }
    let more = if out.len() > LIST { format!(" and {} more", out.len() - LIST) } else { String::new() };
    Some(format!(
        "{} frame(s) fit far worse than the trial (marker RMS above {OUTLIER_RATIO}× the median {:.1} mm and {:.0} mm \
         over it; marked `rms_outlier` in the JSON): {}{more}; check them for swapped or mislabelled markers",
        out.len(),
        1e3 * median_rms(frames),
        1e3 * OUTLIER_MARGIN_M,
        out[..out.len().min(LIST)].join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lm::State;
    use crate::markers::names::map_names;

    fn sol(rms: f64, residuals: Vec<f64>) -> Solution {
        Solution {
            state: State { qpos: vec![], delta: vec![], offsets: vec![] },
            cost: 0.0,
            marker_cost: 0.0,
            rms,
            residuals,
            accepted: vec![],
            used_markers: 0,
            flag: None,
        }
    }

    #[test]
    fn outliers_need_both_the_ratio_and_the_margin() {
        let mm = |v: f64| sol(v / 1e3, vec![]);
        // Median 2.5 mm: 8 mm is over 3× the median but not 10 mm above it; 20 mm is both.
        let frames: Vec<Solution> = [2.0, 2.0, 1.5, 2.5, 8.0, 20.0, f64::NAN].iter().map(|&v| mm(v)).collect();
        assert_eq!(rms_outliers(&frames), vec![false, false, false, false, false, true, false]);
        // A noisy trial (median 20 mm): 35 mm is 15 mm above the median but under 3× it.
        let noisy: Vec<Solution> = [20.0, 19.0, 21.0, 35.0].iter().map(|&v| mm(v)).collect();
        assert!(rms_outliers(&noisy).iter().all(|o| !o));
        let clean: Vec<Solution> = [0.5, 0.5, 0.6, 1.8].iter().map(|&v| mm(v)).collect();
        assert!(rms_outliers(&clean).iter().all(|o| !o), "3× a clean median is not an outlier");
        let times: Vec<f64> = (0..7).map(|f| f as f64 * 0.1).collect();
        let note = outlier_note(&frames, &times).unwrap();
        assert!(note.starts_with("1 frame(s)") && note.contains("t=0.500 s (20.0 mm)"), "{note}");
        assert!(outlier_note(&clean, &times).is_none());
    }

    #[test]
    fn used_markers_are_those_with_a_residual() {
        assert_eq!(used_markers(&sol(0.0, vec![0.1, f64::NAN, 0.0, f64::NAN])), vec![0, 2]);
    }

    #[test]
    fn a_never_seen_marker_is_dropped_and_partial_gaps_are_noted() {
        let names: Vec<String> = ["A", "B", "C", "D", "X"].iter().map(|s| s.to_string()).collect();
        let nan = [f64::NAN; 3];
        let frames = (0..20)
            .map(|f| {
                vec![
                    [0.0; 3],                            // A: zero-filled throughout
                    if f < 5 { nan } else { [1.0; 3] },  // B: 25% missing
                    if f == 3 { nan } else { [2.0; 3] }, // C: 5% missing
                    [3.0; 3],                            // D: complete
                    [0.0; 3],                            // X: not in the set
                ]
            })
            .collect();
        let traj = MarkerTrajectory {
            names,
            times: (0..20).map(|f| f as f64 / 100.0).collect(),
            rate: None,
            frames,
            meta: None,
        };
        let set: Vec<String> = ["A", "B", "C", "D"].iter().map(|s| s.to_string()).collect();
        let map = map_names(&traj.names, &set);
        let p = prepare(&traj, &map, &set).unwrap();
        assert_eq!(p.dropped, vec![0]);
        assert!(p.traj.frames.iter().all(|f| f[0][0].is_nan() && f[4][0].is_nan() && f[3][0] == 3.0));
        assert_eq!(p.notes.len(), 3, "{:?}", p.notes);
        assert!(p.notes[0].contains("`A`") && p.notes[0].contains("all 20 frames") && p.notes[0].contains("(0,0,0)"));
        assert!(p.notes[0].ends_with("dropped from the fit"), "{}", p.notes[0]);
        assert!(
            p.notes[1].contains("`B`") && p.notes[1].contains("5 of 20 frames (25%; longest gap 5 frames (0.05 s)")
        );
        assert!(p.notes[2].contains("C 5%") && !p.notes[2].contains("D"), "{}", p.notes[2]);
        // Nothing to mask: the caller's trajectory is used as it is.
        let clean = MarkerTrajectory { frames: vec![vec![[1.0; 3]; 5]; 20], ..traj.clone() };
        assert!(matches!(prepare(&clean, &map, &set).unwrap().traj, Cow::Borrowed(_)));
        // Every matched marker missing everywhere: nothing to fit.
        let empty = MarkerTrajectory { frames: vec![vec![[0.0; 3]; 5]; 20], ..traj };
        assert!(matches!(prepare(&empty, &map, &set), Err(FitError::NoData(_))));
    }
}
