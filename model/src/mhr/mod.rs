//! MHR (Momentum Human Rig) body model: rig data, its safetensors loader, an f64 CPU reference
//! forward and the batched GPU forward.

pub mod cpu;
pub mod gpu;
pub mod layout;
pub mod rig;
pub mod synth;

pub use cpu::{to_camera_metres, Ablation, CorrectiveStages, CpuOptions, MhrTrace, SkelState};
pub use gpu::{
    CameraOutputs, ForwardOptions, GpuRig, MhrInputs, MhrOutputs, PackedRig, UploadOptions, VertexSet, MHR_KEYPOINTS,
};
pub use rig::{
    KeypointRegressor, LoadOptions, MhrError, MhrRig, PoseCorrectives, Skeleton, SkinInfluence, Skinning, MHR_JOINTS,
    MHR_MODEL_PARAMS, PARAMS_PER_JOINT,
};
