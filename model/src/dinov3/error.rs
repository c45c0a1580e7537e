//! Why a DINOv3 checkpoint could not be loaded or a forward input was refused.

use safetensors::{Dtype, SafeTensorError};

/// Errors of the DINOv3 loader and forward pass, each naming the file and tensor involved.
#[derive(Debug, thiserror::Error)]
pub enum Dinov3Error {
    /// The file could not be read.
    #[error("{file}: cannot read: {err}")]
    Io {
        /// File that failed.
        file: String,
        /// Underlying error.
        #[source]
        err: std::io::Error,
    },
    /// The bytes are not a complete safetensors file.
    #[error("{file}: not a valid safetensors file (truncated or corrupt): {err}")]
    Format {
        /// File that failed.
        file: String,
        /// What the parser said.
        #[source]
        err: SafeTensorError,
    },
    /// No (or more than one) DINOv3 backbone naming layout was recognised.
    #[error("{file}: {detail}")]
    Layout {
        /// File that failed.
        file: String,
        /// What was looked for and found.
        detail: String,
    },
    /// A tensor the model needs is absent.
    #[error("{file}: missing tensor `{tensor}` (expected shape {expected})")]
    MissingTensor {
        /// File that failed.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Expected shape (`[1, 1, D]`-style where a size is not known yet).
        expected: String,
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
    /// A tensor has the wrong shape.
    #[error("{file}: tensor `{tensor}` has shape {found:?}, expected {expected}")]
    Shape {
        /// File that failed.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Shape in the file.
        found: Vec<usize>,
        /// Expected shape (`[1, 1, D]`-style where a size is not known yet).
        expected: String,
    },
    /// A tensor has a dtype the loader does not take.
    #[error("{file}: tensor `{tensor}` has dtype {found:?}, expected F32, F16 or BF16")]
    Dtype {
        /// File that failed.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Dtype in the file.
        found: Dtype,
    },
    /// The tensors imply a configuration the model cannot run, or hold unusable values.
    #[error("{file}: {detail}")]
    Invalid {
        /// File that failed.
        file: String,
        /// What is wrong.
        detail: String,
    },
    /// A forward input was refused.
    #[error("DINOv3 input: {0}")]
    Input(String),
    /// A kernel refused its operands or the device failed.
    #[error(transparent)]
    Engine(#[from] b3d_engine::EngineError),
}
