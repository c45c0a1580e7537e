//! SAM-3D-Body "body" path: person crop and camera conditioning, the promptable decoder, the
//! pose/camera heads and the MHR rig in the loop (docs/architecture.md#image-to-mhr).

pub mod condition;
pub mod crop;
pub mod decoder;
pub mod error;
pub mod heads;
pub mod random;
pub mod weights;

pub use error::Sam3dError;
pub use weights::{LoadOptions, Sam3dConfig, Sam3dWeights};
pub mod decoder_gpu;
pub mod nn;
pub use decoder::{BodyOutput, Decoder, DecoderTrace, PersonInputs};
pub use decoder_gpu::GpuDecoder;
pub use heads::CropCamera;
