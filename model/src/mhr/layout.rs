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

use std::collections::HashMap;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use super::cpu::SkelState;
use super::rig::{
    check_pmi, Dim, KeypointRegressor, LoadOptions, MhrError, MhrRig, PoseCorrectives, Reader, Skeleton, Skinning,
    CORRECTIVE_SKIPPED_JOINTS, FLOAT, PARAMS_PER_JOINT,
};
use super::synth::fk_levels;

/// Value of the `format` metadata entry.
pub const FORMAT: &str = "b3d-mhr";
/// Value of the `version` metadata entry.
pub const VERSION: &str = "1";

/// Whether the file is in our layout.
pub(crate) fn is_b3d(st: &SafeTensors<'_>) -> bool {
    st.tensor("skeleton.parents").is_ok()
}

/// Reads our layout (see the module docs).
pub(crate) fn from_reader(r: &Reader<'_>, options: &LoadOptions) -> Result<MhrRig, MhrError> {
    use Dim::{Any, Is};
    let (shape, parents_raw) = r.ints("skeleton.parents", &[Any("J")])?;
    let j = shape[0];
    if j < CORRECTIVE_SKIPPED_JOINTS + 1 {
        return Err(r.invalid("skeleton.parents", format!("{j} joints; the rig needs at least 3")));
    }
    let mut parents = Vec::with_capacity(j);
    for (i, &p) in parents_raw.iter().enumerate() {
        parents.push(match p {
            -1 if i == 0 => None,
            p if p >= 0 && (p as usize) < i => Some(p as usize),
            _ => {
                return Err(r.invalid(
                    "skeleton.parents",
                    format!("joint {i} has parent {p}; expected -1 for joint 0 and an earlier joint otherwise"),
                ))
            }
        });
    }
    let (_, offsets) = r.floats("skeleton.offsets", &[Is("J", j), Is("", 3)])?;
    let (_, prerot) = r.floats("skeleton.prerotations", &[Is("J", j), Is("", 4)])?;
    for (i, q) in prerot.chunks_exact(4).enumerate() {
        let n = q.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        if (n - 1.0).abs() > 1e-3 {
            return Err(r.invalid("skeleton.prerotations", format!("joint {i} quaternion has norm {n}, expected 1")));
        }
    }
    let pmi_levels = fk_levels(&parents);
    check_pmi(&parents, &pmi_levels).map_err(|reason| r.invalid("skeleton.parents", reason))?;

    let (shape, base_shape) = r.floats("blendshapes.base", &[Any("V"), Is("", 3)])?;
    let v = shape[0];
    let (shape, identity_basis) = r.floats("blendshapes.identity", &[Any("I"), Is("V", v), Is("", 3)])?;
    let identity_count = shape[0];
    let (shape, expr_basis) = r.floats("blendshapes.expression", &[Any("E"), Is("V", v), Is("", 3)])?;
    let expr_count = shape[0];

    let pt_dims: Vec<Dim> = match options.model_params {
        Some(n) => vec![Is("7·J", PARAMS_PER_JOINT * j), Is("N", n)],
        None => vec![Is("7·J", PARAMS_PER_JOINT * j), Any("N")],
    };
    let (shape, param_transform) = r.floats("parameter_transform", &pt_dims)?;
    let model_params = shape[1];
    if model_params == 0 {
        return Err(r.invalid("parameter_transform", "has no columns; a rig needs at least one model parameter"));
    }

    let (influences, vertex_start) = r.skin(["skin.weights", "skin.joints", "skin.vertices"], j, v)?;

    let features = 6 * (j - CORRECTIVE_SKIPPED_JOINTS);
    let dense_view = r.required("correctives.dense", &[Is("3·V", 3 * v), Any("H")], FLOAT)?;
    let hidden = dense_view.shape()[1];
    if hidden == 0 {
        return Err(r.invalid("correctives.dense", "has no hidden units"));
    }
    let dense = r.to_f32("correctives.dense", &dense_view)?;
    let (shape, sw) = r.floats("correctives.sparse_weights", &[Any("K")])?;
    let k = shape[0];
    let (_, si) = r.ints("correctives.sparse_indices", &[Is("", 2), Is("K", k)])?;
    let rows = r.indices("correctives.sparse_indices", &si[..k], hidden, "hidden-unit")?;
    let cols = r.indices("correctives.sparse_indices", &si[k..], features, "feature")?;
    let sparse = (0..k).map(|i| (rows[i], cols[i], sw[i])).collect();

    let keypoints = match r.view("keypoints.regressor", &[Any("R"), Is("V + J", v + j)])? {
        Some(view) => {
            let d = r.to_f32("keypoints.regressor", &view)?;
            Some(KeypointRegressor::from_dense(view.shape()[0], v + j, &d)?)
        }
        None => None,
    };

    let mut rig = MhrRig {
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
        skinning: Skinning { influences, vertex_start, inverse_bind_pose: Vec::new() },
        correctives: PoseCorrectives { hidden, features, sparse, dense },
        keypoints,
    };
    rig.skinning.inverse_bind_pose = match r.view("skeleton.inverse_bind_pose", &[Is("J", j), Is("", 8)])? {
        Some(view) => r
            .to_f32("skeleton.inverse_bind_pose", &view)?
            .chunks_exact(8)
            .map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])
            .collect(),
        None => rig.rest_states().iter().map(|s| s.inverse().packed().map(|x| x as f32)).collect(),
    };
    Ok(rig)
}

