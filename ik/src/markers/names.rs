//! Mapping the marker names of a file onto B3D-99's 102 markers.
//!
//! A file name is matched, in this order of preference, by: the exact name; the name ignoring
//! case; a known alias (the MeTRAbs `bml_movi_87` spellings `lhee`, `ltoe`, `rhee`, `rtoe`, `pelv`,
//! `thor` and MyoSkeleton's `thorax`, and the lab spellings of `crate::markerset::aliases`: `R.ASIS`,
//! `RASI` → `rasis`, …); and then the same three again after dropping a
//! `Subject:` prefix as Vicon writes it. Each pass only claims B3D-99 markers no better match
//! has claimed, so `LHeel` wins over `lhee` whatever their order in the file; a file name whose
//! target is already taken is reported as a duplicate and ignored. Names that match nothing are
//! reported, never fatal: a lab marker set rarely covers all 102 sites, and rarely only those.

use std::collections::HashMap;

use super::MarkerTrajectory;

/// At most this many names of each kind are listed in [`NameMap::summary`]: a file with tens
/// of thousands of unknown names gets one readable line, not megabytes (every target of
/// B3D-99's 102 still fits).
pub const SHOWN_NAMES: usize = 120;

/// The first [`SHOWN_NAMES`] of `total` names, then how many more there are.
fn list(names: impl Iterator<Item = String>, total: usize) -> String {
    let mut s: Vec<String> = names.take(SHOWN_NAMES).collect();
    if total > SHOWN_NAMES {
        s.push(format!("… and {} more", total - SHOWN_NAMES));
    }
    s.join(", ")
}

/// Aliases of B3D-99 marker names seen in other tools, compared ignoring case.
const ALIASES: [(&str, &str); 8] = [
    ("lhee", "LHeel"),
    ("ltoe", "LBigToe"),
    ("rhee", "RHeel"),
    ("rtoe", "RBigToe"),
    ("pelv", "CHip"),
    ("thor", "Neck"),
    ("thorax", "Neck"),
    ("head", "Head"),
];

/// How a file marker name was matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum MatchKind {
    /// Same spelling.
    Exact,
    /// Same letters, different case.
    CaseInsensitive,
    /// A known alias (MeTRAbs or MyoSkeleton spelling).
    Alias,
    /// One of the above after dropping a `Subject:` prefix.
    Prefixed,
}

/// Correspondence between the markers of a file and a target marker list (B3D-99's 102).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NameMap {
    /// Per file marker (file order), the index of its target marker, or `None` if unused.
    pub index: Vec<Option<usize>>,
    /// Per file marker, how it was matched (`None` where `index` is `None`).
    pub kind: Vec<Option<MatchKind>>,
    /// File markers that match no target name, in file order.
    pub unknown: Vec<String>,
    /// File markers ignored because a better or earlier match took their target: (file, target).
    pub duplicates: Vec<(String, String)>,
    /// Target markers that no file marker supplies, in target order.
    pub absent: Vec<String>,
    /// Number of target markers.
    pub n_targets: usize,
}

impl NameMap {
    /// Per target marker, the index of the file marker that supplies it.
    pub fn sources(&self) -> Vec<Option<usize>> {
        let mut out = vec![None; self.n_targets];
        for (f, t) in self.index.iter().enumerate() {
            if let Some(t) = *t {
                out[t] = Some(f);
            }
        }
        out
    }

    /// Number of target markers supplied by the file.
    pub fn matched(&self) -> usize {
        self.index.iter().filter(|i| i.is_some()).count()
    }

    /// One frame of file markers rearranged into target order; NaN where the target is absent.
    pub fn reorder(&self, frame: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let mut out = vec![[f64::NAN; 3]; self.n_targets];
        for (p, t) in frame.iter().zip(&self.index) {
            if let Some(t) = *t {
                out[t] = *p;
            }
        }
        out
    }

    /// Every frame of a trajectory in target order (`[frame][target]`).
    pub fn reorder_all(&self, traj: &MarkerTrajectory) -> Vec<Vec<[f64; 3]>> {
        traj.frames.iter().map(|f| self.reorder(f)).collect()
    }

