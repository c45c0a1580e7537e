//! The observability threshold of a fit (docs/fit.md#observability): before fitting, how many
//! of the marker set's markers the trial supplies and which body segments carry none of them.
//! A lab file fitted against the wrong marker set matches a handful of names and would still
//! produce a skeleton, an RMS and flat waveforms that look like a result; this says so first.
//!
//! - fewer than [`MIN_MATCHED`] weighted markers seen: [`Verdict::Refuse`] (the page shows an
//!   error and no result; the CLI prints the same text as a warning and fits anyway);
//! - every marker there, but a segment of [`SEGMENTS`] with none: [`Verdict::Warn`], naming the
//!   unobserved segments, whose joint angles the markers do not measure (they are held, coupled
//!   or follow from neighbours, see [`super::observe`]);
//! - else [`Verdict::Observed`].
//!
//! A marker counts when it is matched, has a positive weight and is present in at least
//! [`super::observe::MIN_PRESENCE`] of the frames (the rule of the coordinate analysis).

use crate::markers::names::map_names;
use crate::markers::MarkerTrajectory;
use crate::markerset::MarkerSet;

/// Below this many seen markers the fit is refused: the root alone needs three, and a few more
/// are needed before any joint angle is measured rather than guessed.
pub const MIN_MATCHED: usize = 6;

/// The segments whose observation is checked: a label and the B3D-99 bodies it spans (a body
/// name ending in `*` stands for every body with that prefix, the fingers of a hand).
pub const SEGMENTS: &[(&str, &[&str])] = &[
    ("pelvis", &["pelvis"]),
    ("trunk", &["lumbar1", "lumbar2", "lumbar3", "lumbar4", "lumbar5", "thorax"]),
    ("head", &["head"]),
    ("right thigh", &["femur_r"]),
    ("right shank", &["tibia_r"]),
    ("right foot", &["talus_r", "calcn_r", "toes_r"]),
    ("left thigh", &["femur_l"]),
    ("left shank", &["tibia_l"]),
    ("left foot", &["talus_l", "calcn_l", "toes_l"]),
    ("right upper arm", &["humerus_r"]),
    ("right forearm", &["ulna_r", "radius_r"]),
    ("right hand", &["hand_r", "thumb_*_r", "index_*_r", "middle_*_r", "ring_*_r", "little_*_r"]),
    ("left upper arm", &["humerus_l"]),
    ("left forearm", &["ulna_l", "radius_l"]),
    ("left hand", &["hand_l", "thumb_*_l", "index_*_l", "middle_*_l", "ring_*_l", "little_*_l"]),
];

/// What the page and the CLI do with a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Every segment carries a seen marker.
    Observed,
    /// Fitted, with a prominent warning naming the unobserved segments.
    Warn,
    /// Too few markers: the page refuses the fit.
    Refuse,
}

/// The check of one trial against one marker set.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Report {
    /// Weighted markers of the set that the trial supplies (present often enough).
    pub seen: usize,
    /// Markers of the set.
    pub markers: usize,
    /// Segments of [`SEGMENTS`] with no seen marker, in table order.
    pub unobserved: Vec<String>,
    /// The outcome.
    pub verdict: Verdict,
}

/// Whether B3D-99 body `body` belongs to a segment spanning `bodies`.
fn in_segment(body: &str, bodies: &[&str]) -> bool {
    bodies.iter().any(|b| match b.split_once('*') {
        Some((head, tail)) => body.starts_with(head) && body.ends_with(tail) && body.len() > head.len() + tail.len(),
        None => body == *b,
    })
}

/// Check `traj` against `set` (names matched as the fit matches them).
pub fn check(set: &MarkerSet, traj: &MarkerTrajectory) -> Report {
    let map = map_names(&traj.names, &set.names());
    let sources = map.sources();
    let n = traj.frames.len();
    let seen: Vec<bool> = set
        .markers()
        .iter()
        .zip(&sources)
        .map(|(m, src)| {
            let Some(i) = *src else { return false };
            let present =
                traj.frames.iter().filter(|f| f.get(i).is_some_and(|p| p.iter().all(|v| v.is_finite()))).count();
            m.effective_weight() > 0.0 && present > 0 && present as f64 >= super::observe::MIN_PRESENCE * n as f64
        })
        .collect();
    let count = seen.iter().filter(|s| **s).count();
    let unobserved: Vec<String> = SEGMENTS
        .iter()
        .filter(|(_, bodies)| !set.markers().iter().zip(&seen).any(|(m, s)| *s && in_segment(&m.body, bodies)))
        .map(|(label, _)| label.to_string())
        .collect();
    let verdict = if count < MIN_MATCHED {
        Verdict::Refuse
    } else if unobserved.is_empty() {
        Verdict::Observed
    } else {
        Verdict::Warn
    };
    Report { seen: count, markers: set.len(), unobserved, verdict }
}

