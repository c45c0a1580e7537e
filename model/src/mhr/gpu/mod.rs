//! Batched GPU forward of the MHR rig, in the reference order: blendshapes → parameter transform
//! → skeleton FK → pose correctives → linear blend skinning → keypoints (as upstream MHR's forward
//! and SAM-3D-Body's MHR head run it; docs/architecture.md#image-to-mhr).
//!
//! The rig goes to the device once ([`GpuRig::upload`]); [`GpuRig::forward`] records every stage
//! into one engine [`Batch`]. Dense products use the engine's matmul: the blendshapes as
//! `coeffs · basis + base`, and the 3000→3V corrective layer transposed (`W · hiddenᵀ`, giving
//! `[3V, B]`) so the large weight is the operand the matmul can split along its rows and is stored
//! in chunks of at most one storage binding. Sparse and per-joint work is in `shaders/mhr.wgsl`;
//! every kernel there has a plain-Rust twin in [`mod@reference`].

use b3d_engine::ops::matmul::{matmul_with, Epilogue, Layout, Tile};
use b3d_engine::{Batch, DType, Gpu, Tensor};

use super::cpu::Ablation;
use super::rig::{MhrError, MhrRig, PARAMS_PER_JOINT};

mod kernels;
mod pack;
pub mod reference;
#[cfg(test)]
mod tests;

pub use kernels::contract;
pub(crate) use kernels::NO_PARENT;
use kernels::{record_camera, record_keypoints, record_skeleton, record_skin, record_sparse, SkinArgs};
pub use pack::{Csr, PackedRig, UploadOptions, VertexSet};

/// Floats per joint in the uploaded skeleton table (the kernel's `RIG_WORDS`).
pub(crate) const SKEL_STRIDE: usize = kernels::RIG_WORDS as usize;
/// Keypoint rows SAM-3D-Body keeps (MHR70).
pub const MHR_KEYPOINTS: usize = 70;

pub(crate) fn u32_of(what: &str, v: usize) -> Result<u32, MhrError> {
    u32::try_from(v)
        .map_err(|_| MhrError::Unsupported(format!("{what} = {v} exceeds the 32-bit index range of the kernels")))
}

/// Options of one GPU forward.
#[derive(Clone, Copy, Debug)]
pub struct ForwardOptions {
    /// Apply the pose correctives (upstream `apply_correctives`).
    pub correctives: bool,
    /// Also produce metres in SAM-3D-Body's camera axes (y and z negated).
    pub camera: bool,
    /// Also keep the skinning input `rest + corrective offsets` (for tests and debugging).
    pub trace: bool,
    /// Test-only removal of pieces; all off by default. Never set outside tests.
    pub ablation: Ablation,
}

impl Default for ForwardOptions {
    fn default() -> Self {
        Self { correctives: true, camera: false, trace: false, ablation: Ablation::default() }
    }
}

/// Inputs of one forward: f32 device tensors.
#[derive(Clone, Copy, Debug)]
pub struct MhrInputs<'a> {
    /// Identity coefficients `[1 or B, I]` (one row is shared by the whole batch).
    pub identity: &'a Tensor,
    /// Model parameters `[B, N]`.
    pub model_params: &'a Tensor,
    /// Expression coefficients `[B, E]`; `None` means zeros.
    pub expr: Option<&'a Tensor>,
}

/// Outputs in metres and SAM-3D-Body camera axes (`x/100, −y/100, −z/100`).
#[derive(Clone, Debug)]
pub struct CameraOutputs {
    /// Vertices `[B, Vs, 3]`.
    pub vertices: Tensor,
    /// Joint positions `[B, J, 3]`.
    pub joints: Tensor,
    /// Keypoints `[B, R, 3]`, when the rig keeps keypoint rows.
    pub keypoints: Option<Tensor>,
}

