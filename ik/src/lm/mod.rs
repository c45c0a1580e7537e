//! Staged Levenberg–Marquardt inverse kinematics (the B3D paper, Methods and Appendix A.8):
//! fit pose, scale-group deltas and marker offsets of a body model to observed markers.
//!
//! Objective, as a sum of squared residuals:
//! - markers: `√w_k · (site_k(q, δ, o) − t_k)` over the markers with a finite target and
//!   weight > 0 (others are masked out, never propagated);
//! - scale prior `√w_scale · δ_g`, offset prior `√w_offset · o_k`;
//! - joint limits: `√w_limit · violation` of each limited hinge/slide, and of each ball joint's
//!   rotation angle beyond its cone;
//! - the coordinate prior of the model ([`prior`]: coordinate tasks, coordinates held at a
//!   value or coupled in a ratio);
//! - locked DOFs (B3D-99's knee rotation and adduction) are held at their start value.
//!
//! Pose steps live in the tangent space (free and ball joints rotate by body-frame angular
//! increments and stay unit quaternions). Each LM step solves the damped normal equations
//! `(JᵀJ + λ·D) Δ = −Jᵀr` with Marquardt's diagonal D; offsets are eliminated first by a Schur
//! complement (each marker's offset touches only its own three residuals, and its block is a
//! multiple of the identity because the site Jacobian in the offset is a rotation).

pub mod band_pcg;
pub mod cpu;
pub mod gpu;
pub mod prior;
pub mod shared;
pub mod temporal;
#[cfg(not(target_arch = "wasm32"))]
pub mod temporal_gpu;

pub use cpu::{solve, IkModel, LmError};
pub use prior::{PosePrior, PriorEntry, PriorError};

/// Runs a future whose work never suspends (CPU solves behind an async API, such as
/// [`shared::fit_subject_batched`] with the CPU solver) by polling it once.
///
/// Such a future is ready on its first poll. One that is not (a GPU solver's read-back slipped
/// in, say) needs a real executor: it answers [`LmError::Suspended`] instead of spinning on
/// `Pending` forever, since nothing would ever wake it here.
pub fn run_ready<T, E: From<LmError>>(fut: impl std::future::Future<Output = Result<T, E>>) -> Result<T, E> {
    let mut fut = std::pin::pin!(fut);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    match fut.as_mut().poll(&mut cx) {
        std::task::Poll::Ready(r) => r,
        std::task::Poll::Pending => Err(LmError::Suspended.into()),
    }
}

/// Which unknowns a stage moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stage {
    /// LM iterations of the stage.
    pub iterations: usize,
    /// The free root joint.
    pub root: bool,
    /// All other unlocked joints except the hands.
    pub body: bool,
    /// Hand and finger joints (bodies in the hand scale groups).
    pub hands: bool,
    /// Scale-group deltas.
    pub scale: bool,
    /// Marker offsets.
    pub offsets: bool,
}

/// Solver settings; [`Config::cold`] and [`Config::warm`] are the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The stages, run in order.
    pub stages: Vec<Stage>,
    /// Initial damping λ of every stage.
    pub damping: f64,
    /// Weight of the scale prior (on δ²).
    pub w_scale: f64,
    /// Weight of the offset prior (on o², metres).
    pub w_offset: f64,
    /// Weight of joint-limit and ball-cone violations (radians or metres).
    pub w_limit: f64,
    /// Stop a stage early when the relative cost decrease of an accepted step is below this.
    pub tolerance: f64,
}

impl Config {
    fn staged(iters: [usize; 3]) -> Self {
        let stage = |iterations, root, body, scale, offsets| Stage {
            iterations,
            root,
            body,
            hands: body && offsets,
            scale,
            offsets,
        };
        Config {
            stages: vec![
                stage(iters[0], true, false, false, false),
                stage(iters[1], true, true, true, false),
                stage(iters[2], true, true, true, true),
            ],
            damping: 2.0,
            w_scale: 0.05,
            w_offset: 100.0,
            w_limit: 100.0,
            tolerance: 1e-10,
        }
    }

    /// Cold start from the neutral pose: 133 + 133 + 134 iterations.
    pub fn cold() -> Self {
        Self::staged([133, 133, 134])
    }

    /// Warm start from a prediction: 100 + 100 + 100 iterations.
    pub fn warm() -> Self {
        Self::staged([100, 100, 100])
    }

    /// The same schedule with `iterations[i]` iterations in stage `i` (stages beyond the list
    /// keep theirs).
    pub fn with_iterations(&self, iterations: &[usize]) -> Self {
        let mut out = self.clone();
        for (s, &n) in out.stages.iter_mut().zip(iterations) {
            s.iterations = n;
        }
        out
    }
}

/// Observed markers of one frame, in the model's marker order.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// Target positions (world, metres); NaN = missing.
    pub positions: Vec<[f64; 3]>,
    /// Confidence weights; 0 = ignore.
    pub weights: Vec<f64>,
}

impl Targets {
    /// The markers `state` puts on the model, each axis moved by `noise` metres times a roughly
    /// standard-normal draw ([`Rng::normal`], one triple per marker in marker order), all
    /// weighted 1: problems with a known answer for tests, benches and examples.
    ///
    /// [`Rng::normal`]: b3d_engine::rng::Rng::normal
    pub fn synthetic(
        ik: &IkModel,
        state: &State,
        noise: f64,
        rng: &mut b3d_engine::rng::Rng,
    ) -> Result<Targets, crate::fk::FkError> {
        let scales = ik.scale.body_scales(&state.delta)?;
        let offsets = (!state.offsets.is_empty()).then_some(state.offsets.as_slice());
        let out = crate::fk::forward(&ik.model, &state.qpos, &crate::fk::Params { scales: Some(&scales), offsets })?;
        let positions = ik
            .marker_sites
            .iter()
            .map(|&s| {
                let n = rng.normal(3);
                let x = out.site_xpos[s];
                [0, 1, 2].map(|k| x[k] + noise * n[k] as f64)
            })
            .collect();
        Ok(Targets { positions, weights: vec![1.0; ik.marker_sites.len()] })
    }
}

/// Model parameters of one problem.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Generalized coordinates (nq).
    pub qpos: Vec<f64>,
    /// Scale-group deltas.
    pub delta: Vec<f64>,
    /// Marker offsets in body frames (nsite × 3, metres).
    pub offsets: Vec<f64>,
}

/// Result of one problem.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// The fitted parameters.
    pub state: State,
    /// Final objective (sum of squared residuals, priors included).
    pub cost: f64,
    /// Final marker part of the objective.
    pub marker_cost: f64,
    /// Root-mean-square marker error over the used markers (metres).
    pub rms: f64,
    /// Per-marker distance to the target (metres); NaN where masked.
    pub residuals: Vec<f64>,
    /// Accepted steps per stage.
    pub accepted: Vec<usize>,
    /// Markers that entered the fit.
    pub used_markers: usize,
    /// Why the result should not be trusted, if so (e.g. no usable markers).
    pub flag: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ready_returns_a_ready_future_and_refuses_a_suspending_one() {
        assert_eq!(run_ready(async { Ok::<_, LmError>(7) }).unwrap(), 7);
        // A future that never completes: before, this polled forever.
        let r: Result<(), LmError> = run_ready(std::future::pending());
        assert!(matches!(r, Err(LmError::Suspended)), "{r:?}");
    }
}
