//! The f64 CPU reference of the staged LM solver (one problem at a time).

use super::prior::{PosePrior, PriorError};
use super::{Config, Solution, Stage, State, Targets};
use crate::fk::{self, integrate, Params};
use crate::mjcf::{JointType, Model};
use crate::scale::ScaleMatrix;

/// Errors of IK inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LmError {
    /// An input has the wrong length.
    #[error("{what}: expected {expected} values, got {got}")]
    Length {
        /// Which input.
        what: &'static str,
        /// Expected count.
        expected: usize,
        /// Given count.
        got: usize,
    },
    /// A solve behind an async API suspended where it was expected to run straight through
    /// ([`super::run_ready`]); it needs an async executor.
    #[error(
        "the solve suspended on an await point; drive it with an async executor (e.g. the GPU solver's async API)"
    )]
    Suspended,
    /// The start state is not finite.
    #[error("start state: {what}[{index}] is not finite")]
    NotFinite {
        /// Which part.
        what: &'static str,
        /// Index.
        index: usize,
    },
}

/// A body model prepared for IK: tree, scaling, which site each marker is, locked DOFs and the
/// DOFs that belong to the hands.
#[derive(Debug, Clone, PartialEq)]
pub struct IkModel {
    /// The kinematic tree.
    pub model: Model,
    /// The group→body scaling matrix.
    pub scale: ScaleMatrix,
    /// Site index of each marker.
    pub marker_sites: Vec<usize>,
    /// DOFs held fixed.
    pub locked_dofs: Vec<usize>,
    /// DOFs of the hands and fingers (moved only in stages with `hands`).
    pub hand_dofs: Vec<usize>,
    /// Quadratic prior on hinge/slide coordinates (coordinate tasks, held and coupled DOFs).
    pub prior: PosePrior,
}

impl IkModel {
    /// B3D-99 with its 102 markers, 14 groups, locked knee DOFs; hand DOFs are those of bodies
    /// in the hand scale groups.
    pub fn b3d99() -> Self {
        let b = crate::b3d99::B3d99::get();
        let m = &b.model;
        let hand_groups = [11usize, 12];
        let hand_dofs = (0..m.nv)
            .filter(|&d| {
                let j = m.joints.iter().find(|j| j.dof_adr <= d && d < j.dof_adr + j.nv());
                j.is_some_and(|j| b.scale.groups_of(j.body).iter().any(|g| hand_groups.contains(g)))
            })
            .collect();
        IkModel {
            model: m.clone(),
            scale: b.scale.clone(),
            marker_sites: b.marker_sites.clone(),
            locked_dofs: b.locked_dofs.clone(),
            hand_dofs,
            prior: PosePrior::default(),
        }
    }

    /// Lock hinge/slide DOF `dof` at `value`: it leaves every stage's unknowns, and the neutral
    /// start (the cold start of every frame) carries `value`.
    pub fn lock(&mut self, dof: usize, value: f64) -> Result<(), PriorError> {
        let m = &self.model;
        let j = m.joints.iter().find(|j| j.dof_adr <= dof && dof < j.dof_adr + j.nv());
        let Some(j) = j.filter(|j| matches!(j.kind, JointType::Hinge | JointType::Slide)) else {
            return Err(PriorError::NotScalar { dof, what: "only hinge and slide DOFs can be locked".into() });
        };
        if !value.is_finite() {
            return Err(PriorError::Bad { what: "locked value", value, nonnegative: false });
        }
        let adr = j.qpos_adr;
        self.model.qpos0[adr] = value;
        if !self.locked_dofs.contains(&dof) {
            self.locked_dofs.push(dof);
        }
        Ok(())
    }

    /// Number of markers.
    pub fn nmarkers(&self) -> usize {
        self.marker_sites.len()
    }

