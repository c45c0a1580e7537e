//! Sequence refinement (issue 18): one subject over a trajectory, per-frame poses with ONE set
//! of scale-group deltas and marker offsets, and a temporal prior on every coordinate's
//! acceleration; the f64 CPU reference. See docs/fit.md ("Temporal refinement").
//!
//! Objective (sum of squares, metres² like the staged LM's):
//! - per frame, the LM's terms ([`super`]): weighted marker residuals, joint limits and ball
//!   cones, the coordinate prior of [`IkModel::prior`]; locked DOFs stay where they start;
//! - once for the sequence: the scale prior `w_scale · δ²` and offset prior `w_offset · o²`
//!   (as the shared-subject M-step counts them, [`super::shared`]);
//! - the temporal prior `w_acc · Σ_t ‖a_t‖²` over the interior frames of each window, per joint:
//!   `a_t = 2/(h₁+h₂) · (d(t,t+1)/h₂ − d(t−1,t)/h₁)` with the actual frame spacings h₁, h₂ (so
//!   uneven spacing and dropped frames give the physical acceleration), `d` the coordinate
//!   difference for hinges and slides and the free joint's translation, and for balls and the
//!   free rotation the relative rotation's log map `log(q_sᶜ q_u)` (body frame): rad/s² and m/s².
//!
//! Solver: damped Gauss–Newton (Marquardt) over all frames. The pose part of the normal matrix
//! is block-banded (a second difference couples t−1, t, t+1, so block bandwidth 2); the scale
//! deltas couple every frame and are a Schur complement: `B⁻¹` of the banded block by a
//! block-banded Cholesky applied to `[C | g]` (ng + 1 right-hand sides), then a dense ng × ng
//! solve. Offsets: each marker's offset enters its residuals linearly through the body rotation,
//! so its block is a multiple of the identity; but each offset is seen in every frame, and
//! eliminating it onto the poses would fill the banded matrix densely. So the offsets are
//! updated by an exact block step of their own (the per-marker closed form, which minimises the
//! objective over the offsets with poses and scales fixed) before each pose/scale step — a block
//! Gauss–Seidel that never increases the objective.
//!
//! Long sequences run in overlapping windows of [`TemporalOptions::window`] frames, each sharing
//! [`TemporalOptions::overlap`] frames with the next; a window keeps its middle (its first and
//! last `overlap / 2` frames go to the neighbours, except at the sequence's ends) so no seam
//! sits at a window's free edge. With several windows the shared parameters are fitted over all
//! frames between two window passes (the M-step of [`super::shared`], poses fixed).

// Blocks are walked by index over several arrays at once (rows, columns, frames).
#![allow(clippy::needless_range_loop)]

use super::band_pcg::{BandSystem, Columns};
use super::cpu::{ball_angle, cholesky_solve, normalize_quats, IkModel, LmError};
use super::{shared, Config, Solution, State, Targets};
use crate::fk::{self, integrate, Params};
use crate::mjcf::orient::quat_mul_wxyz;
use crate::mjcf::JointType;

/// Default weight of the temporal prior (metres² · s⁴ per rad², or s⁴ on a translation).
///
/// For a coordinate whose markers give it the information `I` (m²/rad²; ≈ 1 for a knee seen by
/// five markers 0.1–0.5 m away) the prior acts as a low-pass with gain `1 / (1 + (ω/ω_c)⁴)`,
/// `ω_c = (I / w_acc)^¼`: 5e-7 puts ω_c at ≈ 6 Hz for I = 1 (≈ 4 Hz for an elbow, I ≈ 0.2),
/// the cut-off labs use for gait, independent of the frame rate (30–240 Hz alike).
pub const W_ACC_DEFAULT: f64 = 5e-7;

/// Default PCG iterations per Gauss–Newton step of the GPU path (docs/fit.md, "GPU path"):
/// measured on B3D-99 at 100 Hz (`ik/tests/temporal_gpu.rs`), 30 reach the CPU path's objective
/// as closely as 60 at half the time.
pub const PCG_ITERATIONS: usize = 30;

/// With several windows: shared-parameter M-steps between window passes (so
/// `WINDOW_ROUNDS + 1` passes over the windows).
pub const WINDOW_ROUNDS: usize = 2;

/// Errors of the sequence refinement.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TemporalError {
    /// A frame's input was refused by the LM's checks.
    #[error(transparent)]
    Lm(#[from] LmError),
    /// Frame times must be finite and strictly increasing.
    #[error("frame times: time[{index}] = {value} s is not finite or not after the previous frame's")]
    Times {
        /// The frame.
        index: usize,
        /// Its time.
        value: f64,
    },
    /// An option is out of range.
    #[error("temporal options: {0}")]
    Options(String),
    /// The GPU's banded solve failed (the device's message).
    #[error("temporal refinement on the GPU: {0}")]
    Gpu(String),
}

/// Settings of [`refine`].
#[derive(Debug, Clone, PartialEq)]
pub struct TemporalOptions {
    /// Weight of the acceleration prior ([`W_ACC_DEFAULT`]).
    pub w_acc: f64,
    /// Gauss–Newton iterations per window pass.
    pub iterations: usize,
    /// Frames per window; a sequence no longer than this is solved in one piece.
    pub window: usize,
    /// Frames two neighbouring windows share (≥ 4, ≤ window − 2): the later window holds the
    /// first half at the earlier one's answer and solves the second half again.
    pub overlap: usize,
    /// The staged LM's settings whose weights the per-frame terms use (`w_scale`, `w_offset`,
    /// `w_limit`); its stages and damping are not used.
    pub lm: Config,
    /// Initial Marquardt damping λ (the staged LM's 2: a smaller start from the per-frame
    /// solutions converged to a worse minimum on the acceptance trial, ik/tests/temporal.rs).
    pub damping: f64,
    /// Stop when an accepted step lowers the objective by less than this fraction.
    pub tolerance: f64,
    /// Hold the shared scale deltas and offsets at the start's (e.g. a static-trial
    /// placement); only the poses move.
    pub fixed_shared: bool,
    /// PCG iterations per Gauss–Newton step of the GPU path (`super::temporal_gpu`,
    /// [`PCG_ITERATIONS`]); the CPU path solves exactly and ignores it.
    pub pcg_iterations: usize,
}

impl Default for TemporalOptions {
    fn default() -> Self {
        TemporalOptions {
            w_acc: W_ACC_DEFAULT,
            iterations: 20,
            window: 300,
            overlap: 40,
            lm: Config::warm(),
            damping: 2.0,
            tolerance: 1e-9,
            fixed_shared: false,
            pcg_iterations: PCG_ITERATIONS,
        }
    }
}

/// Result of [`refine`].
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// Per-frame solutions (each frame's LM objective, residuals, used markers, as the LM's).
    pub frames: Vec<Solution>,
    /// The shared scale-group deltas.
    pub delta: Vec<f64>,
    /// The shared marker offsets (nsite × 3).
    pub offsets: Vec<f64>,
    /// The sequence objective at the start.
    pub cost_before: f64,
    /// The sequence objective at the end.
    pub cost_after: f64,
    /// Accepted Gauss–Newton steps over all windows.
    pub accepted: usize,
}

/// One joint's part of the temporal prior: rotation (ball, free rotation) or vector
/// (hinge/slide: 1, free translation: 3) at `qadr`, with the stage columns of its DOFs.
#[derive(Debug, Clone)]
struct Group {
    rot: bool,
    qadr: usize,
    cols: Vec<Option<usize>>,
}

/// A problem over a window of frames.
struct Seq<'a> {
    ik: &'a IkModel,
    opts: &'a TemporalOptions,
    times: &'a [f64],
    targets: &'a [Targets],
    used: Vec<Vec<usize>>,
    dofs: Vec<usize>,
    groups: Vec<Group>,
    /// Whether the shared parameters move.
    shared: bool,
    /// Leading frames held fixed (a window's boundary from the window before).
    fixed: usize,
}

