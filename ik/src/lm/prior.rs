//! A quadratic prior on hinge and slide coordinates, part of the LM objective of every solver
//! (CPU and GPU): `Σ_(a,b,v) v · e_a · e_b` with `e_d = q_d − q̄_d`, over a symmetric list of
//! entries (both `(a, b)` and `(b, a)` stored for an off-diagonal pair).
//!
//! It carries three things a fit needs: a coordinate held near a value (an OpenSim
//! `IKCoordinateTask`, or an undetermined coordinate held at neutral: one diagonal entry),
//! and coordinates coupled in a ratio (the lumbar levels sharing one trunk rotation: the
//! residuals `√w · (e_i − s_i · Σe / Σs)`, whose Gram matrix is a dense block). In LM terms the
//! prior is a linear residual `L e` with `LᵀL = C`, so it adds `C` to `JᵀJ` and `C e` to `Jᵀr`
//! (the solvers' gradient convention: half the cost's gradient).

use crate::mjcf::{JointType, Model};

/// Errors building a prior.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PriorError {
    /// The DOF is not a hinge or slide of the model.
    #[error("DOF {dof}: a coordinate prior applies to hinge and slide DOFs only ({what})")]
    NotScalar {
        /// The DOF.
        dof: usize,
        /// What it is.
        what: String,
    },
    /// A value or weight is not finite, or a weight is negative.
    #[error("{what} {value} must be finite{}", if *.nonnegative { " and ≥ 0" } else { "" })]
    Bad {
        /// Which number.
        what: &'static str,
        /// The value given.
        value: f64,
        /// Whether it must be ≥ 0.
        nonnegative: bool,
    },
    /// A coupling needs at least two DOFs and one ratio per DOF with a non-zero sum.
    #[error("coupling of {dofs} DOFs with {ratios} ratios summing to {sum}: need ≥ 2 DOFs, one ratio each, sum ≠ 0")]
    Coupling {
        /// DOFs given.
        dofs: usize,
        /// Ratios given.
        ratios: usize,
        /// Their sum.
        sum: f64,
    },
}

/// One entry of the prior's symmetric matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorEntry {
    /// Row DOF.
    pub a: usize,
    /// Column DOF.
    pub b: usize,
    /// Value (cost per rad² or m²).
    pub v: f64,
}

/// The quadratic coordinate prior of an [`super::IkModel`] (see the module docs).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PosePrior {
    /// Targets q̄ by DOF (`nv` long once any entry exists; only hinge/slide DOFs are read).
    pub target: Vec<f64>,
    /// The symmetric matrix, merged: one entry per `(a, b)`.
    pub entries: Vec<PriorEntry>,
    /// qpos address of each DOF in `target` (hinge/slide: their one qpos number).
    pub qpos_of: Vec<usize>,
}

fn check(what: &'static str, value: f64, nonnegative: bool) -> Result<(), PriorError> {
    if !value.is_finite() || (nonnegative && value < 0.0) {
        return Err(PriorError::Bad { what, value, nonnegative });
    }
    Ok(())
}