    /// Per marker, whether it moves with a hand joint. While the hand joints are frozen (the
    /// stages before the full pose) such markers could only be matched by twisting the whole
    /// arm into a wrong basin, so both solvers leave them out of those stages.
    pub fn hand_markers(&self) -> Vec<bool> {
        let m = &self.model;
        let hand_bodies: Vec<usize> = self
            .hand_dofs
            .iter()
            .filter_map(|&d| m.joints.iter().find(|j| j.dof_adr <= d && d < j.dof_adr + j.nv()))
            .map(|j| j.body)
            .collect();
        self.marker_sites
            .iter()
            .map(|&s| hand_bodies.iter().any(|&h| crate::fk::cpu::is_ancestor(m, h, m.sites[s].body)))
            .collect()
    }

    /// The neutral start state (qpos0, zero deltas and offsets).
    pub fn neutral(&self) -> State {
        State {
            qpos: self.model.qpos0.clone(),
            delta: vec![0.0; self.scale.ngroups()],
            offsets: vec![0.0; 3 * self.model.sites.len()],
        }
    }
}

/// Dense Cholesky factor L (lower, row-major, `a = L Lᵀ`) of the n × n SPD `a` (its lower
/// triangle read); `None` when `a` is not positive definite. The LM, the sequence refinement's
/// blocks and the band PCG's preconditioner share it.
pub fn cholesky(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}

/// Dense Cholesky solve of the SPD system `a x = b` (n × n, row-major); `None` when `a` is not
/// positive definite.
pub fn cholesky_solve(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let l = cholesky(a, n)?;
    let mut y = vec![0.0; n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * y[k];
        }
        y[i] = s / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    Some(x)
}

struct Eval {
    cost: f64,
    marker_cost: f64,
    fk: fk::Fk,
}

/// Rotation angle of a ball quaternion and its unit axis (body frame).
pub(crate) fn ball_angle(q: &[f64]) -> (f64, [f64; 3]) {
    let s = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let v = [s * q[1], s * q[2], s * q[3]];
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let angle = 2.0 * n.atan2(s * q[0]);
    if n < 1e-12 {
        (angle, [0.0; 3])
    } else {
        (angle, [v[0] / n, v[1] / n, v[2] / n])
    }
}

/// One marker's offset block in the Schur complement: its site, A = Jpᵀ Jo (one row per
/// pose/scale column), the offset gradient, and the block's scalar diagonal (w + w_offset).
struct OffsetBlock {
    site: usize,
    a_rows: Vec<[f64; 3]>,
    go: [f64; 3],
    d: f64,
}

#[derive(Clone)]
struct Solver<'a> {
    ik: &'a IkModel,
    cfg: &'a Config,
    targets: &'a Targets,
    used: Vec<usize>,
}

