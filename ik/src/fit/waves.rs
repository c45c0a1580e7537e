//! The schedule of a batched trajectory fit (`fit --solver gpu`): a sequential fit warm-starts
//! each frame from the one before, which a batched solver cannot do in one batch; solving every
//! frame from its own cold start instead lands frames in different minima along the fit's flat
//! directions (jitter of several degrees) and some in a worse basin. So:
//! 1. key frames every [`SPACING`] frames (and the last) are solved cold, in one batch;
//! 2. waves: wave `i` solves the frames `i` away from their nearest key, each warm from its
//!    neighbour one frame closer to the key (solved by the wave before), all in one batch;
//! 3. repair: a frame whose marker RMS is far above its neighbours' ([`far_above`]) is solved
//!    again warm from each neighbour and keeps the better answer; repeated while that helps,
//!    so a run of frames in a wrong basin is eaten from its edges; what is still far above is
//!    flagged.
//!
//! Every frame thus starts from a solved neighbour, as in the sequential fit, and the batches
//! stay wide (frames / [`SPACING`] problems each).

use super::{FitError, FrameSolver, Problem};
use crate::lm::{Config, IkModel, Solution, State, Targets};

/// Frames between key frames. The answers do not depend on it: on `data/walk.trc` spacings of
/// 4, 8, 16 and 40 all passed the 0.5° comparison with the CPU fit on every compared coordinate
/// (tests/fit_gpu.rs, lavapipe). The cost does: a fit runs about `SPACING / 2` waves one after
/// the other (latency on a real GPU), against `frames / SPACING` cold solves (work: a cold
/// schedule is several warm ones, and a warm one stops early); and lavapipe needs batches of a
/// few 16-problem workgroups to use its cores (spacing 40 on 40 frames, waves of two frames,
/// took 2.6× the CPU fit's time against about 1× at 8 on the same machine).
pub const SPACING: usize = 8;

/// Repair passes at most (each moves a run of bad frames' edges in by one frame).
const REPAIR_PASSES: usize = SPACING;

/// Which frame each frame is warm-started from, wave by wave.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schedule {
    /// Frames solved cold, in one batch.
    pub keys: Vec<usize>,
    /// Per wave, `(frame, from)`: solve `frame` warm from the solution of `from`.
    pub waves: Vec<Vec<(usize, usize)>>,
}

/// The schedule of `n` frames with keys every `spacing` frames (and the last frame).
pub fn schedule(n: usize, spacing: usize) -> Schedule {
    let spacing = spacing.max(1);
    let mut keys: Vec<usize> = (0..n).step_by(spacing).collect();
    if n > 0 && keys.last() != Some(&(n - 1)) {
        keys.push(n - 1);
    }
    let mut waves: Vec<Vec<(usize, usize)>> = Vec::new();
    for w in keys.windows(2) {
        let (a, b) = (w[0], w[1]);
        for f in a + 1..b {
            // From the nearer key; ties go left.
            let (wave, from) = if f - a <= b - f { (f - a, f - 1) } else { (b - f, f + 1) };
            if waves.len() < wave {
                waves.resize(wave, Vec::new());
            }
            waves[wave - 1].push((f, from));
        }
    }
    Schedule { keys, waves }
}

/// Whether a marker RMS `rms` is far above the `typical` one of its neighbours: by half as much
/// again and 3 mm (noise and a marker more or less move it by less; a wrong basin by more, e.g.
/// 37–45 mm against 15 mm on a running trial).
pub fn far_above(rms: f64, typical: f64) -> bool {
    rms > 1.5 * typical + 0.003
}

