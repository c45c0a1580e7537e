//! Host side of the kernels in `shaders/mhr.wgsl`: parameters, bindings and dispatch.

use b3d_engine::batch::grid;
use b3d_engine::contract::{Contract, WgslStruct};
use b3d_engine::registry::{Defines, Kernel};
use b3d_engine::{Batch, DType, Gpu, Tensor};

use super::u32_of;
use crate::mhr::cpu::Ablation;
use crate::mhr::rig::{MhrError, CORRECTIVE_SKIPPED_JOINTS};

const KERNEL: Kernel = Kernel {
    name: "mhr",
    source: include_str!("../../../../shaders/mhr.wgsl"),
    includes: &[
        MHR_WGSL,
        <SparseParams as WgslStruct>::WGSL,
        <SkeletonParams as WgslStruct>::WGSL,
        <SkinParams as WgslStruct>::WGSL,
        <KeypointParams as WgslStruct>::WGSL,
        <CameraParams as WgslStruct>::WGSL,
    ],
    unchecked: false,
};

b3d_engine::wgsl_consts! {
    /// The numbers the MHR host and `shaders/mhr.wgsl` share, as WGSL constants.
    MHR_WGSL;
    /// Invocations per workgroup of every MHR kernel.
    WG: u32 = 64;
    /// Floats per joint in the packed skeleton: offset (3), unused, pre-rotation (4), inverse
    /// bind pose (8).
    pub(crate) RIG_WORDS: u32 = 16;
    /// Floats per joint state `[t, q xyzw, s]`.
    pub(crate) STATE_WORDS: u32 = 8;
    /// Parent index of a root joint.
    pub(crate) NO_PARENT: u32 = 0xffffffff;
}

// The entry points of `shaders/mhr.wgsl`, one per kernel.
const SPARSE_ROWS: &str = "sparse_rows";
const SKELETON: &str = "skeleton";
const SKIN_VERTICES: &str = "skin_vertices";
const KEYPOINT_ROWS: &str = "keypoint_rows";
const TO_CAMERA_METRES: &str = "to_camera_metres";

fn sparse_defines(relu: bool) -> Defines {
    vec![("RELU", (relu as u32).to_string())]
}

fn skeleton_defines(ablation: Ablation) -> Defines {
    vec![
        ("NO_PREROTATIONS", (ablation.no_prerotations as u32).to_string()),
        ("NO_SCALE_PROPAGATION", (ablation.no_scale_propagation as u32).to_string()),
    ]
}

/// `restc_binding` is the corrected rest's binding slot: after the correctives when present.
fn skin_defines(corr: bool, write_rest: bool, restc_binding: usize) -> Defines {
    vec![
        ("CORR", (corr as u32).to_string()),
        ("WRITE_REST", (write_rest as u32).to_string()),
        ("BIND_RESTC", restc_binding.to_string()),
    ]
}

/// Every entry point in every build the host compiles, for the contract test.
pub fn contract() -> Contract {
    let mut builds = vec![sparse_defines(false), sparse_defines(true)];
    for (no_prerotations, no_scale_propagation) in [(false, false), (true, false), (false, true), (true, true)] {
        builds.push(skeleton_defines(Ablation { no_prerotations, no_scale_propagation }));
    }
    for corr in [false, true] {
        for write_rest in [false, true] {
            builds.push(skin_defines(corr, write_rest, 6 + corr as usize));
        }
    }
    builds.push(vec![]);
    Contract {
        kernel: KERNEL,
        entries: vec![SPARSE_ROWS, SKELETON, SKIN_VERTICES, KEYPOINT_ROWS, TO_CAMERA_METRES],
        builds,
        structs: vec![
            SparseParams::layout(),
            SkeletonParams::layout(),
            SkinParams::layout(),
            KeypointParams::layout(),
            CameraParams::layout(),
        ],
    }
}

/// The binding offset of `t` in words of `width` floats; kernels that load wide words need views
/// that start on one (every tensor the rig and the forward create does).
fn wide_word(t: &Tensor, what: &str, width: u32) -> Result<u32, MhrError> {
    let w = word(t, what)?;
    if w % width != 0 {
        return Err(MhrError::Unsupported(format!("{what} starts at word {w}, not on a {width}-word boundary")));
    }
    Ok(w / width)
}

fn word(t: &Tensor, what: &str) -> Result<u32, MhrError> {
    Ok(t.bind_range(what)?.word_offset)
}

fn groups(gpu: &Gpu, threads: usize) -> Result<[u32; 3], MhrError> {
    Ok(grid(gpu, u32_of("workgroups", threads.div_ceil(WG as usize))?))
}

b3d_engine::gpu_struct! {
    struct SparseParams {
        rows: u32,
        cols: u32,
        batch: u32,
        off_x: u32,
        off_ptr: u32,
        off_ent: u32,
        off_y: u32,
        _pad: u32,
    }
}

