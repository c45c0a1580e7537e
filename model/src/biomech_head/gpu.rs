//! The head on the GPU: the weights as device tensors and the batched forward, recorded into one
//! [`Batch`]: `mhr_proj`, the concatenation, the three MLPs (engine matmul with bias and ReLU in
//! the epilogue) and the 6D → quaternion kernel `shaders/rot6d.wgsl`.

use b3d_engine::batch::grid;
use b3d_engine::contract::{Contract, WgslStruct};
use b3d_engine::ops::layout::concat;
use b3d_engine::ops::matmul::{linear, Act, Epilogue};
use b3d_engine::registry::Kernel;
use b3d_engine::{Batch, DType, Gpu, Tensor};

use super::rot6d::{BlockKind, NetLayout, KIND_BALL, KIND_FREE, KIND_PASS, ROT6D_WGSL};
use super::{check_inputs, finish, HeadConfig, HeadError, HeadOutput, HeadWeights, Linear, MHR_POSE, NET, NQ};

const KERNEL: Kernel = Kernel {
    name: "rot6d",
    source: include_str!("../../../shaders/rot6d.wgsl"),
    includes: &[ROT6D_WGSL, <Rot6dParams as WgslStruct>::WGSL],
    unchecked: false,
};

/// Invocations per workgroup of the 6D kernel.
const WG: u32 = 64;

b3d_engine::gpu_struct! {
    struct Rot6dParams {
        persons: u32,
        blocks: u32,
        net_len: u32,
        nq: u32,
        off_tab: u32,
        off_net: u32,
        off_q: u32,
        _p0: u32,
    }
}

fn wg_defines() -> b3d_engine::registry::Defines {
    vec![("WG", WG.to_string())]
}

/// The kernel, entry point, builds and structs, for the model crate's contract tests.
pub fn contract() -> Contract {
    Contract { kernel: KERNEL, entries: vec!["main"], builds: vec![wg_defines()], structs: vec![Rot6dParams::layout()] }
}

fn u32_of(what: &'static str, v: usize) -> Result<u32, HeadError> {
    u32::try_from(v)
        .map_err(|_| HeadError::Input { what, detail: format!("{v} does not fit the kernel's 32-bit indices") })
}

/// Record `qpos [n, nq] = rot6d(net [n, net])` for `layout`'s blocks (`table` from [`table`]).
pub fn record_rot6d(batch: &mut Batch, net: &Tensor, table: &Tensor, layout: &NetLayout) -> Result<Tensor, HeadError> {
    let gpu = batch.gpu().clone();
    let n = match *net.shape() {
        [n, w] if w == layout.net => n,
        ref s => {
            return Err(HeadError::Input { what: "net", detail: format!("shape {s:?}, expected [N, {}]", layout.net) })
        }
    };
    net.expect_dtype("rot6d", "net", DType::F32)?;
    table.expect_dtype("rot6d", "table", DType::U32)?;
    table.expect_shape("rot6d", "table", &[3 * layout.blocks.len()])?;
    let qpos = Tensor::empty(&gpu, &[n, layout.nq], DType::F32)?;
    let threads = u32_of("persons × blocks", n.saturating_mul(layout.blocks.len()))?;
    let p = Rot6dParams {
        persons: u32_of("persons", n)?,
        blocks: u32_of("blocks", layout.blocks.len())?,
        net_len: u32_of("network width", layout.net)?,
        nq: u32_of("qpos width", layout.nq)?,
        off_tab: table.bind_range("table")?.word_offset,
        off_net: net.bind_range("net")?.word_offset,
        off_q: qpos.bind_range("qpos")?.word_offset,
        _p0: 0,
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &wg_defines())?;
    batch.dispatch(
        &pipe,
        bytemuck::bytes_of(&p),
        &[("table", table), ("net", net), ("qpos", &qpos)],
        grid(&gpu, threads.div_ceil(WG)),
    )?;
    Ok(qpos)
}

/// The kernel's block table of `layout`: (kind, net offset, qpos offset) per block.
pub fn table(gpu: &Gpu, layout: &NetLayout) -> Result<Tensor, HeadError> {
    let mut t = Vec::with_capacity(3 * layout.blocks.len());
    for b in &layout.blocks {
        let kind = match b.kind {
            BlockKind::Free => KIND_FREE,
            BlockKind::Ball => KIND_BALL,
            BlockKind::Pass => KIND_PASS,
        };
        t.extend([kind, u32_of("net offset", b.net)?, u32_of("qpos offset", b.qpos)?]);
    }
    Ok(Tensor::from_u32(gpu, &[t.len()], &t)?)
}