/// The median marker RMS of the solved, unflagged frames within [`SPACING`] of `f` (not `f`).
fn typical_rms(frames: &[Solution], f: usize) -> Option<f64> {
    let lo = f.saturating_sub(SPACING);
    let hi = (f + SPACING + 1).min(frames.len());
    let mut v: Vec<f64> = (lo..hi).filter(|&g| g != f && frames[g].flag.is_none()).map(|g| frames[g].rms).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Solves `all` by the schedule above with `solver`: keys with `cold` from `start_of`, the rest
/// with `warm` from a solved neighbour (cold from `start_of` where that neighbour is flagged).
/// `progress(frames)` is called after each batch with the frames it finished.
pub async fn solve<S: FrameSolver>(
    solver: &S,
    ik: &IkModel,
    cold: &Config,
    warm: &Config,
    all: &[Targets],
    start_of: &dyn Fn(&Targets) -> State,
    mut progress: impl FnMut(usize),
) -> Result<Vec<Solution>, FitError> {
    let n = all.len();
    let plan = schedule(n, SPACING);
    let mut frames: Vec<Option<Solution>> = vec![None; n];
    let keys: Vec<Problem> = plan.keys.iter().map(|&f| (all[f].clone(), start_of(&all[f]))).collect();
    let sols = solver.solve(ik, cold, &keys).await?;
    place(&mut frames, &plan.keys, sols)?;
    progress(plan.keys.len());
    for wave in &plan.waves {
        let (mut wf, mut wp, mut cf, mut cp) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &(f, from) in wave {
            match frames[from].as_ref().filter(|s| s.flag.is_none()) {
                Some(s) => {
                    wf.push(f);
                    wp.push((all[f].clone(), s.state.clone()));
                }
                None => {
                    cf.push(f);
                    cp.push((all[f].clone(), start_of(&all[f])));
                }
            }
        }
        if !wp.is_empty() {
            let sols = solver.solve(ik, warm, &wp).await?;
            place(&mut frames, &wf, sols)?;
        }
        if !cp.is_empty() {
            let sols = solver.solve(ik, cold, &cp).await?;
            place(&mut frames, &cf, sols)?;
        }
        progress(wave.len());
    }
    let mut frames: Vec<Solution> =
        frames.into_iter().enumerate().map(|(f, s)| s.ok_or(FitError::NoSolution(f))).collect::<Result<_, _>>()?;
    repair(solver, ik, warm, all, &mut frames).await?;
    Ok(frames)
}

fn place(frames: &mut [Option<Solution>], at: &[usize], sols: Vec<Solution>) -> Result<(), FitError> {
    if sols.len() != at.len() {
        return Err(FitError::NoSolution(sols.len()));
    }
    for (&f, s) in at.iter().zip(sols) {
        frames[f] = Some(s);
    }
    Ok(())
}

/// The frames far above their neighbours' RMS.
fn outliers(frames: &[Solution]) -> Vec<(usize, f64)> {
    (0..frames.len())
        .filter(|&f| frames[f].flag.is_none())
        .filter_map(|f| typical_rms(frames, f).filter(|&t| far_above(frames[f].rms, t)).map(|t| (f, t)))
        .collect()
}

/// Step 3 of the module docs.
async fn repair<S: FrameSolver>(
    solver: &S,
    ik: &IkModel,
    warm: &Config,
    all: &[Targets],
    frames: &mut [Solution],
) -> Result<(), FitError> {
    let n = frames.len();
    for _ in 0..REPAIR_PASSES {
        let bad = outliers(frames);
        let mut at = Vec::new();
        let mut problems = Vec::new();
        for &(f, _) in &bad {
            for g in [f.wrapping_sub(1), f + 1] {
                // From a neighbour that is not itself an outlier (a run's edges first).
                if g < n && frames[g].flag.is_none() && !bad.iter().any(|&(b, _)| b == g) {
                    at.push(f);
                    problems.push((all[f].clone(), frames[g].state.clone()));
                }
            }
        }
        if problems.is_empty() {
            break;
        }
        let sols = solver.solve(ik, warm, &problems).await?;
        if sols.len() != problems.len() {
            return Err(FitError::NoSolution(sols.len()));
        }
        let mut improved = false;
        for (f, s) in at.into_iter().zip(sols) {
            if s.flag.is_none() && s.cost < frames[f].cost {
                frames[f] = s;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    for (f, typical) in outliers(frames) {
        frames[f].flag = Some(format!(
            "marker RMS {:.1} mm is far above its neighbours' {:.1} mm, also when solved from them",
            frames[f].rms * 1e3,
            typical * 1e3
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::Solved;

    /// A stand-in solver with two basins: an answer keeps its start's basin (`qpos[0]` > 0.5:
    /// the wrong one, 40 mm; else 15 mm), and a frame whose first weight is 7 is 40 mm in any.
    struct Basins;

    impl FrameSolver for Basins {
        fn batched(&self) -> bool {
            true
        }

        async fn solve(&self, _: &IkModel, _: &Config, problems: &[Problem]) -> Solved {
            Ok(problems
                .iter()
                .map(|(t, s)| {
                    let rms = if s.qpos[0] > 0.5 || t.weights[0] == 7.0 { 0.040 } else { 0.015 };
                    Solution {
                        state: s.clone(),
                        cost: rms * rms,
                        marker_cost: rms * rms,
                        rms,
                        residuals: vec![rms],
                        accepted: vec![1],
                        used_markers: 10,
                        flag: None,
                    }
                })
                .collect())
        }
    }

    #[test]
    fn a_key_in_a_wrong_basin_is_repaired_from_its_neighbours_and_a_hopeless_frame_flagged() {
        let ik = IkModel::b3d99();
        let n = 40;
        let mut all = vec![Targets { positions: vec![[0.0; 3]], weights: vec![1.0] }; n];
        all[29].weights[0] = 7.0;
        // The key at frame 16 starts in the wrong basin, and so do the waves it seeds.
        let start = |t: &Targets| State {
            qpos: vec![if t.weights[0] == 2.0 { 1.0 } else { 0.0 }],
            delta: vec![],
            offsets: vec![],
        };
        all[16].weights[0] = 2.0;
        let mut done = 0;
        let cfg = Config::warm();
        let sols = crate::lm::run_ready(solve(&Basins, &ik, &cfg, &cfg, &all, &start, |k| done += k)).unwrap();
        assert_eq!((sols.len(), done), (n, n));
        for (f, s) in sols.iter().enumerate() {
            if f == 29 {
                assert!(s.flag.as_deref().is_some_and(|m| m.contains("far above")), "{:?}", s.flag);
            } else {
                assert!(s.flag.is_none() && s.rms < 0.02, "frame {f}: {} mm, {:?}", s.rms * 1e3, s.flag);
            }
        }
    }

    #[test]
    fn every_frame_is_solved_once_from_a_frame_solved_before_it() {
        for n in [1usize, 2, 7, 8, 9, 17, 40, 301] {
            let s = schedule(n, SPACING);
            let mut when = vec![None; n];
            for &k in &s.keys {
                assert!(when[k].replace(0).is_none(), "n {n}: key {k} twice");
            }
            for (i, w) in s.waves.iter().enumerate() {
                for &(f, from) in w {
                    assert!(from.abs_diff(f) == 1, "n {n}: {f} from {from}");
                    assert!(when[from].is_some_and(|t| t <= i), "n {n}: {from} not solved before wave {i}");
                    assert!(when[f].replace(i + 1).is_none(), "n {n}: frame {f} twice");
                }
            }
            assert!(when.iter().all(Option::is_some), "n {n}: a frame left out");
            assert!(s.waves.len() <= SPACING / 2, "n {n}: {} waves", s.waves.len());
        }
        assert_eq!(schedule(0, SPACING), Schedule { keys: vec![], waves: vec![] });
    }

    #[test]
    fn far_above_needs_both_a_ratio_and_millimetres() {
        assert!(far_above(0.040, 0.015));
        assert!(!far_above(0.016, 0.010));
        assert!(!far_above(0.0035, 0.0005));
    }
}
