//! B3D-99, the project's full-body biomechanical model (docs/b3d99.md): 99 qpos (nv 94),
//! 102 marker sites, 14 scale groups, knee rotation and varus/valgus locked.
//!
//! The model is generated from the table in [`table`] ([`generate_mjcf`]) and the generated
//! MJCF is committed as `ik/data/b3d99.xml` and embedded in the binary ([`MJCF`]); a test
//! checks the two agree, so a change to the table is one edit plus
//! `B3D_BLESS=1 cargo test -p b3d-ik --test b3d99` to rewrite the file.
//!
//! qpos layout (MuJoCo order, depth-first): root free 0–6; right leg 7–15 (hip ball 7–10,
//! knee flexion/rotation/adduction 11–13, ankle 14, subtalar 15); left leg 16–24; lumbar levels
//! L5/S1…L1/L2 (extension, bending, rotation each) 25–39; neck 40–42; right arm 43–70
//! (shoulder ball 43–46, elbow 47, pro/sup 48, wrist 49–50, 20 finger hinges 51–70); left arm
//! 71–98.

mod build;
pub mod table;
mod writer;
pub(crate) use writer::preamble as mjcf_preamble;

use std::sync::OnceLock;

use crate::mjcf::{self, JointType, MjcfError, Model};
use crate::scale::ScaleMatrix;

pub use build::{bodies, markers, BodyRow, JointRow};

/// Number of generalized coordinates.
pub const NQ: usize = 99;
/// Number of velocity DOFs: 99 − 1 (free: quaternion 4 → angular velocity 3) − 4 (balls). The
/// count of 98 once quoted for it is wrong; 94 is what MuJoCo compiles (docs/b3d99.md).
pub const NV: usize = 94;
/// Number of marker sites.
pub const NMARKERS: usize = 102;
/// Number of scale groups.
pub const NGROUPS: usize = 14;

/// The generated MJCF, as committed in `ik/data/b3d99.xml`.
pub const MJCF: &str = include_str!("../../data/b3d99.xml");

/// Generates the MJCF text of B3D-99 from the table.
pub fn generate_mjcf() -> String {
    writer::mjcf(&bodies())
}

/// The B3D-99 model with its marker order, scale groups and locked DOFs.
#[derive(Debug, Clone)]
pub struct B3d99 {
    /// The compiled kinematic tree (MuJoCo order).
    pub model: Model,
    /// Marker names in the model's order (87 MoVi, 10 fingertips, 5 face; docs/b3d99.md#markers).
    pub marker_names: Vec<String>,
    /// Site index (MuJoCo order) of each marker.
    pub marker_sites: Vec<usize>,
    /// The 14-group scaling matrix.
    pub scale: ScaleMatrix,
    /// Velocity DOFs held at 0 unless freed (knee rotation and adduction).
    pub locked_dofs: Vec<usize>,
    /// qpos indices of the same locked joints.
    pub locked_qpos: Vec<usize>,
}

impl B3d99 {
    /// Compiles the embedded MJCF and resolves markers, groups and locks.
    pub fn load() -> Result<Self, MjcfError> {
        Self::from_model(mjcf::from_str(MJCF)?)
    }

    /// The shared instance (compiled once per process).
    pub fn get() -> &'static B3d99 {
        static MODEL: OnceLock<B3d99> = OnceLock::new();
        // The embedded file is checked by the tests; failing here means a broken build.
        MODEL.get_or_init(|| match B3d99::load() {
            Ok(m) => m,
            Err(e) => panic!("the embedded B3D-99 MJCF does not compile: {e}"),
        })
    }

    fn from_model(model: Model) -> Result<Self, MjcfError> {
        let err = |message: String| MjcfError { path: "b3d99".into(), line: 0, file: None, message };
        let rows = bodies();
        let marker_names: Vec<String> = markers().into_iter().map(|(n, _, _)| n).collect();
        let marker_sites = marker_names
            .iter()
            .map(|n| model.site_id(n).ok_or_else(|| err(format!("marker site `{n}` missing"))))
            .collect::<Result<Vec<_>, _>>()?;
        let mut entries = Vec::new();
        for r in &rows {
            let b = model.body_id(&r.name).ok_or_else(|| err(format!("body `{}` missing", r.name)))?;
            entries.push((b, r.group));
            entries.push((b, NGROUPS - 1));
        }
        let names = table::GROUPS.iter().map(|s| s.to_string()).collect();
        let scale = ScaleMatrix::new(model.bodies.len(), names, &entries).map_err(|e| err(e.to_string()))?;
        let mut locked_dofs = Vec::new();
        let mut locked_qpos = Vec::new();
        for r in &rows {
            for j in &r.joints {
                if let JointRow::Hinge(name, _, _, true) = j {
                    let id = model.joint_id(name).ok_or_else(|| err(format!("joint `{name}` missing")))?;
                    locked_dofs.push(model.joints[id].dof_adr);
                    locked_qpos.push(model.joints[id].qpos_adr);
                }
            }
        }
        Ok(Self { model, marker_names, marker_sites, scale, locked_dofs, locked_qpos })
    }

    /// The neutral pose (MuJoCo `qpos0`): standing, anatomical position.
    pub fn neutral(&self) -> Vec<f64> {
        self.model.qpos0.clone()
    }

    /// Index of a marker by name.
    pub fn marker(&self, name: &str) -> Option<usize> {
        self.marker_names.iter().position(|n| n == name)
    }

    /// qpos index of the named joint's first coordinate.
    pub fn qpos_of(&self, joint: &str) -> Option<usize> {
        self.model.joint_id(joint).map(|j| self.model.joints[j].qpos_adr)
    }

    /// Whether every joint is a free, ball or hinge joint (the model has no slides).
    pub fn is_rotational(&self) -> bool {
        self.model.joints.iter().all(|j| j.kind != JointType::Slide)
    }
}