/// The unknowns of a window.
#[derive(Debug, Clone, PartialEq)]
struct Vars {
    qpos: Vec<Vec<f64>>,
    delta: Vec<f64>,
    offsets: Vec<f64>,
}

/// Block-banded symmetric matrix: per frame t the blocks (t, t), (t, t−1), (t, t−2), p × p
/// row-major; with the scale coupling `c` (per frame p × ng) and the scale block `s`.
#[derive(Debug, Clone)]
struct Normal {
    p: usize,
    ng: usize,
    band: Vec<[Vec<f64>; 3]>,
    c: Vec<Vec<f64>>,
    s: Vec<f64>,
    g: Vec<Vec<f64>>,
    gs: Vec<f64>,
}

fn used(t: &Targets) -> Vec<usize> {
    (0..t.weights.len())
        .filter(|&k| t.weights[k] > 0.0 && t.weights[k].is_finite() && t.positions[k].iter().all(|v| v.is_finite()))
        .collect()
}

/// Conjugate of a unit quaternion.
fn conj(q: &[f64]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Log map of a unit quaternion: the rotation vector (shortest way round).
fn qlog(q: &[f64; 4]) -> [f64; 3] {
    let s = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let v = [s * q[1], s * q[2], s * q[3]];
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let k = if n < 1e-12 { 2.0 } else { 2.0 * n.atan2(s * q[0]) / n };
    [k * v[0], k * v[1], k * v[2]]
}

/// Inverse right Jacobian of SO(3) at φ (3 × 3 row-major): log(exp(φ)exp(δ)) ≈ φ + Jr⁻¹ δ;
/// at −φ it is the inverse left Jacobian.
fn jr_inv(phi: &[f64; 3]) -> [f64; 9] {
    let t2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2];
    let t = t2.sqrt();
    let c = if t < 1e-4 { 1.0 / 12.0 + t2 / 720.0 } else { 1.0 / t2 - (1.0 + t.cos()) / (2.0 * t * t.sin()) };
    let k = [0.0, -phi[2], phi[1], phi[2], 0.0, -phi[0], -phi[1], phi[0], 0.0];
    let mut out = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            let k2: f64 = (0..3).map(|l| k[i * 3 + l] * k[l * 3 + j]).sum();
            out[i * 3 + j] = (i == j) as u8 as f64 + 0.5 * k[i * 3 + j] + c * k2;
        }
    }
    out
}

