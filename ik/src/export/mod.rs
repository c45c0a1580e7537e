//! Exports of a fitted trajectory (docs/fit.md#exports): the fitted (virtual) markers as a TRC
//! ([`fitted_markers`], [`stage_trc`]), the observed and fitted markers as a float C3D
//! ([`c3d`], [`stage_c3d`]) and the subject's scaled B3D-99 as an MJCF that stock MuJoCo loads
//! ([`mjcf`], [`stage_model`]), all staged in the fit's [`OutputSet`] so they are
//! published with the `.mot` and JSON or not at all.
//!
//! Both are written in the marker file's lab frame: the fit never turns the file's frame into
//! B3D-99's (the free root absorbs any orientation, [`crate::markers`]), so the fitted root pose,
//! the fitted markers and the exported model's world frame are all the file's.

pub mod c3d;
pub mod mjcf;

use std::path::PathBuf;

use crate::fit::FitResult;
use crate::fk::{self, FkError, Params};
use crate::io::OutputSet;
use crate::lm::IkModel;
use crate::markers::{MarkerTrajectory, Units};
use crate::scale::ScaleError;

/// Errors of the exports, naming the file or the item that is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The fit has no shared subject scale (per-frame scale mode): no single model replays it.
    #[error(
        "the fit has per-frame scales and marker offsets (no shared subject scale), so no single scaled model \
         replays it: fit with one scale for the trial (the default, a static trial or the temporal refinement)"
    )]
    NoSharedScale,
    /// The fit result does not belong to the model it is exported with.
    #[error("the fit does not match the model it is exported with: {0}")]
    Mismatch(String),
    /// FK of a fitted frame failed.
    #[error("frame {frame}: {error}")]
    Fk {
        /// Frame index.
        frame: usize,
        /// What FK refused.
        error: FkError,
    },
    /// The scale deltas cannot be turned into body scales.
    #[error(transparent)]
    Scale(#[from] ScaleError),
    /// The fitted markers do not form a writable trajectory (names, frame counts).
    #[error("{file}: {msg}")]
    Content {
        /// The file being written.
        file: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// Staging a file failed.
    #[error(transparent)]
    Write(#[from] crate::io::WriteError),
}

fn check(fit: &FitResult, ik: &IkModel) -> Result<(), ExportError> {
    if fit.marker_sites != ik.marker_sites {
        return Err(ExportError::Mismatch(format!(
            "the fit's {} marker sites are not the model's {}",
            fit.marker_sites.len(),
            ik.marker_sites.len()
        )));
    }
    let want = 3 * ik.model.sites.len();
    let state = fit.frames.iter().map(|s| &s.state).find(|s| s.offsets.len() != want || s.qpos.len() != ik.model.nq);
    if let Some(s) = state {
        return Err(ExportError::Mismatch(format!(
            "a frame has {} qpos and {} offsets, the model {} and {want}",
            s.qpos.len(),
            s.offsets.len(),
            ik.model.nq
        )));
    }
    Ok(())
}

/// The fitted markers of every frame: the marker set's sites placed by FK of the frame's fitted
/// qpos with its scale deltas and marker offsets (in shared mode the subject's), in the fit's
/// marker order and the file's lab frame, metres. Frames the fit flagged (not solved, not
/// finite, underdetermined) are missing samples (NaN), as gaps are on input.
pub fn fitted_markers(fit: &FitResult, ik: &IkModel, rate: Option<f64>) -> Result<MarkerTrajectory, ExportError> {
    check(fit, ik)?;
    let nan = [f64::NAN; 3];
    let mut frames = Vec::with_capacity(fit.frames.len());
    for (f, s) in fit.frames.iter().enumerate() {
        if s.flag.is_some() {
            frames.push(vec![nan; fit.marker_sites.len()]);
            continue;
        }
        let scales = ik.scale.body_scales(&s.state.delta)?;
        let p = Params { scales: Some(&scales), offsets: Some(&s.state.offsets) };
        let out = fk::forward(&ik.model, &s.state.qpos, &p).map_err(|error| ExportError::Fk { frame: f, error })?;
        frames.push(fit.marker_sites.iter().map(|&site| out.site_xpos[site]).collect());
    }
    Ok(MarkerTrajectory { names: fit.marker_names.clone(), times: fit.times.clone(), rate, frames, meta: None })
}

/// Stage `<stem>.fitted.trc`, the [`fitted_markers`] in `units` (values in their shortest exact
/// decimal form, so they read back to the metre values within a rounding of the unit
/// conversion); returns its final path.
pub fn stage_trc(
    fit: &FitResult,
    ik: &IkModel,
    set: &mut OutputSet,
    stem: &str,
    units: Units,
    rate: Option<f64>,
) -> Result<PathBuf, ExportError> {
    let name = format!("{stem}.fitted.trc");
    let traj = fitted_markers(fit, ik, rate)?;
    let text = crate::markers::format_trc(&traj, units, &name)
        .map_err(|msg| ExportError::Content { file: set.path(&name), msg })?;
    Ok(set.add(&name, text.as_bytes())?)
}

/// The scaled-model MJCF of a fit ([`mjcf::scaled_mjcf`] with the fit's shared scale deltas and
/// marker offsets); a per-frame-scale fit is refused ([`ExportError::NoSharedScale`]).
pub fn scaled_model(fit: &FitResult, ik: &IkModel, name: &str) -> Result<String, ExportError> {
    check(fit, ik)?;
    let shared = fit.shared.as_ref().ok_or(ExportError::NoSharedScale)?;
    mjcf::scaled_mjcf(ik, &shared.delta, &shared.offsets, name)
}

/// Stage `<stem>.scaled.xml`, the fit's [`scaled_model`]; returns its final path.
pub fn stage_model(fit: &FitResult, ik: &IkModel, set: &mut OutputSet, stem: &str) -> Result<PathBuf, ExportError> {
    let text = scaled_model(fit, ik, stem)?;
    Ok(set.add(&format!("{stem}.scaled.xml"), text.as_bytes())?)
}

/// Suffix of the fitted markers' labels in the C3D export (`lasis` observed, `lasis_fit`
/// fitted): a refit of the file matches the observed ones and reports these as unknown.
pub const FITTED_SUFFIX: &str = "_fit";

/// The observed markers (`observed`, the trajectory as fitted) followed by the
/// [`fitted_markers`] labelled `<name>`[`FITTED_SUFFIX`], on the fit's frames.
pub fn observed_and_fitted(
    fit: &FitResult,
    ik: &IkModel,
    observed: &MarkerTrajectory,
) -> Result<MarkerTrajectory, ExportError> {
    if observed.times != fit.times {
        return Err(ExportError::Mismatch(format!(
            "the observed trajectory has {} frames at other times than the fit's {}",
            observed.len(),
            fit.times.len()
        )));
    }
    let fitted = fitted_markers(fit, ik, observed.rate)?;
    let mut names = observed.names.clone();
    names.extend(fitted.names.iter().map(|n| format!("{n}{FITTED_SUFFIX}")));
    let frames =
        observed.frames.iter().zip(&fitted.frames).map(|(o, f)| o.iter().chain(f).copied().collect()).collect();
    Ok(MarkerTrajectory { names, times: fit.times.clone(), rate: observed.rate, frames, meta: None })
}

/// Stage `<stem>.fitted.c3d`: [`observed_and_fitted`] as a float C3D in `units`
/// ([`c3d::format_c3d`]); returns its final path.
pub fn stage_c3d(
    fit: &FitResult,
    ik: &IkModel,
    observed: &MarkerTrajectory,
    set: &mut OutputSet,
    stem: &str,
    units: Units,
) -> Result<PathBuf, ExportError> {
    let name = format!("{stem}.fitted.c3d");
    let named = |e: ExportError| match e {
        ExportError::Content { msg, .. } => ExportError::Content { file: set.path(&name), msg },
        e => e,
    };
    let traj = observed_and_fitted(fit, ik, observed).map_err(named)?;
    let bytes = c3d::format_c3d(&traj, units).map_err(named)?;
    Ok(set.add(&name, &bytes)?)
}