fn f32_bytes(d: &[f32]) -> Vec<u8> {
    d.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn i32_bytes(what: &str, d: impl IntoIterator<Item = i64>) -> Result<Vec<u8>, MhrError> {
    let mut out = Vec::new();
    for x in d {
        let x = i32::try_from(x)
            .map_err(|_| MhrError::Unsupported(format!("{what}: index {x} does not fit an I32 tensor")))?;
        out.extend_from_slice(&x.to_le_bytes());
    }
    Ok(out)
}

impl MhrRig {
    /// Serialises the rig in our layout (see [`crate::mhr::layout`]), F32 and I32 tensors.
    pub fn to_b3d_bytes(&self) -> Result<Vec<u8>, MhrError> {
        let j = self.joints();
        let v = self.vertices;
        let sk = &self.skeleton;
        let inf = &self.skinning.influences;
        let c = &self.correctives;
        let mut tensors: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            (
                "skeleton.parents",
                Dtype::I32,
                vec![j],
                i32_bytes("parents", sk.parents.iter().map(|p| p.map_or(-1, |p| p as i64)))?,
            ),
            ("skeleton.offsets", Dtype::F32, vec![j, 3], f32_bytes(&sk.offsets.concat())),
            ("skeleton.prerotations", Dtype::F32, vec![j, 4], f32_bytes(&sk.prerotations.concat())),
            (
                "skeleton.inverse_bind_pose",
                Dtype::F32,
                vec![j, 8],
                f32_bytes(&self.skinning.inverse_bind_pose.concat()),
            ),
            (
                "parameter_transform",
                Dtype::F32,
                vec![PARAMS_PER_JOINT * j, self.model_params],
                f32_bytes(&self.param_transform),
            ),
            ("blendshapes.base", Dtype::F32, vec![v, 3], f32_bytes(&self.base_shape)),
            ("blendshapes.identity", Dtype::F32, vec![self.identity_count, v, 3], f32_bytes(&self.identity_basis)),
            ("blendshapes.expression", Dtype::F32, vec![self.expr_count, v, 3], f32_bytes(&self.expr_basis)),
            (
                "skin.vertices",
                Dtype::I32,
                vec![inf.len()],
                i32_bytes("skin vertices", inf.iter().map(|x| x.vertex as i64))?,
            ),
            ("skin.joints", Dtype::I32, vec![inf.len()], i32_bytes("skin joints", inf.iter().map(|x| x.joint as i64))?),
            ("skin.weights", Dtype::F32, vec![inf.len()], f32_bytes(&inf.iter().map(|x| x.weight).collect::<Vec<_>>())),
            (
                "correctives.sparse_indices",
                Dtype::I32,
                vec![2, c.sparse.len()],
                i32_bytes(
                    "corrective indices",
                    c.sparse.iter().map(|x| x.0 as i64).chain(c.sparse.iter().map(|x| x.1 as i64)),
                )?,
            ),
            (
                "correctives.sparse_weights",
                Dtype::F32,
                vec![c.sparse.len()],
                f32_bytes(&c.sparse.iter().map(|x| x.2).collect::<Vec<_>>()),
            ),
            ("correctives.dense", Dtype::F32, vec![3 * v, c.hidden], f32_bytes(&c.dense)),
        ];
        if let Some(reg) = &self.keypoints {
            let mut dense = vec![0.0f32; reg.rows.len() * reg.columns];
            for (r, row) in reg.rows.iter().enumerate() {
                for &(col, w) in row {
                    dense[r * reg.columns + col] += w;
                }
            }
            tensors.push(("keypoints.regressor", Dtype::F32, vec![reg.rows.len(), reg.columns], f32_bytes(&dense)));
        }
        let views = tensors
            .iter()
            .map(|(n, d, s, b)| TensorView::new(*d, s.clone(), b).map(|v| (n.to_string(), v)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|err| MhrError::Format { file: "<b3d-mhr writer>".into(), err })?;
        let meta: HashMap<String, String> =
            [("format".to_string(), FORMAT.to_string()), ("version".to_string(), VERSION.to_string())].into();
        safetensors::serialize(views, Some(meta))
            .map_err(|err| MhrError::Format { file: "<b3d-mhr writer>".into(), err })
    }
}

impl SkelState {
    /// The inverse similarity: `y ↦ R⁻¹(y − t) / s`.
    pub fn inverse(&self) -> Self {
        let q = super::cpu::quat_normalize(self.q);
        let qi = [-q[0], -q[1], -q[2], q[3]];
        let s = 1.0 / self.s;
        let r = super::cpu::quat_rotate(qi, self.t);
        Self { t: [-s * r[0], -s * r[1], -s * r[2]], q: qi, s }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mhr::CpuOptions;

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
            matches!(err, MhrError::MissingTensor { .. })
                && err.to_string().contains("correctives.dense")
                && err.to_string().contains("[3·V=900, H]"),
            "{err}"
        );
        // A parameter transform whose width is not the caller's model-parameter count.
        let err = MhrRig::from_bytes(&ours, "f", &LoadOptions { model_params: Some(41) }).unwrap_err();
        assert!(
            matches!(err, MhrError::Shape { .. })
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
