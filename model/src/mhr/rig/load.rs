//! Loading a rig: the entry points ([`MhrRig::load`], [`MhrRig::from_bytes`],
//! [`MhrRig::from_weights`]), the checks both layouts share, and the Comfy-Org SAM-3D-Body
//! `mhr.*` layout (ours is read by [`crate::mhr::layout`]).
//!
//! Comfy-Org layout (J joints, V vertices, N model parameters, I identity and E expression
//! shapes, F = 6·(J−2) corrective features, H hidden units, T skinning triplets):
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
//! any integer dtype.

use super::types::{
    Blendshapes, KeypointRegressor, LoadOptions, MhrError, MhrRig, PoseCorrectives, Skeleton, SkinInfluence, Skinning,
    CORRECTIVE_SKIPPED_JOINTS, PARAMS_PER_JOINT,
};
use crate::weights::{WeightsError, WeightsFile};

impl KeypointRegressor {
    /// Reads a dense `[R, V + J]` regressor tensor from safetensors bytes (e.g. SAM-3D-Body's
    /// `head_pose.keypoint_mapping`, `[308, 18439 + 127]`); `file` names the source in errors.
    pub fn from_bytes(
        bytes: &[u8],
        file: &str,
        tensor: &str,
        vertices: usize,
        joints: usize,
    ) -> Result<Self, MhrError> {
        let r = WeightsFile::from_slice(bytes, file)?;
        let (shape, dense) = r.read::<f32>(tensor, format!("[R, V + J={}]", vertices + joints))?;
        Self::from_dense(shape[0], vertices + joints, &dense)
    }
}

impl MhrRig {
    /// Loads a rig from a safetensors file (not available on wasm32; use [`MhrRig::from_bytes`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load(path: impl AsRef<std::path::Path>, options: &LoadOptions) -> Result<Self, MhrError> {
        Self::from_weights(&WeightsFile::open(path)?, options)
    }

    /// Parses a rig from safetensors bytes in either layout (the Comfy-Org `mhr.*` one, see
    /// [`crate::mhr::rig::load`], or ours, see [`crate::mhr::layout`]); `file` names the source in errors.
    pub fn from_bytes(bytes: &[u8], file: &str, options: &LoadOptions) -> Result<Self, MhrError> {
        Self::from_weights(&WeightsFile::from_slice(bytes, file)?, options)
    }

    /// Reads a rig from an opened weights file (which may hold other networks too).
    pub fn from_weights(r: &WeightsFile<'_>, options: &LoadOptions) -> Result<Self, MhrError> {
        if crate::mhr::layout::is_b3d(r) {
            crate::mhr::layout::read(r, options)
        } else {
            read_comfy(r, options)
        }
    }
}

/// Parents from an int tensor `[J]`: −1 for joint 0, an earlier joint for every other, J ≥ 3.
pub(crate) fn parents(r: &WeightsFile<'_>, name: &str) -> Result<Vec<Option<usize>>, WeightsError> {
    let raw = r.values::<i64>(name, "[J]")?;
    let j = raw.len();
    if j < CORRECTIVE_SKIPPED_JOINTS + 1 {
        return Err(r.invalid(name, format!("{j} joints; the rig needs at least 3")));
    }
    raw.iter()
        .enumerate()
        .map(|(i, &p)| match p {
            // Serial FK and the prefix-multiplication check both rely on parents preceding children.
            -1 if i == 0 => Ok(None),
            p if p >= 0 && (p as usize) < i => Ok(Some(p as usize)),
            _ => Err(r.invalid(
                name,
                format!("joint {i} has parent {p}; expected -1 for joint 0 and an earlier joint otherwise"),
            )),
        })
        .collect()
}

/// Rest offsets and pre-rotations of the joints.
pub(crate) type JointFrames = (Vec<[f32; 3]>, Vec<[f32; 4]>);

/// Rest offsets `[J, 3]` and unit pre-rotation quaternions `[J, 4]` (xyzw) of `j` joints.
pub(crate) fn joint_frames(
    r: &WeightsFile<'_>,
    [offsets, prerotations]: [&str; 2],
    j: usize,
) -> Result<JointFrames, WeightsError> {
    let off = r.values::<f32>(offsets, format!("[J={j}, 3]"))?;
    let pre = r.values::<f32>(prerotations, format!("[J={j}, 4]"))?;
    for (i, q) in pre.chunks_exact(4).enumerate() {
        let n = q.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        if (n - 1.0).abs() > 1e-3 {
            return Err(r.invalid(prerotations, format!("joint {i} quaternion has norm {n}, expected 1")));
        }
    }
    Ok((
        off.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        pre.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
    ))
}