/// `y[b, r] = Σ w · x[b, col]` over the CSR rows (`x: [B, cols]` → `[B, rows]`), optional ReLU.
pub(crate) fn record_sparse(
    batch: &mut Batch,
    x: &Tensor,
    ptr: &Tensor,
    ent: &Tensor,
    rows: usize,
    relu: bool,
) -> Result<Tensor, MhrError> {
    let gpu = batch.gpu().clone();
    let (b, cols) = match x.shape() {
        [b, c] => (*b, *c),
        s => return Err(MhrError::Unsupported(format!("sparse rows: input must be [B, cols], got {s:?}"))),
    };
    let y = Tensor::empty(&gpu, &[b, rows], DType::F32)?;
    let p = SparseParams {
        rows: u32_of("rows", rows)?,
        cols: u32_of("columns", cols)?,
        batch: u32_of("batch", b)?,
        off_x: word(x, "x")?,
        off_ptr: word(ptr, "row starts")?,
        off_ent: wide_word(ent, "entries", 2)?,
        off_y: word(&y, "y")?,
        _pad: 0,
    };
    u32_of("sparse outputs", b * rows)?;
    let pipe = gpu.pipeline(&KERNEL, SPARSE_ROWS, &sparse_defines(relu))?;
    batch.dispatch(
        &pipe,
        bytemuck::bytes_of(&p),
        &[("x", x), ("row starts", ptr), ("entries", ent), ("y", &y)],
        groups(&gpu, b * rows)?,
    )?;
    Ok(y)
}

b3d_engine::gpu_struct! {
    struct SkeletonParams {
        joints: u32,
        batch: u32,
        off_jp: u32,
        off_rig: u32,
        off_par: u32,
        off_local: u32,
        off_global: u32,
        off_skin: u32,
        off_feat: u32,
        skipped: u32,
        _p0: u32,
        _p1: u32,
    }
}

/// What the skeleton kernel writes.
pub(crate) struct SkeletonOut {
    pub(crate) local: Tensor,
    pub(crate) global: Tensor,
    pub(crate) skin: Tensor,
    pub(crate) features: Tensor,
}

/// Local states, global FK, skinning transforms and corrective features from `jp: [B, 7·J]`.
pub(crate) fn record_skeleton(
    batch: &mut Batch,
    jp: &Tensor,
    skeleton: &Tensor,
    parents: &Tensor,
    joints: usize,
    ablation: Ablation,
) -> Result<SkeletonOut, MhrError> {
    let gpu = batch.gpu().clone();
    let b = jp.shape()[0];
    let st = |n: usize| Tensor::empty(&gpu, &[b, n, STATE_WORDS as usize], DType::F32);
    let (local, global, skin) = (st(joints)?, st(joints)?, st(joints)?);
    let nf = 6 * (joints - CORRECTIVE_SKIPPED_JOINTS);
    let features = Tensor::empty(&gpu, &[b, nf], DType::F32)?;
    let p = SkeletonParams {
        joints: u32_of("joints", joints)?,
        batch: u32_of("batch", b)?,
        off_jp: word(jp, "joint params")?,
        off_rig: word(skeleton, "skeleton")?,
        off_par: word(parents, "parents")?,
        off_local: word(&local, "local state")?,
        off_global: word(&global, "global state")?,
        off_skin: word(&skin, "skin transforms")?,
        off_feat: word(&features, "features")?,
        skipped: CORRECTIVE_SKIPPED_JOINTS as u32,
        _p0: 0,
        _p1: 0,
    };
    let pipe = gpu.pipeline(&KERNEL, SKELETON, &skeleton_defines(ablation))?;
    batch.dispatch(
        &pipe,
        bytemuck::bytes_of(&p),
        &[
            ("joint params", jp),
            ("skeleton", skeleton),
            ("parents", parents),
            ("local state", &local),
            ("global state", &global),
            ("skin transforms", &skin),
            ("features", &features),
        ],
        groups(&gpu, b)?,
    )?;
    Ok(SkeletonOut { local, global, skin, features })
}

b3d_engine::gpu_struct! {
    struct SkinParams {
        verts: u32,
        batch: u32,
        joints: u32,
        rest_stride: u32,
        off_rest: u32,
        off_corr: u32,
        off_ptr: u32,
        off_ent: u32,
        off_xf: u32,
        off_out: u32,
        off_restc: u32,
        _pad: u32,
    }
}

/// Operands of the skinning kernel.
pub(crate) struct SkinArgs<'a> {
    pub(crate) rest: &'a Tensor,
    pub(crate) rest_stride: usize,
    pub(crate) corr: Option<&'a Tensor>,
    pub(crate) ptr: &'a Tensor,
    pub(crate) ent: &'a Tensor,
    pub(crate) xf: &'a Tensor,
    pub(crate) verts: usize,
    pub(crate) joints: usize,
    pub(crate) batch: usize,
    pub(crate) write_rest: bool,
}

