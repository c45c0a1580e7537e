//! DINOv3 ViT backbones (S/16 … 7B/16) on the engine's kernels, loading transformers, Meta and
//! Comfy-Org checkpoints (with the transformers `config.json` beside the weights when there is one).
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use b3d_model::dinov3::Dinov3;
//! let gpu = b3d_model::engine::Gpu::new(Default::default())?;
//! let model = Dinov3::load(&gpu, "dinov3_vith16plus.safetensors")?;
//! let images = b3d_model::engine::Tensor::from_f32(&gpu, &[1, 3, 512, 512], &vec![0.0; 3 * 512 * 512])?;
//! let out = model.forward(&images)?; // out.patch_grid: [1, 1280, 32, 32]
//! # Ok(()) }
//! ```

pub mod config;
pub mod error;
pub mod forward;
pub mod hf_config;
pub mod layout;
pub mod weights;

pub use config::{Config, Ffn, Variant};
pub use error::Dinov3Error;
pub use forward::{check_run, rope_tables, Dinov3, ForwardOptions, Output, MAX_INPUT_SIDE};
pub use hf_config::HfConfig;
pub use layout::Layout;
pub use weights::{LoadInfo, LoadOptions, Precision};

/// ImageNet mean used by every DINOv3 web (LVD-1689M) checkpoint and SAM-3D-Body.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation, likewise.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