/// Template `[V, 3]`, identity `[I, V, 3]` and expression `[E, V, 3]` shapes.
pub(crate) fn blendshapes(
    r: &WeightsFile<'_>,
    [base, identity, expression]: [&str; 3],
) -> Result<Blendshapes, WeightsError> {
    let (shape, base) = r.read::<f32>(base, "[V, 3]")?;
    let v = shape[0];
    let (shape, id) = r.read::<f32>(identity, format!("[I, V={v}, 3]"))?;
    let (eshape, ex) = r.read::<f32>(expression, format!("[E, V={v}, 3]"))?;
    Ok(Blendshapes { vertices: v, base, identity: (id, shape[0]), expression: (ex, eshape[0]) })
}

/// Skin triplets from the tensors `[weights, joints, vertices]`: indices checked against `j`
/// joints and `v` vertices and the vertex-major order the skinning kernel relies on; the inverse
/// bind pose is left empty for the caller.
pub(crate) fn skin(r: &WeightsFile<'_>, [wn, jn, vn]: [&str; 3], j: usize, v: usize) -> Result<Skinning, WeightsError> {
    let (shape, weights) = r.read::<f32>(wn, "[T]")?;
    let t = shape[0];
    let joints = r.values::<i64>(jn, format!("[T={t}]"))?;
    let verts = r.values::<i64>(vn, format!("[T={t}]"))?;
    let joints = r.indices(jn, &joints, j, "joint")?;
    let verts = r.indices(vn, &verts, v, "vertex")?;
    let mut vertex_start = vec![0usize; v + 1];
    for k in 0..t {
        if k > 0 && verts[k] < verts[k - 1] {
            return Err(r.invalid(vn, format!("entry {k} breaks vertex-major order")));
        }
        vertex_start[verts[k] + 1] += 1;
    }
    for i in 0..v {
        vertex_start[i + 1] += vertex_start[i];
    }
    let influences = (0..t).map(|k| SkinInfluence { vertex: verts[k], joint: joints[k], weight: weights[k] }).collect();
    Ok(Skinning { influences, vertex_start, inverse_bind_pose: Vec::new() })
}

/// Inverse bind pose `[J, 8]` rows `[t, q xyzw, s]`, `None` when the tensor is absent.
pub(crate) fn inverse_bind_pose(
    r: &WeightsFile<'_>,
    name: &str,
    j: usize,
) -> Result<Option<Vec<[f32; 8]>>, WeightsError> {
    let rows = r.read_optional::<f32>(name, format!("[J={j}, 8]"))?;
    Ok(rows.map(|(_, v)| v.chunks_exact(8).map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]).collect()))
}

/// Pose correctives of `j` joints and `v` vertices with `hidden` units: sparse first layer from
/// `[indices [2, K], weights [K]]`, dense second layer `[3·V, H]`.
pub(crate) fn correctives(
    r: &WeightsFile<'_>,
    [indices, weights, dense]: [&str; 3],
    hidden: usize,
    j: usize,
    v: usize,
) -> Result<PoseCorrectives, WeightsError> {
    let features = 6 * (j - CORRECTIVE_SKIPPED_JOINTS);
    let (shape, sw) = r.read::<f32>(weights, "[K]")?;
    let k = shape[0];
    let si = r.values::<i64>(indices, format!("[2, K={k}]"))?;
    let rows = r.indices(indices, &si[..k], hidden, "hidden-unit")?;
    let cols = r.indices(indices, &si[k..], features, "feature")?;
    let sparse = (0..k).map(|i| (rows[i], cols[i], sw[i])).collect();
    let dense = r.values::<f32>(dense, format!("[3·V={}, H={hidden}]", 3 * v))?;
    Ok(PoseCorrectives { hidden, features, sparse, dense })
}

/// The optional keypoint regressor `[R, V + J]`.
pub(crate) fn keypoints(
    r: &WeightsFile<'_>,
    name: &str,
    v: usize,
    j: usize,
) -> Result<Option<KeypointRegressor>, MhrError> {
    match r.read_optional::<f32>(name, format!("[R, V + J={}]", v + j))? {
        Some((shape, dense)) => Ok(Some(KeypointRegressor::from_dense(shape[0], v + j, &dense)?)),
        None => Ok(None),
    }
}

