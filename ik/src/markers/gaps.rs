//! Gaps in marker trajectories: samples the file does not have, and samples written as exactly
//! (0, 0, 0), the convention of many exporters (Vicon Nexus, Qualisys, Motive CSV) for "not
//! seen". A real marker at the lab origin to the last bit in all three coordinates does not
//! happen in a recording, so the readers turn such samples into `[NaN; 3]` ([`mask_zero_filled`])
//! and a [`GapReport`] says, per marker, how many frames are missing and how many of those were
//! zero-filled. Everything here is one pass over the samples (linear in the file size).

use super::MarkerTrajectory;

/// Whether a sample is the exporters' "not seen" point: exactly (0, 0, 0) (−0 included).
pub fn is_zero_filled(p: &[f64; 3]) -> bool {
    p.iter().all(|&c| c == 0.0)
}

/// Turn every zero-filled sample of `traj` into `[NaN; 3]`; returns, per marker, how many were.
pub fn mask_zero_filled(traj: &mut MarkerTrajectory) -> Vec<usize> {
    let mut counts = vec![0; traj.names.len()];
    for frame in &mut traj.frames {
        for (p, c) in frame.iter_mut().zip(counts.iter_mut()) {
            if is_zero_filled(p) {
                *p = [f64::NAN; 3];
                *c += 1;
            }
        }
    }
    counts
}

/// The gaps of one marker.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MarkerGaps {
    /// The marker's name as the file spells it (print it through [`crate::text::sanitize`]).
    pub name: String,
    /// Frames in which it is missing (not in the file, NaN, or zero-filled).
    pub missing: usize,
    /// How many of those were zero-filled (0, 0, 0) samples.
    pub zero_filled: usize,
    /// Longest run of consecutive missing frames.
    pub longest: usize,
    /// Frames of the trajectory.
    pub frames: usize,
}

impl MarkerGaps {
    /// Fraction of the frames in which the marker is missing (0 for an empty trajectory).
    pub fn fraction(&self) -> f64 {
        if self.frames == 0 {
            0.0
        } else {
            self.missing as f64 / self.frames as f64
        }
    }

    /// Whether the marker is missing in every frame.
    pub fn never_seen(&self) -> bool {
        self.frames > 0 && self.missing == self.frames
    }

    /// One line for a lab: `RTOE: missing in 30 of 30 frames (100%), all zero-filled (0,0,0)`.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "{}: missing in {} of {} frames ({:.0}%)",
            crate::text::sanitize(&self.name),
            self.missing,
            self.frames,
            100.0 * self.fraction()
        );
        if self.missing > 1 && self.longest < self.missing {
            s += &format!(", longest gap {} frames", self.longest);
        }
        match self.zero_filled {
            0 => {}
            z if z == self.missing => s += ", all written as (0,0,0)",
            z => s += &format!(", {z} of them written as (0,0,0)"),
        }
        s
    }
}

/// Per-marker gaps of a trajectory, in file order.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct GapReport {
    /// Frames of the trajectory.
    pub frames: usize,
    /// One entry per marker of the file, in file order.
    pub markers: Vec<MarkerGaps>,
}

impl GapReport {
    /// The gaps of `traj` as it stands: NaN samples are missing, and so are zero-filled ones
    /// still in it (a hand-built trajectory), which are counted as zero-filled.
    pub fn of(traj: &MarkerTrajectory) -> GapReport {
        GapReport::with_zero_filled(traj, &[])
    }

