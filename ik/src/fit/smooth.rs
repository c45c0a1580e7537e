//! `--filter-angles`: the zero-lag Butterworth low-pass of [`crate::filter`] over fitted joint
//! coordinates, after the per-frame fit (and the temporal refinement, when asked); every
//! frame's objective and marker residuals are then evaluated again, so the `.mot`, the JSON and
//! the plots describe the filtered poses (docs/filters.md#angles). `fit` runs it on a marker
//! trajectory's fit, `infer` on a tracked person's frames.

use super::{temporal::problem, FitError, FitOptions, FitResult};
use crate::filter::{filter_coordinates, CoordFilterReport};
use crate::lm::{self, Config, IkModel, Solution, Targets};
use crate::markers::MarkerTrajectory;

/// Settings of the angle filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AngleFilter {
    /// Butterworth design order (run forward and backward).
    pub order: usize,
    /// Cut-off frequency (Hz).
    pub cutoff_hz: f64,
    /// Gaps (unsolved frames) of at most this many seconds are bridged for the filter.
    pub max_gap_s: f64,
}

/// Filter the poses of `solutions` (frames at `times`, fitted on `targets` with `ik`) in
/// place, re-evaluate each frame's objective with `cfg`'s weights, and return the report and a
/// sentence for the notes. Scales and offsets are left alone; a frame with non-finite
/// coordinates stays as it was.
pub fn filter_solutions(
    ik: &IkModel,
    cfg: &Config,
    times: &[f64],
    targets: &[Targets],
    solutions: &mut [Solution],
    filter: &AngleFilter,
) -> Result<(CoordFilterReport, String), FitError> {
    if targets.len() != solutions.len() {
        return Err(lm::LmError::Length {
            what: "targets of the filtered frames",
            expected: solutions.len(),
            got: targets.len(),
        }
        .into());
    }
    let mut qpos: Vec<Vec<f64>> = solutions.iter().map(|s| s.state.qpos.clone()).collect();
    let report = filter_coordinates(&ik.model, times, &mut qpos, filter.order, filter.cutoff_hz, filter.max_gap_s)?;
    // The objective is evaluated with no stage (no step taken), as the GPU solver reads out.
    let eval = Config { stages: vec![], ..cfg.clone() };
    let mut rms_before = Vec::new();
    let mut rms_after = Vec::new();
    for ((sol, q), t) in solutions.iter_mut().zip(qpos).zip(targets) {
        if q.iter().any(|v| !v.is_finite()) {
            continue;
        }
        let mut state = sol.state.clone();
        state.qpos = q;
        let new = lm::cpu::solve(ik, &eval, t, &state)?;
        rms_before.push(sol.rms);
        rms_after.push(new.rms);
        let flag = sol.flag.take().or(new.flag.clone());
        *sol = Solution { flag, accepted: sol.accepted.clone(), ..new };
    }
    let median = |v: &mut Vec<f64>| {
        v.retain(|x| x.is_finite());
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let (b, a) = (median(&mut rms_before), median(&mut rms_after));
    let note = format!(
        "joint angles low-passed at {} Hz (zero-lag Butterworth, design order {}, {:.3} Hz frames, gaps up to {} s bridged): median marker RMS {:.1} → {:.1} mm over the filtered poses",
        filter.cutoff_hz,
        filter.order,
        report.rate_hz,
        filter.max_gap_s,
        b * 1e3,
        a * 1e3
    );
    Ok((report, note))
}

/// [`filter_solutions`] on `result` (the fit of `traj` with `opts`, whose model and targets are
/// rebuilt as the fit built them); the note is added to `result.notes`.
pub fn filter_angles(
    result: &mut FitResult,
    traj: &MarkerTrajectory,
    opts: &FitOptions,
    filter: &AngleFilter,
) -> Result<CoordFilterReport, FitError> {
    let (ik, targets) = problem(result, traj, opts)?;
    let (report, note) = filter_solutions(&ik, &opts.warm, &result.times, &targets, &mut result.frames, filter)?;
    result.notes.push(note);
    Ok(report)
}
