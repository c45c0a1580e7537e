//! MHR rig data and its loader for the Comfy-Org SAM-3D-Body `mhr.*` safetensors layout (our
//! own layout, which the same loader reads, is in [`super::layout`]).
//!
//! Layout (J joints, V vertices, N model parameters, I identity and E expression shapes,
//! F = 6·(J−2) corrective features, H hidden units, T skinning triplets):
//!
//! | tensor | shape | dtype |
//! |---|---|---|
//! | `mhr.base_shape` | `[V, 3]` | float |
//! | `mhr.identity_basis` | `[I, V, 3]` | float |
//! | `mhr.expr_basis` | `[E, V, 3]` | float |
//! | `mhr.param_transform` | `[7·J, N + I]` (last I columns zero) | float |
//! | `mhr.skel_joint_translation_offsets` | `[J, 3]` | float |
//! | `mhr.skel_joint_prerotations` | `[J, 4]` xyzw | float |
//! | `mhr.skel_joint_parents` | `[J]` | int |
//! | `mhr.skel_pmi`, `mhr.skel_pmi_buffer_sizes` | `[2, P]`, `[L]` | int |
//! | `mhr.lbs_inverse_bind_pose` | `[J, 8]` `[t, q xyzw, s]` | float |
//! | `mhr.lbs_skin_weights`, `mhr.lbs_skin_indices`, `mhr.lbs_vert_indices` | `[T]` | float, int, int |
//! | `mhr.pose_corr_sparse_indices`, `mhr.pose_corr_sparse_weight`, `mhr.pose_corr_sparse_shape` | `[2, K]`, `[K]`, `[2]` = `[H, F]` | int, float, int |
//! | `mhr.pose_corr_weight` | `[3·V, H]` | float |
//! | `aux.keypoint_regressor` (optional) | `[R, V + J]` | float |
//!
//! "float" is f32, f64, f16 or bf16 (stored here as f32, the upstream storage type); "int" is
//! i32 or i64.

use std::fmt;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensorError, SafeTensors};

/// Joint parameters per joint: `[tx, ty, tz, rx, ry, rz, sc]`.
pub const PARAMS_PER_JOINT: usize = 7;
/// Joints of the released MHR skeleton.
pub const MHR_JOINTS: usize = 127;
/// Model parameters of the released MHR rig (rigid + pose + scale).
pub const MHR_MODEL_PARAMS: usize = 204;
/// Joints at the start of the chain whose rotations feed no pose corrective (world and root).
pub const CORRECTIVE_SKIPPED_JOINTS: usize = 2;

/// Why a rig could not be loaded or a forward input was refused.
#[derive(Debug, thiserror::Error)]
pub enum MhrError {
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
        /// Underlying error.
        #[source]
        err: SafeTensorError,
    },
    /// A required tensor is absent.
    #[error("{file}: missing tensor `{tensor}` (expected shape {expected}, dtype {dtype})")]
    MissingTensor {
        /// File that failed.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Expected shape.
        expected: String,
        /// Accepted dtypes.
        dtype: &'static str,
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
        /// Expected shape.
        expected: String,
    },
    /// A tensor has an unsupported dtype.
    #[error("{file}: tensor `{tensor}` has dtype {found:?}, expected {expected}")]
    Dtype {
        /// File that failed.
        file: String,
        /// Tensor name.
        tensor: String,
        /// Dtype in the file.
        found: Dtype,
        /// Accepted dtypes.
        expected: &'static str,
    },
    /// A tensor has the right shape but inconsistent contents.
    #[error("{file}: tensor `{tensor}`: {reason}")]
    Invalid {
        /// File that failed.
        file: String,
        /// Tensor name.
        tensor: String,
        /// What is wrong.
        reason: String,
    },
    /// A GPU forward input tensor has the wrong shape or dtype.
    #[error("MHR GPU forward input `{input}` is {found}, expected {expected}")]
    InputShape {
        /// Input name.
        input: &'static str,
        /// Shape and dtype given.
        found: String,
        /// What the rig needs.
        expected: String,
    },
    /// The GPU engine refused or failed an operation.
    #[error("MHR on the GPU: {0}")]
    Engine(#[from] b3d_engine::EngineError),
    /// The rig cannot be used the way the caller asked.
    #[error("MHR GPU rig: {0}")]
    Unsupported(String),
    /// A forward input has the wrong length.
    #[error("MHR forward input `{input}` has length {found}, expected {expected}")]
    InputLength {
        /// Input name.
        input: &'static str,
        /// Given length.
        found: usize,
        /// Expected length.
        expected: usize,
    },
}

