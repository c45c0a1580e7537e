//! Our own safetensors layout of the MHR rig ("b3d-mhr", version 1), read by
//! [`MhrRig::from_bytes`] and written by [`MhrRig::to_b3d_bytes`] and `tools/convert_mhr.py`
//! (which builds it from the official MHR assets: FBX + `.model` + npz).
//!
//! J joints, V vertices, N model parameters, I identity and E expression shapes, T skinning
//! triplets, K sparse corrective entries, H corrective hidden units, R keypoint rows:
//!
//! | tensor | shape | dtype | content |
//! |---|---|---|---|
//! | `skeleton.parents` | `[J]` | int | parent joint, −1 for joint 0; parents precede children |
//! | `skeleton.offsets` | `[J, 3]` | float | translation offset in the parent frame, cm |
//! | `skeleton.prerotations` | `[J, 4]` | float | pre-rotation quaternion, xyzw |
//! | `skeleton.inverse_bind_pose` | `[J, 8]` | float | optional `[t, q xyzw, s]`; when absent, the inverse of the rest (all joint parameters 0) global state |
//! | `parameter_transform` | `[7·J, N]` | float | joint parameters = PT · model parameters, per joint `[tx, ty, tz, rx, ry, rz, sc]`; no blendshape columns |
//! | `blendshapes.base` | `[V, 3]` | float | template vertices, cm |
//! | `blendshapes.identity` | `[I, V, 3]` | float | identity shapes |
//! | `blendshapes.expression` | `[E, V, 3]` | float | expression shapes |
//! | `skin.vertices`, `skin.joints`, `skin.weights` | `[T]` each | int, int, float | skinning triplets in vertex-major order |
//! | `correctives.sparse_indices` | `[2, K]` | int | row 0 hidden unit, row 1 feature (6 per joint from joint 2) |
//! | `correctives.sparse_weights` | `[K]` | float | values at those indices (duplicates sum) |
//! | `correctives.dense` | `[3·V, H]` | float | second layer, row = vertex·3 + coordinate |
//! | `keypoints.regressor` | `[R, V + J]` | float | optional, over `[vertices; joint positions]` |
//!
//! "float" is F32, F64, F16 or BF16 and "int" I32 or I64. The header metadata carries
//! `format = b3d-mhr` and `version = 1` (the loader keys on the `skeleton.parents` tensor), and
//! may carry `joint_names` and `model_parameter_names` (newline-separated), which the loader
//! ignores. The FK prefix-multiplication plan is derived from the parents.

use super::cpu::SkelState;
use super::rig::load::{
    blendshapes, check_pmi, correctives, inverse_bind_pose, joint_frames, keypoints, parents, skin,
};
use super::rig::{LoadOptions, MhrError, MhrRig, Skeleton, PARAMS_PER_JOINT};
use super::synth::fk_levels;
use crate::weights::{WeightsFile, WeightsWriter};

/// Value of the `format` metadata entry.
pub const FORMAT: &str = "b3d-mhr";
/// Value of the `version` metadata entry.
pub const VERSION: &str = "1";

/// Whether the file is in our layout.
pub(crate) fn is_b3d(r: &WeightsFile<'_>) -> bool {
    r.contains("skeleton.parents")
}

/// Reads our layout (see the module docs).
pub(crate) fn read(r: &WeightsFile<'_>, options: &LoadOptions) -> Result<MhrRig, MhrError> {
    let parents = parents(r, "skeleton.parents")?;
    let j = parents.len();
    let (offsets, prerotations) = joint_frames(r, ["skeleton.offsets", "skeleton.prerotations"], j)?;
    let pmi_levels = fk_levels(&parents);
    check_pmi(&parents, &pmi_levels).map_err(|reason| r.invalid("skeleton.parents", reason))?;

    let shapes = blendshapes(r, ["blendshapes.base", "blendshapes.identity", "blendshapes.expression"])?;
    let v = shapes.vertices;
    let pt_shape = match options.model_params {
        Some(n) => format!("[7·J={}, N={n}]", PARAMS_PER_JOINT * j),
        None => format!("[7·J={}, N]", PARAMS_PER_JOINT * j),
    };
    let (shape, param_transform) = r.read::<f32>("parameter_transform", pt_shape)?;
    let model_params = shape[1];
    if model_params == 0 {
        return Err(r
            .invalid("parameter_transform", "has no columns; a rig needs at least one model parameter")
            .into());
    }

    let mut skinning = skin(r, ["skin.weights", "skin.joints", "skin.vertices"], j, v)?;
    // Absent: MhrRig::assemble derives it from the rest pose.
    skinning.inverse_bind_pose = inverse_bind_pose(r, "skeleton.inverse_bind_pose", j)?.unwrap_or_default();

    let hidden = r.require::<f32>("correctives.dense", format!("[3·V={}, H]", 3 * v))?.shape()[1];
    if hidden == 0 {
        return Err(r.invalid("correctives.dense", "has no hidden units").into());
    }
    let names = ["correctives.sparse_indices", "correctives.sparse_weights", "correctives.dense"];
    let correctives = correctives(r, names, hidden, j, v)?;
    let keypoints = keypoints(r, "keypoints.regressor", v, j)?;
    let skeleton = Skeleton { parents, offsets, prerotations, pmi_levels };
    Ok(MhrRig::assemble(skeleton, shapes, model_params, param_transform, skinning, correctives, keypoints))
}

