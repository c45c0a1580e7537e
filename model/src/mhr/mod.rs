//! MHR (Momentum Human Rig) body model: rig data, its safetensors loader and an f64 CPU
//! reference forward (spec: shared/specs/mhr.md).

pub mod cpu;
pub mod rig;

pub use cpu::{to_camera_metres, Ablation, CorrectiveStages, CpuOptions, MhrTrace, SkelState};
pub use rig::{
    KeypointRegressor, LoadOptions, MhrError, MhrRig, PoseCorrectives, Skeleton, SkinInfluence,
    Skinning, MHR_JOINTS, MHR_MODEL_PARAMS, PARAMS_PER_JOINT,
};