/// Options for loading a rig.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Model-parameter count the caller will feed (e.g. [`MHR_MODEL_PARAMS`]); `None` infers it
    /// as the parameter-transform width minus the identity-shape count.
    pub model_params: Option<usize>,
}

/// Skeleton: joint hierarchy, rest offsets, pre-rotations and the FK prefix-multiplication plan.
#[derive(Clone, Debug)]
pub struct Skeleton {
    /// Parent of each joint; `None` for the root. Parents precede children.
    pub parents: Vec<Option<usize>>,
    /// Translation offset of each joint in its parent's frame, cm.
    pub offsets: Vec<[f32; 3]>,
    /// Pre-rotation of each joint, quaternion xyzw.
    pub prerotations: Vec<[f32; 4]>,
    /// FK prefix-multiplication levels: per level, `(joint, ancestor)` pairs meaning
    /// `G[joint] = G[ancestor] ∘ G[joint]`, all pairs of a level reading the previous level.
    pub pmi_levels: Vec<Vec<(usize, usize)>>,
}

impl Skeleton {
    /// Number of joints.
    pub fn len(&self) -> usize {
        self.parents.len()
    }

    /// Whether the skeleton has no joints.
    pub fn is_empty(&self) -> bool {
        self.parents.is_empty()
    }
}

/// One skinning influence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkinInfluence {
    /// Vertex index.
    pub vertex: usize,
    /// Joint index.
    pub joint: usize,
    /// Weight.
    pub weight: f32,
}

/// Linear-blend-skinning data.
#[derive(Clone, Debug)]
pub struct Skinning {
    /// Influences in vertex-major order.
    pub influences: Vec<SkinInfluence>,
    /// `influences[vertex_start[v]..vertex_start[v + 1]]` are vertex v's; length V + 1.
    pub vertex_start: Vec<usize>,
    /// Inverse bind pose per joint, `[t(3), q xyzw(4), s]`.
    pub inverse_bind_pose: Vec<[f32; 8]>,
}

/// Pose-corrective network: sparse features→hidden layer, ReLU, dense hidden→vertex offsets.
#[derive(Clone, Debug)]
pub struct PoseCorrectives {
    /// Hidden units H.
    pub hidden: usize,
    /// Input features F = 6·(J−2).
    pub features: usize,
    /// Sparse first layer as `(hidden unit, feature, weight)`; duplicates sum.
    pub sparse: Vec<(usize, usize, f32)>,
    /// Dense second layer, row-major `[3·V, H]`, row = vertex·3 + coordinate.
    pub dense: Vec<f32>,
}

/// Sparse linear keypoint regressor over `[vertices (V); joint positions (J)]`.
#[derive(Clone, Debug)]
pub struct KeypointRegressor {
    /// Per keypoint, its non-zero `(column, weight)` entries.
    pub rows: Vec<Vec<(usize, f32)>>,
    /// Columns: V + J.
    pub columns: usize,
}

impl KeypointRegressor {
    /// Builds a regressor from a dense row-major `[rows, columns]` matrix, keeping non-zeros.
    pub fn from_dense(rows: usize, columns: usize, dense: &[f32]) -> Result<Self, MhrError> {
        if dense.len() != rows * columns || columns == 0 {
            return Err(MhrError::InputLength {
                input: "dense keypoint regressor",
                found: dense.len(),
                expected: rows * columns,
            });
        }
        let rows = dense
            .chunks_exact(columns)
            .take(rows)
            .map(|r| r.iter().enumerate().filter(|(_, w)| **w != 0.0).map(|(c, w)| (c, *w)).collect())
            .collect();
        Ok(Self { rows, columns })
    }