impl Seq<'_> {
    fn nf(&self) -> usize {
        self.targets.len()
    }

    /// Difference of group `g` from frame `s` to frame `u` (1 or 3 numbers).
    fn diff(&self, g: &Group, qs: &[f64], qu: &[f64]) -> Vec<f64> {
        let a = g.qadr;
        if g.rot {
            qlog(&quat_mul_wxyz(&conj(&qs[a..a + 4]), &[qu[a], qu[a + 1], qu[a + 2], qu[a + 3]])).to_vec()
        } else {
            (0..g.cols.len()).map(|i| qu[a + i] - qs[a + i]).collect()
        }
    }

    /// Coefficients of the acceleration at interior frame t: (c/h₁, c/h₂) with c = 2/(h₁+h₂).
    fn acc_coef(&self, t: usize) -> (f64, f64) {
        let h1 = self.times[t] - self.times[t - 1];
        let h2 = self.times[t + 1] - self.times[t];
        let c = 2.0 / (h1 + h2);
        (c / h1, c / h2)
    }

    /// The sequence objective, and per frame its LM terms.
    fn cost(&self, v: &Vars) -> f64 {
        let m = &self.ik.model;
        let cfg = &self.opts.lm;
        let Ok(scales) = self.ik.scale.body_scales(&v.delta) else { return f64::INFINITY };
        let mut c = 0.0;
        if self.shared {
            c += cfg.w_scale * v.delta.iter().map(|d| d * d).sum::<f64>();
            c += cfg.w_offset * v.offsets.iter().map(|o| o * o).sum::<f64>();
        }
        for (f, q) in v.qpos.iter().enumerate() {
            let Ok(out) = fk::forward(m, q, &Params { scales: Some(&scales), offsets: Some(&v.offsets) }) else {
                return f64::INFINITY;
            };
            let t = &self.targets[f];
            for &k in &self.used[f] {
                let x = out.site_xpos[self.ik.marker_sites[k]];
                let p = t.positions[k];
                c += t.weights[k] * ((x[0] - p[0]).powi(2) + (x[1] - p[1]).powi(2) + (x[2] - p[2]).powi(2));
            }
            c += frame_priors(self.ik, cfg, q);
        }
        for t in 1..self.nf().saturating_sub(1) {
            let (k1, k2) = self.acc_coef(t);
            for g in &self.groups {
                let d1 = self.diff(g, &v.qpos[t - 1], &v.qpos[t]);
                let d2 = self.diff(g, &v.qpos[t], &v.qpos[t + 1]);
                c += self.opts.w_acc * d1.iter().zip(&d2).map(|(a, b)| (k2 * b - k1 * a).powi(2)).sum::<f64>();
            }
        }
        c
    }

    /// The exact minimiser over the offsets of the markers seen, poses and scales fixed.
    fn offset_step(&self, v: &Vars) -> Vars {
        let m = &self.ik.model;
        let ns = m.sites.len();
        let w_off = self.opts.lm.w_offset;
        let Ok(scales) = self.ik.scale.body_scales(&v.delta) else { return v.clone() };
        // Per site: Σ w Rᵀ (x − t) at the current offsets, and Σ w.
        let mut go = vec![[0.0f64; 3]; ns];
        let mut dsum = vec![0.0f64; ns];
        for (f, q) in v.qpos.iter().enumerate() {
            let Ok(out) = fk::forward(m, q, &Params { scales: Some(&scales), offsets: Some(&v.offsets) }) else {
                return v.clone();
            };
            let t = &self.targets[f];
            for &k in &self.used[f] {
                let site = self.ik.marker_sites[k];
                let w = t.weights[k];
                let x = out.site_xpos[site];
                let p = t.positions[k];
                let r = [x[0] - p[0], x[1] - p[1], x[2] - p[2]];
                let rot = out.xmat[m.sites[site].body];
                for j in 0..3 {
                    go[site][j] += w * (r[0] * rot[j] + r[1] * rot[3 + j] + r[2] * rot[6 + j]);
                }
                dsum[site] += w;
            }
        }
        let mut next = v.clone();
        for site in (0..ns).filter(|&s| dsum[s] > 0.0) {
            for j in 0..3 {
                let o = v.offsets[3 * site + j];
                next.offsets[3 * site + j] = o - (go[site][j] + w_off * o) / (dsum[site] + w_off);
            }
        }
        next
    }

    /// Gauss–Newton normal equations at `v` (half the gradient, as the LM's).
    fn linearize(&self, v: &Vars) -> Option<Normal> {
        let m = &self.ik.model;
        let (nv, nb) = (m.nv, m.bodies.len());
        let p = self.dofs.len();
        let ng = if self.shared { self.ik.scale.ngroups() } else { 0 };
        let nf = self.nf();
        let cfg = &self.opts.lm;
        let scales = self.ik.scale.body_scales(&v.delta).ok()?;
        let mut col = vec![None; nv];
        for (a, &d) in self.dofs.iter().enumerate() {
            col[d] = Some(a);
        }
        let zero = || [vec![0.0; p * p], vec![0.0; p * p], vec![0.0; p * p]];
        let mut n = Normal {
            p,
            ng,
            band: (0..nf).map(|_| zero()).collect(),
            c: vec![vec![0.0; p * ng]; nf],
            s: vec![0.0; ng * ng],
            g: vec![vec![0.0; p]; nf],
            gs: vec![0.0; ng],
        };
        // Which scale groups each body's scale responds to (none where clamped).
        let raw_ok: Vec<bool> = (0..nb)
            .map(|b| {
                let raw = 1.0 + self.ik.scale.groups_of(b).iter().map(|&q| v.delta[q]).sum::<f64>();
                raw > crate::scale::MIN_SCALE && raw < crate::scale::MAX_SCALE
            })
            .collect();
        for f in 0..nf {
            let q = &v.qpos[f];
            let out = fk::forward(m, q, &Params { scales: Some(&scales), offsets: Some(&v.offsets) }).ok()?;
            let t = &self.targets[f];
            let (h, g) = (&mut n.band[f][0], &mut n.g[f]);
            for &k in &self.used[f] {
                let site = self.ik.marker_sites[k];
                let w = t.weights[k];
                let x = out.site_xpos[site];
                let tp = t.positions[k];
                let r = [x[0] - tp[0], x[1] - tp[1], x[2] - tp[2]];
                let jq = fk::jac_site(m, &out, site);
                // Non-zero pose columns only (the DOFs above the site's body).
                let nz: Vec<(usize, [f64; 3])> = self
                    .dofs
                    .iter()
                    .enumerate()
                    .map(|(a, &d)| (a, [jq[d], jq[nv + d], jq[2 * nv + d]]))
                    .filter(|(_, c)| c.iter().any(|x| *x != 0.0))
                    .collect();
                for &(a, ca) in &nz {
                    g[a] += w * (ca[0] * r[0] + ca[1] * r[1] + ca[2] * r[2]);
                    for &(b, cb) in &nz {
                        h[a * p + b] += w * (ca[0] * cb[0] + ca[1] * cb[1] + ca[2] * cb[2]);
                    }
                }
                if ng > 0 {
                    let (js, _) = fk::site_param_jacobian(m, &out, site);
                    let mut sc = vec![[0.0f64; 3]; ng];
                    for b in (0..nb).filter(|&b| raw_ok[b]) {
                        for &gi in self.ik.scale.groups_of(b) {
                            for rr in 0..3 {
                                sc[gi][rr] += js[rr * nb + b];
                            }
                        }
                    }
                    for a in 0..ng {
                        let ca = sc[a];
                        n.gs[a] += w * (ca[0] * r[0] + ca[1] * r[1] + ca[2] * r[2]);
                        for b in 0..ng {
                            let cb = sc[b];
                            n.s[a * ng + b] += w * (ca[0] * cb[0] + ca[1] * cb[1] + ca[2] * cb[2]);
                        }
                        for &(i, ci) in &nz {
                            n.c[f][i * ng + a] += w * (ci[0] * ca[0] + ci[1] * ca[1] + ci[2] * ca[2]);
                        }
                    }
                }
            }
            add_frame_priors(self.ik, cfg, q, &self.dofs, &col, h, g);
        }
        if ng > 0 {
            for a in 0..ng {
                n.s[a * ng + a] += cfg.w_scale;
                n.gs[a] += cfg.w_scale * v.delta[a];
            }
        }
        // The temporal prior: residual √w·a_t with blocks over frames t−1, t, t+1.
        let w = self.opts.w_acc;
        for t in 1..nf.saturating_sub(1) {
            let (k1, k2) = self.acc_coef(t);
            for gr in &self.groups {
                let d1 = self.diff(gr, &v.qpos[t - 1], &v.qpos[t]);
                let d2 = self.diff(gr, &v.qpos[t], &v.qpos[t + 1]);
                let dim = d1.len();
                let r: Vec<f64> = (0..dim).map(|i| k2 * d2[i] - k1 * d1[i]).collect();
                // Jacobians (dim × dim) of a_t on frames t−1, t, t+1.
                let eye = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
                let (jr1, jl1, jr2, jl2) = if gr.rot {
                    let a1 = [d1[0], d1[1], d1[2]];
                    let a2 = [d2[0], d2[1], d2[2]];
                    (jr_inv(&a1), jr_inv(&a1.map(|x| -x)), jr_inv(&a2), jr_inv(&a2.map(|x| -x)))
                } else {
                    (eye, eye, eye, eye)
                };
                let e =
                    |mat: &[f64; 9], i: usize, j: usize| if gr.rot { mat[i * 3 + j] } else { (i == j) as u8 as f64 };
                let mut jac = [[0.0f64; 9]; 3];
                for i in 0..dim {
                    for j in 0..dim {
                        jac[0][i * 3 + j] = k1 * e(&jl1, i, j);
                        jac[1][i * 3 + j] = -k2 * e(&jl2, i, j) - k1 * e(&jr1, i, j);
                        jac[2][i * 3 + j] = k2 * e(&jr2, i, j);
                    }
                }
                let frames = [t - 1, t, t + 1];
                for ia in 0..3 {
                    for j in 0..dim {
                        let Some(ca) = gr.cols[j] else { continue };
                        let gj: f64 = (0..dim).map(|i| jac[ia][i * 3 + j] * r[i]).sum();
                        n.g[frames[ia]][ca] += w * gj;
                        for ib in 0..=ia {
                            let blk = &mut n.band[frames[ia]][ia - ib];
                            for l in 0..dim {
                                let Some(cb) = gr.cols[l] else { continue };
                                let v: f64 = (0..dim).map(|i| jac[ia][i * 3 + j] * jac[ib][i * 3 + l]).sum();
                                blk[ca * p + cb] += w * v;
                            }
                        }
                    }
                }
            }
        }
        // Held frames: no unknowns (identity block, no gradient, no coupling).
        for t in 0..self.fixed.min(nf) {
            n.g[t].iter_mut().for_each(|x| *x = 0.0);
            n.c[t].iter_mut().for_each(|x| *x = 0.0);
            n.band[t] = zero();
            for a in 0..p {
                n.band[t][0][a * p + a] = 1.0;
            }
            for k in 1..=2 {
                if t + k < nf && t + k >= self.fixed {
                    n.band[t + k][k].iter_mut().for_each(|x| *x = 0.0);
                }
            }
        }
        Some(n)
    }

    /// Apply a step: per-frame tangent steps and the scale step.
    fn apply(&self, v: &Vars, dx: &[Vec<f64>], ds: &[f64]) -> Vars {
        let m = &self.ik.model;
        let mut next = v.clone();
        let mut tv = vec![0.0; m.nv];
        for (q, x) in next.qpos.iter_mut().zip(dx) {
            tv.iter_mut().for_each(|t| *t = 0.0);
            for (a, &d) in self.dofs.iter().enumerate() {
                tv[d] = x[a];
            }
            integrate(m, q, &tv, 1.0);
        }
        for (d, s) in next.delta.iter_mut().zip(ds) {
            *d += s;
        }
        next
    }
}

/// Solutions of a batch of banded systems, per system `None` where it could not be solved (not
/// SPD, not finite): the linear solve of a Gauss–Newton step, exact ([`cpu_band_solve`]) or the
/// GPU's PCG (`super::temporal_gpu`).
pub(crate) type BandSolve<'a> = dyn FnMut(&[BandSystem]) -> Result<Vec<Option<Columns>>, TemporalError> + 'a;

/// The exact banded solve: the block-banded Cholesky of each system, every column.
pub(crate) fn cpu_band_solve(systems: &[BandSystem]) -> Result<Vec<Option<Columns>>, TemporalError> {
    Ok(systems
        .iter()
        .map(|s| BandChol::new(&s.band, s.p).map(|f| s.rhs.iter().map(|b| f.solve(b)).collect()))
        .collect())
}

/// One window's Gauss–Newton iteration state in [`solve_lockstep`].
struct Run {
    v: Vars,
    cost: f64,
    lambda: f64,
    accepted: usize,
    iter: usize,
    n: Option<Normal>,
    done: bool,
}

