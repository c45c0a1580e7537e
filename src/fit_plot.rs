//! The waveform PNG of `b3d-wgpu fit`: right and left curves of the main clinical angles of a
//! [`FitResult`], drawn by [`crate::charts`] (the `.mot` and JSON are `b3d-ik`'s).

use std::path::PathBuf;

use crate::charts::{self, Format};
use crate::fit::{mot_columns_with, FitError, FitResult, MotStyle};
use crate::ik::io::OutputSet;

/// The angles drawn, one panel each: clinical names with + flexion whatever the `.mot`'s
/// layout and knee sign, read from the raw B3D-99 column set (`fit --all-coordinates`).
const PANELS: [&str; 6] =
    ["hip_flexion", "hip_adduction", "knee_flexion", "ankle_dorsiflexion", "shoulder_elevation", "elbow_flexion"];

/// The panels drawn: per clinical angle its title and the right and left series (degrees; a
/// side the fit held at neutral is all NaN).
fn panel_series(fit: &FitResult) -> Vec<(String, Vec<f64>, Vec<f64>)> {
    let (names, rows) = mot_columns_with(fit, MotStyle { all_coordinates: true, ..fit.mot });
    let col = |n: &str| -> Vec<f64> {
        let i = names.iter().position(|x| x == n);
        rows.iter().map(|r| i.map_or(f64::NAN, |i| r[i])).collect()
    };
    // A side whose coordinates were held at neutral is not drawn: a flat 0° line would read as
    // a measurement (docs/fit.md#undetermined-coordinates).
    let nothing = vec![f64::NAN; rows.len()];
    let series: Vec<(String, Vec<f64>, Vec<f64>)> = PANELS
        .iter()
        .map(|n| {
            let held = |side: &str| fit.observability.column_held(&format!("{n}_{side}"));
            let label = match (held("r"), held("l")) {
                (true, true) => format!("{}: not fitted, held at neutral", n.replace('_', " ")),
                (true, false) => format!("{}: right not fitted", n.replace('_', " ")),
                (false, true) => format!("{}: left not fitted", n.replace('_', " ")),
                (false, false) => n.replace('_', " "),
            };
            let side = |s: &str| if held(s) { nothing.clone() } else { col(&format!("{n}_{s}")) };
            (label, side("r"), side("l"))
        })
        .collect();
    series
}

/// Stage `<stem>.png` in the run's output set (beside [`crate::fit::stage_outputs`]); returns
/// its final path.
pub fn stage_png(fit: &FitResult, set: &mut OutputSet, stem: &str) -> Result<PathBuf, FitError> {
    let name = format!("{stem}.png");
    let png = set.path(&name);
    let err = |msg: String| FitError::Write { file: png.clone(), msg };
    let series = panel_series(fit);
    let panels: Vec<(&str, &[f64], &[f64])> =
        series.iter().map(|(n, r, l)| (n.as_str(), r.as_slice(), l.as_slice())).collect();
    let title = format!("{stem}: B3D-99 fit, {} frames", fit.frames.len());
    let bytes = charts::series_panels(&title, &fit.times, &panels, Format::Png).map_err(|e| err(e.to_string()))?;
    Ok(set.add(&name, &bytes)?)
}

/// Stage `<stem>.cycles.png`: the same angles as mean ± SD over the gait cycles between
/// consecutive heel strikes of each side (docs/plots.md#gait-cycles); returns its final path.
pub fn stage_cycles_png(
    fit: &FitResult,
    strikes: &crate::ik::cycles::Strikes,
    set: &mut OutputSet,
    stem: &str,
) -> Result<PathBuf, FitError> {
    use crate::ik::cycles::normalise;
    let name = format!("{stem}.cycles.png");
    let file = set.path(&name);
    let series = panel_series(fit);
    let cycles: Vec<(String, Vec<_>, Vec<_>)> = series
        .iter()
        .map(|(n, r, l)| (n.clone(), normalise(&fit.times, r, &strikes.right), normalise(&fit.times, l, &strikes.left)))
        .collect();
    let panels: Vec<(&str, &[_], &[_])> =
        cycles.iter().map(|(n, r, l)| (n.as_str(), r.as_slice(), l.as_slice())).collect();
    let source = match strikes.source {
        crate::ik::cycles::EventSource::File => "events of the file",
        crate::ik::cycles::EventSource::HeelSpeed => "strikes from the fitted heel speed",
    };
    let title = format!("{stem}: gait cycles ({source})");
    let bytes = charts::cycle_panels(&title, &panels, Format::Png)
        .map_err(|e| FitError::Write { file: file.clone(), msg: e.to_string() })?;
    Ok(set.add(&name, &bytes)?)
}
