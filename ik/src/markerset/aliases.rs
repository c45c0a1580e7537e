//! Lab spellings of B3D-99's built-in markers: the names OpenSim's Gait2392/Gait2354 and
//! Rajagopal example sets, Vicon's Plug-in-Gait and the CAST protocol give to a landmark the
//! built-in set also has (`R.ASIS`, `RASI`, `RIAS` → `rasis`). The name matcher
//! ([`crate::markers::names`]) consults [`lab_alias`] in its alias pass, after exact and
//! case-insensitive matches, so a lab file fitted without its own marker set still gets its
//! pelvis, knees, ankles, feet, shoulders and elbows.
//!
//! A name is compared in its *folded* form: ASCII letters and digits only, lower case
//! (`R.Knee.Lat`, `R_Knee_Lat` and `rkneelat` are one spelling). Sided names are listed once,
//! for the right side: a folded name starting with `l` is looked up as its `r` twin and the
//! target mirrored (`rasis` → `lasis`, `RHeel` → `LHeel`). Only landmarks that are the same
//! bony or skin point are listed; a wand or cluster marker (Plug-in-Gait `RTHI`, `RTIB`) has no
//! built-in twin and stays unmatched (docs/fit.md#lab-marker-names).

/// Right-side (and midline) folded spellings and the built-in marker each one names.
pub const LAB_ALIASES: &[(&str, &str)] = &[
    // Pelvis: anterior and posterior superior iliac spines (Plug-in-Gait RASI/RPSI, CAST RIAS/RIPS).
    ("rasi", "rasis"),
    ("rias", "rasis"),
    ("rpsi", "rpsis"),
    ("rips", "rpsis"),
    // Hip joint centres (virtual markers of CAST and of OpenSim's scaled models).
    ("rhjc", "RHip"),
    ("rhipjc", "RHip"),
    // Greater trochanter (CAST RGT, Rajagopal's R.Trochanter).
    ("rgt", "rthigh"),
    ("rtrochanter", "rthigh"),
    ("rgreatertrochanter", "rthigh"),
    // Knee: lateral and medial epicondyles (Gait2392 R.Knee.Lat/Med, Plug-in-Gait RKNE, CAST RLE/RME).
    ("rknee", "rknem"),
    ("rkneelat", "rknem"),
    ("rkne", "rknem"),
    ("rle", "rknem"),
    ("rlfe", "rknem"),
    ("rlatknee", "rknem"),
    ("rkneemed", "rinnerknee"),
    ("rme", "rinnerknee"),
    ("rmfe", "rinnerknee"),
    ("rmedknee", "rinnerknee"),
    ("rkjc", "RKnee"),
    // Ankle: lateral malleolus (Gait2392 R.Ankle.Lat, Plug-in-Gait RANK, CAST RLM) and centre.
    ("rankle", "rankm"),
    ("ranklelat", "rankm"),
    ("rank", "rankm"),
    ("rlm", "rankm"),
    ("rlatankle", "rankm"),
    ("rajc", "RAnkle"),
    // Foot: heel, 1st/5th metatarsal heads, toe tip (Gait2392 R.Heel/R.Midfoot.Lat/R.Toe.Tip,
    // Plug-in-Gait RHEE/RTOE, CAST RCA/RFM/RVM).
    ("rcal", "RHeel"),
    ("rca", "RHeel"),
    ("rheel", "RHeel"),
    ("rhee", "RHeel"),
    ("rtoetip", "RBigToe"),
    ("rtoe", "RBigToe"),
    ("rmidfootlat", "rfifthmetatarsal"),
    ("rvmh", "rfifthmetatarsal"),
    ("rvm", "rfifthmetatarsal"),
    ("rmt5", "rfifthmetatarsal"),
    ("r5mt", "rfifthmetatarsal"),
    ("rmet5", "rfifthmetatarsal"),
    ("rfmh", "rfirstmetatarsal"),
    ("rfm", "rfirstmetatarsal"),
    ("rmt1", "rfirstmetatarsal"),
    ("r1mt", "rfirstmetatarsal"),
    ("rmet1", "rfirstmetatarsal"),
    // Shoulder: acromion (Gait2392 R.Acromium, its misspelling, Plug-in-Gait RSHO, CAST RAC).
    ("racromium", "rshom"),
    ("racromion", "rshom"),
    ("rsho", "rshom"),
    ("rshoulder", "rshom"),
    ("rac", "rshom"),
    ("racr", "rshom"),
    // Elbow: lateral and medial humeral epicondyles (Plug-in-Gait RELB, CAST RLHE/RMHE).
    ("relbow", "relbm"),
    ("relbowlat", "relbm"),
    ("relb", "relbm"),
    ("rlhe", "relbm"),
    ("rlel", "relbm"),
    ("relbowmed", "relbinner"),
    ("rmhe", "relbinner"),
    ("rmel", "relbinner"),
    ("rejc", "RElbow"),
    // Wrist: radial and ulnar styloids (Plug-in-Gait RWRA/RWRB, CAST RRS/RUS).
    ("rwra", "rwrithumbside"),
    ("rrs", "rwrithumbside"),
    ("rradstyloid", "rwrithumbside"),
    ("rwristrad", "rwrithumbside"),
    ("rwrb", "rwripinkieside"),
    ("rus", "rwripinkieside"),
    ("rulnstyloid", "rwripinkieside"),
    ("rwristuln", "rwripinkieside"),
    ("rwjc", "RWrist"),
    // Head (Plug-in-Gait RFHD/RBHD).
    ("rfhd", "rfronthead"),
    ("rbhd", "rbackhead"),
    // Midline: C7, T10, jugular notch, xiphoid process, sternum.
    ("c7", "backneck"),
    ("t10", "upperback"),
    ("clav", "clavicle"),
    ("ij", "clavicle"),
    ("jugularnotch", "clavicle"),
    ("strn", "sternum"),
    ("px", "sternum"),
    ("xiphoid", "sternum"),
];