/// Linear blend skinning of `rest (+ corr)` → `[B, Vs, 3]` (and the corrected rest on request).
pub(crate) fn record_skin(batch: &mut Batch, a: &SkinArgs<'_>) -> Result<(Tensor, Option<Tensor>), MhrError> {
    let gpu = batch.gpu().clone();
    let out = Tensor::empty(&gpu, &[a.batch, a.verts, 3], DType::F32)?;
    let restc = if a.write_rest { Some(Tensor::empty(&gpu, &[a.batch, 3 * a.verts], DType::F32)?) } else { None };
    let p = SkinParams {
        verts: u32_of("vertices", a.verts)?,
        batch: u32_of("batch", a.batch)?,
        joints: u32_of("joints", a.joints)?,
        rest_stride: u32_of("rest stride", a.rest_stride)?,
        off_rest: word(a.rest, "rest")?,
        off_corr: match a.corr {
            Some(c) => word(c, "corrective offsets")?,
            None => 0,
        },
        off_ptr: word(a.ptr, "skin starts")?,
        off_ent: wide_word(a.ent, "skin entries", 2)?,
        off_xf: wide_word(a.xf, "skin transforms", 4)?,
        off_out: word(&out, "vertices")?,
        off_restc: match &restc {
            Some(r) => word(r, "rest corrected")?,
            None => 0,
        },
        _pad: 0,
    };
    u32_of("skinned vertices", a.batch * a.verts * 3)?;
    let mut tensors: Vec<(&str, &Tensor)> = vec![
        ("rest", a.rest),
        ("skin starts", a.ptr),
        ("skin entries", a.ent),
        ("skin transforms", a.xf),
        ("vertices", &out),
    ];
    if let Some(c) = a.corr {
        tensors.push(("corrective offsets", c));
    }
    if let Some(r) = &restc {
        tensors.push(("rest corrected", r));
    }
    let pipe = gpu.pipeline(&KERNEL, SKIN_VERTICES, &skin_defines(a.corr.is_some(), a.write_rest, tensors.len()))?;
    batch.dispatch(&pipe, bytemuck::bytes_of(&p), &tensors, groups(&gpu, a.batch * a.verts)?)?;
    Ok((out, restc))
}

b3d_engine::gpu_struct! {
    struct KeypointParams {
        rows: u32,
        verts: u32,
        joints: u32,
        batch: u32,
        off_v: u32,
        off_g: u32,
        off_ptr: u32,
        off_ent: u32,
        off_out: u32,
        _p0: u32,
        _p1: u32,
        _p2: u32,
    }
}

/// Keypoints `[B, R, 3]` from vertices `[B, Vs, 3]` and global states `[B, J, 8]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn record_keypoints(
    batch: &mut Batch,
    verts: &Tensor,
    global: &Tensor,
    ptr: &Tensor,
    ent: &Tensor,
    rows: usize,
    nv: usize,
    joints: usize,
    b: usize,
) -> Result<Tensor, MhrError> {
    let gpu = batch.gpu().clone();
    let out = Tensor::empty(&gpu, &[b, rows, 3], DType::F32)?;
    let p = KeypointParams {
        rows: u32_of("keypoint rows", rows)?,
        verts: u32_of("vertices", nv)?,
        joints: u32_of("joints", joints)?,
        batch: u32_of("batch", b)?,
        off_v: word(verts, "vertices")?,
        off_g: word(global, "global state")?,
        off_ptr: word(ptr, "keypoint starts")?,
        off_ent: wide_word(ent, "keypoint entries", 2)?,
        off_out: word(&out, "keypoints")?,
        _p0: 0,
        _p1: 0,
        _p2: 0,
    };
    let pipe = gpu.pipeline(&KERNEL, KEYPOINT_ROWS, &[])?;
    batch.dispatch(
        &pipe,
        bytemuck::bytes_of(&p),
        &[
            ("vertices", verts),
            ("global state", global),
            ("keypoint starts", ptr),
            ("keypoint entries", ent),
            ("keypoints", &out),
        ],
        groups(&gpu, b * rows)?,
    )?;
    Ok(out)
}

b3d_engine::gpu_struct! {
    struct CameraParams {
        points: u32,
        stride: u32,
        off_in: u32,
        off_out: u32,
    }
}

/// `[points, 3]` camera metres from the first three floats of every `stride` floats of `src`.
pub(crate) fn record_camera(batch: &mut Batch, src: &Tensor, stride: usize, points: usize) -> Result<Tensor, MhrError> {
    let gpu = batch.gpu().clone();
    let out = Tensor::empty(&gpu, &[points, 3], DType::F32)?;
    let p = CameraParams {
        points: u32_of("points", points)?,
        stride: u32_of("stride", stride)?,
        off_in: word(src, "points")?,
        off_out: word(&out, "camera points")?,
    };
    let pipe = gpu.pipeline(&KERNEL, TO_CAMERA_METRES, &[])?;
    batch.dispatch(
        &pipe,
        bytemuck::bytes_of(&p),
        &[("points", src), ("camera points", &out)],
        groups(&gpu, points)?,
    )?;
    Ok(out)
}
