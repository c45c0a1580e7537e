//! Marker-based IK for whole trajectories (`b3d-wgpu fit`): a marker set (the built-in MoVi
//! set or a lab's, e.g. imported from OpenSim), name matching of the file's columns against it,
//! a robust root start, shared subject scale (default) or per-frame scale, warm-started frame
//! to frame, and the outputs (OpenSim `.mot`, JSON, waveform PNG).
//!
//! The solver is the staged Levenberg–Marquardt of `b3d_ik::lm` (its f64 CPU reference; the
//! batched GPU solver will take its place behind the same call).

pub mod example;
mod output;
mod root;

pub use output::{mot_columns, opensim_angles, opensim_names, write_outputs, MotStyle};

use b3d_ik::lm::{self, shared, Config, Solution, State, Targets};
use b3d_ik::markerset::{MarkerSet, MarkerSetError};

use crate::markers::{names::NameMap, MarkerTrajectory};

/// Errors of a trajectory fit.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// No file marker matched a marker of the set.
    #[error("no marker of the file matches a name of the marker set ({0})")]
    NoMarkers(String),
    /// The marker set cannot be fitted.
    #[error(transparent)]
    MarkerSet(#[from] MarkerSetError),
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
    /// The markers the file's columns are matched against (default: the built-in MoVi set).
    pub markerset: MarkerSet,
    /// Sign conventions of the OpenSim-named `.mot` columns.
    pub mot: MotStyle,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            shared_scale: true,
            cold: Config::cold(),
            warm: Config::warm(),
            scale_frames: 8,
            rounds: 2,
            markerset: MarkerSet::movi(),
            mot: MotStyle::default(),
        }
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
    /// How file markers were matched to the set's.
    pub names: NameMap,
    /// The set's marker names, in the order of the solutions' residuals.
    pub marker_names: Vec<String>,
    /// Site index of each marker in the fitted model.
    pub marker_sites: Vec<usize>,
    /// Sign conventions of the OpenSim-named `.mot` columns.
    pub mot: MotStyle,
}

/// Targets of frame `f` in marker-set order (missing = NaN, weight 0; else the set's weight).
fn targets(map: &NameMap, traj: &MarkerTrajectory, f: usize, set_weights: &[f64]) -> Targets {
    let positions = map.reorder(&traj.frames[f]);
    let weights = positions.iter().zip(set_weights).map(|(p, w)| if p.iter().all(|v| v.is_finite()) { *w } else { 0.0 }).collect();
    Targets { positions, weights }
}

/// Fit B3D-99 through `opts.markerset` to every frame of `traj`; `progress(done, total)` is
/// called after each frame.
pub fn fit_trajectory(traj: &MarkerTrajectory, opts: &FitOptions, mut progress: impl FnMut(usize, usize)) -> Result<FitResult, FitError> {
    if traj.is_empty() {
        return Err(FitError::Empty);
    }
    let ik = opts.markerset.ik_model()?;
    let map = crate::markers::names::map_names(&traj.names, &opts.markerset.names());
    if map.matched() == 0 {
        return Err(FitError::NoMarkers(traj.names.join(", ")));
    }
    let set_weights = opts.markerset.weights();
    let all: Vec<Targets> = (0..traj.len()).map(|f| targets(&map, traj, f, &set_weights)).collect();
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
    for t in &all {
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
        done += 1;
        progress(done, total);
    }
    Ok(FitResult {
        times: traj.times.clone(),
        frames,
        shared,
        names: map,
        marker_names: opts.markerset.names(),
        marker_sites: ik.marker_sites.clone(),
        mot: opts.mot,
    })
}