/// The Comfy-Org layout (see the module docs).
fn read_comfy(r: &WeightsFile<'_>, options: &LoadOptions) -> Result<MhrRig, MhrError> {
    let parents = parents(r, "mhr.skel_joint_parents")?;
    let j = parents.len();
    let (offsets, prerotations) =
        joint_frames(r, ["mhr.skel_joint_translation_offsets", "mhr.skel_joint_prerotations"], j)?;
    let sizes = r.values::<i64>("mhr.skel_pmi_buffer_sizes", "[L]")?;
    if sizes.iter().any(|&s| s < 0) {
        return Err(r.invalid("mhr.skel_pmi_buffer_sizes", "negative level size").into());
    }
    let p = sizes.iter().sum::<i64>() as usize;
    let pmi = r.values::<i64>("mhr.skel_pmi", format!("[2, sum(skel_pmi_buffer_sizes)={p}]"))?;
    let pairs = r.indices("mhr.skel_pmi", &pmi, j, "joint")?;
    let mut pmi_levels = Vec::with_capacity(sizes.len());
    let mut at = 0;
    for &s in &sizes {
        let s = s as usize;
        pmi_levels.push((at..at + s).map(|k| (pairs[k], pairs[p + k])).collect());
        at += s;
    }
    check_pmi(&parents, &pmi_levels).map_err(|reason| r.invalid("mhr.skel_pmi", reason))?;

    let shapes = blendshapes(r, ["mhr.base_shape", "mhr.identity_basis", "mhr.expr_basis"])?;
    let (v, identity_count) = (shapes.vertices, shapes.identity.1);
    let (model_params, param_transform) = comfy_param_transform(r, options, j, identity_count)?;

    let mut skinning = skin(r, ["mhr.lbs_skin_weights", "mhr.lbs_skin_indices", "mhr.lbs_vert_indices"], j, v)?;
    let ibp = "mhr.lbs_inverse_bind_pose";
    skinning.inverse_bind_pose = inverse_bind_pose(r, ibp, j)?.ok_or_else(|| WeightsError::MissingTensor {
        file: r.file().into(),
        tensor: r.full_name(ibp),
        expected: format!("[J={j}, 8]"),
        dtype: <f32 as crate::weights::Element>::ACCEPTS,
    })?;

    let features = 6 * (j - CORRECTIVE_SKIPPED_JOINTS);
    let corr_shape = r.values::<i64>("mhr.pose_corr_sparse_shape", [2])?;
    if corr_shape[1] != features as i64 || corr_shape[0] <= 0 {
        return Err(r
            .invalid(
                "mhr.pose_corr_sparse_shape",
                format!("is {corr_shape:?}, expected [H, 6·(J−2)={features}] with H > 0"),
            )
            .into());
    }
    let correctives = correctives(
        r,
        ["mhr.pose_corr_sparse_indices", "mhr.pose_corr_sparse_weight", "mhr.pose_corr_weight"],
        corr_shape[0] as usize,
        j,
        v,
    )?;
    let keypoints = keypoints(r, "aux.keypoint_regressor", v, j)?;
    let skeleton = Skeleton { parents, offsets, prerotations, pmi_levels };
    Ok(MhrRig::assemble(skeleton, shapes, model_params, param_transform, skinning, correctives, keypoints))
}

/// The `[7·J, N + I]` parameter transform without its identity columns, which drive no joint
/// upstream: `(N, [7·J, N] row-major)`.
fn comfy_param_transform(
    r: &WeightsFile<'_>,
    options: &LoadOptions,
    j: usize,
    identity_count: usize,
) -> Result<(usize, Vec<f32>), MhrError> {
    let name = "mhr.param_transform";
    let rows = PARAMS_PER_JOINT * j;
    let view = r.require::<f32>(name, format!("[7·J={rows}, N + I]"))?;
    let width = view.shape()[1];
    let shape_error = |expected: String| WeightsError::Shape {
        file: r.file().into(),
        tensor: r.full_name(name),
        found: view.shape().to_vec(),
        expected,
    };
    let model_params = match options.model_params {
        Some(0) => {
            return Err(r
                .invalid(name, "LoadOptions::model_params is 0; a rig needs at least one model parameter")
                .into())
        }
        Some(n) => n,
        None => width.checked_sub(identity_count).filter(|n| *n > 0).ok_or_else(|| {
            shape_error(format!("[7·J={rows}, N + I] with N > 0 model parameters and I={identity_count}"))
        })?,
    };
    if width != model_params + identity_count {
        return Err(shape_error(format!(
            "[7·J={rows}, N + I={}] (model parameters N={model_params} + identity shapes I={identity_count})",
            model_params + identity_count
        ))
        .into());
    }
    let full = view.to::<f32>()?;
    let mut param_transform = Vec::with_capacity(rows * model_params);
    for (row, vals) in full.chunks_exact(width).enumerate() {
        // A non-zero in the identity columns means the width does not split into N model
        // parameters + I identity columns as assumed.
        if let Some(c) = vals[model_params..].iter().position(|x| *x != 0.0) {
            return Err(r
                .invalid(
                    name,
                    format!(
                        "row {row} column {} is non-zero but lies in the {identity_count} identity columns after the \
                         {model_params} model parameters: the width does not match the model-parameter count",
                        model_params + c
                    ),
                )
                .into());
        }
        param_transform.extend_from_slice(&vals[..model_params]);
    }
    Ok((model_params, param_transform))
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