/// Everything one forward leaves on the device (cm, model axes).
#[derive(Clone, Debug)]
pub struct MhrOutputs {
    /// Posed vertices `[B, Vs, 3]` (Vs = [`GpuRig::vertex_ids`]).
    pub vertices: Tensor,
    /// Global joint states `[B, J, 8]` as `[t, q xyzw, s]`.
    pub skel_state: Tensor,
    /// Keypoints `[B, R, 3]`, when the rig keeps keypoint rows.
    pub keypoints: Option<Tensor>,
    /// Camera-frame metres, with [`ForwardOptions::camera`].
    pub camera: Option<CameraOutputs>,
    /// Joint parameters `[B, 7·J]`.
    pub joint_params: Tensor,
    /// Local joint states `[B, J, 8]`.
    pub local_state: Tensor,
    /// Skinning transforms `global ∘ inverse bind pose` `[B, J, 8]`.
    pub skin_transforms: Tensor,
    /// Base + identity shapes `[1 or B, Vs·3]` (one row when the identity is shared).
    pub rest_identity: Tensor,
    /// + expression shapes `[1 or B, Vs·3]`.
    pub rest_blendshaped: Tensor,
    /// Corrective features `[B, F]`.
    pub corr_features: Tensor,
    /// Corrective hidden units after ReLU `[B, H]`, with correctives on.
    pub corr_hidden: Option<Tensor>,
    /// Corrective vertex offsets, **transposed** `[Vs·3, B]`, with correctives on.
    pub corr_offsets: Option<Tensor>,
    /// Skinning input `[B, Vs·3]`, with [`ForwardOptions::trace`].
    pub rest_corrected: Option<Tensor>,
}

/// An MHR rig on the device, uploaded once and reused by every forward.
pub struct GpuRig {
    gpu: Gpu,
    joints: usize,
    model_params: usize,
    identity_count: usize,
    expr_count: usize,
    hidden: usize,
    keypoint_rows: usize,
    vertex_ids: Vec<u32>,
    base: Tensor,
    identity_basis: Tensor,
    expr_basis: Tensor,
    pt_ptr: Tensor,
    pt_ent: Tensor,
    skeleton: Tensor,
    parents: Tensor,
    corr_ptr: Tensor,
    corr_ent: Tensor,
    /// `(first row, [rows, H])` chunks of the dense corrective layer, each within one binding.
    corr_dense: Vec<(usize, Tensor)>,
    skin_ptr: Tensor,
    skin_ent: Tensor,
    keypoints: Option<(Tensor, Tensor)>,
}

impl GpuRig {
    /// Uploads `rig` to `gpu`.
    pub fn upload(gpu: &Gpu, rig: &MhrRig, options: &UploadOptions) -> Result<Self, MhrError> {
        Self::upload_packed(gpu, &PackedRig::new(rig, options)?)
    }

    /// Uploads an already packed rig.
    pub fn upload_packed(gpu: &Gpu, p: &PackedRig<'_>) -> Result<Self, MhrError> {
        let vs3 = 3 * p.vertices();
        let f32t = |shape: &[usize], d: &[f32]| Tensor::from_f32(gpu, shape, d);
        let u32t = |d: &[u32]| Tensor::from_u32(gpu, &[d.len()], d);
        let h = p.hidden;
        // Chunks stay below one binding even after the pool rounds sizes up (≤ 12.5%).
        let budget = gpu.max_binding() / 8 * 7;
        let rows_per_chunk = (budget / (4 * h.max(1) as u64)) as usize / 64 * 64;
        if rows_per_chunk == 0 {
            return Err(MhrError::Unsupported(format!(
                "the corrective layer's rows of {h} floats do not fit 64 to a storage binding of {} bytes",
                gpu.max_binding()
            )));
        }
        let mut corr_dense = Vec::new();
        let mut start = 0;
        while start < vs3 {
            let rows = rows_per_chunk.min(vs3 - start);
            corr_dense.push((start, f32t(&[rows, h], &p.corr_dense[start * h..(start + rows) * h])?));
            start += rows;
        }
        let keypoints = match &p.keypoints {
            Some(k) => Some((u32t(&k.ptr)?, u32t(&k.ent)?)),
            None => None,
        };
        Ok(Self {
            gpu: gpu.clone(),
            joints: p.joints,
            model_params: p.model_params,
            identity_count: p.identity_count,
            expr_count: p.expr_count,
            hidden: h,
            keypoint_rows: p.keypoints.as_ref().map_or(0, Csr::rows),
            vertex_ids: p.vertex_ids.clone(),
            base: f32t(&[vs3], &p.base)?,
            identity_basis: f32t(&[p.identity_count, vs3], &p.identity_basis)?,
            expr_basis: f32t(&[p.expr_count, vs3], &p.expr_basis)?,
            pt_ptr: u32t(&p.param_transform.ptr)?,
            pt_ent: u32t(&p.param_transform.ent)?,
            skeleton: f32t(&[p.joints, SKEL_STRIDE], &p.skeleton)?,
            parents: u32t(&p.parents)?,
            corr_ptr: u32t(&p.corr_sparse.ptr)?,
            corr_ent: u32t(&p.corr_sparse.ent)?,
            corr_dense,
            skin_ptr: u32t(&p.skin.ptr)?,
            skin_ent: u32t(&p.skin.ent)?,
            keypoints,
        })
    }

