//! The sequence refinement ([`super::temporal`]) with its linear solves on the GPU: the
//! linearisation, the Schur step on the scale and accept/reject stay on the CPU in f64, the
//! banded solve `B⁻¹ [−g | C]` of every Gauss–Newton step is [`TemporalOptions::pcg_iterations`]
//! iterations of the batched f32 PCG ([`super::band_pcg`]) over all sequences' systems and
//! columns at once. An inexact step is only a worse trial: the f64 accept/reject keeps the
//! objective monotone (docs/fit.md, "Temporal refinement", GPU path).

use super::band_pcg::{BandPcg, BandSystem, Columns};
use super::temporal::{refine_many_with, Refined, SeqProblem, TemporalError, TemporalOptions};
use super::{IkModel, State, Targets};

/// Solutions of `systems` by `pcg` (systems grouped by block size, one batch per size); a
/// system whose answer is not finite gets `None` (the step is rejected, λ grows).
fn gpu_band_solve(
    pcg: &BandPcg,
    iterations: usize,
    systems: &[BandSystem],
) -> Result<Vec<Option<Columns>>, TemporalError> {
    let mut out: Vec<Option<Columns>> = vec![None; systems.len()];
    let mut sizes: Vec<usize> = systems.iter().map(|s| s.p).collect();
    sizes.sort_unstable();
    sizes.dedup();
    for p in sizes {
        let idx: Vec<usize> = (0..systems.len()).filter(|&i| systems[i].p == p).collect();
        let group: Vec<BandSystem> = idx.iter().map(|&i| systems[i].clone()).collect();
        let sols = pcg.solve(&group, iterations).map_err(|e| TemporalError::Gpu(e.to_string()))?;
        for (&i, x) in idx.iter().zip(sols) {
            out[i] = x.iter().flatten().flatten().all(|v| v.is_finite()).then_some(x);
        }
    }
    Ok(out)
}

/// [`super::temporal::refine`] with the banded solves on `pcg`'s device.
pub fn refine_gpu(
    pcg: &BandPcg,
    ik: &IkModel,
    times: &[f64],
    targets: &[Targets],
    start: &[State],
    opts: &TemporalOptions,
) -> Result<Refined, TemporalError> {
    let mut out = refine_many_gpu(pcg, &[(ik, times, targets, start)], opts)?;
    out.pop().ok_or(TemporalError::Options("no sequence".into()))
}

/// Several sequences (subjects, trials) refined together: those no longer than
/// `opts.window` run their Gauss–Newton steps in lockstep, each round one batched PCG over all
/// their systems and columns; longer ones run window after window, each a batch of its own.
/// Each sequence's answer is the one it gets alone.
pub fn refine_many_gpu(
    pcg: &BandPcg,
    problems: &[SeqProblem],
    opts: &TemporalOptions,
) -> Result<Vec<Refined>, TemporalError> {
    let k = opts.pcg_iterations;
    let mut band = |s: &[BandSystem]| gpu_band_solve(pcg, k, s);
    refine_many_with(problems, opts, &mut band)
}
