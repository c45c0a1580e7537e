//! The data of an MHR rig: skeleton, blendshapes, parameter transform, skinning, pose
//! correctives and keypoint regressor, and the one place a rig is assembled from them.

use crate::weights::WeightsError;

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
    /// The safetensors file could not be read, or a tensor is missing, mis-shaped, of the wrong
    /// dtype or holds inconsistent contents.
    #[error(transparent)]
    Weights(#[from] WeightsError),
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

/// The blendshapes of a rig (V vertices): template, identity and expression shapes.
#[derive(Clone, Debug)]
pub(crate) struct Blendshapes {
    /// Vertex count V.
    pub vertices: usize,
    /// Template vertices `[V, 3]`.
    pub base: Vec<f32>,
    /// Identity shapes `[I, V, 3]` and I.
    pub identity: (Vec<f32>, usize),
    /// Expression shapes `[E, V, 3]` and E.
    pub expression: (Vec<f32>, usize),
}

impl MhrRig {
    /// Assembles a rig from its parts; an absent inverse bind pose (`skinning.inverse_bind_pose`
    /// empty) is derived as the inverse of the rest pose.
    pub(crate) fn assemble(
        skeleton: Skeleton,
        shapes: Blendshapes,
        model_params: usize,
        param_transform: Vec<f32>,
        skinning: Skinning,
        correctives: PoseCorrectives,
        keypoints: Option<KeypointRegressor>,
    ) -> MhrRig {
        let derive = skinning.inverse_bind_pose.is_empty();
        let mut rig = MhrRig {
            vertices: shapes.vertices,
            model_params,
            base_shape: shapes.base,
            identity_basis: shapes.identity.0,
            identity_count: shapes.identity.1,
            expr_basis: shapes.expression.0,
            expr_count: shapes.expression.1,
            param_transform,
            skeleton,
            skinning,
            correctives,
            keypoints,
        };
        if derive {
            rig.skinning.inverse_bind_pose =
                rig.rest_states().iter().map(|s| s.inverse().packed().map(|x| x as f32)).collect();
        }
        rig
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.skeleton.len()
    }
}
