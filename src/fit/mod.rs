//! Marker-based IK for whole trajectories (`b3d-wgpu fit`): name matching, a robust root start,
//! shared subject scale (default) or per-frame scale, warm-started frame to frame, and the
//! outputs (OpenSim `.mot`, JSON, waveform PNG).
//!
//! The solver is the staged Levenberg–Marquardt of `b3d_ik::lm` (its f64 CPU reference; the
//! batched GPU solver will take its place behind the same call).

pub mod example;
mod output;
mod root;

pub use output::{mot_columns, write_outputs};

use b3d_ik::lm::{self, shared, Config, IkModel, Solution, State, Targets};

use crate::markers::{names::NameMap, MarkerTrajectory};

/// Errors of a trajectory fit.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// No file marker matched a B3D-99 marker.
    #[error("no marker of the file matches a B3D-99 marker name ({0})")]
    NoMarkers(String),
    /// The trajectory has no frames.
    #[error("the trajectory has no frames")]
    Empty,
    /// The solver refused its input.
    #[error(transparent)]
    Solver(#[from] lm::LmError),
    /// Writing an output failed.
    #[error("{file}: {msg}")]
    Write {
        /// The file.
        file: std::path::PathBuf,
        /// What went wrong.
        msg: String,
    },
}

/// How to fit.
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// One set of scales and offsets for the whole file (the paper's subject mode).
    pub shared_scale: bool,
    /// Schedule of a cold start (neutral pose after the rigid root fit).
    pub cold: Config,
    /// Schedule of a warm start (from the previous frame).
    pub warm: Config,
    /// Frames used to fit the shared scale (evenly spaced).
    pub scale_frames: usize,
    /// E/M rounds of the shared-scale fit.
    pub rounds: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions { shared_scale: true, cold: Config::cold(), warm: Config::warm(), scale_frames: 8, rounds: 2 }
    }
}

/// A fitted trajectory.
#[derive(Debug, Clone)]
pub struct FitResult {
    /// Frame times (s).
    pub times: Vec<f64>,
    /// Per-frame solutions (qpos, scale deltas, offsets, residuals, flags).
    pub frames: Vec<Solution>,
    /// The shared scale and offsets, in shared mode.
    pub shared: Option<shared::Shared>,
    /// How file markers were matched to B3D-99's.
    pub names: NameMap,
}

/// Targets of frame `f` in B3D-99 marker order (missing = NaN, weight 0).
fn targets(map: &NameMap, traj: &MarkerTrajectory, f: usize) -> Targets {
    let positions = map.reorder(&traj.frames[f]);
    let weights = positions.iter().map(|p| if p.iter().all(|v| v.is_finite()) { 1.0 } else { 0.0 }).collect();
    Targets { positions, weights }
}

/// Fit B3D-99 to every frame of `traj`; `progress(done, total)` is called after each frame.
pub fn fit_trajectory(traj: &MarkerTrajectory, opts: &FitOptions, mut progress: impl FnMut(usize, usize)) -> Result<FitResult, FitError> {
    if traj.is_empty() {
        return Err(FitError::Empty);
    }
    let ik = IkModel::b3d99();
    let map = crate::markers::names::map_b3d99(&traj.names);
    if map.matched() == 0 {
        return Err(FitError::NoMarkers(traj.names.join(", ")));
    }
    let all: Vec<Targets> = (0..traj.len()).map(|f| targets(&map, traj, f)).collect();
    let start_of = |t: &Targets| root::initialise(&ik, t);
    let n = all.len();
    let total = n + if opts.shared_scale { opts.scale_frames.min(n) } else { 0 };
    let mut done = 0;
    let shared = if opts.shared_scale {
        // Evenly spaced frames with the most markers carry the subject's proportions.
        let k = opts.scale_frames.clamp(1, n);
        let picks: Vec<usize> = (0..k).map(|i| i * n / k).collect();
        let frames: Vec<(State, &Targets)> = picks.iter().map(|&f| (start_of(&all[f]), &all[f])).collect();
        let (s, _) = shared::fit_subject(&ik, &opts.cold, &frames, opts.rounds)?;
        done += k;
        progress(done, total);
        Some(s)
    } else {
        None
    };
    let cold = if shared.is_some() { shared::pose_only(&opts.cold) } else { opts.cold.clone() };
    let warm = if shared.is_some() { shared::pose_only(&opts.warm) } else { opts.warm.clone() };
    let mut frames: Vec<Solution> = Vec::with_capacity(n);
    for (f, t) in all.iter().enumerate() {
        // Video mode: warm from the previous frame unless it failed; cold (rigid root fit) else.
        let prev = frames.last().filter(|s| s.flag.is_none());
        let (mut start, cfg) = match prev {
            Some(p) => (p.state.clone(), &warm),
            None => (start_of(t), &cold),
        };
        if let Some(s) = &shared {
            start.delta.clone_from(&s.delta);
            start.offsets.clone_from(&s.offsets);
        }
        let mut sol = lm::solve(&ik, cfg, t, &start)?;
        if sol.flag.is_none() && sol.used_markers < 4 {
            sol.flag = Some(format!("only {} markers: the pose is underdetermined", sol.used_markers));
        }
        frames.push(sol);
        let _ = f;
        done += 1;
        progress(done, total);
    }
    Ok(FitResult { times: traj.times.clone(), frames, shared, names: map })
}