/// The Gauss–Newton iterations of several windows in lockstep: each round, every window still
/// running contributes its damped system at its current λ, `band` solves them all at once, and
/// each window accepts or rejects its step on its own (f64, as [`Seq::solve`] always did: a
/// window alone goes through exactly the same steps).
fn solve_lockstep(seqs: &[Seq], vars: Vec<Vars>, band: &mut BandSolve) -> Result<Vec<(Vars, usize)>, TemporalError> {
    let mut runs: Vec<Run> = seqs
        .iter()
        .zip(vars)
        .map(|(s, v)| Run { cost: s.cost(&v), v, lambda: s.opts.damping, accepted: 0, iter: 0, n: None, done: false })
        .collect();
    loop {
        for (s, r) in seqs.iter().zip(runs.iter_mut()) {
            if r.done || r.n.is_some() {
                continue;
            }
            if r.iter >= s.opts.iterations {
                r.done = true;
                continue;
            }
            if s.shared {
                let o = s.offset_step(&r.v);
                let c = s.cost(&o);
                if c < r.cost {
                    r.v = o;
                    r.cost = c;
                }
            }
            r.n = s.linearize(&r.v);
            r.done = r.n.is_none();
        }
        let active: Vec<usize> = (0..runs.len()).filter(|&i| !runs[i].done).collect();
        if active.is_empty() {
            break;
        }
        let systems: Vec<BandSystem> =
            active.iter().filter_map(|&i| runs[i].n.as_ref().map(|n| n.damped(runs[i].lambda))).collect();
        let sols = band(&systems)?;
        for (&i, sol) in active.iter().zip(sols) {
            let (s, r) = (&seqs[i], &mut runs[i]);
            let Some(n) = r.n.as_ref() else { continue };
            if let Some((dx, ds)) = sol.and_then(|x| n.finish(r.lambda, x)) {
                let trial = s.apply(&r.v, &dx, &ds);
                let c = s.cost(&trial);
                if c.is_finite() && c < r.cost {
                    let rel = (r.cost - c) / r.cost.max(1e-300);
                    r.v = trial;
                    r.cost = c;
                    r.accepted += 1;
                    r.lambda = (r.lambda * 0.3).max(1e-9);
                    r.iter += 1;
                    r.n = None;
                    r.done = rel < s.opts.tolerance;
                    continue;
                }
            }
            r.lambda *= 10.0;
            if r.lambda > 1e12 {
                r.done = true;
            }
        }
    }
    Ok(runs.into_iter().map(|r| (r.v, r.accepted)).collect())
}

/// Joint limits, ball cones and the coordinate prior of one frame.
fn frame_priors(ik: &IkModel, cfg: &Config, q: &[f64]) -> f64 {
    let mut c = ik.prior.cost(q);
    for j in &ik.model.joints {
        match j.kind {
            JointType::Hinge | JointType::Slide if j.limited => {
                let x = q[j.qpos_adr];
                let v = (x - j.range[1]).max(0.0) + (x - j.range[0]).min(0.0);
                c += cfg.w_limit * v * v;
            }
            JointType::Ball if j.limited => {
                let (a, _) = ball_angle(&q[j.qpos_adr..j.qpos_adr + 4]);
                let v = (a - j.range[1]).max(0.0);
                c += cfg.w_limit * v * v;
            }
            _ => {}
        }
    }
    c
}

/// [`frame_priors`]' normal-equation terms on the columns of `dofs` (full symmetric block).
fn add_frame_priors(
    ik: &IkModel,
    cfg: &Config,
    q: &[f64],
    dofs: &[usize],
    col: &[Option<usize>],
    h: &mut [f64],
    g: &mut [f64],
) {
    let m = &ik.model;
    let p = dofs.len();
    for j in &m.joints {
        match j.kind {
            JointType::Hinge | JointType::Slide if j.limited => {
                let Some(a) = col[j.dof_adr] else { continue };
                let x = q[j.qpos_adr];
                let v = (x - j.range[1]).max(0.0) + (x - j.range[0]).min(0.0);
                if v != 0.0 {
                    h[a * p + a] += cfg.w_limit;
                    g[a] += cfg.w_limit * v;
                }
            }
            JointType::Ball if j.limited => {
                let (angle, axis) = ball_angle(&q[j.qpos_adr..j.qpos_adr + 4]);
                let v = (angle - j.range[1]).max(0.0);
                if v > 0.0 {
                    for i in 0..3 {
                        let Some(ai) = col[j.dof_adr + i] else { continue };
                        g[ai] += cfg.w_limit * v * axis[i];
                        for k in 0..3 {
                            let Some(ak) = col[j.dof_adr + k] else { continue };
                            h[ai * p + ak] += cfg.w_limit * axis[i] * axis[k];
                        }
                    }
                }
            }
            _ => {}
        }
    }
    if !ik.prior.is_empty() {
        ik.prior.add_to(q, col, h, g, p);
    }
}

/// Dot product with eight independent partial sums: the banded factorisation is almost all dot
/// products of block rows, and one running sum would wait on each add's latency (about 4× slower
/// here, benches/RESULTS.md "Sequence refinement").
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    let mut acc = [0.0f64; 8];
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// The factor of a block-banded SPD matrix (block bandwidth 2), same layout as its blocks.
struct BandChol {
    p: usize,
    l: Vec<[Vec<f64>; 3]>,
}

impl BandChol {
    /// Factorise `band` (blocks (t,t), (t,t−1), (t,t−2) per frame).
    fn new(band: &[[Vec<f64>; 3]], p: usize) -> Option<Self> {
        let nf = band.len();
        let mut l: Vec<[Vec<f64>; 3]> = Vec::with_capacity(nf);
        for t in 0..nf {
            let mut row = [vec![0.0; p * p], vec![0.0; p * p], vec![0.0; p * p]];
            for k in (1..=2).rev().filter(|&k| k <= t) {
                // M = B(t,t−k) − Σ_{j>k} L(t,t−j) L(t−k,t−j)ᵀ, then L(t,t−k) = M L(t−k,t−k)⁻ᵀ.
                let mut mm = band[t][k].clone();
                for j in (k + 1..=2).filter(|&j| j <= t) {
                    let (a, b) = (&row[j], &l[t - k][j - k]);
                    for i in 0..p {
                        for c in 0..p {
                            mm[i * p + c] -= dot(&a[i * p..i * p + p], &b[c * p..c * p + p]);
                        }
                    }
                }
                let d = &l[t - k][0];
                for i in 0..p {
                    for c in 0..p {
                        let s = mm[i * p + c] - dot(&row[k][i * p..i * p + c], &d[c * p..c * p + c]);
                        row[k][i * p + c] = s / d[c * p + c];
                    }
                }
            }
            let mut mm = band[t][0].clone();
            for k in (1..=2).filter(|&k| k <= t) {
                let a = &row[k];
                for i in 0..p {
                    for c in 0..=i {
                        let s = dot(&a[i * p..i * p + p], &a[c * p..c * p + p]);
                        mm[i * p + c] -= s;
                        if c != i {
                            mm[c * p + i] -= s;
                        }
                    }
                }
            }
            row[0] = super::cpu::cholesky(&mm, p)?;
            l.push(row);
        }
        Some(BandChol { p, l })
    }

    /// Solve `B x = b` (per frame p numbers).
    fn solve(&self, b: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let (p, nf) = (self.p, self.l.len());
        let mut y: Vec<Vec<f64>> = Vec::with_capacity(nf);
        for t in 0..nf {
            let mut r = b[t].clone();
            for k in (1..=2).filter(|&k| k <= t) {
                for i in 0..p {
                    r[i] -= dot(&self.l[t][k][i * p..i * p + p], &y[t - k]);
                }
            }
            let d = &self.l[t][0];
            for i in 0..p {
                let s = r[i] - dot(&d[i * p..i * p + i], &r[..i]);
                r[i] = s / d[i * p + i];
            }
            y.push(r);
        }
        for t in (0..nf).rev() {
            let mut r = std::mem::take(&mut y[t]);
            for k in (1..=2).filter(|&k| t + k < nf) {
                let lk = &self.l[t + k][k];
                let xk = &y[t + k];
                for (x, &xv) in xk.iter().enumerate() {
                    for (ri, l) in r.iter_mut().zip(&lk[x * p..x * p + p]) {
                        *ri -= l * xv;
                    }
                }
            }
            let d = &self.l[t][0];
            // Lᵀ by columns: once x_i is known, take it out of the rows above.
            for i in (0..p).rev() {
                r[i] /= d[i * p + i];
                let xi = r[i];
                for (rx, l) in r[..i].iter_mut().zip(&d[i * p..i * p + i]) {
                    *rx -= l * xi;
                }
            }
            y[t] = r;
        }
        y
    }
}