impl Solver<'_> {
    fn eval(&self, st: &State) -> Eval {
        let m = &self.ik.model;
        let scales = self.ik.scale.body_scales(&st.delta).unwrap_or_else(|_| vec![1.0; m.bodies.len()]);
        let fk = fk::forward(m, &st.qpos, &Params { scales: Some(&scales), offsets: Some(&st.offsets) })
            .unwrap_or_else(|_| unreachable!("the state was validated and stays finite"));
        let mut marker_cost = 0.0;
        for &k in &self.used {
            let x = fk.site_xpos[self.ik.marker_sites[k]];
            let t = self.targets.positions[k];
            marker_cost +=
                self.targets.weights[k] * ((x[0] - t[0]).powi(2) + (x[1] - t[1]).powi(2) + (x[2] - t[2]).powi(2));
        }
        let mut cost = marker_cost;
        cost += self.cfg.w_scale * st.delta.iter().map(|d| d * d).sum::<f64>();
        cost += self.cfg.w_offset * st.offsets.iter().map(|o| o * o).sum::<f64>();
        cost += self.ik.prior.cost(&st.qpos);
        for j in &m.joints {
            match j.kind {
                JointType::Hinge | JointType::Slide if j.limited => {
                    let q = st.qpos[j.qpos_adr];
                    let v = (q - j.range[1]).max(0.0) + (q - j.range[0]).min(0.0);
                    cost += self.cfg.w_limit * v * v;
                }
                JointType::Ball if j.limited => {
                    let (a, _) = ball_angle(&st.qpos[j.qpos_adr..j.qpos_adr + 4]);
                    let v = (a - j.range[1]).max(0.0);
                    cost += self.cfg.w_limit * v * v;
                }
                _ => {}
            }
        }
        Eval { cost, marker_cost, fk }
    }

    /// One damped step from `st` (evaluated as `ev`) at damping `lambda`; `None` if the damped
    /// system could not be factorised.
    fn step(&self, st: &State, ev: &Eval, stage: &Stage, dofs: &[usize], lambda: f64) -> Option<State> {
        let m = &self.ik.model;
        let nv = m.nv;
        let ng = if stage.scale { self.ik.scale.ngroups() } else { 0 };
        let np = dofs.len() + ng;
        let mut h = vec![0.0; np * np];
        let mut g = vec![0.0; np];
        // Per used marker (offset stage): A = Jpᵀ Jo (np × 3), go = Joᵀ r, d = w + w_offset.
        let mut blocks: Vec<OffsetBlock> = Vec::new();
        for &k in &self.used {
            let site = self.ik.marker_sites[k];
            let w = self.targets.weights[k];
            let x = ev.fk.site_xpos[site];
            let t = self.targets.positions[k];
            let r = [x[0] - t[0], x[1] - t[1], x[2] - t[2]];
            let jq = fk::jac_site(m, &ev.fk, site);
            let (js, rot) = fk::site_param_jacobian(m, &ev.fk, site);
            // Columns of this marker's residual Jacobian (unweighted), 3 rows each.
            let mut cols: Vec<[f64; 3]> = dofs.iter().map(|&d| [jq[d], jq[nv + d], jq[2 * nv + d]]).collect();
            if ng > 0 {
                let nb = m.bodies.len();
                for gi in 0..ng {
                    let mut c = [0.0; 3];
                    for b in 0..nb {
                        let raw = 1.0 + self.ik.scale.groups_of(b).iter().map(|&q| st.delta[q]).sum::<f64>();
                        if self.ik.scale.groups_of(b).contains(&gi)
                            && raw > crate::scale::MIN_SCALE
                            && raw < crate::scale::MAX_SCALE
                        {
                            for r in 0..3 {
                                c[r] += js[r * nb + b];
                            }
                        }
                    }
                    cols.push(c);
                }
            }
            for a in 0..np {
                g[a] += w * (cols[a][0] * r[0] + cols[a][1] * r[1] + cols[a][2] * r[2]);
                for b in 0..=a {
                    let v = w * (cols[a][0] * cols[b][0] + cols[a][1] * cols[b][1] + cols[a][2] * cols[b][2]);
                    h[a * np + b] += v;
                }
            }
            if stage.offsets {
                // ∂x/∂o = R (rows of the body rotation): A[a] = w · colsᵀ R.
                let a_rows: Vec<[f64; 3]> = cols
                    .iter()
                    .map(|c| {
                        let mut out = [0.0; 3];
                        for j in 0..3 {
                            out[j] = w * (c[0] * rot[j] + c[1] * rot[3 + j] + c[2] * rot[6 + j]);
                        }
                        out
                    })
                    .collect();
                let o = &st.offsets[3 * site..3 * site + 3];
                let mut go = [0.0; 3];
                for j in 0..3 {
                    go[j] = w * (r[0] * rot[j] + r[1] * rot[3 + j] + r[2] * rot[6 + j]) + self.cfg.w_offset * o[j];
                }
                blocks.push(OffsetBlock { site, a_rows, go, d: w + self.cfg.w_offset });
            }
        }
        // Priors on the pose and scale columns.
        for (a, &d) in dofs.iter().enumerate() {
            let j = m.joints.iter().find(|j| j.dof_adr <= d && d < j.dof_adr + j.nv()).unwrap_or(&m.joints[0]);
            match j.kind {
                JointType::Hinge | JointType::Slide if j.limited => {
                    let q = st.qpos[j.qpos_adr];
                    let v = (q - j.range[1]).max(0.0) + (q - j.range[0]).min(0.0);
                    if v != 0.0 {
                        h[a * np + a] += self.cfg.w_limit;
                        g[a] += self.cfg.w_limit * v;
                    }
                }
                JointType::Ball if j.limited && d == j.dof_adr && a + 2 < dofs.len() && dofs[a + 2] == d + 2 => {
                    // Cone residual √w·(angle − max): its Jacobian over the ball's three
                    // body-frame DOFs is the rotation axis.
                    let (angle, axis) = ball_angle(&st.qpos[j.qpos_adr..j.qpos_adr + 4]);
                    let v = (angle - j.range[1]).max(0.0);
                    if v > 0.0 {
                        for i in 0..3 {
                            g[a + i] += self.cfg.w_limit * v * axis[i];
                            for k in 0..=i {
                                h[(a + i) * np + a + k] += self.cfg.w_limit * axis[i] * axis[k];
                            }
                        }
                    }
                }
                _ => {}
            }
        }
        for gi in 0..ng {
            let a = dofs.len() + gi;
            h[a * np + a] += self.cfg.w_scale;
            g[a] += self.cfg.w_scale * st.delta[gi];
        }
        if !self.ik.prior.is_empty() {
            // Lower and upper entries both land; the copy below keeps the lower ones.
            let mut col = vec![None; nv];
            for (a, &d) in dofs.iter().enumerate() {
                col[d] = Some(a);
            }
            self.ik.prior.add_to(&st.qpos, &col, &mut h, &mut g, np);
        }
        for a in 0..np {
            for b in 0..a {
                h[b * np + a] = h[a * np + b];
            }
        }
        // Marquardt damping, then the Schur complement of the offset blocks.
        let mut s = h.clone();
        for a in 0..np {
            s[a * np + a] += lambda * h[a * np + a].max(1e-9);
        }
        let mut rhs: Vec<f64> = g.iter().map(|v| -v).collect();
        for OffsetBlock { a_rows, go, d, .. } in &blocks {
            let dd = d * (1.0 + lambda);
            for a in 0..np {
                let ga = a_rows[a];
                rhs[a] += (ga[0] * go[0] + ga[1] * go[1] + ga[2] * go[2]) / dd;
                for b in 0..np {
                    let gb = a_rows[b];
                    s[a * np + b] -= (ga[0] * gb[0] + ga[1] * gb[1] + ga[2] * gb[2]) / dd;
                }
            }
        }
        let dp = cholesky_solve(&s, &rhs, np)?;
        let mut next = st.clone();
        let mut v = vec![0.0; nv];
        for (a, &d) in dofs.iter().enumerate() {
            v[d] = dp[a];
        }
        integrate(m, &mut next.qpos, &v, 1.0);
        for gi in 0..ng {
            next.delta[gi] += dp[dofs.len() + gi];
        }
        for OffsetBlock { site, a_rows, go, d } in &blocks {
            let dd = d * (1.0 + lambda);
            for j in 0..3 {
                let atdp: f64 = (0..np).map(|a| a_rows[a][j] * dp[a]).sum();
                next.offsets[3 * site + j] -= (go[j] + atdp) / dd;
            }
        }
        Some(next)
    }
}

