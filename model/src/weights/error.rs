//! The one error of safetensors reading and writing, shared by every loader of the crate.

use safetensors::{Dtype, SafeTensorError};

/// Why a safetensors file could not be read or written; every case names the file and, where it
/// applies, the tensor and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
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
    /// A required tensor is absent.
    #[error("{file}: missing tensor `{tensor}` (expected shape {expected}, dtype {dtype})")]
    MissingTensor {
        /// File that failed.
        file: String,
        /// Tensor name as stored in the file (prefix included).
        tensor: String,
        /// Expected shape (`[J=20, 3]`-style where a size is named).
        expected: String,
        /// Accepted dtypes.
        dtype: &'static str,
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
    /// A tensor has a dtype the caller cannot take.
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
    /// A tensor has the right shape and dtype but unusable contents (e.g. an index out of range).
    #[error("{file}: tensor `{tensor}`: {reason}")]
    Invalid {
        /// File that failed.
        file: String,
        /// Tensor name as stored in the file.
        tensor: String,
        /// What is wrong.
        reason: String,
    },
    /// A tensor handed to the writer does not match its declared shape.
    #[error("{file}: cannot write tensor `{tensor}`: {reason}")]
    WriteTensor {
        /// File being written (`(in memory)` before a path is known).
        file: String,
        /// Tensor name.
        tensor: String,
        /// What is wrong.
        reason: String,
    },
    /// The file could not be written.
    #[error("{file}: cannot write: {err}")]
    WriteIo {
        /// File that failed.
        file: String,
        /// Underlying error.
        #[source]
        err: std::io::Error,
    },
    /// The serialiser refused the tensors.
    #[error("{file}: cannot serialise the tensors: {err}")]
    Serialize {
        /// File being written.
        file: String,
        /// What the serialiser said.
        #[source]
        err: SafeTensorError,
    },
}

impl WeightsError {
    /// The file the error is about.
    pub fn file(&self) -> &str {
        match self {
            Self::Io { file, .. }
            | Self::Format { file, .. }
            | Self::MissingTensor { file, .. }
            | Self::Shape { file, .. }
            | Self::Dtype { file, .. }
            | Self::Invalid { file, .. }
            | Self::WriteTensor { file, .. }
            | Self::WriteIo { file, .. }
            | Self::Serialize { file, .. } => file,
        }
    }

    /// The tensor the error is about, when it is about one.
    pub fn tensor(&self) -> Option<&str> {
        match self {
            Self::MissingTensor { tensor, .. }
            | Self::Shape { tensor, .. }
            | Self::Dtype { tensor, .. }
            | Self::Invalid { tensor, .. }
            | Self::WriteTensor { tensor, .. } => Some(tensor),
            Self::Io { .. } | Self::Format { .. } | Self::WriteIo { .. } | Self::Serialize { .. } => None,
        }
    }
}