    /// A short report for the command line: counts, then the unknown, duplicate and absent names
    /// (file names sanitised: no control characters reach the terminal).
    pub fn summary(&self) -> String {
        let clean = |v: &[String]| list(v.iter().map(|n| crate::text::sanitize(n)), v.len());
        let mut s = format!("{} of {} markers matched", self.matched(), self.n_targets);
        if !self.unknown.is_empty() {
            s += &format!("; {} unknown (ignored): {}", self.unknown.len(), clean(&self.unknown));
        }
        if !self.duplicates.is_empty() {
            let d: Vec<String> = self
                .duplicates
                .iter()
                .take(SHOWN_NAMES)
                .map(|(f, t)| format!("{} (→ {})", crate::text::sanitize(f), crate::text::sanitize(t)))
                .collect();
            s += &format!(
                "; {} duplicates (ignored): {}",
                self.duplicates.len(),
                list(d.into_iter(), self.duplicates.len())
            );
        }
        if !self.absent.is_empty() {
            s += &format!("; {} absent: {}", self.absent.len(), clean(&self.absent));
        }
        s
    }
}

/// The target names indexed for each rule: building this is linear, and so every lookup is
/// O(1) (a scan of the targets per file name made large files quadratic).
struct Targets<'a> {
    /// Exact name → first target of that name.
    exact: HashMap<&'a str, usize>,
    /// ASCII-lowercased name → the target of that spelling, `None` when two targets share it.
    folded: HashMap<String, Option<usize>>,
}

impl<'a> Targets<'a> {
    fn new(targets: &'a [String]) -> Self {
        let mut exact = HashMap::with_capacity(targets.len());
        let mut folded: HashMap<String, Option<usize>> = HashMap::with_capacity(targets.len());
        for (i, t) in targets.iter().enumerate() {
            exact.entry(t.as_str()).or_insert(i);
            folded.entry(t.to_ascii_lowercase()).and_modify(|v| *v = None).or_insert(Some(i));
        }
        Targets { exact, folded }
    }

    /// Target index of `name` by one rule, or `None`; a case-insensitive match must be unique.
    fn lookup(&self, name: &str, kind: MatchKind) -> Option<usize> {
        match kind {
            MatchKind::Exact => self.exact.get(name).copied(),
            MatchKind::CaseInsensitive => self.folded.get(&name.to_ascii_lowercase()).copied().flatten(),
            MatchKind::Alias => ALIASES
                .iter()
                .find(|(alias, _)| alias.eq_ignore_ascii_case(name))
                .map(|(_, canonical)| canonical.to_string())
                .or_else(|| crate::markerset::aliases::lab_alias(name))
                .and_then(|canonical| self.exact.get(canonical.as_str()).copied()),
            MatchKind::Prefixed => {
                let (_, bare) = name.rsplit_once(':')?;
                [MatchKind::Exact, MatchKind::CaseInsensitive, MatchKind::Alias]
                    .into_iter()
                    .find_map(|k| self.lookup(bare, k))
            }
        }
    }
}

/// Match file marker names onto `targets` (see the module docs for the rules). Linear in the
/// number of names.
pub fn map_names(file_names: &[String], targets: &[String]) -> NameMap {
    let table = Targets::new(targets);
    let mut index = vec![None; file_names.len()];
    let mut kind = vec![None; file_names.len()];
    let mut claimed = vec![false; targets.len()];
    let mut wanted: Vec<Option<usize>> = vec![None; file_names.len()];
    for rule in [MatchKind::Exact, MatchKind::CaseInsensitive, MatchKind::Alias, MatchKind::Prefixed] {
        for (f, name) in file_names.iter().enumerate() {
            if index[f].is_some() {
                continue;
            }
            let Some(t) = table.lookup(name, rule) else {
                continue;
            };
            wanted[f].get_or_insert(t);
            if !claimed[t] {
                claimed[t] = true;
                index[f] = Some(t);
                kind[f] = Some(rule);
            }
        }
    }
    let mut unknown = Vec::new();
    let mut duplicates = Vec::new();
    for (f, name) in file_names.iter().enumerate() {
        match (index[f], wanted[f]) {
            (Some(_), _) => {}
            (None, Some(t)) => duplicates.push((name.clone(), targets[t].clone())),
            (None, None) => unknown.push(name.clone()),
        }
    }
    let absent = targets.iter().zip(&claimed).filter(|(_, c)| !**c).map(|(t, _)| t.clone()).collect();
    NameMap { index, kind, unknown, duplicates, absent, n_targets: targets.len() }
}

/// Match file marker names onto the 102 B3D-99 markers, in `B3d99::get().marker_names` order.
pub fn map_b3d99(file_names: &[String]) -> NameMap {
    map_names(file_names, &crate::b3d99::B3d99::get().marker_names)
}