    /// The gaps of `traj`, adding `zero_filled[m]` (what [`mask_zero_filled`] returned when the
    /// reader masked them) to marker `m`'s zero-filled count.
    pub fn with_zero_filled(traj: &MarkerTrajectory, zero_filled: &[usize]) -> GapReport {
        let nm = traj.names.len();
        let (mut missing, mut zeros, mut run, mut longest) = (vec![0; nm], vec![0; nm], vec![0; nm], vec![0; nm]);
        for frame in &traj.frames {
            for (m, p) in frame.iter().enumerate().take(nm) {
                let zero = is_zero_filled(p);
                if zero || !p.iter().all(|c| c.is_finite()) {
                    missing[m] += 1;
                    zeros[m] += usize::from(zero);
                    run[m] += 1;
                    longest[m] = longest[m].max(run[m]);
                } else {
                    run[m] = 0;
                }
            }
        }
        let markers = traj
            .names
            .iter()
            .enumerate()
            .map(|(m, name)| MarkerGaps {
                name: name.clone(),
                missing: missing[m],
                zero_filled: zeros[m] + zero_filled.get(m).copied().unwrap_or(0),
                longest: longest[m],
                frames: traj.frames.len(),
            })
            .collect();
        GapReport { frames: traj.frames.len(), markers }
    }

    /// The markers with at least one missing frame.
    pub fn with_gaps(&self) -> impl Iterator<Item = &MarkerGaps> {
        self.markers.iter().filter(|g| g.missing > 0)
    }

    /// Whether no marker misses any frame.
    pub fn is_complete(&self) -> bool {
        self.with_gaps().next().is_none()
    }

    /// One line per marker with gaps (names sanitised), most-missing first.
    pub fn lines(&self) -> Vec<String> {
        let mut g: Vec<&MarkerGaps> = self.with_gaps().collect();
        g.sort_by_key(|m| std::cmp::Reverse(m.missing));
        g.into_iter().map(MarkerGaps::describe).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(frames: Vec<Vec<[f64; 3]>>) -> MarkerTrajectory {
        let n = frames.len();
        MarkerTrajectory {
            names: vec!["A".into(), "B\u{1b}[31m".into()],
            times: (0..n).map(|f| f as f64 * 0.01).collect(),
            rate: None,
            frames,
            meta: None,
        }
    }

    #[test]
    fn zero_filled_samples_are_masked_and_counted() {
        let nan = [f64::NAN; 3];
        let mut t = traj(vec![
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
            vec![[-0.0, 0.0, 0.0], nan],
            vec![[0.1, 0.2, 0.3], [0.0; 3]],
        ]);
        let before = GapReport::of(&t);
        assert_eq!((before.markers[0].missing, before.markers[0].zero_filled, before.markers[0].longest), (2, 2, 2));
        assert_eq!((before.markers[1].missing, before.markers[1].zero_filled, before.markers[1].longest), (2, 1, 2));
        let counts = mask_zero_filled(&mut t);
        assert_eq!(counts, vec![2, 1]);
        assert!(t.frames[0][0][0].is_nan() && t.frames[1][0][2].is_nan() && t.frames[2][1][1].is_nan());
        // A point with one zero coordinate is a real point.
        assert_eq!(t.frames[0][1], [1.0, 0.0, 0.0]);
        assert_eq!(GapReport::with_zero_filled(&t, &counts), before);
        assert!(t.validate().is_ok());
    }

    #[test]
    fn report_lines_name_the_markers_safely_most_missing_first() {
        let nan = [f64::NAN; 3];
        let t = traj(vec![vec![[0.0; 3], [1.0; 3]], vec![[0.0; 3], nan], vec![[0.0; 3], [1.0; 3]]]);
        let r = GapReport::of(&t);
        assert!(r.markers[0].never_seen() && !r.markers[1].never_seen());
        let lines = r.lines();
        assert_eq!(lines[0], "A: missing in 3 of 3 frames (100%), all written as (0,0,0)");
        assert!(lines[1].starts_with("B\\u{1b}[31m: missing in 1 of 3 frames (33%)"), "{}", lines[1]);
        assert!(!lines.iter().any(|l| l.chars().any(char::is_control)));
        assert!(!GapReport::of(&traj(vec![vec![[1.0; 3], [2.0; 3]]])).lines().iter().any(|_| true));
    }
}
