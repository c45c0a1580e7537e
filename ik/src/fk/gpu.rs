//! Batched FK on the GPU (f32): thousands of poses per dispatch, each with its own scale-group
//! deltas and marker offsets; plus the site Jacobian and the reverse-mode VJP for training.
//! Kernel: `shaders/fk.wgsl`, completed per model by [`super::codegen`] (one invocation per
//! pose running the unrolled tree); the CPU reference is [`super::cpu`].

use std::hash::{Hash, Hasher};
use std::sync::Arc;

use b3d_engine::batch::{grid, Batch};
use b3d_engine::contract::{Contract, WgslStruct};
use b3d_engine::registry::Kernel;
use b3d_engine::{wgpu, DType, EngineError, Gpu, Tensor};

use super::codegen::{self, Variant};
use super::FkError;
use crate::mjcf::Model;
use crate::scale::ScaleMatrix;

// Unchecked: every index is `offset + pose · width + constant` with `pose < batch`, and the
// host checks each tensor's exact shape before dispatch (see `check`); optional inputs are only
// read behind their `has_*` flag. Bounds checks on the thousands of straight-line loads and
// stores would otherwise dominate on llvmpipe.
/// Quaternion helpers shared with the LM kernel.
pub(crate) const QUAT: &str = include_str!("../../../shaders/quat.wgsl");
const KERNEL: Kernel = Kernel {
    name: "fk",
    source: include_str!("../../../shaders/fk.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL, SCALE_WGSL, FK_WGSL, QUAT],
    unchecked: true,
};

b3d_engine::wgsl_consts! {
    /// The FK kernel's launch shape as WGSL constants.
    FK_WGSL;
    /// Poses per workgroup.
    WORKGROUP: u32 = 64;
}

b3d_engine::wgsl_consts! {
    /// The per-body scale clip as WGSL constants (FK and LM kernels).
    pub(crate) SCALE_WGSL;
    /// Smallest per-body scale (f32 copy of [`crate::scale::MIN_SCALE`]).
    pub(crate) MIN_SCALE: f32 = 0.05;
    /// Largest per-body scale (f32 copy of [`crate::scale::MAX_SCALE`]).
    pub(crate) MAX_SCALE: f32 = 5.0;
}
// The kernels clip as the f64 reference does.
const _: () = assert!(crate::scale::MIN_SCALE as f32 == MIN_SCALE && crate::scale::MAX_SCALE as f32 == MAX_SCALE);

b3d_engine::gpu_struct! {
    struct Params {
        batch: u32,
        has_delta: u32,
        has_offsets: u32,
        off_q: u32,
        off_d: u32,
        off_o: u32,
        off_a: u32,
        off_b: u32,
        off_c: u32,
        off_e: u32,
        _pad0: u32,
        _pad1: u32,
    }
}

/// A model prepared for the GPU: its kinematic tree and scaling table, from which the kernels
/// are generated (once per model and variant, on first use).
pub struct GpuModel {
    model: Arc<Model>,
    scale: Arc<ScaleMatrix>,
    key: String,
    dummy: Tensor,
    tables: Tensor,
    /// Bodies (world included).
    pub nbody: usize,
    /// Sites.
    pub nsite: usize,
    /// Generalized coordinates.
    pub nq: usize,
    /// Velocity DOFs.
    pub nv: usize,
    /// Scale groups.
    pub ngroups: usize,
}

impl GpuModel {
    /// Prepares `m` with its scaling table (use [`ScaleMatrix::none`] for unscaled models).
    pub fn new(gpu: &Gpu, m: &Model, scale: &ScaleMatrix) -> Result<Self, FkError> {
        let bad = |detail: String| FkError::Engine(EngineError::Invalid { op: "fk", detail });
        if scale.nbody() != m.bodies.len() {
            return Err(bad(format!("scale matrix has {} rows for {} bodies", scale.nbody(), m.bodies.len())));
        }
        // The pipeline cache is keyed by the model's content, so equal models share kernels.
        let mut h = std::collections::hash_map::DefaultHasher::new();
        format!("{m:?}{scale:?}").hash(&mut h);
        Ok(Self {
            model: Arc::new(m.clone()),
            scale: Arc::new(scale.clone()),
            key: format!("{:016x}", h.finish()),
            dummy: Tensor::from_f32(gpu, &[4], &[0.0; 4])?,
            tables: {
                let t = codegen::jacobian_tables(m);
                Tensor::from_u32(gpu, &[t.len()], &t)?
            },
            nbody: m.bodies.len(),
            nsite: m.sites.len(),
            nq: m.nq,
            nv: m.nv,
            ngroups: scale.ngroups(),
        })
    }

    /// Width of one pose's row in the packed VJP output: `nv + ngroups + 3·nsite`.
    pub fn grad_width(&self) -> usize {
        self.nv + self.ngroups + 3 * self.nsite
    }

    fn pipeline(&self, gpu: &Gpu, variant: Variant) -> Result<Arc<wgpu::ComputePipeline>, FkError> {
        let key = [(flag(variant), "1".to_string()), ("MODEL", self.key.clone())];
        Ok(gpu.pipeline_generated(&KERNEL, "main", &key, || codegen::defines(&self.model, &self.scale, variant))?)
    }
}

/// The define that selects `variant`'s bindings and code in `shaders/fk.wgsl`.
fn flag(variant: Variant) -> &'static str {
    match variant {
        Variant::Forward => "FORWARD",
        Variant::Jacobian => "JAC",
        Variant::Vjp => "VJP",
        Variant::LmFrames => "LMFRAMES",
        Variant::Sites => "SITES",
    }
}

