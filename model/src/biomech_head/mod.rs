//! The biomechanical head (docs/head.md): a SAM-3D-Body pose token and the frozen MHR head's pose
//! parameters → B3D-99 coordinates, 14 scale-group deltas and 102 marker offsets.
//!
//! `z = [pose_token (D) ; mhr_proj(mhr_pose) (D)]` feeds three independent two-layer MLPs
//! `Linear(2D → H) → ReLU → Linear(H → out)`: `qpos` (the 109-number network space of
//! [`NetLayout`]), `scale` (14) and `offset` (306 = 102 × 3, metres). The network space holds
//! each quaternion of B3D-99's qpos as a 6D block (the first two columns of its rotation);
//! [`net_to_qpos`] turns it back into B3D-99's 99 coordinates.
//!
//! [`forward_cpu`] is the f32 reference (f64 accumulation); [`GpuHead`] runs the same forward
//! batched over persons in one submission with the engine's matmul and `shaders/rot6d.wgsl`.

mod cpu;
pub mod gpu;
pub mod rot6d;
mod weights;

use b3d_engine::EngineError;

pub use cpu::forward_cpu;
pub use gpu::GpuHead;
pub use rot6d::{net_to_qpos, qpos_to_net, quat_to_sixd, sixd_to_quat, BlockKind, NetBlock, NetLayout};
pub use weights::{HeadWeights, Linear, Mlp};

use crate::weights::WeightsError;

/// Pose entries of the MHR parameters the head reads: 3 translation, 3 global rotation, 130 body.
pub const MHR_POSE: usize = 136;
/// Size of the MHR head's full parameter vector, of which [`MHR_POSE`] are taken.
pub const MHR_PARAMS: usize = 204;
/// Size of the network space (B3D-99 qpos with each quaternion as a 6D block).
pub const NET: usize = 109;
/// B3D-99's qpos size.
pub const NQ: usize = 99;
/// B3D-99's scale groups.
pub const NSCALE: usize = 14;
/// B3D-99's markers (each with a 3D offset).
pub const NMARKERS: usize = 102;
/// Width of the `offset` MLP's output (`NMARKERS · 3`).
pub const NOFFSETS: usize = NMARKERS * 3;

/// The sizes the weights carry: the pose token's width `D` and the MLPs' hidden width `H`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeadConfig {
    /// Pose-token width `D` (1024 in the released SAM-3D-Body); `mhr_proj` maps 136 → D.
    pub token: usize,
    /// Hidden width `H` of each MLP (2048 released).
    pub hidden: usize,
}

impl HeadConfig {
    /// The released widths: D = 1024, H = 2048.
    pub const RELEASED: HeadConfig = HeadConfig { token: 1024, hidden: 2048 };
}

/// The head's outputs for `n` persons, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadOutput {
    /// Persons.
    pub n: usize,
    /// Network-space outputs `[n, NET]` (6D blocks, before the conversion to quaternions).
    pub net: Vec<f32>,
    /// B3D-99 qpos `[n, NQ]` (quaternions w, x, y, z with w ≥ 0).
    pub qpos: Vec<f32>,
    /// Zero-centred scale-group deltas `[n, NSCALE]`.
    pub scale_delta: Vec<f32>,
    /// Marker offsets `[n, NMARKERS, 3]`, metres in each site's body frame.
    pub offsets: Vec<f32>,
}