fn i32s(what: &str, d: impl IntoIterator<Item = i64>) -> Result<Vec<i32>, MhrError> {
    d.into_iter()
        .map(|x| {
            i32::try_from(x).map_err(|_| MhrError::Unsupported(format!("{what}: index {x} does not fit an I32 tensor")))
        })
        .collect()
}

impl MhrRig {
    /// Serialises the rig in our layout (see [`crate::mhr::layout`]), F32 and I32 tensors.
    pub fn to_b3d_bytes(&self) -> Result<Vec<u8>, MhrError> {
        let j = self.joints();
        let v = self.vertices;
        let sk = &self.skeleton;
        let inf = &self.skinning.influences;
        let c = &self.correctives;
        let parents = i32s("parents", sk.parents.iter().map(|p| p.map_or(-1, |p| p as i64)))?;
        let mut w = WeightsWriter::new();
        w.metadata("format", FORMAT).metadata("version", VERSION);
        w.i32("skeleton.parents", &[j], &parents)?
            .f32("skeleton.offsets", &[j, 3], &sk.offsets.concat())?
            .f32("skeleton.prerotations", &[j, 4], &sk.prerotations.concat())?
            .f32("skeleton.inverse_bind_pose", &[j, 8], &self.skinning.inverse_bind_pose.concat())?
            .f32("parameter_transform", &[PARAMS_PER_JOINT * j, self.model_params], &self.param_transform)?
            .f32("blendshapes.base", &[v, 3], &self.base_shape)?
            .f32("blendshapes.identity", &[self.identity_count, v, 3], &self.identity_basis)?
            .f32("blendshapes.expression", &[self.expr_count, v, 3], &self.expr_basis)?
            .i32("skin.vertices", &[inf.len()], &i32s("skin vertices", inf.iter().map(|x| x.vertex as i64))?)?
            .i32("skin.joints", &[inf.len()], &i32s("skin joints", inf.iter().map(|x| x.joint as i64))?)?
            .f32("skin.weights", &[inf.len()], &inf.iter().map(|x| x.weight).collect::<Vec<_>>())?
            .i32(
                "correctives.sparse_indices",
                &[2, c.sparse.len()],
                &i32s(
                    "corrective indices",
                    c.sparse.iter().map(|x| x.0 as i64).chain(c.sparse.iter().map(|x| x.1 as i64)),
                )?,
            )?
            .f32("correctives.sparse_weights", &[c.sparse.len()], &c.sparse.iter().map(|x| x.2).collect::<Vec<_>>())?
            .f32("correctives.dense", &[3 * v, c.hidden], &c.dense)?;
        if let Some(reg) = &self.keypoints {
            let mut dense = vec![0.0f32; reg.rows.len() * reg.columns];
            for (r, row) in reg.rows.iter().enumerate() {
                for &(col, wt) in row {
                    dense[r * reg.columns + col] += wt;
                }
            }
            w.f32("keypoints.regressor", &[reg.rows.len(), reg.columns], &dense)?;
        }
        Ok(w.to_bytes()?)
    }
}

impl SkelState {
    /// The inverse similarity: `y ↦ R⁻¹(y − t) / s`.
    pub fn inverse(&self) -> Self {
        let q = super::cpu::quat_normalize_xyzw(self.q);
        let qi = [-q[0], -q[1], -q[2], q[3]];
        let s = 1.0 / self.s;
        let r = super::cpu::quat_rotate_xyzw(qi, self.t);
        Self { t: [-s * r[0], -s * r[1], -s * r[2]], q: qi, s }
    }
}

#[cfg(test)]
mod tests {
    use safetensors::tensor::TensorView;
    use safetensors::{Dtype, SafeTensors};

    use super::*;
    use crate::mhr::CpuOptions;
    use crate::weights::WeightsError;

    fn comfy() -> (Vec<u8>, MhrRig) {
        let path =
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mhr/rig_small.safetensors");
        let bytes = std::fs::read(&path).unwrap();
        let rig = MhrRig::from_bytes(&bytes, "rig_small", &LoadOptions::default()).unwrap();
        (bytes, rig)
    }