impl PosePrior {
    /// Whether the prior adds nothing.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    fn init(&mut self, m: &Model) {
        if self.target.len() != m.nv {
            self.target = vec![0.0; m.nv];
            self.qpos_of = vec![0; m.nv];
            for j in &m.joints {
                if matches!(j.kind, JointType::Hinge | JointType::Slide) {
                    self.target[j.dof_adr] = m.qpos0[j.qpos_adr];
                    self.qpos_of[j.dof_adr] = j.qpos_adr;
                }
            }
        }
    }

    fn scalar(m: &Model, dof: usize) -> Result<(), PriorError> {
        let j = m.joints.iter().find(|j| j.dof_adr <= dof && dof < j.dof_adr + j.nv());
        match j {
            Some(j) if matches!(j.kind, JointType::Hinge | JointType::Slide) => Ok(()),
            Some(j) => Err(PriorError::NotScalar { dof, what: format!("{:?} joint {:?}", j.kind, j.name) }),
            None => Err(PriorError::NotScalar { dof, what: format!("the model has {} DOFs", m.nv) }),
        }
    }

    fn add(&mut self, a: usize, b: usize, v: f64) {
        match self.entries.iter_mut().find(|e| e.a == a && e.b == b) {
            Some(e) => e.v += v,
            None => self.entries.push(PriorEntry { a, b, v }),
        }
    }

    /// Hold DOF `dof` near `value` with `weight` (cost `weight · (q − value)²`). A DOF that
    /// already has a diagonal term keeps one, centred on the weighted mean of the two targets.
    pub fn hold(&mut self, m: &Model, dof: usize, value: f64, weight: f64) -> Result<(), PriorError> {
        Self::scalar(m, dof)?;
        check("prior value", value, false)?;
        check("prior weight", weight, true)?;
        self.init(m);
        let old = self.entries.iter().find(|e| e.a == dof && e.b == dof).map_or(0.0, |e| e.v);
        if old + weight > 0.0 {
            self.target[dof] = (old * self.target[dof] + weight * value) / (old + weight);
        }
        self.add(dof, dof, weight);
        Ok(())
    }

    /// Couple `dofs` so that their deviations from the targets keep the ratios `ratios`
    /// (residuals `√weight · (e_i − s_i · Σe / Σs)`); the sum stays free.
    pub fn couple(&mut self, m: &Model, dofs: &[usize], ratios: &[f64], weight: f64) -> Result<(), PriorError> {
        let sum: f64 = ratios.iter().sum();
        if dofs.len() < 2 || ratios.len() != dofs.len() || sum == 0.0 || !sum.is_finite() {
            return Err(PriorError::Coupling { dofs: dofs.len(), ratios: ratios.len(), sum });
        }
        for &d in dofs {
            Self::scalar(m, d)?;
        }
        check("coupling weight", weight, true)?;
        self.init(m);
        // L = I − s·1ᵀ/Σs; C = w·LᵀL.
        let n = dofs.len();
        let l = |i: usize, j: usize| (i == j) as u8 as f64 - ratios[i] / sum;
        for a in 0..n {
            for b in 0..n {
                let v: f64 = (0..n).map(|i| l(i, a) * l(i, b)).sum();
                if v != 0.0 {
                    self.add(dofs[a], dofs[b], weight * v);
                }
            }
        }
        Ok(())
    }

    /// The prior's cost at `qpos`.
    pub fn cost(&self, qpos: &[f64]) -> f64 {
        let e = |d: usize| qpos[self.qpos_of[d]] - self.target[d];
        self.entries.iter().map(|p| p.v * e(p.a) * e(p.b)).sum()
    }

    /// Add the prior to normal equations over the columns `col` (per DOF, `None` where the DOF
    /// is fixed in the stage): `h` (row-major, `np` wide) gets `C`, `g` gets `C e`.
    pub fn add_to(&self, qpos: &[f64], col: &[Option<usize>], h: &mut [f64], g: &mut [f64], np: usize) {
        for p in &self.entries {
            let Some(ca) = col[p.a] else { continue };
            g[ca] += p.v * (qpos[self.qpos_of[p.b]] - self.target[p.b]);
            if let Some(cb) = col[p.b] {
                h[ca * np + cb] += p.v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The DOFs of the five lumbar extension levels.
    pub(super) fn lumbar_extension(m: &Model) -> Vec<usize> {
        crate::b3d99::table::LUMBAR_LEVELS
            .iter()
            .map(|l| m.joints[m.joint_id(&format!("{l}_extension")).unwrap()].dof_adr)
            .collect()
    }

    #[test]
    fn a_coupling_leaves_the_ratio_direction_free_and_penalises_the_rest() {
        let b = crate::b3d99::B3d99::get();
        let m = &b.model;
        let dofs = lumbar_extension(m);
        let ratios = [1.0, 2.0, 1.0, 1.0, 3.0];
        let mut p = PosePrior::default();
        p.couple(m, &dofs, &ratios, 10.0).unwrap();
        let mut q = m.qpos0.clone();
        for (i, &d) in dofs.iter().enumerate() {
            q[p.qpos_of[d]] = 0.05 * ratios[i];
        }
        assert!(p.cost(&q).abs() < 1e-15, "{}", p.cost(&q));
        q[p.qpos_of[dofs[0]]] += 0.1;
        assert!(p.cost(&q) > 1e-3);
        // The gradient C·e matches the cost's central difference (half of it).
        let mut h = vec![0.0; m.nv * m.nv];
        let mut g = vec![0.0; m.nv];
        let col: Vec<Option<usize>> = (0..m.nv).map(Some).collect();
        p.add_to(&q, &col, &mut h, &mut g, m.nv);
        for &d in &dofs {
            let a = p.qpos_of[d];
            let (mut up, mut dn) = (q.clone(), q.clone());
            up[a] += 1e-6;
            dn[a] -= 1e-6;
            let fd = (p.cost(&up) - p.cost(&dn)) / 2e-6;
            assert!((0.5 * fd - g[d]).abs() < 1e-6, "{d}: {fd} vs {}", g[d]);
        }
    }

    #[test]
    fn holds_merge_and_refuse_non_scalar_dofs() {
        let b = crate::b3d99::B3d99::get();
        let m = &b.model;
        let d = m.joints[m.joint_id("neck_rotation").unwrap()].dof_adr;
        let mut p = PosePrior::default();
        p.hold(m, d, 0.2, 1.0).unwrap();
        p.hold(m, d, 0.4, 3.0).unwrap();
        assert_eq!(p.entries.len(), 1);
        assert!((p.target[d] - 0.35).abs() < 1e-12 && p.entries[0].v == 4.0);
        assert!(matches!(p.hold(m, 0, 0.0, 1.0), Err(PriorError::NotScalar { .. })));
        assert!(matches!(p.hold(m, d, f64::NAN, 1.0), Err(PriorError::Bad { .. })));
        assert!(matches!(p.couple(m, &[d], &[1.0], 1.0), Err(PriorError::Coupling { .. })));
    }
}

impl PosePrior {
    /// Hold the sum of `dofs` near `value` with `weight` (cost `weight · (Σ q_i − value)²`, an
    /// OpenSim coordinate task on a joint B3D-99 splits into levels, e.g. `lumbar_extension`
    /// over the five lumbar levels). The targets of `dofs` are re-centred on `value` split in
    /// `ratios` (any other entry on these DOFs then acts around the new targets); the split
    /// itself is left free.
    pub fn hold_sum(
        &mut self,
        m: &Model,
        dofs: &[usize],
        ratios: &[f64],
        value: f64,
        weight: f64,
    ) -> Result<(), PriorError> {
        let sum: f64 = ratios.iter().sum();
        if dofs.is_empty() || ratios.len() != dofs.len() || sum == 0.0 || !sum.is_finite() {
            return Err(PriorError::Coupling { dofs: dofs.len(), ratios: ratios.len(), sum });
        }
        for &d in dofs {
            Self::scalar(m, d)?;
        }
        check("prior value", value, false)?;
        check("prior weight", weight, true)?;
        self.init(m);
        for (&d, r) in dofs.iter().zip(ratios) {
            self.target[d] = value * r / sum;
        }
        for &a in dofs {
            for &b in dofs {
                self.add(a, b, weight);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod hold_sum_tests {
    use super::tests::lumbar_extension;
    use super::*;

    #[test]
    fn hold_sum_costs_the_squared_sum_error_and_leaves_the_split_free() {
        let b = crate::b3d99::B3d99::get();
        let m = &b.model;
        let dofs = lumbar_extension(m);
        let mut p = PosePrior::default();
        p.hold_sum(m, &dofs, &[1.0; 5], 0.3, 2.0).unwrap();
        let mut q = m.qpos0.clone();
        // Any split of 0.3 costs nothing; 0.4 in all costs 2 · 0.1².
        for (i, &d) in dofs.iter().enumerate() {
            q[p.qpos_of[d]] = [0.3, 0.0, -0.1, 0.05, 0.05][i];
        }
        assert!(p.cost(&q).abs() < 1e-15, "{}", p.cost(&q));
        q[p.qpos_of[dofs[2]]] += 0.1;
        assert!((p.cost(&q) - 0.02).abs() < 1e-12, "{}", p.cost(&q));
        let mut h = vec![0.0; m.nv * m.nv];
        let mut g = vec![0.0; m.nv];
        let col: Vec<Option<usize>> = (0..m.nv).map(Some).collect();
        p.add_to(&q, &col, &mut h, &mut g, m.nv);
        for &d in &dofs {
            assert!((g[d] - 2.0 * 0.1).abs() < 1e-12, "{d}: {}", g[d]);
        }
        assert!(matches!(p.hold_sum(m, &dofs, &[1.0], 0.0, 1.0), Err(PriorError::Coupling { .. })));
        assert!(matches!(p.hold_sum(m, &[0], &[1.0], 0.0, 1.0), Err(PriorError::NotScalar { .. })));
    }
}