/// What the head refuses or fails at; each case names the file, tensor or input and what was
/// expected.
#[derive(Debug, thiserror::Error)]
pub enum HeadError {
    /// The weights file could not be read or written, or a tensor is missing, misshapen, of an
    /// unusable dtype or holds a non-finite value.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The header metadata says the file is not a head for this body model and layout.
    #[error("{file}: metadata `{key}` is {}, expected `{expected}` (a b3d-head for B3D-99 with the 109-number network space)", .found.as_ref().map(|f| format!("`{f}`")).unwrap_or_else(|| "missing".into()))]
    Metadata {
        /// The file.
        file: String,
        /// The metadata key.
        key: &'static str,
        /// Its value in the file, `None` when absent.
        found: Option<String>,
        /// The value this build needs.
        expected: String,
    },
    /// The file holds a tensor the head does not have (another architecture).
    #[error("{file}: unexpected tensor `{tensor}` (a b3d-head has only mhr_proj.*, qpos.{{0,2}}.*, scale.{{0,2}}.*, offset.{{0,2}}.*)")]
    UnexpectedTensor {
        /// The file.
        file: String,
        /// The tensor.
        tensor: String,
    },
    /// An input has the wrong size or holds a non-finite value.
    #[error("head input `{what}`: {detail}")]
    Input {
        /// The input (`pose_token`, `mhr_pose`, `model_params`, a configuration size).
        what: &'static str,
        /// What is wrong and what was expected.
        detail: String,
    },
    /// The forward produced a non-finite output (weights or inputs far outside their range).
    #[error("head output `{output}`: person {person}, element {index} is {value} (not finite)")]
    NonFinite {
        /// The output.
        output: &'static str,
        /// The person (row).
        person: usize,
        /// The element within the row.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The B3D-99 model compiled into this build does not give the layout the head format fixes.
    #[error(
        "the B3D-99 model gives a network space of {net} and a qpos of {nq}; the b3d-head format needs {NET} and {NQ}"
    )]
    Layout {
        /// Network-space size derived from the model.
        net: usize,
        /// qpos size of the model.
        nq: usize,
    },
    /// The GPU refused or failed a dispatch.
    #[error(transparent)]
    Engine(#[from] EngineError),
}

/// The 136 pose entries (translation, global rotation, body) of the MHR head's 204 parameters.
pub fn mhr_pose(model_params: &[f64]) -> Result<[f32; MHR_POSE], HeadError> {
    if model_params.len() != MHR_PARAMS {
        return Err(HeadError::Input {
            what: "model_params",
            detail: format!("{} values, expected the MHR head's {MHR_PARAMS}", model_params.len()),
        });
    }
    let mut out = [0.0f32; MHR_POSE];
    for (i, (o, &v)) in out.iter_mut().zip(model_params).enumerate() {
        let f = v as f32;
        if !f.is_finite() {
            return Err(HeadError::Input {
                what: "model_params",
                detail: format!("element {i} = {v} is not a finite f32"),
            });
        }
        *o = f;
    }
    Ok(out)
}

/// Checks the per-person inputs against the configuration: `[n, D]` and `[n, 136]`, finite.
pub(crate) fn check_inputs(cfg: HeadConfig, pose_token: &[f32], mhr_pose: &[f32], n: usize) -> Result<(), HeadError> {
    for (what, x, w) in [("pose_token", pose_token, cfg.token), ("mhr_pose", mhr_pose, MHR_POSE)] {
        let want =
            n.checked_mul(w).ok_or_else(|| HeadError::Input { what, detail: format!("{n} rows of {w} overflow") })?;
        if x.len() != want {
            return Err(HeadError::Input {
                what,
                detail: format!("{} values, expected [n={n}, {w}] = {want}", x.len()),
            });
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(HeadError::Input {
                what,
                detail: format!("person {}, element {} is {} (not finite)", i / w.max(1), i % w.max(1), x[i]),
            });
        }
    }
    Ok(())
}

/// Refuses the first non-finite value of an `[n, width]` output.
pub(crate) fn check_finite(output: &'static str, x: &[f32], width: usize) -> Result<(), HeadError> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(HeadError::NonFinite { output, person: i / width.max(1), index: i % width.max(1), value: x[i] }),
        None => Ok(()),
    }
}

/// Checks every output of a forward and assembles them.
pub(crate) fn finish(
    n: usize,
    net: Vec<f32>,
    qpos: Vec<f32>,
    scale_delta: Vec<f32>,
    offsets: Vec<f32>,
) -> Result<HeadOutput, HeadError> {
    check_finite("net", &net, NET)?;
    check_finite("qpos", &qpos, NQ)?;
    check_finite("scale_delta", &scale_delta, NSCALE)?;
    check_finite("offsets", &offsets, NOFFSETS)?;
    Ok(HeadOutput { n, net, qpos, scale_delta, offsets })
}