struct GpuLinear {
    w: Tensor,
    b: Tensor,
}

impl GpuLinear {
    fn upload(gpu: &Gpu, l: &Linear) -> Result<Self, HeadError> {
        Ok(GpuLinear {
            w: Tensor::from_f32(gpu, &[l.out, l.inp], &l.weight)?,
            b: Tensor::from_f32(gpu, &[l.out], &l.bias)?,
        })
    }

    fn record(&self, batch: &mut Batch, x: &Tensor, act: Act) -> Result<Tensor, HeadError> {
        Ok(linear(batch, x, &self.w, Epilogue { bias: Some(&self.b), act, ..Default::default() })?)
    }
}

/// The head's weights on a device (f32), ready for batched forwards.
pub struct GpuHead {
    gpu: Gpu,
    cfg: HeadConfig,
    mhr_proj: GpuLinear,
    mlps: Vec<(GpuLinear, GpuLinear)>,
    table: Tensor,
}

impl GpuHead {
    /// Checks the weights and uploads them.
    pub fn upload(gpu: &Gpu, w: &HeadWeights) -> Result<Self, HeadError> {
        w.check()?;
        let mlps = w
            .mlps()
            .into_iter()
            .map(|(_, m)| Ok((GpuLinear::upload(gpu, &m.l0)?, GpuLinear::upload(gpu, &m.l2)?)))
            .collect::<Result<_, HeadError>>()?;
        Ok(GpuHead {
            gpu: gpu.clone(),
            cfg: w.config(),
            mhr_proj: GpuLinear::upload(gpu, &w.mhr_proj)?,
            mlps,
            table: table(gpu, NetLayout::b3d99())?,
        })
    }

    /// The widths D and H.
    pub fn config(&self) -> HeadConfig {
        self.cfg
    }

    /// Record the forward of device inputs `pose_token [n, D]`, `mhr_pose [n, 136]` into `batch`;
    /// returns `(net, qpos, scale_delta, offsets)` tensors (`offsets` as `[n, 306]`).
    pub fn record(&self, batch: &mut Batch, pose_token: &Tensor, mhr_pose: &Tensor) -> Result<[Tensor; 4], HeadError> {
        let proj = self.mhr_proj.record(batch, mhr_pose, Act::None)?;
        let z = concat(batch, &[pose_token, &proj], 1)?;
        let mut outs = Vec::with_capacity(3);
        for (l0, l2) in &self.mlps {
            let h = l0.record(batch, &z, Act::Relu)?;
            outs.push(l2.record(batch, &h, Act::None)?);
        }
        let qpos = record_rot6d(batch, &outs[0], &self.table, NetLayout::b3d99())?;
        let mut it = outs.into_iter();
        match (it.next(), it.next(), it.next()) {
            (Some(net), Some(scale), Some(offsets)) => Ok([net, qpos, scale, offsets]),
            _ => Err(HeadError::Input { what: "weights", detail: "the head needs three MLPs".into() }),
        }
    }

    /// The forward of `n` persons from host rows, in one submission; outputs read back and
    /// checked finite.
    pub fn forward(&self, pose_token: &[f32], mhr_pose: &[f32], n: usize) -> Result<HeadOutput, HeadError> {
        check_inputs(self.cfg, pose_token, mhr_pose, n)?;
        if n == 0 {
            return finish(0, Vec::new(), Vec::new(), Vec::new(), Vec::new());
        }
        let tok = Tensor::from_f32(&self.gpu, &[n, self.cfg.token], pose_token)?;
        let mp = Tensor::from_f32(&self.gpu, &[n, MHR_POSE], mhr_pose)?;
        let mut batch = Batch::new(&self.gpu);
        let [net, qpos, scale, offsets] = self.record(&mut batch, &tok, &mp)?;
        batch.submit();
        let (net, qpos) = (net.read_f32()?, qpos.read_f32()?);
        debug_assert_eq!((net.len(), qpos.len()), (n * NET, n * NQ));
        finish(n, net, qpos, scale.read_f32()?, offsets.read_f32()?)
    }
}