fn stage_dofs(ik: &IkModel, stage: &Stage) -> Vec<usize> {
    let m = &ik.model;
    let mut out = Vec::new();
    for j in &m.joints {
        let is_root = j.kind == JointType::Free;
        for d in j.dof_adr..j.dof_adr + j.nv() {
            let hand = ik.hand_dofs.contains(&d);
            let take = if is_root {
                stage.root
            } else if hand {
                stage.hands
            } else {
                stage.body
            };
            if take && !ik.locked_dofs.contains(&d) {
                out.push(d);
            }
        }
    }
    out
}

/// Normalises every free/ball quaternion of `qpos` in place (a zero one becomes the identity).
pub fn normalize_quats(m: &Model, qpos: &mut [f64]) {
    for j in &m.joints {
        let a = j.qpos_adr + if j.kind == JointType::Free { 3 } else { 0 };
        if matches!(j.kind, JointType::Free | JointType::Ball) {
            let n = qpos[a..a + 4].iter().map(|x| x * x).sum::<f64>().sqrt();
            if n > 1e-12 {
                qpos[a..a + 4].iter_mut().for_each(|x| *x /= n);
            } else {
                qpos[a..a + 4].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
            }
        }
    }
}

/// The lengths of one problem's targets and start against `ik`, and the start's finiteness.
pub(crate) fn check_problem(ik: &IkModel, targets: &Targets, start: &State) -> Result<(), LmError> {
    let m = &ik.model;
    let nm = ik.nmarkers();
    let checks = [
        ("target positions", targets.positions.len(), nm),
        ("target weights", targets.weights.len(), nm),
        ("qpos", start.qpos.len(), m.nq),
        ("scale deltas", start.delta.len(), ik.scale.ngroups()),
        ("offsets", start.offsets.len(), 3 * m.sites.len()),
    ];
    for (what, got, expected) in checks {
        if got != expected {
            return Err(LmError::Length { what, expected, got });
        }
    }
    for (what, v) in [("qpos", &start.qpos), ("delta", &start.delta), ("offsets", &start.offsets)] {
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(LmError::NotFinite { what, index });
        }
    }
    Ok(())
}