    /// Reads a dense `[R, V + J]` regressor tensor from safetensors bytes (e.g. SAM-3D-Body's
    /// `head_pose.keypoint_mapping`, `[308, 18439 + 127]`); `file` names the source in errors.
    pub fn from_bytes(
        bytes: &[u8],
        file: &str,
        tensor: &str,
        vertices: usize,
        joints: usize,
    ) -> Result<Self, MhrError> {
        let st = SafeTensors::deserialize(bytes).map_err(|err| MhrError::Format { file: file.into(), err })?;
        let r = Reader { file, st };
        let dims = [Dim::Any("R"), Dim::Is("V + J", vertices + joints)];
        let (shape, dense) = r.floats(tensor, &dims)?;
        Self::from_dense(shape[0], vertices + joints, &dense)
    }
}

/// A loaded MHR rig (any size; the released one has 127 joints, 18,439 vertices).
#[derive(Clone, Debug)]
pub struct MhrRig {
    /// Vertex count V.
    pub vertices: usize,
    /// Model-parameter count N.
    pub model_params: usize,
    /// Template vertices `[V, 3]`, cm.
    pub base_shape: Vec<f32>,
    /// Identity shapes `[I, V, 3]`.
    pub identity_basis: Vec<f32>,
    /// Identity shape count I.
    pub identity_count: usize,
    /// Expression shapes `[E, V, 3]`.
    pub expr_basis: Vec<f32>,
    /// Expression shape count E.
    pub expr_count: usize,
    /// Parameter transform, row-major `[7·J, N]` (the all-zero identity columns are dropped).
    pub param_transform: Vec<f32>,
    /// Skeleton.
    pub skeleton: Skeleton,
    /// Skinning.
    pub skinning: Skinning,
    /// Pose correctives.
    pub correctives: PoseCorrectives,
    /// Keypoint regressor, when the file carries one (`aux.keypoint_regressor`).
    pub keypoints: Option<KeypointRegressor>,
}

/// One expected dimension of a tensor.
#[derive(Clone, Copy)]
pub(crate) enum Dim {
    /// Any size, named for messages.
    Any(&'static str),
    /// Exactly this size, named for messages.
    Is(&'static str, usize),
}

pub(crate) struct Expected<'a>(pub(crate) &'a [Dim]);

impl fmt::Display for Expected<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            match d {
                Dim::Any(n) => write!(f, "{n}")?,
                Dim::Is("", v) => write!(f, "{v}")?,
                Dim::Is(n, v) => write!(f, "{n}={v}")?,
            }
        }
        f.write_str("]")
    }
}

pub(crate) const FLOAT: &str = "F32, F64, F16 or BF16";
pub(crate) const INT: &str = "I32 or I64";

pub(crate) struct Reader<'a> {
    pub(crate) file: &'a str,
    pub(crate) st: SafeTensors<'a>,
}