    /// Rig vertex of each output vertex slot (all vertices, or the keypoints' support).
    pub fn vertex_ids(&self) -> &[u32] {
        &self.vertex_ids
    }

    /// Joints J.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// Keypoint rows R the forward produces.
    pub fn keypoint_rows(&self) -> usize {
        self.keypoint_rows
    }

    /// Chunks the dense corrective layer is stored in (one matmul each).
    pub fn corrective_chunks(&self) -> usize {
        self.corr_dense.len()
    }

    fn check_input(&self, input: &'static str, t: &Tensor, rows: &[usize], cols: usize) -> Result<(), MhrError> {
        let ok =
            t.dtype() == DType::F32 && t.shape().len() == 2 && rows.contains(&t.shape()[0]) && t.shape()[1] == cols;
        if ok {
            return Ok(());
        }
        let rows_s: Vec<String> = rows.iter().map(usize::to_string).collect();
        Err(MhrError::InputShape {
            input,
            found: format!("{:?} {:?}", t.shape(), t.dtype()),
            expected: format!("[{}, {cols}] F32", rows_s.join(" or ")),
        })
    }

    /// Records the whole forward into `batch` (submit it, then read the outputs).
    pub fn forward(
        &self,
        batch: &mut Batch,
        inputs: &MhrInputs<'_>,
        options: &ForwardOptions,
    ) -> Result<MhrOutputs, MhrError> {
        let mp = inputs.model_params;
        let b = match mp.shape() {
            [b, _] if *b > 0 => *b,
            _ => 0,
        };
        if b == 0 {
            return Err(MhrError::InputShape {
                input: "model_params",
                found: format!("{:?}", mp.shape()),
                expected: format!("[B ≥ 1, {}] F32", self.model_params),
            });
        }
        self.check_input("model_params", mp, &[b], self.model_params)?;
        self.check_input("identity", inputs.identity, &[1, b], self.identity_count)?;
        if let Some(e) = inputs.expr {
            self.check_input("expr", e, &[b], self.expr_count)?;
        }
        let vs3 = 3 * self.vertex_ids.len();
        let j = self.joints;

        // Blendshapes; with no shapes of a kind the previous stage is reused as it is.
        let base_row = self.base.reshape(&[1, vs3])?;
        let rest_identity = if self.identity_count == 0 {
            base_row
        } else {
            matmul_with(
                batch,
                inputs.identity,
                &self.identity_basis,
                Layout::Nn,
                Epilogue { bias: Some(&self.base), ..Default::default() },
                blend_tile(inputs.identity.shape()[0]),
            )?
        };
        let rest_blendshaped = match inputs.expr {
            Some(e) if self.expr_count > 0 => {
                let ep = if rest_identity.shape()[0] == b {
                    Epilogue { residual: Some(&rest_identity), ..Default::default() }
                } else {
                    // One shared identity row broadcasts as a bias.
                    Epilogue { bias: Some(&rest_identity.reshape(&[vs3])?), ..Default::default() }
                };
                matmul_with(batch, e, &self.expr_basis, Layout::Nn, ep, blend_tile(b))?
            }
            _ => rest_identity.clone(),
        };

        let joint_params = record_sparse(batch, mp, &self.pt_ptr, &self.pt_ent, PARAMS_PER_JOINT * j, false)?;
        let sk = record_skeleton(batch, &joint_params, &self.skeleton, &self.parents, j, options.ablation)?;

        let (corr_hidden, corr_offsets) = if options.correctives {
            let hidden = record_sparse(batch, &sk.features, &self.corr_ptr, &self.corr_ent, self.hidden, true)?;
            let tile = corrective_tile(b);
            let offsets = if let [(_, w)] = &self.corr_dense[..] {
                matmul_with(batch, w, &hidden, Layout::Bt, Epilogue::default(), tile)?
            } else {
                let all = Tensor::empty(&self.gpu, &[vs3, b], DType::F32)?;
                for (start, w) in &self.corr_dense {
                    let part = matmul_with(batch, w, &hidden, Layout::Bt, Epilogue::default(), tile)?;
                    batch.copy(&part, &all.narrow(*start, w.shape()[0])?)?;
                }
                all
            };
            (Some(hidden), Some(offsets))
        } else {
            (None, None)
        };

        let rest_stride = if rest_blendshaped.shape()[0] == 1 { 0 } else { vs3 };
        let (vertices, rest_corrected) = record_skin(
            batch,
            &SkinArgs {
                rest: &rest_blendshaped,
                rest_stride,
                corr: corr_offsets.as_ref(),
                ptr: &self.skin_ptr,
                ent: &self.skin_ent,
                xf: &sk.skin,
                verts: self.vertex_ids.len(),
                joints: j,
                batch: b,
                write_rest: options.trace,
            },
        )?;
        let keypoints = match &self.keypoints {
            Some((ptr, ent)) => Some(record_keypoints(
                batch,
                &vertices,
                &sk.global,
                ptr,
                ent,
                self.keypoint_rows,
                self.vertex_ids.len(),
                j,
                b,
            )?),
            None => None,
        };
        let camera = if options.camera {
            let nv = self.vertex_ids.len();
            Some(CameraOutputs {
                vertices: record_camera(batch, &vertices, 3, b * nv)?.reshape(&[b, nv, 3])?,
                joints: record_camera(batch, &sk.global, kernels::STATE_WORDS as usize, b * j)?.reshape(&[b, j, 3])?,
                keypoints: match &keypoints {
                    Some(k) => Some(record_camera(batch, k, 3, b * self.keypoint_rows)?.reshape(&[
                        b,
                        self.keypoint_rows,
                        3,
                    ])?),
                    None => None,
                },
            })
        } else {
            None
        };
        Ok(MhrOutputs {
            vertices,
            skel_state: sk.global,
            keypoints,
            camera,
            joint_params,
            local_state: sk.local,
            skin_transforms: sk.skin,
            rest_identity,
            rest_blendshaped,
            corr_features: sk.features,
            corr_hidden,
            corr_offsets,
            rest_corrected,
        })
    }
}

/// The matmul tile for `W [3V, H] · hiddenᵀ` with N = B output columns: the default tiles span
/// 64 columns per workgroup, so small batches get narrow tiles (one column per invocation row)
/// instead of computing up to 64× the useful work.
fn corrective_tile(b: usize) -> Option<Tile> {
    (b < 64).then(|| Tile { tm: 4, tn: b.clamp(1, 8) as u32, wgx: 1, wgy: 64, subgroup: false })
}

/// The matmul tile for `coeffs [B, K] · basis [K, 3V]`: the default tiles are 128 rows tall, so
/// small batches get one tile row of B rows.
fn blend_tile(b: usize) -> Option<Tile> {
    (b < 16).then(|| Tile { tm: b.clamp(1, 8) as u32, tn: 4, wgx: 64, wgy: 1, subgroup: false })
}
