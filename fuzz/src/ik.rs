//! Fuzz entry points for the readers of `b3d-ik`: marker files (`.trc`, `.csv`, `.json`), MJCF
//! and the OpenSim XML files. Shared by `fuzz/fuzz_targets/` and `ik/tests/fuzz_regressions.rs`
//! (compiled into both with `#[path]`): keep it free of anything but `b3d_ik` and `std`.
//!
//! Every function takes the raw input and must return without panicking, whatever it is; an
//! `Err` from the reader is a success. The readers are handed text the way their file readers
//! hand it (`std::fs::read_to_string`), so input that is not UTF-8 stops here.

use std::path::Path;

use b3d_ik::markers::{self, Units};
use b3d_ik::markerset::opensim::{self, ImportOptions};

/// The target names this module serves, as the folders under `fuzz/regressions/` spell them.
pub const TARGETS: &[&str] = &["trc", "csv", "json", "c3d", "mjcf", "opensim"];

/// Runs the entry point of `target` (one of [`TARGETS`]) on `data`; `false` for an unknown name.
pub fn run(target: &str, data: &[u8]) -> bool {
    match target {
        "trc" => trc(data),
        "csv" => csv(data),
        "json" => json(data),
        "c3d" => c3d(data),
        "mjcf" => mjcf(data),
        "opensim" => opensim(data),
        _ => return false,
    }
    true
}

/// A `.trc` marker file.
pub fn trc(data: &[u8]) {
    marker_file(data, "fuzz.trc");
}

/// A `.csv` marker table.
pub fn csv(data: &[u8]) {
    marker_file(data, "fuzz.csv");
}

/// A `.json` marker file.
pub fn json(data: &[u8]) {
    marker_file(data, "fuzz.json");
}

/// A `.c3d` marker file (binary: header, parameter section, point data) and what `fit` does
/// next with it.
pub fn c3d(data: &[u8]) {
    let units = match data.last().map(|b| b % 8) {
        Some(0) => Some(Units::Millimetres),
        _ => None,
    };
    if let Ok((traj, report)) = markers::parse_bytes_with_gaps(data, Path::new("fuzz.c3d"), units) {
        follow_up(&traj, &report);
    }
}

/// Parses marker text as `markers::read_with_gaps` does for `file`'s extension, then runs what
/// `fit` does next with a trajectory: validation, the gap report and the B3D-99 name matching.
fn marker_file(data: &[u8], file: &str) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    // The last byte picks a units override now and then, so both paths get exercised.
    let units = match data.last().map(|b| b % 8) {
        Some(0) => Some(Units::Millimetres),
        Some(1) => Some(Units::Metres),
        _ => None,
    };
    if let Ok((traj, report)) = markers::parse_with_gaps(text, Path::new(file), units) {
        follow_up(&traj, &report);
    }
}

/// What `fit` does with a trajectory it read: validation, the gap report, the name matching.
fn follow_up(traj: &markers::MarkerTrajectory, report: &markers::GapReport) {
    let _ = traj.validate();
    let _ = report.lines();
    let map = markers::names::map_b3d99(&traj.names);
    let _ = map.summary();
    let _ = map.reorder_all(traj);
}

/// MJCF text, loaded without includes (`mjcf::from_str`); a model that loads is put through one
/// forward-kinematics pass at its `qpos0`, since everything that loads a model does that next.
pub fn mjcf(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(model) = b3d_ik::mjcf::from_str(text) {
        let _ = b3d_ik::fk::forward(&model, &model.qpos0, &b3d_ik::fk::Params::default());
    }
}

/// OpenSim XML: the same text through every OpenSim reader (marker set, with and without
/// skipping unknown bodies; IK setup; IK marker tasks; model coordinates).
pub fn opensim(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    for skip_unknown_bodies in [false, true] {
        if let Ok(import) = opensim::parse_markerset(text, "fuzz.xml", ImportOptions { skip_unknown_bodies }) {
            let _ = import.set.ik_model();
        }
    }
    let _ = opensim::parse_ik_setup(text, "fuzz.xml");
    let _ = opensim::parse_ik_tasks(text, "fuzz.xml");
    let _ = opensim::parse_coordinates(text, "fuzz.xml");
}
