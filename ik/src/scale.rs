//! Segment scaling (docs/b3d99.md#scale-groups): a 0/1 group→body matrix maps zero-centred group
//! deltas δ to per-body isotropic scales `s_b = clip(1 + Σ_g M[b,g] δ_g, 0.05, 5)`.
//!
//! A body's scale acts on the positions of its children (a child's origin is written in this
//! body's frame, so this scale sets the length of the segment that ends at the child) and on
//! its own sites; marker offsets are added after scaling and are not scaled.

/// Smallest per-body scale.
pub const MIN_SCALE: f64 = 0.05;
/// Largest per-body scale.
pub const MAX_SCALE: f64 = 5.0;

/// Errors of scale inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScaleError {
    /// δ has the wrong length.
    #[error("scale deltas: expected {expected} values (one per group), got {got}")]
    Length {
        /// Number of groups.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A δ value is NaN or infinite.
    #[error("scale delta {index} (group `{group}`) is not finite: {value}")]
    NotFinite {
        /// Group index.
        index: usize,
        /// Group name.
        group: String,
        /// The value.
        value: f64,
    },
    /// A matrix entry names a body or group that does not exist.
    #[error("scale matrix entry (body {body}, group {group}) is outside {nbody} bodies × {ngroups} groups")]
    Entry {
        /// Body index.
        body: usize,
        /// Group index.
        group: usize,
        /// Number of bodies.
        nbody: usize,
        /// Number of groups.
        ngroups: usize,
    },
}

/// The group→body scaling matrix of a model (bodies include the world, whose row is empty).
#[derive(Debug, Clone, PartialEq)]
pub struct ScaleMatrix {
    names: Vec<String>,
    nbody: usize,
    /// For each body, the groups it belongs to.
    member: Vec<Vec<usize>>,
}

impl ScaleMatrix {
    /// A matrix from group names and (body, group) memberships.
    pub fn new(nbody: usize, names: Vec<String>, entries: &[(usize, usize)]) -> Result<Self, ScaleError> {
        let mut member = vec![Vec::new(); nbody];
        for &(body, group) in entries {
            if body >= nbody || group >= names.len() {
                return Err(ScaleError::Entry { body, group, nbody, ngroups: names.len() });
            }
            if !member[body].contains(&group) {
                member[body].push(group);
            }
        }
        Ok(Self { names, nbody, member })
    }

    /// No groups: every body keeps scale 1 (any model without a scaling table).
    pub fn none(nbody: usize) -> Self {
        Self { names: Vec::new(), nbody, member: vec![Vec::new(); nbody] }
    }

    /// Group names, in δ order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Number of groups.
    pub fn ngroups(&self) -> usize {
        self.names.len()
    }

    /// Number of bodies (rows).
    pub fn nbody(&self) -> usize {
        self.nbody
    }

    /// Groups body `b` belongs to.
    pub fn groups_of(&self, b: usize) -> &[usize] {
        &self.member[b]
    }

    /// The dense matrix, row-major nbody × ngroups, 0/1 entries.
    pub fn dense(&self) -> Vec<f64> {
        let g = self.ngroups();
        let mut m = vec![0.0; self.nbody * g];
        for (b, groups) in self.member.iter().enumerate() {
            for &k in groups {
                m[b * g + k] = 1.0;
            }
        }
        m
    }

    fn check(&self, delta: &[f64]) -> Result<(), ScaleError> {
        if delta.len() != self.ngroups() {
            return Err(ScaleError::Length { expected: self.ngroups(), got: delta.len() });
        }
        if let Some((index, &value)) = delta.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ScaleError::NotFinite { index, group: self.names[index].clone(), value });
        }
        Ok(())
    }

    fn raw(&self, b: usize, delta: &[f64]) -> f64 {
        1.0 + self.member[b].iter().map(|&g| delta[g]).sum::<f64>()
    }

    /// Per-body scales for group deltas `delta`, clipped to [`MIN_SCALE`, `MAX_SCALE`].
    pub fn body_scales(&self, delta: &[f64]) -> Result<Vec<f64>, ScaleError> {
        self.check(delta)?;
        Ok((0..self.nbody).map(|b| self.raw(b, delta).clamp(MIN_SCALE, MAX_SCALE)).collect())
    }

    /// Chain rule from per-body scale gradients to group-delta gradients; zero where a body's
    /// scale is clipped (the clip is flat there).
    pub fn group_grad(&self, delta: &[f64], body_grad: &[f64]) -> Result<Vec<f64>, ScaleError> {
        self.check(delta)?;
        let mut g = vec![0.0; self.ngroups()];
        for (b, &grad) in body_grad.iter().enumerate().take(self.nbody) {
            let raw = self.raw(b, delta);
            if raw > MIN_SCALE && raw < MAX_SCALE {
                for &k in &self.member[b] {
                    g[k] += grad;
                }
            }
        }
        Ok(g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn additive_and_clipped() {
        let m = ScaleMatrix::new(3, vec!["a".into(), "all".into()], &[(1, 0), (1, 1), (2, 1)]).unwrap();
        let s = m.body_scales(&[0.2, 0.1]).unwrap();
        assert_eq!(s, vec![1.0, 1.3, 1.1]);
        let s = m.body_scales(&[10.0, -2.0]).unwrap();
        assert_eq!(s, vec![1.0, 5.0, MIN_SCALE]);
        let g = m.group_grad(&[10.0, -2.0], &[1.0, 1.0, 1.0]).unwrap();
        assert_eq!(g, vec![0.0, 0.0], "both bodies clipped: no gradient");
        let g = m.group_grad(&[0.0, 0.0], &[7.0, 2.0, 3.0]).unwrap();
        assert_eq!(g, vec![2.0, 5.0]);
        assert!(matches!(m.body_scales(&[0.0]), Err(ScaleError::Length { expected: 2, got: 1 })));
        let e = m.body_scales(&[f64::NAN, 0.0]).unwrap_err().to_string();
        assert!(e.contains("group `a`"), "{e}");
        assert!(ScaleMatrix::new(3, vec!["a".into()], &[(3, 0)]).is_err());
    }
}