impl<'a> Reader<'a> {
    pub(crate) fn view(&self, name: &str, dims: &[Dim]) -> Result<Option<TensorView<'a>>, MhrError> {
        let view = match self.st.tensor(name) {
            Ok(v) => v,
            Err(SafeTensorError::TensorNotFound(_)) => return Ok(None),
            Err(err) => return Err(MhrError::Format { file: self.file.into(), err }),
        };
        let shape = view.shape();
        let ok = shape.len() == dims.len()
            && shape.iter().zip(dims).all(|(s, d)| match d {
                Dim::Any(_) => true,
                Dim::Is(_, v) => s == v,
            });
        if !ok {
            return Err(MhrError::Shape {
                file: self.file.into(),
                tensor: name.into(),
                found: shape.to_vec(),
                expected: Expected(dims).to_string(),
            });
        }
        Ok(Some(view))
    }

    pub(crate) fn required(&self, name: &str, dims: &[Dim], dtype: &'static str) -> Result<TensorView<'a>, MhrError> {
        self.view(name, dims)?.ok_or_else(|| MhrError::MissingTensor {
            file: self.file.into(),
            tensor: name.into(),
            expected: Expected(dims).to_string(),
            dtype,
        })
    }

    pub(crate) fn floats(&self, name: &str, dims: &[Dim]) -> Result<(Vec<usize>, Vec<f32>), MhrError> {
        let v = self.required(name, dims, FLOAT)?;
        Ok((v.shape().to_vec(), self.to_f32(name, &v)?))
    }

    pub(crate) fn ints(&self, name: &str, dims: &[Dim]) -> Result<(Vec<usize>, Vec<i64>), MhrError> {
        let v = self.required(name, dims, INT)?;
        let data = v.data();
        let out = match v.dtype() {
            Dtype::I32 => data.chunks_exact(4).map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as i64).collect(),
            Dtype::I64 => data
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect(),
            found => return Err(MhrError::Dtype { file: self.file.into(), tensor: name.into(), found, expected: INT }),
        };
        Ok((v.shape().to_vec(), out))
    }

    pub(crate) fn to_f32(&self, name: &str, v: &TensorView<'_>) -> Result<Vec<f32>, MhrError> {
        let data = v.data();
        Ok(match v.dtype() {
            Dtype::F32 => data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
            // Upstream stores f32; an f64 file is rounded to the storage type the GPU uses.
            Dtype::F64 => data
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
                .collect(),
            Dtype::F16 => data.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            Dtype::BF16 => data.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            found => {
                return Err(MhrError::Dtype { file: self.file.into(), tensor: name.into(), found, expected: FLOAT })
            }
        })
    }

    pub(crate) fn invalid(&self, tensor: &str, reason: impl Into<String>) -> MhrError {
        MhrError::Invalid { file: self.file.into(), tensor: tensor.into(), reason: reason.into() }
    }

    /// Skin triplets from the tensors `[weights, joints, vertices]`: indices checked against
    /// `j` joints and `v` vertices and the vertex-major order the skinning kernel relies on;
    /// returns the influences and each vertex's first influence (length V + 1).
    pub(crate) fn skin(
        &self,
        names: [&str; 3],
        j: usize,
        v: usize,
    ) -> Result<(Vec<SkinInfluence>, Vec<usize>), MhrError> {
        use Dim::{Any, Is};
        let [wn, jn, vn] = names;
        let (shape, weights) = self.floats(wn, &[Any("T")])?;
        let t = shape[0];
        let (_, joints) = self.ints(jn, &[Is("T", t)])?;
        let (_, verts) = self.ints(vn, &[Is("T", t)])?;
        let joints = self.indices(jn, &joints, j, "joint")?;
        let verts = self.indices(vn, &verts, v, "vertex")?;
        let mut vertex_start = vec![0usize; v + 1];
        for k in 0..t {
            if k > 0 && verts[k] < verts[k - 1] {
                return Err(self.invalid(vn, format!("entry {k} breaks vertex-major order")));
            }
            vertex_start[verts[k] + 1] += 1;
        }
        for i in 0..v {
            vertex_start[i + 1] += vertex_start[i];
        }
        let influences =
            (0..t).map(|k| SkinInfluence { vertex: verts[k], joint: joints[k], weight: weights[k] }).collect();
        Ok((influences, vertex_start))
    }

    /// Converts stored indices to `usize`, refusing any outside `0..bound`.
    pub(crate) fn indices(
        &self,
        tensor: &str,
        values: &[i64],
        bound: usize,
        what: &str,
    ) -> Result<Vec<usize>, MhrError> {
        values
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                usize::try_from(x)
                    .ok()
                    .filter(|&u| u < bound)
                    .ok_or_else(|| self.invalid(tensor, format!("entry {i} = {x} is not a {what} index in 0..{bound}")))
            })
            .collect()
    }
}