/// The FK kernel's builds for `m` (forward, Jacobian, VJP, sites only), for the contract test.
pub fn contract(m: &Model, scale: &ScaleMatrix) -> Contract {
    let builds = [Variant::Forward, Variant::Jacobian, Variant::Vjp, Variant::Sites]
        .into_iter()
        .map(|v| {
            let mut d = vec![(flag(v), "1".to_string())];
            d.extend(codegen::defines(m, scale, v));
            d
        })
        .collect();
    Contract { kernel: KERNEL, entries: vec!["main"], builds, structs: vec![Params::layout()] }
}

/// Per-pose inputs: qpos [B, nq], optional group deltas [B, ngroups] and offsets [B, nsite, 3].
#[derive(Clone, Copy)]
pub struct Inputs<'a> {
    /// Generalized coordinates (f32).
    pub qpos: &'a Tensor,
    /// Scale-group deltas; `None` = all bodies at scale 1.
    pub delta: Option<&'a Tensor>,
    /// Marker offsets in body frames; `None` = 0.
    pub offsets: Option<&'a Tensor>,
}

/// Per-pose inputs uploaded from host data after [`super::check_batch`], the validation the
/// CPU path runs too: the GPU takes exactly the inputs the CPU reference takes.
pub struct HostInputs {
    /// qpos [B, nq].
    pub qpos: Tensor,
    /// Scale-group deltas [B, ngroups].
    pub delta: Option<Tensor>,
    /// Marker offsets [B, nsite, 3].
    pub offsets: Option<Tensor>,
}

impl HostInputs {
    /// Validates `batch` poses of host data (f32 or f64, row by row) and uploads them as f32;
    /// refuses, naming pose and element, what the CPU path refuses and any finite value that
    /// f32 cannot hold.
    pub fn upload<T: Copy + Into<f64>>(
        gpu: &Gpu,
        gm: &GpuModel,
        batch: usize,
        qpos: &[T],
        delta: Option<&[T]>,
        offsets: Option<&[T]>,
    ) -> Result<Self, FkError> {
        let m = &gm.model;
        super::check_batch(m, &gm.scale, batch, qpos, delta, offsets)?;
        let (ng, ns) = (gm.ngroups, gm.nsite);
        let qpos = to_f32(qpos, gm.nq, |i| super::qpos_item(m, i))?;
        let delta = delta.map(|d| to_f32(d, ng, |i| format!("delta[{i}]"))).transpose()?;
        let offsets = offsets.map(|o| to_f32(o, 3 * ns, |i| format!("offsets[{i}]"))).transpose()?;
        Ok(Self {
            qpos: Tensor::from_f32(gpu, &[batch, gm.nq], &qpos)?,
            delta: delta.map(|d| Tensor::from_f32(gpu, &[batch, ng], &d)).transpose()?,
            offsets: offsets.map(|o| Tensor::from_f32(gpu, &[batch, ns, 3], &o)).transpose()?,
        })
    }