impl Report {
    /// The warning (or refusal) to show, `None` when every segment is observed.
    pub fn message(&self) -> Option<String> {
        let segs = if self.unobserved.is_empty() {
            String::new()
        } else {
            format!("; no marker on {} segment(s): {}", self.unobserved.len(), self.unobserved.join(", "))
        };
        match self.verdict {
            Verdict::Observed => None,
            Verdict::Refuse => Some(format!(
                "only {} of the marker set's {} markers are in the file (at least {MIN_MATCHED} are needed){segs}: \
                 the fit would not measure the pose. Load the lab's marker set (--markerset) or check the file's marker names",
                self.seen, self.markers
            )),
            Verdict::Warn => Some(format!(
                "{} of {} markers seen{segs}: the joint angles of these segments are not measured by the markers \
                 (held at neutral or carried by neighbouring segments)",
                self.seen, self.markers
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::b3d99::B3d99;

    /// A trajectory of `frames` frames holding the named markers (all at 1, 2, 3 m, or NaN).
    fn traj(names: &[&str], frames: usize, missing: &[&str]) -> MarkerTrajectory {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let row: Vec<[f64; 3]> =
            names.iter().map(|n| if missing.contains(&n.as_str()) { [f64::NAN; 3] } else { [1.0, 2.0, 3.0] }).collect();
        MarkerTrajectory {
            times: (0..frames).map(|f| f as f64 / 100.0).collect(),
            frames: vec![row; frames],
            names,
            ..Default::default()
        }
    }

    #[test]
    fn the_full_builtin_set_observes_every_segment() {
        let b = B3d99::get();
        let names: Vec<&str> = b.marker_names.iter().map(String::as_str).collect();
        let r = check(&MarkerSet::movi(), &traj(&names, 3, &[]));
        assert_eq!((r.seen, r.markers, r.verdict), (102, 102, Verdict::Observed));
        assert!(r.unobserved.is_empty() && r.message().is_none(), "{r:?}");
    }

    #[test]
    fn legs_only_warns_naming_the_arms_and_head() {
        let legs = [
            "rasis", "lasis", "rpsis", "lpsis", "rthigh", "lthigh", "rknem", "lknem", "rankm", "lankm", "RHeel",
            "LHeel", "sternum", "backneck",
        ];
        let r = check(&MarkerSet::movi(), &traj(&legs, 4, &[]));
        assert_eq!(r.verdict, Verdict::Warn);
        assert_eq!(r.seen, legs.len());
        let want =
            ["head", "right upper arm", "right forearm", "right hand", "left upper arm", "left forearm", "left hand"];
        assert_eq!(r.unobserved, want);
        let msg = r.message().expect("a warning");
        assert!(msg.contains("14 of 102 markers seen") && msg.contains("right upper arm, right forearm"), "{msg}");
    }

    #[test]
    fn few_or_mostly_missing_markers_are_refused() {
        // Gait2392 spellings without the lab's marker set: one name in common.
        let r = check(&MarkerSet::movi(), &traj(&["Sternum", "V.Sacral", "R.Thigh.Upper"], 2, &[]));
        assert_eq!((r.seen, r.verdict), (1, Verdict::Refuse));
        assert!(r.unobserved.contains(&"pelvis".to_string()));
        assert!(r.message().expect("refusal").contains("only 1 of the marker set's 102"));
        // Six names matched, but one is a gap in every frame: five seen.
        let six = ["rasis", "lasis", "rpsis", "lpsis", "RHeel", "LHeel"];
        assert_eq!(check(&MarkerSet::movi(), &traj(&six, 2, &[])).seen, 6);
        assert_eq!(check(&MarkerSet::movi(), &traj(&six, 2, &["LHeel"])).verdict, Verdict::Refuse);
    }

    #[test]
    fn finger_bodies_count_for_their_hand_only() {
        assert!(in_segment("index_dist_r", &["hand_r", "index_*_r"]));
        assert!(!in_segment("index_dist_l", &["hand_r", "index_*_r"]));
        assert!(!in_segment("index_r", &["index_*_r"]));
        assert!(in_segment("thorax", SEGMENTS[1].1));
    }
}
