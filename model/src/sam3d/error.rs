//! Why a SAM-3D-Body checkpoint could not be loaded or a decoder input was refused.

use crate::mhr::MhrError;
use crate::weights::WeightsError;

/// Errors of the SAM-3D-Body loader, decoder and heads, each naming the file/tensor/input involved.
#[derive(Debug, thiserror::Error)]
pub enum Sam3dError {
    /// The safetensors file could not be read, or a tensor is missing, mis-shaped, of the wrong
    /// dtype or holds unusable contents.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The tensors describe a network this port does not implement; says what differs.
    #[error("{file}: unexpected SAM-3D-Body architecture: {detail}")]
    Architecture {
        /// File that failed.
        file: String,
        /// What was found and what was expected.
        detail: String,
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
    pub(crate) fn input(input: &'static str, reason: impl Into<String>) -> Self {
        Self::Input { input, reason: reason.into() }
    }
}