    /// The tensors as kernel inputs.
    pub fn inputs(&self) -> Inputs<'_> {
        Inputs { qpos: &self.qpos, delta: self.delta.as_ref(), offsets: self.offsets.as_ref() }
    }
}

/// Converts rows of `width` values to f32, refusing finite values that overflow it.
fn to_f32<T: Copy + Into<f64>>(v: &[T], width: usize, item: impl Fn(usize) -> String) -> Result<Vec<f32>, FkError> {
    v.iter()
        .enumerate()
        .map(|(i, &x)| {
            let x: f64 = x.into();
            let y = x as f32;
            if y.is_finite() || !x.is_finite() {
                Ok(y)
            } else {
                let w = width.max(1);
                Err(FkError::Pose { pose: i / w, error: Box::new(FkError::NotF32 { item: item(i % w), value: x }) })
            }
        })
        .collect()
}

/// Batched FK outputs in MuJoCo order.
pub struct FkOut {
    /// Body origins [B, nbody, 3].
    pub xpos: Tensor,
    /// Body orientations (w, x, y, z) [B, nbody, 4].
    pub xquat: Tensor,
    /// Site positions [B, nsite, 3].
    pub site_xpos: Tensor,
}

/// One pose's slice of the packed VJP output.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseGrad {
    /// ∂L/∂q in the tangent space (nv).
    pub qvel: Vec<f32>,
    /// ∂L/∂δ (ngroups), zero where a body's scale is clipped.
    pub delta: Vec<f32>,
    /// ∂L/∂offsets (nsite × 3).
    pub offsets: Vec<f32>,
}

impl GpuModel {
    /// Splits a read-back packed VJP output [B, grad_width] into per-pose gradients.
    pub fn split_grad(&self, packed: &[f32]) -> Vec<PoseGrad> {
        packed
            .chunks_exact(self.grad_width())
            .map(|r| PoseGrad {
                qvel: r[..self.nv].to_vec(),
                delta: r[self.nv..self.nv + self.ngroups].to_vec(),
                offsets: r[self.nv + self.ngroups..].to_vec(),
            })
            .collect()
    }
}

fn check(gm: &GpuModel, inp: &Inputs) -> Result<usize, FkError> {
    let q = inp.qpos;
    q.expect_dtype("fk", "qpos", DType::F32)?;
    let b = match q.shape() {
        [b, n] if *n == gm.nq => *b,
        s => {
            return Err(EngineError::Shape {
                op: "fk",
                detail: format!("qpos has shape {s:?}, expected [batch, {}]", gm.nq),
            }
            .into())
        }
    };
    if let Some(d) = inp.delta {
        d.expect_dtype("fk", "delta", DType::F32)?;
        d.expect_shape("fk", "delta", &[b, gm.ngroups])?;
    }
    if let Some(o) = inp.offsets {
        o.expect_dtype("fk", "offsets", DType::F32)?;
        o.expect_shape("fk", "offsets", &[b, gm.nsite, 3])?;
    }
    Ok(b)
}

/// Poses per dispatch so that no per-pose tensor exceeds one storage binding.
fn chunk(gpu: &Gpu, words_per_pose: usize) -> usize {
    let limit = gpu.max_binding() as usize;
    (limit / (4 * words_per_pose.max(1))).max(1)
}

struct Run<'a> {
    gm: &'a GpuModel,
    inp: Inputs<'a>,
    start: usize,
    len: usize,
}