/// `name` in the folded form the table is keyed by: ASCII letters and digits, lower case.
pub fn fold(name: &str) -> String {
    name.chars().filter(char::is_ascii_alphanumeric).map(|c| c.to_ascii_lowercase()).collect()
}

/// The built-in marker `name` means, by its lab spelling ([`LAB_ALIASES`], either side), or
/// `None`. A folded name equal to a built-in name's folded form (`R.Heel`, `L_ASIS`) maps to it.
pub fn lab_alias(name: &str) -> Option<String> {
    let folded = fold(name);
    if let Some(hit) = builtin_folded(&folded) {
        return Some(hit);
    }
    if let Some((_, to)) = LAB_ALIASES.iter().find(|(from, _)| *from == folded) {
        return Some((*to).to_string());
    }
    let rest = folded.strip_prefix('l')?;
    let twin = format!("r{rest}");
    let (_, to) = LAB_ALIASES.iter().find(|(from, _)| *from == twin)?;
    Some(mirror(to))
}

/// The built-in marker whose folded name is `folded` (the folded names are built once: the
/// matcher asks for every column of a file that may hold tens of thousands).
fn builtin_folded(folded: &str) -> Option<String> {
    static FOLDED: std::sync::OnceLock<Vec<(String, String)>> = std::sync::OnceLock::new();
    let table =
        FOLDED.get_or_init(|| crate::b3d99::B3d99::get().marker_names.iter().map(|m| (fold(m), m.clone())).collect());
    table.iter().find(|(f, _)| f == folded).map(|(_, m)| m.clone())
}

/// The left twin of a right-side built-in name (`rasis` → `lasis`, `RHeel` → `LHeel`).
fn mirror(right: &str) -> String {
    match right.strip_prefix('r') {
        Some(rest) => format!("l{rest}"),
        None => match right.strip_prefix('R') {
            Some(rest) => format!("L{rest}"),
            None => right.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::b3d99::B3d99;
    use crate::markers::names::{map_b3d99, MatchKind};

    #[test]
    fn every_target_is_a_builtin_marker_on_both_sides() {
        let b = B3d99::get();
        for (from, to) in LAB_ALIASES {
            assert_eq!(fold(from), *from, "table keys are folded: {from}");
            assert!(b.marker(to).is_some(), "{from} → {to}: no such built-in marker");
            if let Some(rest) = from.strip_prefix('r') {
                let left = lab_alias(&format!("l{rest}")).expect("left twin");
                assert!(b.marker(&left).is_some(), "l{rest} → {left}: no such built-in marker");
            }
        }
    }

    #[test]
    fn common_lab_spellings_reach_the_same_landmark() {
        for (lab, want) in [
            ("R.ASIS", "rasis"),
            ("RASI", "rasis"),
            ("RASIS", "rasis"),
            ("R_ASIS", "rasis"),
            ("RIAS", "rasis"),
            ("L.ASIS", "lasis"),
            ("LASI", "lasis"),
            ("L.PSIS", "lpsis"),
            ("R.Knee.Lat", "rknem"),
            ("L.Knee.Med", "linnerknee"),
            ("LANK", "lankm"),
            ("R.Heel", "RHeel"),
            ("LCAL", "LHeel"),
            ("R.Toe.Tip", "RBigToe"),
            ("L.Midfoot.Lat", "lfifthmetatarsal"),
            ("R.Acromium", "rshom"),
            ("LSHO", "lshom"),
            ("RELB", "relbm"),
            ("LWRA", "lwrithumbside"),
            ("C7", "backneck"),
            ("CLAV", "clavicle"),
            ("LFHD", "lfronthead"),
        ] {
            assert_eq!(lab_alias(lab).as_deref(), Some(want), "{lab}");
        }
        for none in ["V.Sacral", "RTHI", "LTIB", "R.Shank.Upper", "Top.Head", "", "l", "."] {
            assert_eq!(lab_alias(none), None, "{none}");
        }
    }

    #[test]
    fn the_name_matcher_uses_the_table_after_better_matches() {
        // `rasis` itself wins over its alias; the alias then is a duplicate, not a second source.
        let names: Vec<String> =
            ["RASI", "rasis", "L.ASIS", "Subject1:R.Knee.Lat", "V.Sacral"].iter().map(|s| s.to_string()).collect();
        let map = map_b3d99(&names);
        let b = B3d99::get();
        let target = |f: usize| map.index[f].map(|t| b.marker_names[t].clone());
        assert_eq!(target(1).as_deref(), Some("rasis"));
        assert_eq!(map.kind[1], Some(MatchKind::Exact));
        assert_eq!(target(0), None);
        assert_eq!(map.duplicates, vec![("RASI".to_string(), "rasis".to_string())]);
        assert_eq!((target(2).as_deref(), map.kind[2]), (Some("lasis"), Some(MatchKind::Alias)));
        assert_eq!((target(3).as_deref(), map.kind[3]), (Some("rknem"), Some(MatchKind::Prefixed)));
        assert_eq!(map.unknown, vec!["V.Sacral".to_string()]);
    }
}
