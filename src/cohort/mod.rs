//! Cohorts beyond one machine (docs/cohorts.md): manifests of inputs, deterministic shards for
//! Slurm arrays and Kubernetes Indexed Jobs, per-input status records that make a re-run skip
//! what is done and retry what failed or was killed, and the cohort summary `merge` writes.

pub mod manifest;
pub mod merge;
pub mod shard;
pub mod status;

pub use manifest::{Manifest, Row};
pub use shard::Shard;
pub use status::{State, Status, StatusDir};

/// Why a cohort step could not go on.
#[derive(Debug, thiserror::Error)]
pub enum CohortError {
    /// A file could not be read.
    #[error("{file}: {source}")]
    Read {
        /// The file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A manifest line is malformed.
    #[error("{file}{}: {message}", if *line > 0 { format!(":{line}") } else { String::new() })]
    Manifest {
        /// The manifest.
        file: String,
        /// 1-based line (0: the whole file).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The shard could not be told, or is out of range.
    #[error("{what}: {message}")]
    Shard {
        /// The flag or environment variable.
        what: String,
        /// What is wrong.
        message: String,
    },
    /// A status record could not be written.
    #[error(transparent)]
    Write(#[from] b3d_ik::io::WriteError),
    /// A status record or output could not be serialised.
    #[error("{file}: {message}")]
    Status {
        /// The record.
        file: String,
        /// What went wrong.
        message: String,
    },
}

/// What a sharded run does with a manifest: its rows to process, those skipped as done.
#[derive(Debug, Clone)]
pub struct Plan {
    /// This shard.
    pub shard: Shard,
    /// Rows of this shard to process, in manifest order.
    pub todo: Vec<Row>,
    /// Rows of this shard whose outputs are done and unchanged.
    pub skipped: Vec<Row>,
}

/// The rows of `manifest` that `shard` owns, split into those to process and those done
/// (`redo`: none are done).
pub fn plan(manifest: &Manifest, shard: Shard, status: &StatusDir, redo: bool) -> Plan {
    let mut todo = Vec::new();
    let mut skipped = Vec::new();
    for r in manifest.rows.iter().filter(|r| shard.owns(r.index)) {
        if !redo && status.done(&r.name).is_some() {
            skipped.push(r.clone());
        } else {
            todo.push(r.clone());
        }
    }
    Plan { shard, todo, skipped }
}