impl Run<'_> {
    fn params(&self) -> Result<(Params, Tensor, Tensor, Tensor), FkError> {
        let gm = self.gm;
        let q = self.inp.qpos.narrow(self.start, self.len)?;
        let d = match self.inp.delta {
            Some(d) => d.narrow(self.start, self.len)?,
            None => gm.dummy.clone(),
        };
        let o = match self.inp.offsets {
            Some(o) => o.narrow(self.start, self.len)?,
            None => gm.dummy.clone(),
        };
        let p = Params {
            batch: self.len as u32,
            has_delta: self.inp.delta.is_some() as u32,
            has_offsets: self.inp.offsets.is_some() as u32,
            off_q: q.bind_range("qpos")?.word_offset,
            off_d: d.bind_range("delta")?.word_offset,
            off_o: o.bind_range("offsets")?.word_offset,
            off_a: 0,
            off_b: 0,
            off_c: 0,
            off_e: 0,
            _pad0: 0,
            _pad1: 0,
        };
        Ok((p, q, d, o))
    }
}

fn groups(gpu: &Gpu, n: usize) -> [u32; 3] {
    grid(gpu, (n as u32).div_ceil(WORKGROUP))
}

/// Batched FK: body poses and site positions for every pose of `inp`.
pub fn forward(batch: &mut Batch, gm: &GpuModel, inp: &Inputs) -> Result<FkOut, FkError> {
    let b = check(gm, inp)?;
    let gpu = batch.gpu().clone();
    let out = FkOut {
        xpos: Tensor::empty(&gpu, &[b, gm.nbody, 3], DType::F32)?,
        xquat: Tensor::empty(&gpu, &[b, gm.nbody, 4], DType::F32)?,
        site_xpos: Tensor::empty(&gpu, &[b, gm.nsite, 3], DType::F32)?,
    };
    let pipe = gm.pipeline(&gpu, Variant::Forward)?;
    let step = chunk(&gpu, gm.nbody * 4 + gm.nsite * 3 + gm.nq);
    let mut start = 0;
    while start < b {
        let len = step.min(b - start);
        let run = Run { gm, inp: *inp, start, len };
        let (mut p, q, d, o) = run.params()?;
        let (xp, xq, xs) =
            (out.xpos.narrow(start, len)?, out.xquat.narrow(start, len)?, out.site_xpos.narrow(start, len)?);
        p.off_a = xp.bind_range("xpos")?.word_offset;
        p.off_b = xq.bind_range("xquat")?.word_offset;
        p.off_c = xs.bind_range("site_xpos")?.word_offset;
        let t = [("qpos", &q), ("delta", &d), ("offsets", &o), ("xpos", &xp), ("xquat", &xq), ("site_xpos", &xs)];
        batch.dispatch(&pipe, bytemuck::bytes_of(&p), &t, groups(&gpu, len))?;
        start += len;
    }
    Ok(out)
}

/// Batched FK of the site positions only, [B, nsite, 3] (what the LM and training consume):
/// no body poses, and half the stores of [`forward`]'s sites (see [`Variant::Sites`]).
pub fn forward_sites(batch: &mut Batch, gm: &GpuModel, inp: &Inputs) -> Result<Tensor, FkError> {
    if !gm.nsite.is_multiple_of(2) {
        // A pose's row of 3·nsite floats is then not 8-byte aligned for every pose: the full
        // kernel's scalar stores instead.
        return Ok(forward(batch, gm, inp)?.site_xpos);
    }
    let b = check(gm, inp)?;
    let gpu = batch.gpu().clone();
    let sites = Tensor::empty(&gpu, &[b, gm.nsite, 3], DType::F32)?;
    let pipe = gm.pipeline(&gpu, Variant::Sites)?;
    let step = chunk(&gpu, 3 * gm.nsite + gm.nq);
    let mut start = 0;
    while start < b {
        let len = step.min(b - start);
        let run = Run { gm, inp: *inp, start, len };
        let (mut p, q, d, o) = run.params()?;
        let xs = sites.narrow(start, len)?;
        // Even: the tensor is fresh (offset 0) and every row is 3·nsite, an even count.
        p.off_c = xs.bind_range("site_xy")?.word_offset;
        let t = [("qpos", &q), ("delta", &d), ("offsets", &o), ("site_xy", &xs)];
        batch.dispatch(&pipe, bytemuck::bytes_of(&p), &t, groups(&gpu, len))?;
        start += len;
    }
    Ok(sites)
}