/// Solve one problem from `start` with the staged schedule of `cfg`.
pub fn solve(ik: &IkModel, cfg: &Config, targets: &Targets, start: &State) -> Result<Solution, LmError> {
    check_problem(ik, targets, start)?;
    let m = &ik.model;
    let nm = ik.nmarkers();
    let used: Vec<usize> = (0..nm)
        .filter(|&k| {
            targets.weights[k] > 0.0
                && targets.weights[k].is_finite()
                && targets.positions[k].iter().all(|v| v.is_finite())
        })
        .collect();
    let solver = Solver { ik, cfg, targets, used };
    let mut st = start.clone();
    // Start from unit quaternions (the step retracts onto them from there on).
    normalize_quats(m, &mut st.qpos);
    let mut accepted = Vec::new();
    let flag = if solver.used.is_empty() {
        Some("no usable markers (all missing, non-finite or zero weight)".to_string())
    } else {
        None
    };
    if flag.is_none() {
        // Hand-moved markers sit out the stages that freeze the hands (IkModel::hand_markers).
        let hand = ik.hand_markers();
        for stage in &cfg.stages {
            let dofs = stage_dofs(ik, stage);
            let staged_used: Vec<usize> = solver.used.iter().copied().filter(|&k| stage.hands || !hand[k]).collect();
            let staged = Solver {
                used: if staged_used.is_empty() { solver.used.clone() } else { staged_used },
                ..solver.clone()
            };
            let solver = &staged;
            let mut ev = solver.eval(&st);
            let mut lambda = cfg.damping;
            let mut n_ok = 0;
            for _ in 0..stage.iterations {
                let trial = solver.step(&st, &ev, stage, &dofs, lambda);
                let next = trial.map(|t| (solver.eval(&t), t));
                match next {
                    Some((e, t)) if e.cost.is_finite() && e.cost < ev.cost => {
                        let rel = (ev.cost - e.cost) / ev.cost.max(1e-300);
                        st = t;
                        ev = e;
                        lambda = (lambda * 0.3).max(1e-9);
                        n_ok += 1;
                        if rel < cfg.tolerance {
                            break;
                        }
                    }
                    _ => {
                        lambda *= 10.0;
                        if lambda > 1e12 {
                            break;
                        }
                    }
                }
            }
            accepted.push(n_ok);
        }
    }
    let ev = solver.eval(&st);
    let mut residuals = vec![f64::NAN; nm];
    let mut sq = 0.0;
    for &k in &solver.used {
        let x = ev.fk.site_xpos[ik.marker_sites[k]];
        let t = targets.positions[k];
        let d2 = (x[0] - t[0]).powi(2) + (x[1] - t[1]).powi(2) + (x[2] - t[2]).powi(2);
        residuals[k] = d2.sqrt();
        sq += d2;
    }
    let n = solver.used.len();
    Ok(Solution {
        cost: ev.cost,
        marker_cost: ev.marker_cost,
        rms: if n > 0 { (sq / n as f64).sqrt() } else { f64::NAN },
        residuals,
        accepted,
        used_markers: n,
        flag,
        state: st,
    })
}