impl MhrRig {
    /// Loads a rig from a safetensors file (not available on wasm32; use [`MhrRig::from_bytes`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load(path: impl AsRef<std::path::Path>, options: &LoadOptions) -> Result<Self, MhrError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|err| MhrError::Io { file: file.clone(), err })?;
        Self::from_bytes(&bytes, &file, options)
    }

    /// Parses a rig from safetensors bytes in either layout (the Comfy-Org `mhr.*` one above, or
    /// ours, see [`super::layout`]); `file` names the source in errors.
    pub fn from_bytes(bytes: &[u8], file: &str, options: &LoadOptions) -> Result<Self, MhrError> {
        let st = SafeTensors::deserialize(bytes).map_err(|err| MhrError::Format { file: file.into(), err })?;
        let r = Reader { file, st };
        if super::layout::is_b3d(&r.st) {
            return super::layout::from_reader(&r, options);
        }
        use Dim::{Any, Is};

        let (shape, parents_raw) = r.ints("mhr.skel_joint_parents", &[Any("J")])?;
        let j = shape[0];
        if j < CORRECTIVE_SKIPPED_JOINTS + 1 {
            return Err(r.invalid("mhr.skel_joint_parents", format!("{j} joints; the rig needs at least 3")));
        }
        let mut parents = Vec::with_capacity(j);
        for (i, &p) in parents_raw.iter().enumerate() {
            // Serial FK and the prefix-multiplication check both rely on parents preceding children.
            let parent = match p {
                -1 if i == 0 => None,
                p if p >= 0 && (p as usize) < i => Some(p as usize),
                _ => {
                    return Err(r.invalid(
                        "mhr.skel_joint_parents",
                        format!("joint {i} has parent {p}; expected -1 for joint 0 and an earlier joint otherwise"),
                    ))
                }
            };
            parents.push(parent);
        }
        let (_, offsets) = r.floats("mhr.skel_joint_translation_offsets", &[Is("J", j), Is("", 3)])?;
        let (_, prerot) = r.floats("mhr.skel_joint_prerotations", &[Is("J", j), Is("", 4)])?;
        for (i, q) in prerot.chunks_exact(4).enumerate() {
            let n = q.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
            if (n - 1.0).abs() > 1e-3 {
                return Err(
                    r.invalid("mhr.skel_joint_prerotations", format!("joint {i} quaternion has norm {n}, expected 1"))
                );
            }
        }
        let (_, sizes) = r.ints("mhr.skel_pmi_buffer_sizes", &[Any("L")])?;
        let total: i64 = sizes.iter().sum();
        if sizes.iter().any(|&s| s < 0) {
            return Err(r.invalid("mhr.skel_pmi_buffer_sizes", "negative level size"));
        }
        let (_, pmi) = r.ints("mhr.skel_pmi", &[Is("", 2), Is("sum(skel_pmi_buffer_sizes)", total as usize)])?;
        let pairs_j = r.indices("mhr.skel_pmi", &pmi, j, "joint")?;
        let p = total as usize;
        let mut pmi_levels = Vec::with_capacity(sizes.len());
        let mut at = 0;
        for &s in &sizes {
            let s = s as usize;
            pmi_levels.push((at..at + s).map(|k| (pairs_j[k], pairs_j[p + k])).collect());
            at += s;
        }
        check_pmi(&parents, &pmi_levels).map_err(|reason| r.invalid("mhr.skel_pmi", reason))?;

        let (shape, base_shape) = r.floats("mhr.base_shape", &[Any("V"), Is("", 3)])?;
        let v = shape[0];
        let (shape, identity_basis) = r.floats("mhr.identity_basis", &[Any("I"), Is("V", v), Is("", 3)])?;
        let identity_count = shape[0];
        let (shape, expr_basis) = r.floats("mhr.expr_basis", &[Any("E"), Is("V", v), Is("", 3)])?;
        let expr_count = shape[0];

        let pt_dims_any = [Is("7·J", PARAMS_PER_JOINT * j), Any("N + I")];
        let pt_view = r.required("mhr.param_transform", &pt_dims_any, FLOAT)?;
        let width = pt_view.shape()[1];
        let model_params = match options.model_params {
            Some(0) => {
                return Err(r.invalid(
                    "mhr.param_transform",
                    "LoadOptions::model_params is 0; a rig needs at least one model parameter",
                ))
            }
            Some(n) => n,
            None => width.checked_sub(identity_count).filter(|n| *n > 0).ok_or_else(|| MhrError::Shape {
                file: file.into(),
                tensor: "mhr.param_transform".into(),
                found: pt_view.shape().to_vec(),
                expected: format!("[7·J={}, N + I] with N > 0 model parameters and I={identity_count}", 7 * j),
            })?,
        };
        if width != model_params + identity_count {
            return Err(MhrError::Shape {
                file: file.into(),
                tensor: "mhr.param_transform".into(),
                found: pt_view.shape().to_vec(),
                expected: format!(
                    "[7·J={}, N + I={}] (model parameters N={model_params} + identity shapes I={identity_count})",
                    7 * j,
                    model_params + identity_count
                ),
            });
        }
        let pt_full = r.to_f32("mhr.param_transform", &pt_view)?;
        let mut param_transform = Vec::with_capacity(7 * j * model_params);
        for (row, vals) in pt_full.chunks_exact(width).enumerate() {
            // The identity columns drive no joint upstream; a non-zero there means the width
            // does not split into N model parameters + I identity columns as assumed.
            if let Some(c) = vals[model_params..].iter().position(|x| *x != 0.0) {
                return Err(r.invalid(
                    "mhr.param_transform",
                    format!(
                        "row {row} column {} is non-zero but lies in the {identity_count} identity columns after the \
                         {model_params} model parameters: the width does not match the model-parameter count",
                        model_params + c
                    ),
                ));
            }
            param_transform.extend_from_slice(&vals[..model_params]);
        }

        let (_, ibp) = r.floats("mhr.lbs_inverse_bind_pose", &[Is("J", j), Is("", 8)])?;
        let (influences, vertex_start) =
            r.skin(["mhr.lbs_skin_weights", "mhr.lbs_skin_indices", "mhr.lbs_vert_indices"], j, v)?;

        let features = 6 * (j - CORRECTIVE_SKIPPED_JOINTS);
        let (_, corr_shape) = r.ints("mhr.pose_corr_sparse_shape", &[Is("", 2)])?;
        if corr_shape[1] != features as i64 || corr_shape[0] <= 0 {
            return Err(r.invalid(
                "mhr.pose_corr_sparse_shape",
                format!("is {corr_shape:?}, expected [H, 6·(J−2)={features}] with H > 0"),
            ));
        }
        let hidden = corr_shape[0] as usize;
        let (shape, sw) = r.floats("mhr.pose_corr_sparse_weight", &[Any("K")])?;
        let k = shape[0];
        let (_, si) = r.ints("mhr.pose_corr_sparse_indices", &[Is("", 2), Is("K", k)])?;
        let rows = r.indices("mhr.pose_corr_sparse_indices", &si[..k], hidden, "hidden-unit")?;
        let cols = r.indices("mhr.pose_corr_sparse_indices", &si[k..], features, "feature")?;
        let sparse = (0..k).map(|i| (rows[i], cols[i], sw[i])).collect();
        let (_, dense) = r.floats("mhr.pose_corr_weight", &[Is("3·V", 3 * v), Is("H", hidden)])?;

        let keypoints = match r.view("aux.keypoint_regressor", &[Any("R"), Is("V + J", v + j)])? {
            Some(view) => {
                let dense = r.to_f32("aux.keypoint_regressor", &view)?;
                Some(KeypointRegressor::from_dense(view.shape()[0], v + j, &dense)?)
            }
            None => None,
        };

        Ok(Self {
            vertices: v,
            model_params,
            base_shape,
            identity_basis,
            identity_count,
            expr_basis,
            expr_count,
            param_transform,
            skeleton: Skeleton {
                parents,
                offsets: offsets.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
                prerotations: prerot.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
                pmi_levels,
            },
            skinning: Skinning {
                influences,
                vertex_start,
                inverse_bind_pose: ibp
                    .chunks_exact(8)
                    .map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])
                    .collect(),
            },
            correctives: PoseCorrectives { hidden, features, sparse, dense },
            keypoints,
        })
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.skeleton.len()
    }
}

/// Checks that the prefix-multiplication levels compose every joint's full chain exactly once.
///
/// `top[j]` is the highest joint whose local transform is already folded into `G[j]`; a pair
/// `(j, a)` is valid only when `a` is the parent of `top[j]`, and afterwards `top[j] = top[a]`.
pub(crate) fn check_pmi(parents: &[Option<usize>], levels: &[Vec<(usize, usize)>]) -> Result<(), String> {
    let mut top: Vec<usize> = (0..parents.len()).collect();
    for (l, level) in levels.iter().enumerate() {
        let before = top.clone();
        let mut written = vec![false; parents.len()];
        for &(joint, anc) in level {
            if std::mem::replace(&mut written[joint], true) {
                return Err(format!("level {l} writes joint {joint} twice"));
            }
            if parents[before[joint]] != Some(anc) {
                return Err(format!(
                    "level {l} multiplies joint {joint} by {anc}, but its chain continues at {:?}",
                    parents[before[joint]]
                ));
            }
            top[joint] = before[anc];
        }
    }
    match top.iter().enumerate().find(|(_, t)| parents[**t].is_some()) {
        Some((joint, t)) => Err(format!("joint {joint}'s chain stops at joint {t}, not at the root")),
        None => Ok(()),
    }
}