/// Batched site Jacobians (`mj_jacSite` jacp) [B, nsite, 3, nv].
pub fn jacobian(batch: &mut Batch, gm: &GpuModel, inp: &Inputs) -> Result<Tensor, FkError> {
    let b = check(gm, inp)?;
    let gpu = batch.gpu().clone();
    let jac = Tensor::empty(&gpu, &[b, gm.nsite, 3, gm.nv], DType::F32)?;
    let pipe = gm.pipeline(&gpu, Variant::Jacobian)?;
    let frames = 7 * gm.nv + 3 * gm.nsite;
    let step = chunk(&gpu, (gm.nsite * 3 * gm.nv).max(frames));
    let mut start = 0;
    while start < b {
        let len = step.min(b - start);
        let (mut p, q, d, o) = Run { gm, inp: *inp, start, len }.params()?;
        let j = jac.narrow(start, len)?;
        let scratch = Tensor::empty(&gpu, &[len, frames], DType::F32)?;
        p.off_a = j.bind_range("jacobian")?.word_offset;
        let t = [
            ("qpos", &q),
            ("delta", &d),
            ("offsets", &o),
            ("jacobian", &j),
            ("scratch", &scratch),
            ("tables", &gm.tables),
        ];
        batch.dispatch(&pipe, bytemuck::bytes_of(&p), &t, groups(&gpu, len))?;
        start += len;
    }
    Ok(jac)
}

/// Reverse-mode product through FK: from ∂L/∂site_xpos [B, nsite, 3] and ∂L/∂xpos
/// [B, nbody, 3] to the packed per-pose gradient [B, nv + ngroups + 3·nsite] (qvel, δ,
/// offsets; see [`GpuModel::split_grad`]).
pub fn vjp(
    batch: &mut Batch,
    gm: &GpuModel,
    inp: &Inputs,
    g_site: &Tensor,
    g_xpos: &Tensor,
) -> Result<Tensor, FkError> {
    let b = check(gm, inp)?;
    g_site.expect_dtype("fk_vjp", "site gradient", DType::F32)?;
    g_site.expect_shape("fk_vjp", "site gradient", &[b, gm.nsite, 3])?;
    g_xpos.expect_dtype("fk_vjp", "body gradient", DType::F32)?;
    g_xpos.expect_shape("fk_vjp", "body gradient", &[b, gm.nbody, 3])?;
    let gpu = batch.gpu().clone();
    let grad = Tensor::empty(&gpu, &[b, gm.grad_width()], DType::F32)?;
    let pipe = gm.pipeline(&gpu, Variant::Vjp)?;
    let step = chunk(&gpu, gm.grad_width().max(3 * gm.nsite).max(3 * gm.nbody));
    let mut start = 0;
    while start < b {
        let len = step.min(b - start);
        let (mut p, q, d, o) = Run { gm, inp: *inp, start, len }.params()?;
        let (gs, gx, gr) = (g_site.narrow(start, len)?, g_xpos.narrow(start, len)?, grad.narrow(start, len)?);
        p.off_a = gx.bind_range("body gradient")?.word_offset;
        p.off_c = gr.bind_range("gradient")?.word_offset;
        p.off_e = gs.bind_range("site gradient")?.word_offset;
        let t = [
            ("qpos", &q),
            ("delta", &d),
            ("offsets", &o),
            ("site gradient", &gs),
            ("body gradient", &gx),
            ("gradient", &gr),
        ];
        batch.dispatch(&pipe, bytemuck::bytes_of(&p), &t, groups(&gpu, len))?;
        start += len;
    }
    Ok(grad)
}
