//! OpenSim IK setups on B3D-99: `IKCoordinateTask`s become coordinate holds of the LM's pose
//! prior (`IkModel::prior.hold`: OpenSim's task cost `weight · (q − value)²` in radians is the
//! same quadratic as ours, where a marker costs `weight · m²`), and coordinates an `.osim`
//! locks become locked DOFs (`IkModel::lock`).
//!
//! Coordinate mapping (OpenSim gait models → B3D-99):
//!
//! | OpenSim coordinate | B3D-99 | conversion |
//! |---|---|---|
//! | `ankle_angle_*`, `subtalar_angle_*`, `elbow_flex_*`, `pro_sup_*`, `wrist_flex_*`, `wrist_dev_*` (and any B3D-99 hinge name, e.g. `neck_rotation`) | the hinge of that name | none |
//! | `knee_angle_*` | hinge `knee_angle_*` (+ flexion) | negated when [`CoordinateSetup::knee_flexion_negative`] (gait2392/2354, Hamner 2010) |
//! | `lumbar_extension/bending/rotation` | the sum of the five levels' `*_extension/bending/rotation` | a task holds the sum ([`crate::lm::PosePrior::hold_sum`], split equally); a lock locks each level at a fifth |
//! | `hip_*`, `arm_*` | components of the ball joints `hip_*`, `shoulder_*` | not applied: a note |
//! | `pelvis_*` | components of the free root | not applied: a note |
//! | `mtp_angle_*` | none: B3D-99's toes are welded to the calcaneus | not applied: a note |
//! | anything else | none | not applied: a note |
//!
//! A `default_value` task holds the coordinate at the `.osim`'s `<default_value>` when the
//! model is known, else at B3D-99's neutral value (0); `from_file` tasks are ignored with a note.
//! A locked coordinate takes no task.

use crate::b3d99::table::LUMBAR_LEVELS;
use crate::lm::{IkModel, PriorError};
use crate::markerset::opensim::{CoordinateValue, IkCoordinateTask, OsimCoordinate};
use crate::mjcf::JointType;
use crate::text::sanitize;
use std::collections::{HashMap, HashSet};

/// Coordinate tasks and locks to apply to the IK model of a fit.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CoordinateSetup {
    /// `IKCoordinateTask`s of an IK setup.
    pub tasks: Vec<IkCoordinateTask>,
    /// The `.osim` model's coordinates (for `locked` and `default_value`).
    pub coordinates: Vec<OsimCoordinate>,
    /// The model defines `knee_angle_*` negative in flexion (gait2392/2354, Hamner 2010).
    pub knee_flexion_negative: bool,
}

/// Errors applying a coordinate setup.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    /// A hold or lock was refused.
    #[error("coordinate `{}`: {source}", sanitize(coordinate))]
    Prior {
        /// The OpenSim coordinate.
        coordinate: String,
        /// Why.
        source: PriorError,
    },
}

/// Where an OpenSim coordinate lands on B3D-99.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// One hinge DOF, with the sign from OpenSim's value to B3D-99's.
    Dof {
        /// The DOF.
        dof: usize,
        /// ±1.
        sign: f64,
    },
    /// The sum of several hinge DOFs (the lumbar levels).
    Sum(Vec<usize>),
    /// Not applied, with the reason.
    None(String),
}

fn hinge_dof(ik: &IkModel, name: &str) -> Option<usize> {
    let m = &ik.model;
    m.joint_id(name).map(|j| &m.joints[j]).filter(|j| j.kind == JointType::Hinge).map(|j| j.dof_adr)
}

/// Map OpenSim coordinate `name` onto B3D-99 (see the module docs).
pub fn map_coordinate(ik: &IkModel, name: &str, knee_flexion_negative: bool) -> Target {
    if let Some(side) = name.strip_prefix("knee_angle_") {
        if let Some(dof) = hinge_dof(ik, &format!("knee_angle_{side}")) {
            return Target::Dof { dof, sign: if knee_flexion_negative { -1.0 } else { 1.0 } };
        }
    }
    if let Some(dof) = hinge_dof(ik, name) {
        return Target::Dof { dof, sign: 1.0 };
    }
    if let Some(axis) = name.strip_prefix("lumbar_") {
        let dofs: Option<Vec<usize>> = LUMBAR_LEVELS.iter().map(|l| hinge_dof(ik, &format!("{l}_{axis}"))).collect();
        if let Some(d) = dofs {
            return Target::Sum(d);
        }
    }
    let ball = |joint: &str| {
        format!("a component of B3D-99's ball joint `{joint}` (one rotation, no separate coordinate): not applied")
    };
    let side = sanitize(name.rsplit('_').next().unwrap_or(""));
    Target::None(if name.starts_with("hip_") {
        ball(&format!("hip_{side}"))
    } else if name.starts_with("arm_") {
        ball(&format!("shoulder_{side}"))
    } else if name.starts_with("pelvis_") {
        "a component of B3D-99's free root joint (the pelvis pose follows the markers): not applied".into()
    } else if name.starts_with("mtp_angle") {
        "B3D-99's toes are welded to the calcaneus (no toe joint): not applied".into()
    } else {
        "no B3D-99 coordinate of that name or an OpenSim gait-model counterpart: not applied".into()
    })
}

