//! Forward kinematics of a compiled MJCF model with per-body scales and marker offsets, its
//! derivatives, and the batched GPU version.
//!
//! Semantics are MuJoCo's `mj_kinematics`: a body's frame is its parent's
//! frame moved by `s_parent · body_pos` and turned by `body_quat`, then each of its joints in
//! declaration order (slides translate along the current axis; hinges and balls rotate about
//! the current frame, keeping the joint anchor fixed); free joints take the pose from qpos.
//! Sites sit at `s_body · site_pos + offset` in their body's frame.

pub mod codegen;
pub mod cpu;
pub mod gpu;

pub use cpu::{forward, integrate, jac_point, jac_site, site_param_jacobian, vjp, Fk, FkGrad, Params};

/// Errors of FK inputs, naming the offending entry.
#[derive(Debug, thiserror::Error)]
pub enum FkError {
    /// An input array has the wrong length.
    #[error("{what}: expected {expected} values, got {got}")]
    Length {
        /// Which input.
        what: &'static str,
        /// Expected count.
        expected: usize,
        /// Given count.
        got: usize,
    },
    /// A qpos entry is NaN or infinite.
    #[error("qpos[{index}] (joint `{joint}`) is not finite: {value}")]
    NotFinite {
        /// qpos index.
        index: usize,
        /// Joint name.
        joint: String,
        /// The value.
        value: f64,
    },
    /// A free/ball quaternion in qpos has zero length.
    #[error("qpos[{index}..{}] (joint `{joint}`): quaternion has zero length", index + 4)]
    ZeroQuat {
        /// First qpos index of the quaternion.
        index: usize,
        /// Joint name.
        joint: String,
    },
    /// Scale or offset inputs are not finite.
    #[error("{what}[{index}] is not finite: {value}")]
    BadParam {
        /// Which input.
        what: &'static str,
        /// Index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// Scale-group deltas that cannot be turned into body scales.
    #[error(transparent)]
    Scale(#[from] crate::scale::ScaleError),
    /// A GPU failure.
    #[error(transparent)]
    Engine(#[from] b3d_engine::EngineError),
}

/// Display name of joint `j` (its name, else `#j`) for messages.
pub fn joint_label(m: &crate::mjcf::Model, j: usize) -> String {
    m.joints[j].name.clone().unwrap_or_else(|| format!("#{j}"))
}
