//! Marker-based IK for whole trajectories (`b3d-wgpu fit`): a marker set (the built-in MoVi
//! set or a lab's, e.g. imported from OpenSim), name matching of the file's columns against it,
//! a robust root start, shared subject scale (default) or per-frame scale, warm-started frame
//! to frame, and the outputs (OpenSim `.mot`, JSON; the root crate draws the waveform PNG).
//!
//! The solver is the staged Levenberg–Marquardt of [`crate::lm`]: its f64 CPU reference
//! ([`fit_trajectory`]), or any [`FrameSolver`] through [`fit_trajectory_async`] (the browser
//! build awaits the batched GPU solver's read-back there, which cannot block).

pub mod example;
pub mod gaps;
pub mod observability;
pub mod observe;
mod output;
pub mod placement;
pub mod root;
pub mod setup;
pub mod smooth;
pub mod solver_choice;
pub mod temporal;
pub mod waves;

pub use gaps::{rms_outliers, used_markers};
pub use output::{
    json_text, mot_columns, mot_columns_with, mot_text, opensim_angles, opensim_names, stage_mot, stage_outputs,
    write_outputs, MotStyle,
};

use std::cell::RefCell;
use std::future::Future;
use std::rc::Rc;

use b3d_engine::Gpu;

use crate::lm::gpu::GpuSolver;
use crate::lm::{self, shared, Config, IkModel, Solution, State, Targets};
use crate::markerset::{MarkerSet, MarkerSetError};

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
    /// Every marker matched to the set is missing (or zero-filled) in every frame.
    #[error("every marker matched to the marker set is missing or (0,0,0) in every frame (file markers: {0})")]
    NoData(String),
    /// The solver refused its input.
    #[error(transparent)]
    Solver(#[from] lm::LmError),
    /// A coordinate prior could not be built.
    #[error(transparent)]
    Prior(#[from] lm::PriorError),
    /// A solver returned no solution for a frame.
    #[error("the solver returned no solution for frame {0}")]
    NoSolution(usize),
    /// The GPU solver failed.
    #[error(transparent)]
    GpuSolver(#[from] lm::gpu::GpuLmError),
    /// The static-trial placement cannot run.
    #[error("static trial: {0}")]
    Placement(String),
    /// A coordinate task or lock of the OpenSim setup was refused.
    #[error(transparent)]
    Coordinates(#[from] setup::SetupError),
    /// The temporal refinement refused its input.
    #[error(transparent)]
    Temporal(#[from] lm::temporal::TemporalError),
    /// The angle filter could not run (`--filter-angles`).
    #[error("angle filter: {0}")]
    Filter(#[from] crate::filter::FilterError),
    /// Writing an output failed.
    #[error("{file}: {msg}")]
    Write {
        /// The file.
        file: std::path::PathBuf,
        /// What went wrong.
        msg: String,
    },
}

impl From<crate::io::WriteError> for FitError {
    fn from(e: crate::io::WriteError) -> Self {
        FitError::Write { file: e.file, msg: e.source.to_string() }
    }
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
    /// Layout and sign conventions of the `.mot` columns.
    pub mot: MotStyle,
    /// Hold coordinates the markers do not determine at neutral, couple indistinguishable
    /// ones and pull weak ones toward neutral ([`observe`]); `false` fits every coordinate
    /// freely, as if the markers determined them all.
    pub hold_undetermined: bool,
    /// Scales and marker offsets from a static trial, frozen for the trial (replaces the
    /// shared-scale fit; [`placement`]).
    pub placement: Option<placement::Placement>,
    /// OpenSim coordinate tasks and locked coordinates ([`setup`]).
    pub coordinates: setup::CoordinateSetup,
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
            hold_undetermined: true,
            placement: None,
            coordinates: setup::CoordinateSetup::default(),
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
    /// B3D-99 body each marker rides on (which coordinates the markers can move).
    pub marker_bodies: Vec<usize>,
    /// Layout and sign conventions of the `.mot` columns.
    pub mot: MotStyle,
    /// What the markers determine of each coordinate and what the fit did with it.
    pub observability: observe::Observability,
    /// The static-trial placement, when the fit had one.
    pub placement: Option<placement::PlacementFit>,
    /// What a lab should know about this fit (dropped markers, held coordinates, setup items
    /// ignored, suspicious frames), one sentence each; the CLI prints them, the JSON keeps them.
    pub notes: Vec<String>,
    /// The marker file's metadata ([`MarkerTrajectory::meta`]: a C3D's events and analog
    /// summary), written to the JSON under `c3d`.
    pub meta: Option<Box<crate::markers::C3dMeta>>,
}

/// Targets of frame `f` in marker-set order (missing = NaN, weight 0; else the set's weight).
fn targets(map: &NameMap, traj: &MarkerTrajectory, f: usize, set_weights: &[f64]) -> Targets {
    let positions = map.reorder(&traj.frames[f]);
    let weights = positions
        .iter()
        .zip(set_weights)
        .map(|(p, w)| if p.iter().all(|v| v.is_finite()) { *w } else { 0.0 })
        .collect();
    Targets { positions, weights }
}

/// One per-frame problem: the frame's targets and the state the solver starts from.
pub type Problem = (Targets, State);

/// Solves the per-frame problems of a fit (async so a GPU read-back can be awaited in the browser).
pub trait FrameSolver {
    /// Solve every `(targets, start)` problem with the schedule `cfg`.
    fn solve(&self, ik: &IkModel, cfg: &Config, problems: &[Problem]) -> impl Future<Output = Solved>;

    /// Whether the solver wants many frames per batch (key frames cold, then their neighbours
    /// warm in waves: [`waves`]) rather than one at a time, each warm from the one before.
    fn batched(&self) -> bool {
        false
    }
}

/// What a [`FrameSolver`] returns: one solution per problem, in order.
pub type Solved = Result<Vec<Solution>, FitError>;

/// Any [`FrameSolver`] that awaits `pause()` before each of its solves: the browser build hands
/// the event loop back to the page there, so progress is drawn and the tab stays responsive.
pub struct Yielding<'a, S, P> {
    inner: &'a S,
    pause: P,
}

impl<'a, S, P> Yielding<'a, S, P> {
    /// `inner`, pausing with `pause` before each solve.
    pub fn new(inner: &'a S, pause: P) -> Self {
        Yielding { inner, pause }
    }
}

impl<S: FrameSolver, P: Fn() -> F, F: Future<Output = ()>> FrameSolver for Yielding<'_, S, P> {
    fn batched(&self) -> bool {
        self.inner.batched()
    }

    async fn solve(&self, ik: &IkModel, cfg: &Config, problems: &[Problem]) -> Solved {
        (self.pause)().await;
        self.inner.solve(ik, cfg, problems).await
    }
}

/// The f64 CPU reference ([`crate::lm::solve`]), one problem after the other.
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuSolver;

impl FrameSolver for CpuSolver {
    async fn solve(&self, ik: &IkModel, cfg: &Config, problems: &[Problem]) -> Solved {
        problems.iter().map(|(t, s)| lm::solve(ik, cfg, t, s).map_err(FitError::from)).collect()
    }
}

/// f64 LM iterations that refine each GPU solution by default (see [`GpuFrameSolver`]).
///
/// Measured on `data/walk.trc` against the default CPU fit (tests/fit_gpu.rs, lavapipe): the
/// f32 answers alone are within 0.34° on every OpenSim coordinate (forearm pronation the
/// worst, elbows and wrists 0.08°, legs and pelvis 0.01°) but jitter more in the arms (median
/// second difference of elbow flexion 0.069° vs the CPU's 0.024°); polished, 0.08° at worst
/// and as smooth as the CPU. The polish is CPU time: in a release build ≈ 70 ms/frame, 13 %
/// of a GPU fit on lavapipe (benches/RESULTS.md; 60 % in the unoptimised test build).
/// [`GpuFrameSolver::with_polish`]`(0)` turns it off.
pub const POLISH_ITERATIONS: usize = 100;

/// The batched GPU solver behind [`FrameSolver`], each answer refined by
/// [`POLISH_ITERATIONS`] f64 iterations of the schedule's last stage on the CPU; one
/// [`GpuSolver`] per schedule, built on first use (its tables depend on the stages).
pub struct GpuFrameSolver {
    gpu: Gpu,
    solvers: RefCell<Vec<(Config, Rc<GpuSolver>)>>,
    polish: usize,
}

impl GpuFrameSolver {
    /// A solver on `gpu` for the fits of one marker set.
    pub fn new(gpu: &Gpu) -> Self {
        GpuFrameSolver { gpu: gpu.clone(), solvers: RefCell::new(Vec::new()), polish: POLISH_ITERATIONS }
    }

    /// The same with `iterations` f64 polish iterations per answer (0: the f32 answers as
    /// they are).
    pub fn with_polish(self, iterations: usize) -> Self {
        GpuFrameSolver { polish: iterations, ..self }
    }

    fn for_config(&self, ik: &IkModel, cfg: &Config) -> Result<Rc<GpuSolver>, FitError> {
        // Each fit builds its own model (marker set, held coordinates, priors): match it too.
        if let Some((_, s)) = self.solvers.borrow().iter().find(|(c, s)| c == cfg && s.ik() == ik) {
            return Ok(s.clone());
        }
        let s = Rc::new(GpuSolver::new(&self.gpu, ik, cfg)?);
        self.solvers.borrow_mut().push((cfg.clone(), s.clone()));
        Ok(s)
    }
}

impl FrameSolver for GpuFrameSolver {
    fn batched(&self) -> bool {
        true
    }

    async fn solve(&self, ik: &IkModel, cfg: &Config, problems: &[Problem]) -> Solved {
        let s = self.for_config(ik, cfg)?;
        let sols = s.solve_async(&self.gpu, problems).await?;
        // f32 leaves the end point to the device's rounding (lavapipe and SwiftShader ended
        // 0.1–0.5° apart on the example); f64 iterations of the last stage from the GPU's answer
        // narrow that (hips, knees, ankles ≤ 0.3°; one elbow frame 0.9°) but do not remove it
        // along the fit's flat directions.
        let Some(last) = cfg.stages.last() else { return Ok(sols) };
        // Started near the minimum: light damping, and no early stop (the last, tiny steps are
        // the ones along the flat directions that f32 left where its rounding put them).
        if self.polish == 0 {
            return Ok(sols);
        }
        let polish = Config {
            stages: vec![lm::Stage { iterations: self.polish, ..*last }],
            damping: 1e-3,
            tolerance: 0.0,
            ..cfg.clone()
        };
        sols.into_iter()
            .zip(problems)
            .map(|(g, (t, _))| {
                if g.flag.is_some() {
                    return Ok(g);
                }
                let mut p = lm::solve(ik, &polish, t, &g.state)?;
                p.accepted = g.accepted.iter().chain(&p.accepted).copied().collect();
                Ok(p)
            })
            .collect()
    }
}

/// Fit B3D-99 through `opts.markerset` to every frame of `traj` with the CPU solver;
/// `progress(done, total)` is called after each frame.
pub fn fit_trajectory(
    traj: &MarkerTrajectory,
    opts: &FitOptions,
    progress: impl FnMut(usize, usize),
) -> Result<FitResult, FitError> {
    lm::run_ready(fit_trajectory_async(traj, opts, &CpuSolver, progress))
}

/// [`fit_trajectory`] with the pose solves (those of the shared-subject E-step included; its
/// M-step stays on the f64 CPU path) done by `solver`: frame after frame, warm from the previous
/// one, or with a batched solver in the waves of [`waves`] (key frames cold, every other frame
/// warm from a solved neighbour).
pub async fn fit_trajectory_async(
    traj: &MarkerTrajectory,
    opts: &FitOptions,
    solver: &impl FrameSolver,
    mut progress: impl FnMut(usize, usize),
) -> Result<FitResult, FitError> {
    if traj.is_empty() {
        return Err(FitError::Empty);
    }
    let mut ik = opts.markerset.ik_model()?;
    let mut notes = opts.coordinates.apply(&mut ik)?;
    let map = crate::markers::names::map_names(&traj.names, &opts.markerset.names());
    if map.matched() == 0 {
        let names: Vec<String> = traj.names.iter().map(|n| crate::text::sanitize(n)).collect();
        return Err(FitError::NoMarkers(names.join(", ")));
    }
    // Zero-filled samples are gaps; a marker missing throughout is dropped (gaps.rs).
    let prepared = gaps::prepare(traj, &map, &opts.markerset.names())?;
    let traj = &*prepared.traj;
    let mut set_weights = opts.markerset.weights();
    for &k in &prepared.dropped {
        set_weights[k] = 0.0;
    }
    let all: Vec<Targets> = (0..traj.len()).map(|f| targets(&map, traj, f, &set_weights)).collect();
    let observability = if opts.hold_undetermined {
        let obs = observe::analyse(&ik, &observe::observed(&all));
        observe::apply(&mut ik, &obs)?;
        notes.extend(obs.notes());
        obs
    } else {
        observe::Observability::default()
    };
    let ik = ik;
    let start_of = |t: &Targets| root::initialise(&ik, t);
    let n = all.len();
    let total = n + if opts.shared_scale && opts.placement.is_none() { opts.scale_frames.min(n) } else { 0 };
    let mut done = 0;
    let placed = match &opts.placement {
        Some(p) => Some(placement::fit_static(&ik, &opts.markerset, &opts.cold, p, &all)?),
        None => None,
    };
    let shared = if let Some(p) = &placed {
        notes.extend(p.notes.iter().cloned());
        Some(p.shared.clone())
    } else if opts.shared_scale {
        // Evenly spaced frames with the most markers carry the subject's proportions.
        let k = opts.scale_frames.clamp(1, n);
        let picks: Vec<usize> = (0..k).map(|i| i * n / k).collect();
        let frames: Vec<(State, &Targets)> = picks.iter().map(|&f| (start_of(&all[f]), &all[f])).collect();
        let (s, _) =
            shared::fit_subject_batched(&ik, &opts.cold, &frames, opts.rounds, async |c: &Config, p: &[Problem]| {
                solver.solve(&ik, c, p).await
            })
            .await?;
        done += k;
        progress(done, total);
        Some(s)
    } else {
        None
    };
    let cold = if shared.is_some() { shared::pose_only(&opts.cold) } else { opts.cold.clone() };
    let warm = if shared.is_some() { shared::pose_only(&opts.warm) } else { opts.warm.clone() };
    let with_shared = |mut start: State| {
        if let Some(s) = &shared {
            start.delta.clone_from(&s.delta);
            start.offsets.clone_from(&s.offsets);
        }
        start
    };
    let mut frames: Vec<Solution> = Vec::with_capacity(n);
    if solver.batched() {
        // Keys cold, the rest warm from a solved neighbour in waves (see waves.rs).
        let start = |t: &Targets| with_shared(start_of(t));
        frames = waves::solve(solver, &ik, &cold, &warm, &all, &start, |k| {
            done += k;
            progress(done, total);
        })
        .await?;
    } else {
        for t in &all {
            // Video mode: warm from the previous frame unless it failed; cold (rigid root fit) else.
            let prev = frames.last().filter(|s| s.flag.is_none());
            let (start, cfg) = match prev {
                Some(p) => (p.state.clone(), &warm),
                None => (start_of(t), &cold),
            };
            let sol = solver
                .solve(&ik, cfg, &[(t.clone(), with_shared(start))])
                .await?
                .pop()
                .ok_or(FitError::NoSolution(frames.len()))?;
            frames.push(sol);
            done += 1;
            progress(done, total);
        }
    }
    for sol in &mut frames {
        // Non-finite numbers are never written as if they were a fit (issue 22: 1e308 mm
        // coordinates gave NaN costs and 306-digit translations, unflagged).
        let (st, head) = (&sol.state, [sol.cost, sol.rms]);
        let mut values = head.iter().chain(&st.qpos).chain(&st.delta).chain(&st.offsets);
        if let Some(bad) = values.find(|v| !v.is_finite()).filter(|_| sol.flag.is_none()) {
            sol.flag = Some(format!("the solution is not finite ({bad}): the frame's values are not a fit"));
        }
        if sol.flag.is_none() && sol.used_markers < 4 {
            sol.flag = Some(format!("only {} markers: the pose is underdetermined", sol.used_markers));
        }
    }
    // Data first (gaps), then what the fit decided (setup, coordinates, placement), then frames.
    let notes: Vec<String> =
        prepared.notes.into_iter().chain(notes).chain(gaps::outlier_note(&frames, &traj.times)).collect();
    Ok(FitResult {
        times: traj.times.clone(),
        frames,
        shared,
        names: map,
        marker_names: opts.markerset.names(),
        marker_sites: ik.marker_sites.clone(),
        marker_bodies: ik.marker_sites.iter().map(|&s| ik.model.sites[s].body).collect(),
        mot: opts.mot,
        observability,
        placement: placed,
        notes,
        meta: traj.meta.clone(),
    })
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;

    use super::*;

    /// The CPU solver asking for batches, as the GPU one does (no GPU needed).
    struct BatchedCpu;

    impl FrameSolver for BatchedCpu {
        fn batched(&self) -> bool {
            true
        }

        async fn solve(&self, ik: &IkModel, cfg: &Config, problems: &[Problem]) -> Solved {
            CpuSolver.solve(ik, cfg, problems).await
        }
    }

    #[test]
    fn yielding_pauses_before_each_solve_and_keeps_the_inner_solver_s_mode() {
        let ik = MarkerSet::movi().ik_model().unwrap();
        let pauses = Cell::new(0);
        let pause = || {
            pauses.set(pauses.get() + 1);
            std::future::ready(())
        };
        let cpu = Yielding::new(&CpuSolver, pause);
        assert!(!cpu.batched());
        assert!(Yielding::new(&BatchedCpu, pause).batched());
        // The neutral model's own markers: a solved problem, so the solves are quick.
        let start = ik.neutral();
        let out = crate::fk::forward(&ik.model, &start.qpos, &Default::default()).unwrap();
        let positions = ik.marker_sites.iter().map(|&s| out.site_xpos[s]).collect();
        let t = Targets { positions, weights: vec![1.0; ik.nmarkers()] };
        let problems = vec![(t.clone(), start.clone()), (t, start)];
        for k in 1..=2 {
            let sols = lm::run_ready(cpu.solve(&ik, &Config::warm(), &problems)).unwrap();
            assert_eq!((sols.len(), pauses.get()), (2, k));
        }
    }
}
