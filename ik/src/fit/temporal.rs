//! `fit --temporal`: the sequence refinement of [`crate::lm::temporal`] over a fitted
//! trajectory, seeded from its per-frame solutions and their shared scale (docs/fit.md,
//! "Temporal refinement").

use super::{gaps, observe, targets, FitError, FitOptions, FitResult};
#[cfg(not(target_arch = "wasm32"))]
use crate::lm::band_pcg::BandPcg;
use crate::lm::temporal::{refine, TemporalOptions};
#[cfg(not(target_arch = "wasm32"))]
use crate::lm::temporal_gpu::refine_gpu;
use crate::lm::{shared, Targets};
use crate::markers::MarkerTrajectory;

/// The model and per-frame targets `result` (the fit of `traj` with `opts`) was solved on:
/// marker set, coordinate setup, the held and coupled coordinates of `result.observability`,
/// the set's weights with the markers the fit dropped at 0. Steps after the fit (refinement,
/// filtering, a user's own evaluation) see the problem the fit solved.
pub fn problem(
    result: &FitResult,
    traj: &MarkerTrajectory,
    opts: &FitOptions,
) -> Result<(crate::lm::IkModel, Vec<Targets>), FitError> {
    let n = result.frames.len();
    if n != traj.len() {
        return Err(crate::lm::LmError::Length { what: "fitted frames", expected: traj.len(), got: n }.into());
    }
    let mut ik = opts.markerset.ik_model()?;
    opts.coordinates.apply(&mut ik)?;
    if opts.hold_undetermined {
        observe::apply(&mut ik, &result.observability)?;
    }
    let names = opts.markerset.names();
    let prepared = gaps::prepare(traj, &result.names, &names)?;
    let mut set_weights = opts.markerset.weights();
    for &k in &prepared.dropped {
        set_weights[k] = 0.0;
    }
    let all: Vec<Targets> =
        (0..prepared.traj.len()).map(|f| targets(&result.names, &prepared.traj, f, &set_weights)).collect();
    Ok((ik, all))
}

/// What the refinement did.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The acceleration prior's weight used.
    pub w_acc: f64,
    /// The sequence objective of the per-frame fit.
    pub cost_before: f64,
    /// The sequence objective after the refinement.
    pub cost_after: f64,
    /// Accepted Gauss–Newton steps.
    pub accepted: usize,
}

/// Refine `result` (the fit of `traj` with `opts`) in place: its frames get the refined poses,
/// every frame one shared scale and offsets (also in `result.shared`), and a note says what ran.
/// The model is rebuilt as the fit built it (marker set, coordinate setup, the held and coupled
/// coordinates of `result.observability`). A frame keeps the per-frame fit's flag if it had one.
pub fn apply(
    result: &mut FitResult,
    traj: &MarkerTrajectory,
    opts: &FitOptions,
    topts: &TemporalOptions,
) -> Result<Summary, FitError> {
    apply_with(result, traj, opts, topts, |ik, times, all, start| refine(ik, times, all, start, topts))
}

/// [`apply`] with the refinement's banded solves on the GPU ([`refine_gpu`], f32 PCG of
/// `topts.pcg_iterations` iterations per step; docs/fit.md, "GPU path").
#[cfg(not(target_arch = "wasm32"))]
pub fn apply_gpu(
    pcg: &BandPcg,
    result: &mut FitResult,
    traj: &MarkerTrajectory,
    opts: &FitOptions,
    topts: &TemporalOptions,
) -> Result<Summary, FitError> {
    apply_with(result, traj, opts, topts, |ik, times, all, start| refine_gpu(pcg, ik, times, all, start, topts))
}

fn apply_with(
    result: &mut FitResult,
    traj: &MarkerTrajectory,
    opts: &FitOptions,
    topts: &TemporalOptions,
    refine: impl FnOnce(
        &crate::lm::IkModel,
        &[f64],
        &[Targets],
        &[crate::lm::State],
    ) -> Result<crate::lm::temporal::Refined, crate::lm::temporal::TemporalError>,
) -> Result<Summary, FitError> {
    let n = result.frames.len();
    let (ik, all) = problem(result, traj, opts)?;
    // A frame the per-frame fit could not solve (non-finite) starts from the nearest solved
    // frame before it (else after it); the acceleration prior then bridges it.
    let finite = |s: &crate::lm::State| s.qpos.iter().chain(&s.delta).chain(&s.offsets).all(|v| v.is_finite());
    let good: Vec<usize> = (0..n).filter(|&f| finite(&result.frames[f].state)).collect();
    let Some(&first) = good.first() else {
        return Err(crate::lm::LmError::NotFinite { what: "every fitted frame's qpos", index: 0 }.into());
    };
    let start: Vec<_> = (0..n)
        .map(|f| {
            let src = good.iter().rev().find(|&&g| g <= f).copied().unwrap_or(first);
            result.frames[src].state.clone()
        })
        .collect();
    let r = refine(&ik, &result.times, &all, &start)?;
    for (old, new) in result.frames.iter_mut().zip(r.frames) {
        let flag = old.flag.take().or(new.flag.clone());
        *old = crate::lm::Solution { flag, ..new };
    }
    result.shared = Some(shared::Shared { delta: r.delta, offsets: r.offsets, cost: r.cost_after });
    let rel = if r.cost_before > 0.0 { 100.0 * (r.cost_before - r.cost_after) / r.cost_before } else { 0.0 };
    result.notes.push(format!(
        "temporal refinement (w_acc = {:e} m²·s⁴/rad²): sequence objective {:.6e} → {:.6e} ({rel:.1} % lower), {} steps",
        topts.w_acc, r.cost_before, r.cost_after, r.accepted
    ));
    Ok(Summary { w_acc: topts.w_acc, cost_before: r.cost_before, cost_after: r.cost_after, accepted: r.accepted })
}
