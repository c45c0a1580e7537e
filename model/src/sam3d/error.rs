//! Why a SAM-3D-Body checkpoint could not be loaded or a decoder input was refused.

use safetensors::{Dtype, SafeTensorError};

use crate::mhr::MhrError;

/// Errors of the SAM-3D-Body loader, decoder and heads, each naming the file/tensor/input involved.
#[derive(Debug, thiserror::Error)]
pub enum Sam3dError {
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
    /// A tensor the model needs is absent.
    #[error("{file}: missing tensor `{tensor}` (expected shape {expected})")]
    MissingTensor {
        /// File that failed.
        file: String,
        /// Tensor name as stored in the file (prefix included).
        tensor: String,
        /// Expected shape.
        expected: String,
    },
    /// A tensor has the wrong shape.
    #[error("{file}: tensor `{tensor}` has shape {found:?}, expected {expected}")]
    Shape {
        /// File that failed.
        file: String,
        /// Tensor name as stored in the file.
        tensor: String,
        /// Shape in the file.
        found: Vec<usize>,
        /// Expected shape.
        expected: String,
    },
    /// A tensor has a dtype the loader does not take.
    #[error("{file}: tensor `{tensor}` has dtype {found:?}, expected {expected}")]
    Dtype {
        /// File that failed.
        file: String,
        /// Tensor name as stored in the file.
        tensor: String,
        /// Dtype in the file.
        found: Dtype,
        /// Accepted dtypes.
        expected: &'static str,
    },
    /// The tensors describe a network this port does not implement; says what differs.
    #[error("{file}: unexpected SAM-3D-Body architecture: {detail}")]
    Architecture {
        /// File that failed.
        file: String,
        /// What was found and what was expected.
        detail: String,
    },
    /// A tensor has the right shape but unusable contents (e.g. an index out of range).
    #[error("{file}: tensor `{tensor}`: {reason}")]
    Invalid {
        /// File that failed.
        file: String,
        /// Tensor name as stored in the file.
        tensor: String,
        /// What is wrong.
        reason: String,
    },
    /// A decoder input has the wrong size or an unusable value.
    #[error("SAM-3D-Body decoder input `{input}`: {reason}")]
    Input {
        /// Input name.
        input: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The MHR rig refused its inputs or could not be loaded.
    #[error(transparent)]
    Mhr(#[from] MhrError),
    /// A kernel refused its operands or the device failed.
    #[error(transparent)]
    Engine(#[from] b3d_engine::EngineError),
}

impl Sam3dError {
    /// Re-types an error of the shared safetensors reader (which lives with the MHR loader) as
    /// ours, keeping the file, tensor and expectation it names.
    pub(crate) fn from_reader(e: MhrError) -> Self {
        match e {
            MhrError::Io { file, err } => Self::Io { file, err },
            MhrError::Format { file, err } => Self::Format { file, err },
            MhrError::MissingTensor { file, tensor, expected, .. } => Self::MissingTensor { file, tensor, expected },
            MhrError::Shape { file, tensor, found, expected } => Self::Shape { file, tensor, found, expected },
            MhrError::Dtype { file, tensor, found, expected } => Self::Dtype { file, tensor, found, expected },
            MhrError::Invalid { file, tensor, reason } => Self::Invalid { file, tensor, reason },
            other => Self::Mhr(other),
        }
    }

    pub(crate) fn input(input: &'static str, reason: impl Into<String>) -> Self {
        Self::Input { input, reason: reason.into() }
    }
}