impl CoordinateSetup {
    /// Whether there is nothing to apply.
    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty() && !self.coordinates.iter().any(|c| c.locked)
    }

    /// Lock the model's locked coordinates and hold the task coordinates in `ik`; one note per
    /// coordinate applied or not applied, naming it.
    pub fn apply(&self, ik: &mut IkModel) -> Result<Vec<String>, SetupError> {
        let mut notes = Vec::new();
        // Hash lookups: a scan per task made n tasks over n coordinates quadratic.
        let mut locked: HashSet<&str> = HashSet::new();
        let defaults: HashMap<&str, f64> = {
            let mut d = HashMap::with_capacity(self.coordinates.len());
            for c in &self.coordinates {
                // The first coordinate of a name, as the linear search found it.
                d.entry(c.name.as_str()).or_insert(c.default_value);
            }
            d
        };
        fn err(c: &str) -> impl Fn(PriorError) -> SetupError + '_ {
            move |source| SetupError::Prior { coordinate: c.to_string(), source }
        }
        for c in self.coordinates.iter().filter(|c| c.locked) {
            match map_coordinate(ik, &c.name, self.knee_flexion_negative) {
                Target::Dof { dof, sign } => {
                    ik.lock(dof, sign * c.default_value).map_err(err(&c.name))?;
                    notes.push(format!(
                        "{}: locked in the model at {:.4} (line {})",
                        sanitize(&c.name),
                        c.default_value,
                        c.line
                    ));
                }
                Target::Sum(dofs) => {
                    for &d in &dofs {
                        ik.lock(d, c.default_value / dofs.len() as f64).map_err(err(&c.name))?;
                    }
                    notes.push(format!(
                        "{}: locked in the model at {:.4}, each of the {} lumbar levels at a fifth (line {})",
                        sanitize(&c.name),
                        c.default_value,
                        dofs.len(),
                        c.line
                    ));
                }
                Target::None(why) => notes.push(format!("{}: locked in the model, but {why}", sanitize(&c.name))),
            }
            locked.insert(&c.name);
        }
        for t in &self.tasks {
            let what = format!("IKCoordinateTask {} (line {})", sanitize(&t.name), t.line);
            if !t.apply || t.weight == 0.0 {
                notes.push(format!("{what}: {}, not applied", if t.apply { "weight 0" } else { "apply false" }));
                continue;
            }
            if locked.contains(t.name.as_str()) {
                notes.push(format!("{what}: the coordinate is locked, the task is moot"));
                continue;
            }
            let value = match t.value {
                CoordinateValue::Manual(v) => v,
                CoordinateValue::Default => defaults.get(t.name.as_str()).copied().unwrap_or(0.0),
                CoordinateValue::FromFile => {
                    notes.push(format!(
                        "{what}: value_type from_file (a coordinate trajectory) is not supported: ignored"
                    ));
                    continue;
                }
            };
            match map_coordinate(ik, &t.name, self.knee_flexion_negative) {
                Target::Dof { dof, sign } => {
                    ik.prior.hold(&ik.model, dof, sign * value, t.weight).map_err(err(&t.name))?;
                    let flip = if sign < 0.0 {
                        format!(" (B3D-99 flexion {:.4}: negative in flexion)", -value)
                    } else {
                        String::new()
                    };
                    notes.push(format!("{what}: held at {value:.4}{flip} with weight {}", t.weight));
                }
                Target::Sum(dofs) => {
                    let ratios = vec![1.0; dofs.len()];
                    ik.prior.hold_sum(&ik.model, &dofs, &ratios, value, t.weight).map_err(err(&t.name))?;
                    notes.push(format!(
                        "{what}: the sum of the {} lumbar levels held at {value:.4} with weight {}",
                        dofs.len(),
                        t.weight
                    ));
                }
                Target::None(why) => notes.push(format!("{what}: {why}")),
            }
        }
        Ok(notes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gait_model_coordinates_map_onto_b3d99() {
        let ik = IkModel::b3d99();
        let dof = |n: &str| hinge_dof(&ik, n).unwrap();
        assert_eq!(map_coordinate(&ik, "ankle_angle_r", false), Target::Dof { dof: dof("ankle_angle_r"), sign: 1.0 });
        assert_eq!(map_coordinate(&ik, "knee_angle_l", true), Target::Dof { dof: dof("knee_angle_l"), sign: -1.0 });
        assert!(matches!(map_coordinate(&ik, "lumbar_bending", false), Target::Sum(d) if d.len() == 5));
        let mut absent = vec![("hip_flexion_r", "hip_r"), ("arm_rot_l", "shoulder_l"), ("pelvis_tilt", "root")];
        // Welded toes today; a toe hinge of that name would map like any other.
        if hinge_dof(&ik, "mtp_angle_r").is_none() {
            absent.push(("mtp_angle_r", "toes"));
        }
        for (n, why) in absent {
            match map_coordinate(&ik, n, false) {
                Target::None(s) => assert!(s.contains(why), "{n}: {s}"),
                t => panic!("{n}: {t:?}"),
            }
        }
    }
}