    /// Rewrites a file with `edit` applied to its tensor list.
    fn edited(bytes: &[u8], edit: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>)) -> Vec<u8> {
        let st = SafeTensors::deserialize(bytes).unwrap();
        let mut t: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> =
            st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
        edit(&mut t);
        let views: Vec<(String, TensorView<'_>)> =
            t.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
        safetensors::serialize(views, None).unwrap()
    }

    #[test]
    fn round_trip_keeps_the_rig_and_its_forward() {
        let (_, rig) = comfy();
        let ours = rig.to_b3d_bytes().unwrap();
        let (_, meta) = SafeTensors::read_metadata(&ours).unwrap();
        assert_eq!(meta.metadata().as_ref().and_then(|m| m.get("format")).map(String::as_str), Some(FORMAT));
        let back = MhrRig::from_bytes(&ours, "ours", &LoadOptions::default()).unwrap();
        assert_eq!(back.param_transform, rig.param_transform);
        assert_eq!(back.model_params, 40);
        assert_eq!(back.skinning.influences, rig.skinning.influences);
        assert_eq!(back.skinning.inverse_bind_pose, rig.skinning.inverse_bind_pose);
        assert_eq!(back.correctives.sparse, rig.correctives.sparse);
        assert_eq!(back.keypoints.as_ref().unwrap().rows, rig.keypoints.as_ref().unwrap().rows);
        let mut a = back.skeleton.pmi_levels.clone();
        let mut b = rig.skeleton.pmi_levels.clone();
        a.iter_mut().chain(b.iter_mut()).for_each(|l| l.sort());
        assert_eq!(a, b);
        let x: Vec<f64> = (0..40).map(|i| 0.3 * ((i as f64) * 0.7).sin()).collect();
        let id = vec![0.5; 45];
        let ex = vec![0.2; 72];
        let f0 = rig.forward_cpu(&id, &x, &ex, &CpuOptions::default()).unwrap();
        let f1 = back.forward_cpu(&id, &x, &ex, &CpuOptions::default()).unwrap();
        assert_eq!(f0.vertices, f1.vertices);
    }

    #[test]
    fn derives_the_inverse_bind_pose_when_absent() {
        let (_, rig) = comfy();
        let ours = edited(&rig.to_b3d_bytes().unwrap(), |t| t.retain(|x| x.0 != "skeleton.inverse_bind_pose"));
        let back = MhrRig::from_bytes(&ours, "ours", &LoadOptions::default()).unwrap();
        for (a, b) in back.skinning.inverse_bind_pose.iter().zip(&rig.skinning.inverse_bind_pose) {
            let same = (0..8).map(|k| (a[k] - b[k]).abs()).fold(0.0f32, f32::max);
            let flip = (0..3)
                .chain(7..8)
                .map(|k| (a[k] - b[k]).abs())
                .chain((3..7).map(|k| (a[k] + b[k]).abs()))
                .fold(0.0f32, f32::max);
            assert!(same.min(flip) < 2e-4, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn errors_name_the_tensor_and_shape() {
        let (_, rig) = comfy();
        let ours = rig.to_b3d_bytes().unwrap();
        let err = MhrRig::from_bytes(
            &edited(&ours, |t| t.retain(|x| x.0 != "correctives.dense")),
            "f",
            &LoadOptions::default(),
        )
        .unwrap_err();
        assert!(
            matches!(err, MhrError::Weights(WeightsError::MissingTensor { .. }))
                && err.to_string().contains("correctives.dense")
                && err.to_string().contains("[3·V=900, H]"),
            "{err}"
        );
        // A parameter transform whose width is not the caller's model-parameter count.
        let err = MhrRig::from_bytes(&ours, "f", &LoadOptions { model_params: Some(41) }).unwrap_err();
        assert!(
            matches!(err, MhrError::Weights(WeightsError::Shape { .. }))
                && err.to_string().contains("parameter_transform")
                && err.to_string().contains("N=41"),
            "{err}"
        );
        let err = MhrRig::from_bytes(
            &edited(&ours, |t| {
                let p = t.iter_mut().find(|x| x.0 == "skeleton.parents").unwrap();
                p.3[4..8].copy_from_slice(&5i32.to_le_bytes());
            }),
            "f",
            &LoadOptions::default(),
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("skeleton.parents") && err.to_string().contains("joint 1 has parent 5"),
            "{err}"
        );
        let err = MhrRig::from_bytes(
            &edited(&ours, |t| {
                let p = t.iter_mut().find(|x| x.0 == "skin.joints").unwrap();
                p.3[..4].copy_from_slice(&20i32.to_le_bytes());
            }),
            "f",
            &LoadOptions::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("skin.joints") && err.to_string().contains("0..20"), "{err}");
    }
}
