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
    /// A finite value that the f32 GPU path cannot hold (it would become infinite).
    #[error("{item} = {value:e} does not fit in f32")]
    NotF32 {
        /// The element, e.g. "qpos[3] (joint `hip`)".
        item: String,
        /// The value.
        value: f64,
    },
    /// An error of one pose of a batch.
    #[error("pose {pose}: {error}")]
    Pose {
        /// Pose index in the batch.
        pose: usize,
        /// What is wrong with it.
        error: Box<FkError>,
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

/// The joint that qpos entry `index` belongs to.
fn joint_of_qpos(m: &crate::mjcf::Model, index: usize) -> usize {
    m.joints.iter().rposition(|j| j.qpos_adr <= index).unwrap_or(0)
}

/// Names qpos entry `index` for messages: "qpos[i] (joint `name`)".
pub fn qpos_item(m: &crate::mjcf::Model, index: usize) -> String {
    if m.joints.is_empty() {
        return format!("qpos[{index}]");
    }
    format!("qpos[{index}] (joint `{}`)", joint_label(m, joint_of_qpos(m, index)))
}

/// Smallest quaternion norm FK normalises; shorter ones are refused as zero (both paths).
pub const MIN_QUAT_NORM: f64 = 1e-14;

/// Checks one pose's qpos: its length, every entry finite, every free/ball quaternion of
/// non-zero length. Shared by the CPU reference and the GPU upload, so both refuse alike.
pub fn check_qpos(m: &crate::mjcf::Model, qpos: &[f64]) -> Result<(), FkError> {
    if qpos.len() != m.nq {
        return Err(FkError::Length { what: "qpos", expected: m.nq, got: qpos.len() });
    }
    if let Some(index) = qpos.iter().position(|v| !v.is_finite()) {
        let joint = joint_label(m, joint_of_qpos(m, index));
        return Err(FkError::NotFinite { index, joint, value: qpos[index] });
    }
    for (j, joint) in m.joints.iter().enumerate() {
        let index = match joint.kind {
            crate::mjcf::JointType::Free => joint.qpos_adr + 3,
            crate::mjcf::JointType::Ball => joint.qpos_adr,
            _ => continue,
        };
        let n = qpos[index..index + 4].iter().map(|x| x * x).sum::<f64>().sqrt();
        if n < MIN_QUAT_NORM {
            return Err(FkError::ZeroQuat { index, joint: joint_label(m, j) });
        }
    }
    Ok(())
}

/// Checks one pose's inputs: qpos ([`check_qpos`]), scale-group deltas (ngroups, finite) and
/// marker offsets (nsite × 3, finite).
pub fn check_pose(
    m: &crate::mjcf::Model,
    scale: &crate::scale::ScaleMatrix,
    qpos: &[f64],
    delta: Option<&[f64]>,
    offsets: Option<&[f64]>,
) -> Result<(), FkError> {
    check_qpos(m, qpos)?;
    if let Some(d) = delta {
        scale.body_scales(d)?;
    }
    if let Some(o) = offsets {
        if o.len() != 3 * m.sites.len() {
            return Err(FkError::Length { what: "offsets", expected: 3 * m.sites.len(), got: o.len() });
        }
        if let Some(index) = o.iter().position(|x| !x.is_finite()) {
            return Err(FkError::BadParam { what: "offsets", index, value: o[index] });
        }
    }
    Ok(())
}

/// Checks a batch of `batch` poses laid out row by row (qpos [batch, nq], delta
/// [batch, ngroups], offsets [batch, nsite, 3]), in f32 or f64: the one validation of the CPU
/// and GPU paths. Errors name the pose and the element.
pub fn check_batch<T: Copy + Into<f64>>(
    m: &crate::mjcf::Model,
    scale: &crate::scale::ScaleMatrix,
    batch: usize,
    qpos: &[T],
    delta: Option<&[T]>,
    offsets: Option<&[T]>,
) -> Result<(), FkError> {
    let (nq, ng, no) = (m.nq, scale.ngroups(), 3 * m.sites.len());
    let lengths = [
        ("qpos", Some(qpos.len()), nq),
        ("delta", delta.map(<[T]>::len), ng),
        ("offsets", offsets.map(<[T]>::len), no),
    ];
    for (what, got, width) in lengths {
        if let Some(got) = got {
            if got != batch * width {
                return Err(FkError::Length { what, expected: batch * width, got });
            }
        }
    }
    let row = |v: &[T], i: usize, w: usize| -> Vec<f64> { v[i * w..(i + 1) * w].iter().map(|&x| x.into()).collect() };
    for pose in 0..batch {
        let d = delta.map(|d| row(d, pose, ng));
        let o = offsets.map(|o| row(o, pose, no));
        check_pose(m, scale, &row(qpos, pose, nq), d.as_deref(), o.as_deref())
            .map_err(|e| FkError::Pose { pose, error: Box::new(e) })?;
    }
    Ok(())
}
