//! Validation metrics from the paper (Methods "metrics", Appendix A.1 and A.10): per-trial MJAE,
//! cohort median with nIQR, pooled per-(method, joint) bias correction, PA-MPJPE and rigid MPJPE,
//! all scored only at instants present in both the prediction and the reference.
//!
//! Everything is f64 and dependency-free apart from I/O (serde_json) and PNG encoding (image); the
//! point-set alignment and the output sets are `b3d-ik`'s ([`procrustes`], [`b3d_ik::io::OutputSet`]).

pub mod angles;
pub mod eval;
pub mod io;
pub mod plot;
pub mod procrustes;
pub mod report;
pub mod series;

use std::path::PathBuf;

pub use angles::{bias_offset, cohort, median, mjae, niqr, quantile, signed_errors, CohortStat};
pub use eval::{evaluate, run_eval, EvalOptions, Trial};
pub use io::{read_recording, Recording};
pub use procrustes::{fit_rigid, fit_similarity, pa_mpjpe_frame, rigid_mpjpe_frame, Transform};
pub use report::{EvalReport, JointRow, TrialRow};
pub use series::{match_instants, DEFAULT_TIME_TOLERANCE};

/// Errors from the metrics library; each names the trial, file or joint it concerns.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// The two series share no instant within the tolerance.
    #[error(
        "trial `{trial}`: no common instants between prediction (t = {pred_start:.4}..{pred_end:.4} s, {pred_len} samples) \
         and reference (t = {ref_start:.4}..{ref_end:.4} s, {ref_len} samples) within ±{tolerance} s; \
         are both on the same time base?"
    )]
    NoCommonInstants {
        /// Trial name.
        trial: String,
        /// First prediction time stamp.
        pred_start: f64,
        /// Last prediction time stamp.
        pred_end: f64,
        /// Number of prediction samples.
        pred_len: usize,
        /// First reference time stamp.
        ref_start: f64,
        /// Last reference time stamp.
        ref_end: f64,
        /// Number of reference samples.
        ref_len: usize,
        /// Matching tolerance in seconds.
        tolerance: f64,
    },
    /// A requested joint is absent from one side of a trial.
    #[error("trial `{trial}`: joint `{joint}` is missing from the {side} ({file})")]
    MissingJoint {
        /// Trial name.
        trial: String,
        /// Joint (column) name.
        joint: String,
        /// "prediction" or "reference".
        side: &'static str,
        /// File the side was read from.
        file: String,
    },
    /// A trial, a joint set or a list of values has nothing to score.
    #[error("empty input: {0}")]
    Empty(String),
    /// A NaN or infinite value where a number is needed.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// Inputs of inconsistent length or shape.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// A file could not be parsed; names the file and the 1-based line.
    #[error("{file}:{line}: {msg}")]
    Parse {
        /// File path.
        file: PathBuf,
        /// 1-based line number (0 when unknown).
        line: usize,
        /// What was wrong.
        msg: String,
    },
    /// A file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        /// File path.
        file: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A plot could not be encoded.
    #[error("writing plot {file}: {msg}")]
    Plot {
        /// File path.
        file: PathBuf,
        /// Encoder message.
        msg: String,
    },
}

/// Result type of the metrics library.
pub type Result<T> = std::result::Result<T, MetricsError>;

impl From<b3d_ik::io::WriteError> for MetricsError {
    fn from(e: b3d_ik::io::WriteError) -> Self {
        MetricsError::Io { file: e.file, source: e.source }
    }
}