impl Normal {
    /// The damped step `(H + λ·diag H) Δ = −g`: poses per frame and the scale deltas (the
    /// exact solve; the solver goes through [`Normal::damped`] and [`Normal::finish`]).
    #[cfg(test)]
    fn solve(&self, lambda: f64) -> Option<(Vec<Vec<f64>>, Vec<f64>)> {
        let sys = self.damped(lambda);
        let f = BandChol::new(&sys.band, sys.p)?;
        self.finish(lambda, sys.rhs.iter().map(|b| f.solve(b)).collect())
    }

    /// The banded part of the damped system with its right-hand sides `[−g | C]` (1 + ng
    /// columns), which [`Normal::finish`] turns into the step.
    fn damped(&self, lambda: f64) -> BandSystem {
        let (p, ng) = (self.p, self.ng);
        let mut band = self.band.clone();
        for blk in &mut band {
            for a in 0..p {
                blk[0][a * p + a] += lambda * blk[0][a * p + a].max(1e-9);
            }
        }
        let mut rhs: Vec<Vec<Vec<f64>>> = vec![self.g.iter().map(|g| g.iter().map(|x| -x).collect()).collect()];
        for a in 0..ng {
            rhs.push(self.c.iter().map(|c| (0..p).map(|i| c[i * ng + a]).collect()).collect());
        }
        BandSystem { p, band, rhs }
    }

    /// The step from `B⁻¹ [−g | C]` (`sols`, the columns of [`Normal::damped`]): the Schur
    /// complement on the scale, `(S − Cᵀ B⁻¹ C) y = −gs − Cᵀ z`, then the poses.
    fn finish(&self, lambda: f64, mut sols: Vec<Vec<Vec<f64>>>) -> Option<(Vec<Vec<f64>>, Vec<f64>)> {
        let (p, ng) = (self.p, self.ng);
        if sols.len() != 1 + ng {
            return None;
        }
        let y_cols = sols.split_off(1);
        let z = sols.pop()?;
        if ng == 0 {
            return Some((z, Vec::new()));
        }
        let mut s = self.s.clone();
        for a in 0..ng {
            s[a * ng + a] += lambda * self.s[a * ng + a].max(1e-9);
        }
        let mut rhs: Vec<f64> = self.gs.iter().map(|x| -x).collect();
        for a in 0..ng {
            for (t, c) in self.c.iter().enumerate() {
                rhs[a] -= (0..p).map(|i| c[i * ng + a] * z[t][i]).sum::<f64>();
                for b in 0..ng {
                    s[a * ng + b] -= (0..p).map(|i| c[i * ng + a] * y_cols[b][t][i]).sum::<f64>();
                }
            }
        }
        let ys = cholesky_solve(&s, &rhs, ng)?;
        let mut x = z;
        for (t, xt) in x.iter_mut().enumerate() {
            for (b, yc) in y_cols.iter().enumerate() {
                for i in 0..p {
                    xt[i] -= yc[t][i] * ys[b];
                }
            }
        }
        Some((x, ys))
    }
}

fn check(
    ik: &IkModel,
    times: &[f64],
    targets: &[Targets],
    start: &[State],
    opts: &TemporalOptions,
) -> Result<(), TemporalError> {
    let nf = times.len();
    for (what, got) in [("targets", targets.len()), ("start states", start.len())] {
        if got != nf {
            return Err(LmError::Length { what, expected: nf, got }.into());
        }
    }
    for (i, &t) in times.iter().enumerate() {
        if !t.is_finite() || (i > 0 && t <= times[i - 1]) {
            return Err(TemporalError::Times { index: i, value: t });
        }
    }
    if !(opts.w_acc.is_finite() && opts.w_acc >= 0.0) {
        return Err(TemporalError::Options(format!("w_acc = {} must be finite and ≥ 0", opts.w_acc)));
    }
    if opts.overlap < 4 || opts.overlap + 2 > opts.window {
        return Err(TemporalError::Options(format!(
            "overlap {} must be ≥ 4 (two held frames pin a seam's accelerations) and window {} at least overlap + 2",
            opts.overlap, opts.window
        )));
    }
    for (t, s) in targets.iter().zip(start) {
        super::cpu::check_problem(ik, t, s)?;
    }
    Ok(())
}

/// The temporal groups and moving DOFs of `ik` (every unlocked DOF).
fn structure(ik: &IkModel) -> (Vec<usize>, Vec<Group>) {
    let m = &ik.model;
    let dofs: Vec<usize> = (0..m.nv).filter(|d| !ik.locked_dofs.contains(d)).collect();
    let col = |d: usize| dofs.iter().position(|&x| x == d);
    let mut groups = Vec::new();
    for j in &m.joints {
        let (a, d) = (j.qpos_adr, j.dof_adr);
        let mut push = |rot: bool, qadr: usize, ds: std::ops::Range<usize>| {
            let cols: Vec<Option<usize>> = ds.map(col).collect();
            if cols.iter().any(Option::is_some) {
                groups.push(Group { rot, qadr, cols });
            }
        };
        match j.kind {
            JointType::Hinge | JointType::Slide => push(false, a, d..d + 1),
            JointType::Ball => push(true, a, d..d + 3),
            JointType::Free => {
                push(false, a, d..d + 3);
                push(true, a + 3, d + 3..d + 6);
            }
        }
    }
    (dofs, groups)
}

/// Refine a sequence: per-frame poses with one shared set of scale deltas and offsets and the
/// acceleration prior, from the per-frame solutions `start` (their shared parameters: the mean
/// over frames, which in the fit's shared-scale mode is every frame's).
pub fn refine(
    ik: &IkModel,
    times: &[f64],
    targets: &[Targets],
    start: &[State],
    opts: &TemporalOptions,
) -> Result<Refined, TemporalError> {
    let mut band = cpu_band_solve;
    let mut out = refine_many_with(&[(ik, times, targets, start)], opts, &mut band)?;
    out.pop().ok_or(TemporalError::Options("no sequence".into()))
}

/// One sequence to refine: its model, frame times, targets and per-frame starts.
pub type SeqProblem<'a> = (&'a IkModel, &'a [f64], &'a [Targets], &'a [State]);

/// A problem prepared for the solver: its starting unknowns and the windows' shared pieces.
struct Setup<'a> {
    ik: &'a IkModel,
    times: &'a [f64],
    targets: &'a [Targets],
    opts: &'a TemporalOptions,
    all_used: Vec<Vec<usize>>,
    dofs: Vec<usize>,
    groups: Vec<Group>,
    vars: Vars,
}

impl<'a> Setup<'a> {
    fn new(
        ik: &'a IkModel,
        times: &'a [f64],
        targets: &'a [Targets],
        start: &[State],
        opts: &'a TemporalOptions,
    ) -> Result<Self, TemporalError> {
        check(ik, times, targets, start, opts)?;
        let nf = times.len();
        let m = &ik.model;
        let (dofs, groups) = structure(ik);
        let mean = |f: &dyn Fn(&State) -> &Vec<f64>, n: usize| -> Vec<f64> {
            let mut out = vec![0.0; n];
            for s in start {
                for (o, x) in out.iter_mut().zip(f(s)) {
                    *o += x / nf.max(1) as f64;
                }
            }
            out
        };
        let vars = Vars {
            qpos: start
                .iter()
                .map(|s| {
                    let mut q = s.qpos.clone();
                    normalize_quats(m, &mut q);
                    q
                })
                .collect(),
            delta: mean(&|s| &s.delta, ik.scale.ngroups()),
            offsets: mean(&|s| &s.offsets, 3 * m.sites.len()),
        };
        let all_used = targets.iter().map(used).collect();
        Ok(Setup { ik, times, targets, opts, all_used, dofs, groups, vars })
    }

