//! Why a DINOv3 checkpoint could not be loaded or a forward input was refused.

use crate::weights::WeightsError;

/// Errors of the DINOv3 loader and forward pass, each naming the file and tensor involved.
#[derive(Debug, thiserror::Error)]
pub enum Dinov3Error {
    /// The safetensors file could not be read, or a tensor is missing, mis-shaped or of a dtype
    /// the loader does not take.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// No (or more than one) DINOv3 backbone naming layout was recognised.
    #[error("{file}: {detail}")]
    Layout {
        /// File that failed.
        file: String,
        /// What was looked for and found.
        detail: String,
    },
    /// A tensor under the backbone's prefix that the model does not know.
    #[error("{file}: unexpected tensor `{tensor}` with shape {found:?} in a {layout} DINOv3 checkpoint")]
    ExtraTensor {
        /// File that failed.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Its shape.
        found: Vec<usize>,
        /// The layout the file was read as.
        layout: &'static str,
    },
    /// The tensors imply a configuration the model cannot run, or hold unusable values.
    #[error("{file}: {detail}")]
    Invalid {
        /// File that failed.
        file: String,
        /// What is wrong.
        detail: String,
    },
    /// The Hugging Face `config.json` cannot be read, sets something this port does not run, or
    /// disagrees with the tensors.
    #[error("{file}: `{key}`: {detail}")]
    Config {
        /// The config file.
        file: String,
        /// The setting (`num_attention_heads`, …), or `config.json` for the file as a whole.
        key: String,
        /// What was found and what was expected.
        detail: String,
    },
    /// A forward input was refused.
    #[error("DINOv3 input: {0}")]
    Input(String),
    /// A kernel refused its operands or the device failed.
    #[error(transparent)]
    Engine(#[from] b3d_engine::EngineError),
}
