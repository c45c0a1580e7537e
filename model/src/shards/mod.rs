//! Training shards (docs/train_data.md): what `b3d-wgpu cache` writes once per crop and jitter
//! variant and what `train` and `em` read, so training never re-runs the frozen backbone.
//!
//! One shard is one safetensors file (metadata `format = b3d-shard`, `version = 1`) holding
//! `pose_token [n, D]`, `mhr_pose [n, 136]`, `targets [n, 102, 3]` (Π_M markers, metres, target
//! frame), `target_weight [n, 102]` (all F32) and `subject [n]` (I64). A wrong shape, dtype,
//! a missing tensor or rows counts that disagree refuse the whole file; a row with a non-finite
//! value (or a negative weight) is dropped and reported as a [`MaskedRow`].

use std::path::{Path, PathBuf};

use safetensors::Dtype;

use crate::weights::{WeightsError, WeightsFile, WeightsWriter};

/// The `format` metadata entry of a shard.
pub const FORMAT: &str = "b3d-shard";
/// The `version` metadata entry this reader and writer understand.
pub const VERSION: u32 = 1;
/// Width of the MHR pose vector stored per row (`mhr_pose`).
pub const MHR_POSE_DIM: usize = 136;
/// Markers per row (B3D-99's marker set).
pub const MARKERS: usize = 102;

/// The tensor names, in the order rows are checked.
pub const TENSORS: [&str; 5] = ["pose_token", "mhr_pose", "targets", "target_weight", "subject"];

/// Rows of training data, flat row-major arrays with `n` rows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Shard {
    /// Width D of the pose token (1024 for SAM-3D-Body).
    pub token_width: usize,
    /// Number of rows.
    pub n: usize,
    /// `[n, D]` decoder pose tokens.
    pub pose_token: Vec<f32>,
    /// `[n, 136]` MHR pose parameters.
    pub mhr_pose: Vec<f32>,
    /// `[n, 102, 3]` marker targets Π_M, metres in the target frame.
    pub targets: Vec<f32>,
    /// `[n, 102]` per-row, per-marker target weights (≥ 0).
    pub target_weight: Vec<f32>,
    /// `[n]` subject id of each row (the EM step's shared-subject grouping).
    pub subject: Vec<i64>,
}

/// One row dropped by [`read_shard`] because it cannot be trained on.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskedRow {
    /// The shard file.
    pub shard: String,
    /// The row's index in the file.
    pub row: usize,
    /// The first tensor where the row is unusable.
    pub tensor: String,
    /// What was found (element and value).
    pub detail: String,
}

impl std::fmt::Display for MaskedRow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: row {} masked: tensor `{}`: {}", self.shard, self.row, self.tensor, self.detail)
    }
}

/// A shard as read: the usable rows and the rows that were dropped.
#[derive(Debug, Clone, PartialEq)]
pub struct ShardRead {
    /// The file the rows came from.
    pub file: String,
    /// The usable rows, in file order.
    pub shard: Shard,
    /// The dropped rows, in file order.
    pub masked: Vec<MaskedRow>,
}

/// Why a shard or a shard directory was refused; every case names the file (and tensor).
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// The safetensors layer failed (unreadable file, corrupt header, write failure).
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The header metadata is missing or says another format or version.
    #[error("{file}: not a b3d shard: {reason}")]
    Metadata {
        /// The shard file.
        file: String,
        /// What the metadata holds and what was expected.
        reason: String,
    },
    /// A tensor is missing or has the wrong shape or dtype.
    #[error("{file}: tensor `{tensor}`: {reason}")]
    Tensor {
        /// The shard file (`(in memory)` for a shard being written).
        file: String,
        /// The tensor.
        tensor: String,
        /// What was found and what was expected.
        reason: String,
    },
    /// A shard handed to [`write_shard`] is unusable (array lengths, no rows, non-finite values).
    #[error("{file}: cannot write the shard: tensor `{tensor}`: {reason}")]
    Invalid {
        /// The shard file.
        file: String,
        /// The tensor.
        tensor: String,
        /// What is wrong.
        reason: String,
    },
    /// A directory could not be listed.
    #[error("{dir}: cannot list the shard directory: {reason}")]
    Dir {
        /// The directory.
        dir: String,
        /// What the operating system said.
        reason: String,
    },
    /// A directory holds no `*.safetensors` file.
    #[error("{dir}: no shards (*.safetensors) found")]
    NoShards {
        /// The directory.
        dir: String,
    },
    /// Two shards of one directory have different token widths.
    #[error("{file}: pose_token width {found} differs from {expected} in {first}")]
    TokenWidth {
        /// The shard that differs.
        file: String,
        /// Its width.
        found: usize,
        /// The width of the first shard.
        expected: usize,
        /// The first shard.
        first: String,
    },
}

impl Shard {
    /// An empty shard of token width `d`.
    pub fn new(token_width: usize) -> Shard {
        Shard { token_width, ..Default::default() }
    }