    fn seq(&self, lo: usize, hi: usize, shared: bool, fixed: usize) -> Seq<'a> {
        Seq {
            ik: self.ik,
            opts: self.opts,
            times: &self.times[lo..hi],
            targets: &self.targets[lo..hi],
            used: self.all_used[lo..hi].to_vec(),
            dofs: self.dofs.clone(),
            groups: self.groups.clone(),
            shared,
            fixed,
        }
    }

    fn whole(&self) -> Seq<'a> {
        self.seq(0, self.times.len(), !self.opts.fixed_shared, 0)
    }

    /// The windowed passes (`nf > window`), each window's solve through `band`.
    fn windows(&mut self, band: &mut BandSolve) -> Result<usize, TemporalError> {
        let (opts, ik, targets) = (self.opts, self.ik, self.targets);
        let nf = self.times.len();
        let whole = self.whole();
        let mut accepted = 0;
        // Windows with the shared parameters fixed, the shared M-step over all frames, windows.
        for round in 0..=WINDOW_ROUNDS {
            // Window k+1 starts `overlap` frames before window k ends; its first overlap/2
            // frames are window k's kept answer, held as the boundary of the new window's
            // accelerations, and the rest of the overlap is solved again with what follows.
            let mut lo = 0;
            loop {
                let hi = (lo + opts.window).min(nf);
                let fixed = if lo == 0 { 0 } else { opts.overlap / 2 };
                let s = self.seq(lo, hi, false, fixed);
                let v = Vars { qpos: self.vars.qpos[lo..hi].to_vec(), ..self.vars.clone() };
                let Some((v, n)) = solve_lockstep(std::slice::from_ref(&s), vec![v], band)?.pop() else { break };
                accepted += n;
                let keep_hi = if hi == nf { nf } else { hi - opts.overlap / 2 };
                self.vars.qpos[lo + fixed..keep_hi].clone_from_slice(&v.qpos[fixed..keep_hi - lo]);
                if hi == nf {
                    break;
                }
                lo = hi - opts.overlap;
            }
            if round < WINDOW_ROUNDS && !opts.fixed_shared {
                let vars = &self.vars;
                let frames: Vec<(&[f64], &Targets)> =
                    vars.qpos.iter().map(|q| q.as_slice()).zip(targets.iter()).collect();
                let start = shared::Shared { delta: vars.delta.clone(), offsets: vars.offsets.clone(), cost: 0.0 };
                let sh = shared::fit_shared(ik, &opts.lm, &frames, &start, 20)?;
                let trial = Vars { delta: sh.delta, offsets: sh.offsets, ..vars.clone() };
                if whole.cost(&trial) < whole.cost(vars) {
                    self.vars = trial;
                }
            }
        }
        Ok(accepted)
    }

    /// The result at the current unknowns.
    fn report(self, cost_before: f64, accepted: usize) -> Result<Refined, TemporalError> {
        let cost_after = self.whole().cost(&self.vars);
        let report = Config { stages: Vec::new(), ..self.opts.lm.clone() };
        let vars = self.vars;
        let frames = vars
            .qpos
            .iter()
            .zip(self.targets)
            .map(|(q, t)| {
                let st = State { qpos: q.clone(), delta: vars.delta.clone(), offsets: vars.offsets.clone() };
                super::solve(self.ik, &report, t, &st)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Refined { frames, delta: vars.delta, offsets: vars.offsets, cost_before, cost_after, accepted })
    }
}

