//! The MHR rig: its data ([`MhrRig`] and its parts) and its loaders, for the Comfy-Org
//! SAM-3D-Body `mhr.*` layout (documented in [`load`]) and ours (documented in
//! [`crate::mhr::layout`]).

pub mod load;
mod types;

pub(crate) use types::Blendshapes;
pub use types::{
    KeypointRegressor, LoadOptions, MhrError, MhrRig, PoseCorrectives, Skeleton, SkinInfluence, Skinning,
    CORRECTIVE_SKIPPED_JOINTS, MHR_JOINTS, MHR_MODEL_PARAMS, PARAMS_PER_JOINT,
};