    /// Appends one row; the slices must be `D`, 136, 102·3 and 102 long.
    pub fn push(
        &mut self,
        pose_token: &[f32],
        mhr_pose: &[f32],
        targets: &[f32],
        target_weight: &[f32],
        subject: i64,
    ) -> Result<(), ShardError> {
        let lens = [
            ("pose_token", pose_token.len(), self.token_width),
            ("mhr_pose", mhr_pose.len(), MHR_POSE_DIM),
            ("targets", targets.len(), MARKERS * 3),
            ("target_weight", target_weight.len(), MARKERS),
        ];
        for (tensor, got, want) in lens {
            if got != want {
                return Err(ShardError::Invalid {
                    file: "(in memory)".into(),
                    tensor: tensor.into(),
                    reason: format!("row {} has {got} values, expected {want}", self.n),
                });
            }
        }
        self.pose_token.extend_from_slice(pose_token);
        self.mhr_pose.extend_from_slice(mhr_pose);
        self.targets.extend_from_slice(targets);
        self.target_weight.extend_from_slice(target_weight);
        self.subject.push(subject);
        self.n += 1;
        Ok(())
    }

    /// Row `i`'s 102 targets as f64 points.
    pub fn row_targets(&self, i: usize) -> Vec<[f64; 3]> {
        self.targets[i * MARKERS * 3..(i + 1) * MARKERS * 3]
            .chunks_exact(3)
            .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
            .collect()
    }

    /// Appends every row of `other` (same token width, checked by the caller).
    pub fn extend(&mut self, other: &Shard) {
        self.pose_token.extend_from_slice(&other.pose_token);
        self.mhr_pose.extend_from_slice(&other.mhr_pose);
        self.targets.extend_from_slice(&other.targets);
        self.target_weight.extend_from_slice(&other.target_weight);
        self.subject.extend_from_slice(&other.subject);
        self.n += other.n;
    }

    fn widths(&self) -> [(&'static str, usize); 4] {
        [
            ("pose_token", self.token_width),
            ("mhr_pose", MHR_POSE_DIM),
            ("targets", MARKERS * 3),
            ("target_weight", MARKERS),
        ]
    }

    fn floats(&self, tensor: &str) -> &[f32] {
        match tensor {
            "pose_token" => &self.pose_token,
            "mhr_pose" => &self.mhr_pose,
            "targets" => &self.targets,
            _ => &self.target_weight,
        }
    }
}

/// Why row `row` of a float tensor (`width` values per row) is unusable, if it is.
fn row_problem(tensor: &str, values: &[f32], width: usize, row: usize) -> Option<String> {
    let r = &values[row * width..(row + 1) * width];
    if let Some((j, v)) = r.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Some(format!("element {j} of the row is {v}"));
    }
    if tensor == "target_weight" {
        if let Some((j, v)) = r.iter().enumerate().find(|(_, v)| **v < 0.0) {
            return Some(format!("weight {j} of the row is {v} (weights must be ≥ 0)"));
        }
    }
    None
}

/// Writes `s` to `path` atomically as a safetensors shard; refuses inconsistent lengths, an empty
/// shard and non-finite values (the reader would mask them; the writer never produces them).
pub fn write_shard(path: &Path, s: &Shard) -> Result<(), ShardError> {
    let file = path.display().to_string();
    let bad = |tensor: &str, reason: String| ShardError::Invalid { file: file.clone(), tensor: tensor.into(), reason };
    if s.n == 0 {
        return Err(bad("subject", "the shard has no rows".into()));
    }
    if s.token_width == 0 {
        return Err(bad("pose_token", "token width 0".into()));
    }
    for (tensor, width) in s.widths() {
        let got = s.floats(tensor).len();
        if got != s.n * width {
            return Err(bad(tensor, format!("{got} values for {} rows of {width}", s.n)));
        }
        for row in 0..s.n {
            if let Some(p) = row_problem(tensor, s.floats(tensor), width, row) {
                return Err(bad(tensor, format!("row {row}: {p}")));
            }
        }
    }
    if s.subject.len() != s.n {
        return Err(bad("subject", format!("{} values for {} rows", s.subject.len(), s.n)));
    }
    let mut w = WeightsWriter::new();
    w.metadata("format", FORMAT).metadata("version", VERSION.to_string());
    w.f32("pose_token", &[s.n, s.token_width], &s.pose_token)?
        .f32("mhr_pose", &[s.n, MHR_POSE_DIM], &s.mhr_pose)?
        .f32("targets", &[s.n, MARKERS, 3], &s.targets)?
        .f32("target_weight", &[s.n, MARKERS], &s.target_weight)?
        .i64("subject", &[s.n], &s.subject)?;
    w.write(path)?;
    Ok(())
}