/// [`refine`] of several sequences with the linear solves done by `band`: the sequences that fit
/// one window run their Gauss–Newton steps in lockstep (one `band` call per round for all of
/// them); longer ones run their windows one after another, each window one call per round.
pub(crate) fn refine_many_with(
    problems: &[SeqProblem],
    opts: &TemporalOptions,
    band: &mut BandSolve,
) -> Result<Vec<Refined>, TemporalError> {
    let mut setups = problems
        .iter()
        .map(|&(ik, times, targets, start)| Setup::new(ik, times, targets, start, opts))
        .collect::<Result<Vec<_>, _>>()?;
    let before: Vec<f64> = setups.iter().map(|s| s.whole().cost(&s.vars)).collect();
    let mut accepted = vec![0; setups.len()];
    let single: Vec<usize> = (0..setups.len()).filter(|&i| setups[i].times.len() <= opts.window).collect();
    if !single.is_empty() {
        let seqs: Vec<Seq> = single.iter().map(|&i| setups[i].whole()).collect();
        let vars = single.iter().map(|&i| setups[i].vars.clone()).collect();
        let out = solve_lockstep(&seqs, vars, band)?;
        for (&i, (v, n)) in single.iter().zip(out) {
            setups[i].vars = v;
            accepted[i] = n;
        }
    }
    for (i, s) in setups.iter_mut().enumerate() {
        if s.times.len() > opts.window {
            accepted[i] = s.windows(band)?;
        }
    }
    setups.into_iter().zip(before).zip(accepted).map(|((s, b), n)| s.report(b, n)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scale::ScaleMatrix;

    /// A free base, a ball, a hinge and a slide; two scale groups; nine markers.
    pub(super) fn chain() -> IkModel {
        let xml = r#"<mujoco><compiler angle="radian"/><worldbody>
            <body name="base"><freejoint/><site name="m0" pos="0.1 0 0"/><site name="m0b" pos="0 0.1 0.05"/><site name="m0c" pos="-0.1 0 0.1"/>
              <body name="b1" pos="0 0 0.3"><joint name="ball" type="ball" range="0 1.5"/>
                <site name="m1" pos="0.05 0.1 0.2"/><site name="m1b" pos="-0.08 0 0.1"/>
                <body name="b2" pos="0 0 0.3"><joint name="hinge" axis="0 1 0" range="-1 1"/>
                  <site name="m2" pos="0.1 0 0.15"/><site name="m2b" pos="0 -0.1 0.1"/>
                  <body name="b3" pos="0 0 0.2"><joint name="slide" type="slide" axis="1 0 0"/>
                    <site name="m3" pos="0 0.05 0.1"/><site name="m3b" pos="0.05 0 0.15"/>
                  </body></body></body></body>
            </worldbody></mujoco>"#;
        let model = crate::mjcf::from_str(xml).unwrap();
        let nb = model.bodies.len();
        let scale = ScaleMatrix::new(nb, vec!["a".into(), "b".into()], &[(1, 0), (2, 0), (3, 1), (4, 1)]).unwrap();
        IkModel {
            marker_sites: (0..model.sites.len()).collect(),
            scale,
            locked_dofs: Vec::new(),
            hand_dofs: Vec::new(),
            prior: Default::default(),
            model,
        }
    }

    fn state(ik: &IkModel, t: f64) -> State {
        let mut s = ik.neutral();
        let q = &mut s.qpos;
        q[0] = 0.2 * t;
        q[2] = 0.05 * (3.0 * t).sin();
        let r = crate::mjcf::orient::axis_angle(&[0.0, 0.0, 1.0], 0.3 * (2.0 * t).sin());
        q[3..7].copy_from_slice(&r);
        let b = crate::mjcf::orient::axis_angle(&[0.6, 0.0, 0.8], 0.4 + 0.2 * (4.0 * t).cos());
        q[7..11].copy_from_slice(&b);
        q[11] = 0.5 * (5.0 * t).sin();
        q[12] = 0.02 * t;
        s.delta = vec![0.05, -0.03];
        s
    }

    pub(super) fn problem(ik: &IkModel, times: &[f64]) -> (Vec<Targets>, Vec<State>) {
        let mut rng = b3d_engine::rng::Rng::new(7);
        let truth: Vec<State> = times.iter().map(|&t| state(ik, t)).collect();
        let targets = truth.iter().map(|s| Targets::synthetic(ik, s, 0.005, &mut rng).unwrap()).collect();
        // A perturbed start: off scale, jittered pose.
        let start = truth
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let mut s = s.clone();
                let v: Vec<f64> = (0..ik.model.nv).map(|d| 0.03 * ((i * 7 + d * 3) as f64).sin()).collect();
                integrate(&ik.model, &mut s.qpos, &v, 1.0);
                s.delta = vec![0.0, 0.0];
                s.offsets[3] = 0.01;
                s
            })
            .collect();
        (targets, start)
    }

    pub(super) fn seq<'a>(
        ik: &'a IkModel,
        opts: &'a TemporalOptions,
        times: &'a [f64],
        targets: &'a [Targets],
    ) -> Seq<'a> {
        let (dofs, groups) = structure(ik);
        Seq { ik, opts, times, targets, used: targets.iter().map(used).collect(), dofs, groups, shared: true, fixed: 0 }
    }

    #[test]
    fn gradient_and_normal_matrix_match_finite_differences() {
        let ik = chain();
        // Uneven spacing with a dropped frame.
        let times = [0.0, 0.01, 0.025, 0.03, 0.06, 0.07];
        let (targets, start) = problem(&ik, &times);
        let opts = TemporalOptions { w_acc: 1e-4, ..Default::default() };
        let s = seq(&ik, &opts, &times, &targets);
        let mut v = Vars {
            qpos: start.iter().map(|s| s.qpos.clone()).collect(),
            delta: vec![0.02, -0.01],
            offsets: start[0].offsets.clone(),
        };
        // Push a hinge past its limit and the ball past its cone in one frame.
        v.qpos[2][11] = 1.2;
        let big = crate::mjcf::orient::axis_angle(&[0.0, 1.0, 0.0], 1.7);
        v.qpos[3][7..11].copy_from_slice(&big);
        let n = s.linearize(&v).unwrap();
        let p = s.dofs.len();
        let nf = times.len();
        let h = 1e-5;
        // Gradient: g = ½ ∂cost/∂x for every pose column and scale delta.
        for f in 0..nf {
            for a in 0..p {
                let mut dx = vec![vec![0.0; p]; nf];
                dx[f][a] = h;
                let up = s.cost(&s.apply(&v, &dx, &[0.0, 0.0]));
                dx[f][a] = -h;
                let dn = s.cost(&s.apply(&v, &dx, &[0.0, 0.0]));
                let fd = 0.5 * (up - dn) / (2.0 * h);
                assert!(
                    (fd - n.g[f][a]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "frame {f} col {a}: fd {fd} vs {}",
                    n.g[f][a]
                );
            }
        }
        for a in 0..2 {
            let mut ds = [0.0; 2];
            ds[a] = h;
            let up = s.cost(&s.apply(&v, &vec![vec![0.0; p]; nf], &ds));
            ds[a] = -h;
            let dn = s.cost(&s.apply(&v, &vec![vec![0.0; p]; nf], &ds));
            let fd = 0.5 * (up - dn) / (2.0 * h);
            assert!((fd - n.gs[a]).abs() < 1e-6 * (1.0 + fd.abs()), "scale {a}: fd {fd} vs {}", n.gs[a]);
        }
        // The temporal blocks of the normal matrix: with no markers and no priors the cost is
        // the temporal prior alone, whose Gauss–Newton matrix at a straight-line motion (zero
        // acceleration residual) is its exact Hessian / 2.
        let lin_times = [0.0, 0.1, 0.3, 0.4];
        let empty: Vec<Targets> = (0..4)
            .map(|_| Targets { positions: vec![[f64::NAN; 3]; ik.nmarkers()], weights: vec![0.0; ik.nmarkers()] })
            .collect();
        let mut s2 = seq(&ik, &opts, &lin_times, &empty);
        s2.shared = false;
        let base: Vec<Vec<f64>> = lin_times
            .iter()
            .map(|&t| {
                let mut q = ik.neutral().qpos;
                q[0] = t;
                q[11] = 0.3 * t;
                q
            })
            .collect();
        let v2 = Vars { qpos: base, delta: vec![0.0; 2], offsets: ik.neutral().offsets };
        let n2 = s2.linearize(&v2).unwrap();
        let grad = |v: &Vars| s2.linearize(v).unwrap().g;
        for f in 0..4 {
            for a in [0, 3, 6, 9] {
                let mut dx = vec![vec![0.0; p]; 4];
                dx[f][a] = h;
                let gu = grad(&s2.apply(&v2, &dx, &[]));
                dx[f][a] = -h;
                let gd = grad(&s2.apply(&v2, &dx, &[]));
                for f2 in 0..4 {
                    for b in 0..p {
                        let fd = (gu[f2][b] - gd[f2][b]) / (2.0 * h);
                        let (hi, lo, ca, cb) = if f2 >= f { (f2, f, b, a) } else { (f, f2, a, b) };
                        let got = if hi - lo <= 2 { n2.band[hi][hi - lo][ca * p + cb] } else { 0.0 };
                        assert!((fd - got).abs() < 1e-4 * (1.0 + fd.abs()), "({f2},{b})x({f},{a}): {fd} vs {got}");
                    }
                }
            }
        }
    }

    #[test]
    fn banded_schur_solve_matches_a_dense_solve() {
        let ik = chain();
        let times: Vec<f64> = (0..7).map(|i| i as f64 * 0.02 + if i > 3 { 0.03 } else { 0.0 }).collect();
        let (targets, start) = problem(&ik, &times);
        let opts = TemporalOptions { w_acc: 1e-3, ..Default::default() };
        let s = seq(&ik, &opts, &times, &targets);
        let v = Vars {
            qpos: start.iter().map(|s| s.qpos.clone()).collect(),
            delta: vec![0.0; 2],
            offsets: ik.neutral().offsets,
        };
        let n = s.linearize(&v).unwrap();
        let (p, ng, nf) = (n.p, n.ng, times.len());
        let lambda = 0.1;
        let (dx, ds) = n.solve(lambda).unwrap();
        // The same damped system assembled densely.
        let dim = nf * p + ng;
        let mut a = vec![0.0; dim * dim];
        let mut b = vec![0.0; dim];
        for t in 0..nf {
            for k in 0..=2.min(t) {
                for i in 0..p {
                    for j in 0..p {
                        let v = n.band[t][k][i * p + j];
                        a[(t * p + i) * dim + (t - k) * p + j] = v;
                        a[((t - k) * p + j) * dim + t * p + i] = v;
                    }
                }
            }
            for i in 0..p {
                for g in 0..ng {
                    a[(t * p + i) * dim + nf * p + g] = n.c[t][i * ng + g];
                    a[(nf * p + g) * dim + t * p + i] = n.c[t][i * ng + g];
                }
                b[t * p + i] = -n.g[t][i];
            }
        }
        for g in 0..ng {
            for h in 0..ng {
                a[(nf * p + g) * dim + nf * p + h] = n.s[g * ng + h];
            }
            b[nf * p + g] = -n.gs[g];
        }
        for i in 0..dim {
            a[i * dim + i] += lambda * a[i * dim + i].max(1e-9);
        }
        let x = cholesky_solve(&a, &b, dim).unwrap();
        let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for t in 0..nf {
            for i in 0..p {
                assert!((x[t * p + i] - dx[t][i]).abs() < 1e-9 * scale, "frame {t} col {i}");
            }
        }
        for g in 0..ng {
            assert!((x[nf * p + g] - ds[g]).abs() < 1e-9 * scale, "scale {g}");
        }
    }

    #[test]
    fn refine_lowers_the_objective_and_shares_the_scale_in_one_window_and_in_several() {
        let ik = chain();
        let times: Vec<f64> = (0..40).filter(|i| *i != 17).map(|i| i as f64 * 0.01).collect();
        let (targets, start) = problem(&ik, &times);
        for (window, overlap) in [(300, 40), (14, 6)] {
            let opts = TemporalOptions { w_acc: 1e-6, window, overlap, ..Default::default() };
            let r = refine(&ik, &times, &targets, &start, &opts).unwrap();
            assert!(r.cost_after < 0.5 * r.cost_before, "{window}: {} → {}", r.cost_before, r.cost_after);
            assert_eq!(r.frames.len(), times.len());
            assert!(r.frames.iter().all(|f| f.state.delta == r.delta && f.state.offsets == r.offsets));
            // The scale moved from the (wrong) zero start toward the truth.
            // Seams that did not agree would leave accelerations of (jitter / Δt²) there: the
            // windowed objective was 20× the start's before the windows held their boundary.
            assert!(r.cost_after < 0.05 * r.cost_before, "{window}: {} → {}", r.cost_before, r.cost_after);
            if window > times.len() {
                // One piece: the scale moved from the (wrong) zero start to the truth. (The
                // windows' alternation with the M-step moves it more slowly.)
                assert!((r.delta[0] - 0.05).abs() < 0.01 && (r.delta[1] + 0.03).abs() < 0.01, "{:?}", r.delta);
            }
        }
        let bad = TemporalOptions { window: 5, overlap: 4, ..Default::default() };
        assert!(matches!(refine(&ik, &times, &targets, &start, &bad), Err(TemporalError::Options(_))));
        let mut t2 = times.clone();
        t2[5] = t2[4];
        assert!(matches!(
            refine(&ik, &t2, &targets, &start, &Default::default()),
            Err(TemporalError::Times { index: 5, .. })
        ));
    }
}

/// The GPU path's linear solve against the exact banded one, and the GPU refinement against the
/// CPU's on the chain problem (needs an adapter; lavapipe in CI).
#[cfg(test)]
mod gpu_tests {
    use super::tests::{chain, problem, seq};
    use super::*;
    use crate::lm::band_pcg::BandPcg;
    use crate::lm::temporal_gpu::{refine_gpu, refine_many_gpu};
    use b3d_engine::testing::gpu;

    /// max over columns of ‖b − A x‖ / ‖b‖ (f64).
    fn rel_residual(sys: &BandSystem, x: &[Vec<Vec<f64>>]) -> f64 {
        let mut worst = 0.0f64;
        for (b, xc) in sys.rhs.iter().zip(x) {
            let ax = sys.apply(xc);
            let r: f64 = ax.iter().flatten().zip(b.iter().flatten()).map(|(a, b)| (a - b).powi(2)).sum();
            let n: f64 = b.iter().flatten().map(|v| v * v).sum();
            if n > 0.0 {
                worst = worst.max((r / n).sqrt());
            }
        }
        worst
    }

    #[test]
    fn pcg_reaches_the_banded_cholesky_answer_on_well_and_ill_conditioned_steps() {
        let (_g, gpu) = gpu();
        let pcg = BandPcg::new(&gpu).unwrap();
        let ik = chain();
        // 100 Hz: the acceleration prior's (1/h²)² makes the coupling strong at the default
        // weight; 1e-9 leaves the frames almost independent.
        let times: Vec<f64> = (0..60).map(|i| i as f64 * 0.01).collect();
        let (targets, start) = problem(&ik, &times);
        for (what, w_acc, lambda) in [("well-conditioned", 1e-9, 0.1), ("ill-conditioned", W_ACC_DEFAULT, 1e-4)] {
            let opts = TemporalOptions { w_acc, ..Default::default() };
            let s = seq(&ik, &opts, &times, &targets);
            let v = Vars {
                qpos: start.iter().map(|s| s.qpos.clone()).collect(),
                delta: vec![0.0; 2],
                offsets: ik.neutral().offsets,
            };
            let sys = s.linearize(&v).unwrap().damped(lambda);
            let f = BandChol::new(&sys.band, sys.p).unwrap();
            let exact: Vec<Vec<Vec<f64>>> = sys.rhs.iter().map(|b| f.solve(b)).collect();
            assert!(rel_residual(&sys, &exact) < 1e-10);
            let mut reached = None;
            for k in [5usize, 10, 20, 40, 80, 160, 320, 640, 1280] {
                let x = pcg.solve(std::slice::from_ref(&sys), k).unwrap().remove(0);
                let r = rel_residual(&sys, &x);
                eprintln!("{what}: {k} iterations, relative residual {r:.2e}");
                if r <= 1e-4 {
                    let scale = exact.iter().flatten().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
                    let err = x
                        .iter()
                        .flatten()
                        .flatten()
                        .zip(exact.iter().flatten().flatten())
                        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                    eprintln!("{what}: max |x − x_chol| = {err:.2e} of {scale:.2e}");
                    reached = Some(k);
                    break;
                }
            }
            let k = reached.unwrap_or_else(|| panic!("{what}: PCG did not reach 1e-4 in 1280 iterations"));
            if what == "well-conditioned" {
                assert!(k <= 20, "{what}: {k} iterations");
            }
        }
    }

    #[test]
    fn refine_gpu_reaches_the_cpu_objective_and_two_sequences_batch_as_each_alone() {
        let (_g, gpu) = gpu();
        let pcg = BandPcg::new(&gpu).unwrap();
        let ik = chain();
        let times: Vec<f64> = (0..40).filter(|i| *i != 17).map(|i| i as f64 * 0.01).collect();
        let (targets, start) = problem(&ik, &times);
        let opts = TemporalOptions { w_acc: 1e-6, ..Default::default() };
        let cpu = refine(&ik, &times, &targets, &start, &opts).unwrap();
        let g = refine_gpu(&pcg, &ik, &times, &targets, &start, &opts).unwrap();
        let rel = (g.cost_after - cpu.cost_after).abs() / cpu.cost_after;
        eprintln!(
            "chain: CPU {:.6e}, GPU {:.6e} (rel {rel:.1e}), {} vs {} steps",
            cpu.cost_after, g.cost_after, cpu.accepted, g.accepted
        );
        assert!(g.cost_after < g.cost_before);
        assert!(rel < 1e-3, "GPU objective {} vs CPU {}", g.cost_after, cpu.cost_after);
        // In windows (each window's steps one PCG per round): the same objective as the CPU's.
        let w = TemporalOptions { window: 14, overlap: 6, ..opts.clone() };
        let (cw, gw) = (
            refine(&ik, &times, &targets, &start, &w).unwrap(),
            refine_gpu(&pcg, &ik, &times, &targets, &start, &w).unwrap(),
        );
        let relw = (gw.cost_after - cw.cost_after).abs() / cw.cost_after;
        eprintln!("chain, windows of 14: CPU {:.6e}, GPU {:.6e} (rel {relw:.1e})", cw.cost_after, gw.cost_after);
        assert!(relw < 1e-3, "windowed: GPU objective {} vs CPU {}", gw.cost_after, cw.cost_after);
        // A second, shorter sequence batched with the first: each answer is its own.
        let t2: Vec<f64> = (0..23).map(|i| i as f64 * 0.02).collect();
        let (tg2, st2) = problem(&ik, &t2);
        let alone2 = refine_gpu(&pcg, &ik, &t2, &tg2, &st2, &opts).unwrap();
        let both = refine_many_gpu(&pcg, &[(&ik, &times, &targets, &start), (&ik, &t2, &tg2, &st2)], &opts).unwrap();
        assert_eq!(both.len(), 2);
        for (b, a) in both.iter().zip([&g, &alone2]) {
            assert_eq!(b.accepted, a.accepted);
            assert_eq!(b.delta, a.delta);
            for (fb, fa) in b.frames.iter().zip(&a.frames) {
                assert_eq!(fb.state.qpos, fa.state.qpos);
            }
        }
    }
}