fn decode_f32(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

/// Reads one shard: refuses the file on a missing tensor, a wrong dtype or shape or row counts
/// that disagree; drops (and reports) rows holding a non-finite value or a negative weight.
pub fn read_shard(path: &Path) -> Result<ShardRead, ShardError> {
    let f = WeightsFile::open(path)?;
    let file = f.file().to_string();
    let meta_err = |reason: String| ShardError::Metadata { file: file.clone(), reason };
    let meta = f.metadata().ok_or_else(|| meta_err(format!("no header metadata (expected format={FORMAT})")))?;
    match meta.get("format") {
        Some(v) if v == FORMAT => {}
        other => return Err(meta_err(format!("format is {other:?}, expected {FORMAT:?}"))),
    }
    match meta.get("version") {
        Some(v) if v == &VERSION.to_string() => {}
        other => return Err(meta_err(format!("version is {other:?}, expected \"{VERSION}\""))),
    }
    let terr = |tensor: &str, reason: String| ShardError::Tensor { file: file.clone(), tensor: tensor.into(), reason };
    let get = |name: &str, dtype: Dtype, rank: usize| {
        let t = f.get(name).ok_or_else(|| terr(name, format!("missing (expected {dtype:?}, rank {rank})")))?;
        if t.dtype() != dtype {
            return Err(terr(name, format!("dtype {:?}, expected {dtype:?}", t.dtype())));
        }
        if t.shape().len() != rank {
            return Err(terr(name, format!("shape {:?}, expected rank {rank}", t.shape())));
        }
        Ok(t)
    };
    let subject_t = get("subject", Dtype::I64, 1)?;
    let n = subject_t.shape()[0];
    let token = get("pose_token", Dtype::F32, 2)?;
    let d = token.shape()[1];
    if d == 0 {
        return Err(terr("pose_token", format!("shape {:?}: token width 0", token.shape())));
    }
    let expect: [(&str, Vec<usize>); 4] = [
        ("pose_token", vec![n, d]),
        ("mhr_pose", vec![n, MHR_POSE_DIM]),
        ("targets", vec![n, MARKERS, 3]),
        ("target_weight", vec![n, MARKERS]),
    ];
    let mut floats = Vec::with_capacity(4);
    for (name, shape) in &expect {
        let t = get(name, Dtype::F32, shape.len())?;
        if t.shape() != shape.as_slice() {
            return Err(terr(
                name,
                format!("shape {:?}, expected {shape:?} (n = {n} rows from `subject`, D = {d})", t.shape()),
            ));
        }
        floats.push(decode_f32(t.data()));
    }
    let subject: Vec<i64> =
        subject_t.data().chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect();
    let widths = [d, MHR_POSE_DIM, MARKERS * 3, MARKERS];

    let mut shard = Shard::new(d);
    let mut masked = Vec::new();
    for row in 0..n {
        let problem = (0..4).find_map(|k| row_problem(expect[k].0, &floats[k], widths[k], row).map(|p| (k, p)));
        if let Some((k, detail)) = problem {
            masked.push(MaskedRow { shard: file.clone(), row, tensor: expect[k].0.into(), detail });
            continue;
        }
        let sl = |k: usize| &floats[k][row * widths[k]..(row + 1) * widths[k]];
        shard.push(sl(0), sl(1), sl(2), sl(3), subject[row])?;
    }
    Ok(ShardRead { file, shard, masked })
}

/// The `*.safetensors` files of `dir`, sorted by name.
pub fn shard_paths(dir: &Path) -> Result<Vec<PathBuf>, ShardError> {
    let d = dir.display().to_string();
    let rd = std::fs::read_dir(dir).map_err(|e| ShardError::Dir { dir: d.clone(), reason: e.to_string() })?;
    let mut paths = Vec::new();
    for e in rd {
        let p = e.map_err(|e| ShardError::Dir { dir: d.clone(), reason: e.to_string() })?.path();
        if p.is_file() && p.extension().is_some_and(|x| x == "safetensors") {
            paths.push(p);
        }
    }
    paths.sort();
    if paths.is_empty() {
        return Err(ShardError::NoShards { dir: d });
    }
    Ok(paths)
}

/// Reads every `*.safetensors` shard of `dir` in sorted order; refuses an empty directory and
/// shards whose token widths differ.
pub fn read_dir(dir: &Path) -> Result<Vec<ShardRead>, ShardError> {
    let mut out: Vec<ShardRead> = Vec::new();
    for p in shard_paths(dir)? {
        let r = read_shard(&p)?;
        if let Some(first) = out.first() {
            if first.shard.token_width != r.shard.token_width {
                return Err(ShardError::TokenWidth {
                    file: r.file,
                    found: r.shard.token_width,
                    expected: first.shard.token_width,
                    first: first.file.clone(),
                });
            }
        }
        out.push(r);
    }
    Ok(out)
}

/// Every usable row of a directory's shards in one [`Shard`], plus all masked rows.
pub fn read_dir_merged(dir: &Path) -> Result<(Shard, Vec<MaskedRow>), ShardError> {
    let reads = read_dir(dir)?;
    let mut all = Shard::new(reads.first().map_or(0, |r| r.shard.token_width));
    let mut masked = Vec::new();
    for r in reads {
        all.extend(&r.shard);
        masked.extend(r.masked);
    }
    Ok((all, masked))
}

#[cfg(test)]
mod tests;
