//! The distillation loss of the biomechanical head and its backward (docs/train.md#loss):
//! `shaders/distill.wgsl`, its tables, the dispatches and the plain-Rust reference.
//!
//! One person's loss is `L_b = Σ_i w_i · term_i` over [`TERMS`]: the marker residual through FK,
//! the LM pseudo-labels (stop-gradient), the joint-limit and ball-cone penalty, the 6D
//! column-norm prior and the scale and offset priors. The kernel computes every term with its
//! gradient in one pass; FK's VJP carries the site gradient back to the pose, and the `NETGRAD`
//! pass maps the tangent-space pose gradient onto the head's 6D outputs.

use b3d_engine::autodiff::Backward;
use b3d_engine::batch::{grid, Batch};
use b3d_engine::contract::{Contract, WgslStruct};
use b3d_engine::registry::Kernel;
use b3d_engine::{DType, EngineError, Tensor};
use b3d_ik::fk::gpu::{self as fkgpu, GpuModel};
use b3d_ik::lm::cpu::IkModel;
use b3d_ik::mjcf::JointType;
use bytemuck::Zeroable;

use crate::biomech_head::rot6d::PARALLEL;
use crate::biomech_head::NetLayout;

b3d_engine::wgsl_consts! {
    /// The numbers the loss kernel and this module share.
    pub DISTILL_WGSL;
    /// Words per joint in the table.
    pub JOINT_W: u32 = 8;
    /// Values per person in the terms output ([`TERMS`] and the weighted total).
    pub NTERMS: u32 = 10;
    /// Table kind of a free joint.
    pub KIND_FREE: u32 = 0;
    /// Table kind of a ball joint.
    pub KIND_BALL: u32 = 1;
    /// Table kind of a hinge or slide.
    pub KIND_PASS: u32 = 2;
    /// Flag: the joint is limited (hinge range or ball cone).
    pub FLAG_LIMITED: u32 = 1;
    /// Flag: the coordinate is locked at its model value.
    pub FLAG_LOCKED: u32 = 2;
}

const KERNEL: Kernel = Kernel {
    name: "distill",
    source: include_str!("../../../shaders/distill.wgsl"),
    includes: &[<DistillParams as WgslStruct>::WGSL, DISTILL_WGSL, PARALLEL_WGSL],
    unchecked: false,
};

b3d_engine::wgsl_consts! {
    /// The 6D degeneracy threshold of the forward (`rot6d`), for the backward.
    PARALLEL_WGSL;
    /// See [`crate::biomech_head::rot6d::PARALLEL`].
    PARALLEL_COPY: f32 = 1e-5;
}
const _: () = assert!(PARALLEL_COPY == PARALLEL);

b3d_engine::gpu_struct! {
    /// The loss kernel's sizes, offsets and weights.
    struct DistillParams {
        batch: u32,
        nq: u32,
        nv: u32,
        net: u32,
        ng: u32,
        nsite: u32,
        nm: u32,
        njoint: u32,
        pred_w: u32,
        lab_w: u32,
        dir_w: u32,
        vjp_w: u32,
        njoint_sup: u32,
        nlimit_all: u32,
        nblock6: u32,
        off_tab: u32,
        off_sites: u32,
        off_pred: u32,
        off_lab: u32,
        off_gsite: u32,
        off_dir: u32,
        off_terms: u32,
        off_vjp: u32,
        off_seed: u32,
        off_gnet: u32,
        off_gd: u32,
        off_go: u32,
        w_marker: f32,
        w_joint: f32,
        w_root: f32,
        w_scale: f32,
        w_offset_sup: f32,
        w_limit: f32,
        w_quat_reg: f32,
        w_scale_reg: f32,
        w_offset_reg: f32,
    }
}

/// The loss terms in the kernel's order (the tenth value per person is the weighted total).
pub const TERMS: [&str; 9] =
    ["marker", "joint", "root", "scale", "offset_sup", "limit", "quat_reg", "scale_reg", "offset_reg"];

/// The weight of every term (A.8's values by default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    /// Distillation marker residual (`w_marker`).
    pub marker: f32,
    /// Joint-angle pseudo-labels (`w_joint`).
    pub joint: f32,
    /// Root pose pseudo-label (`w_root`).
    pub root: f32,
    /// Scale pseudo-label (`w_scale`).
    pub scale: f32,
    /// Offset pseudo-label (`w_offset_sup`).
    pub offset_sup: f32,
    /// Joint-limit + ball-cone penalty (`w_joint_limits`).
    pub limit: f32,
    /// 6D column-norm prior (`w_quat_reg`).
    pub quat_reg: f32,
    /// Scale prior toward 0 deltas (`w_scale_reg`).
    pub scale_reg: f32,
    /// Offset-magnitude prior (`w_offset_reg`, off by default).
    pub offset_reg: f32,
}

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            marker: 1.0,
            joint: 2.5,
            root: 2.5,
            scale: 1.0,
            offset_sup: 10.0,
            limit: 100.0,
            quat_reg: 0.1,
            scale_reg: 0.05,
            offset_reg: 0.0,
        }
    }
}

impl LossWeights {
    /// The SPIN-off ablation: no pseudo-label terms (`w_q = w_β = 0`).
    pub fn without_ik(self) -> Self {
        LossWeights { joint: 0.0, root: 0.0, scale: 0.0, offset_sup: 0.0, ..self }
    }

    /// The weights in [`TERMS`] order.
    pub fn as_array(&self) -> [f32; 9] {
        [
            self.marker,
            self.joint,
            self.root,
            self.scale,
            self.offset_sup,
            self.limit,
            self.quat_reg,
            self.scale_reg,
            self.offset_reg,
        ]
    }
}

/// One joint as the kernel reads it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointRow {
    /// [`KIND_FREE`], [`KIND_BALL`] or [`KIND_PASS`].
    pub kind: u32,
    /// First qpos index.
    pub qpos: usize,
    /// First tangent (dof) index.
    pub dof: usize,
    /// First network-space index.
    pub net: usize,
    /// Limited (hinge range, ball cone).
    pub limited: bool,
    /// Locked at `qpos0`.
    pub locked: bool,
    /// Lower limit (hinges).
    pub lo: f32,
    /// Upper limit (hinges) or cone half-angle (balls).
    pub hi: f32,
    /// The model's value (locked coordinates).
    pub qpos0: f32,
}

/// The model's side of the loss: joints, marker sites and sizes.
#[derive(Clone, Debug, PartialEq)]
pub struct LossModel {
    /// Joints in qpos order.
    pub joints: Vec<JointRow>,
    /// Site of each marker.
    pub marker_sites: Vec<usize>,
    /// qpos size.
    pub nq: usize,
    /// Tangent size.
    pub nv: usize,
    /// Network-space size.
    pub net: usize,
    /// Scale groups.
    pub ng: usize,
    /// Sites of the model.
    pub nsite: usize,
}

impl LossModel {
    /// The tables of `ik` in `layout`'s network space.
    pub fn new(ik: &IkModel, layout: &NetLayout) -> Result<Self, EngineError> {
        let m = &ik.model;
        let mut joints = Vec::with_capacity(layout.blocks.len());
        for blk in &layout.blocks {
            let j = m.joints.iter().find(|j| j.qpos_adr == blk.qpos).ok_or_else(|| EngineError::Invalid {
                op: "distill",
                detail: format!("network block `{}` at qpos {} has no joint", blk.joint, blk.qpos),
            })?;
            let kind = match j.kind {
                JointType::Free => KIND_FREE,
                JointType::Ball => KIND_BALL,
                JointType::Hinge | JointType::Slide => KIND_PASS,
            };
            joints.push(JointRow {
                kind,
                qpos: j.qpos_adr,
                dof: j.dof_adr,
                net: blk.net,
                limited: j.limited && kind != KIND_FREE,
                locked: kind == KIND_PASS && ik.locked_dofs.contains(&j.dof_adr),
                lo: j.range[0] as f32,
                hi: j.range[1] as f32,
                qpos0: m.qpos0[j.qpos_adr] as f32,
            });
        }
        Ok(LossModel {
            joints,
            marker_sites: ik.marker_sites.clone(),
            nq: m.nq,
            nv: m.nv,
            net: layout.net,
            ng: ik.scale.ngroups(),
            nsite: m.sites.len(),
        })
    }

    /// Markers.
    pub fn nm(&self) -> usize {
        self.marker_sites.len()
    }

    /// Width of a prediction row: `[qpos | net | delta | offsets]`.
    pub fn pred_w(&self) -> usize {
        self.nq + self.net + self.ng + 3 * self.nm()
    }

    /// Width of a label row: `[targets 3nm | weights nm | qpos~ | delta~ | offsets~ 3nm]`.
    pub fn lab_w(&self) -> usize {
        4 * self.nm() + self.nq + self.ng + 3 * self.nm()
    }

    /// Width of a direct-gradient row: `[tangent nv | net | delta | offsets 3nm]`.
    pub fn dir_w(&self) -> usize {
        self.nv + self.net + self.ng + 3 * self.nm()
    }

    /// Width of FK's packed VJP row.
    pub fn vjp_w(&self) -> usize {
        self.nv + self.ng + 3 * self.nsite
    }

    fn counts(&self) -> (usize, usize, usize) {
        let sup = self.joints.iter().filter(|j| !j.locked && j.kind != KIND_FREE).count();
        let lim = self.joints.iter().filter(|j| !j.locked && j.limited).count();
        let six = self.joints.iter().filter(|j| j.kind != KIND_PASS).count();
        (sup.max(1), lim.max(1), six.max(1))
    }

    /// The kernel's table words.
    pub fn table(&self) -> Vec<u32> {
        let mut t = Vec::with_capacity(self.joints.len() * JOINT_W as usize + self.nm());
        for j in &self.joints {
            let flags = if j.limited { FLAG_LIMITED } else { 0 } | if j.locked { FLAG_LOCKED } else { 0 };
            t.extend([
                j.kind,
                j.qpos as u32,
                j.dof as u32,
                j.net as u32,
                flags,
                j.lo.to_bits(),
                j.hi.to_bits(),
                j.qpos0.to_bits(),
            ]);
        }
        t.extend(self.marker_sites.iter().map(|&s| s as u32));
        t
    }

    fn params(&self, batch: usize, w: &LossWeights) -> DistillParams {
        let (sup, lim, six) = self.counts();
        DistillParams {
            batch: batch as u32,
            nq: self.nq as u32,
            nv: self.nv as u32,
            net: self.net as u32,
            ng: self.ng as u32,
            nsite: self.nsite as u32,
            nm: self.nm() as u32,
            njoint: self.joints.len() as u32,
            pred_w: self.pred_w() as u32,
            lab_w: self.lab_w() as u32,
            dir_w: self.dir_w() as u32,
            vjp_w: self.vjp_w() as u32,
            njoint_sup: sup as u32,
            nlimit_all: lim as u32,
            nblock6: six as u32,
            w_marker: w.marker,
            w_joint: w.joint,
            w_root: w.root,
            w_scale: w.scale,
            w_offset_sup: w.offset_sup,
            w_limit: w.limit,
            w_quat_reg: w.quat_reg,
            w_scale_reg: w.scale_reg,
            w_offset_reg: w.offset_reg,
            ..DistillParams::zeroed()
        }
    }
}

/// The kernel's three builds, for the contract tests.
pub fn contracts() -> Vec<Contract> {
    ["LOSS", "NETGRAD", "LOCK"]
        .into_iter()
        .map(|b| Contract {
            kernel: KERNEL,
            entries: vec!["main"],
            builds: vec![vec![(b, "1".into())]],
            structs: vec![DistillParams::layout()],
        })
        .collect()
}

fn rows(what: &str, t: &Tensor, width: usize) -> Result<usize, EngineError> {
    t.expect_dtype("distill", "input", DType::F32)?;
    let n = t.numel() / width.max(1);
    if n * width != t.numel() {
        return Err(EngineError::Shape {
            op: "distill",
            detail: format!("{what} {:?} is not rows of {width}", t.shape()),
        });
    }
    Ok(n)
}

fn groups(batch: &Batch, n: usize) -> [u32; 3] {
    grid(batch.gpu(), (n as u32).div_ceil(64))
}

/// What one loss pass leaves on the device.
pub struct LossOut {
    /// `[B, NTERMS]`: the unweighted terms and the weighted total per person.
    pub terms: Tensor,
    /// `[B, nsite, 3]`: ∂L_b/∂site positions (for FK's VJP).
    pub gsite: Tensor,
    /// `[B, dir_w]`: the gradient of the direct terms.
    pub direct: Tensor,
}

/// Records the loss of `B` persons: `sites [B, nsite, 3]`, `pred [B, pred_w]`, `labels
/// [B, lab_w]`, `table` from [`LossModel::table`].
pub fn record_loss(
    batch: &mut Batch,
    lm: &LossModel,
    w: &LossWeights,
    table: &Tensor,
    sites: &Tensor,
    pred: &Tensor,
    labels: &Tensor,
) -> Result<LossOut, EngineError> {
    let b = rows("prediction", pred, lm.pred_w())?;
    for (what, t, width) in [("sites", sites, 3 * lm.nsite), ("labels", labels, lm.lab_w())] {
        if rows(what, t, width)? != b {
            return Err(EngineError::Shape {
                op: "distill",
                detail: format!("{what} {:?} is not {b} rows", t.shape()),
            });
        }
    }
    let gpu = batch.gpu().clone();
    let terms = Tensor::empty(&gpu, &[b, NTERMS as usize], DType::F32)?;
    let gsite = Tensor::empty(&gpu, &[b, lm.nsite, 3], DType::F32)?;
    let direct = Tensor::empty(&gpu, &[b, lm.dir_w()], DType::F32)?;
    let p = DistillParams {
        off_tab: table.bind_range("table")?.word_offset,
        off_sites: sites.bind_range("sites")?.word_offset,
        off_pred: pred.bind_range("prediction")?.word_offset,
        off_lab: labels.bind_range("labels")?.word_offset,
        off_gsite: gsite.bind_range("site gradient")?.word_offset,
        off_dir: direct.bind_range("direct gradient")?.word_offset,
        off_terms: terms.bind_range("terms")?.word_offset,
        ..lm.params(b, w)
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[("LOSS", "1".into())])?;
    batch.dispatch(
        &pipe,
        bytemuck::bytes_of(&p),
        &[
            ("sites", sites),
            ("prediction", pred),
            ("labels", labels),
            ("table", table),
            ("site gradient", &gsite),
            ("direct gradient", &direct),
            ("terms", &terms),
        ],
        groups(batch, b),
    )?;
    Ok(LossOut { terms, gsite, direct })
}

/// Records the head-output gradients `(net [B, net], delta [B, ng], offsets [B, 3nm])` from FK's
/// VJP `[B, vjp_w]`, the direct gradient and the per-person seed `[B]`.
#[allow(clippy::too_many_arguments)]
pub fn record_net_grad(
    batch: &mut Batch,
    lm: &LossModel,
    table: &Tensor,
    pred: &Tensor,
    vjp: &Tensor,
    direct: &Tensor,
    seed: &Tensor,
) -> Result<[Tensor; 3], EngineError> {
    let b = rows("prediction", pred, lm.pred_w())?;
    for (what, t, width) in [("VJP", vjp, lm.vjp_w()), ("direct gradient", direct, lm.dir_w()), ("seed", seed, 1)] {
        if rows(what, t, width)? != b {
            return Err(EngineError::Shape {
                op: "distill",
                detail: format!("{what} {:?} is not {b} rows", t.shape()),
            });
        }
    }
    let gpu = batch.gpu().clone();
    let gnet = Tensor::empty(&gpu, &[b, lm.net], DType::F32)?;
    let gd = Tensor::empty(&gpu, &[b, lm.ng], DType::F32)?;
    let go = Tensor::empty(&gpu, &[b, 3 * lm.nm()], DType::F32)?;
    let p = DistillParams {
        off_tab: table.bind_range("table")?.word_offset,
        off_pred: pred.bind_range("prediction")?.word_offset,
        off_vjp: vjp.bind_range("VJP")?.word_offset,
        off_dir: direct.bind_range("direct gradient")?.word_offset,
        off_seed: seed.bind_range("seed")?.word_offset,
        off_gnet: gnet.bind_range("net gradient")?.word_offset,
        off_gd: gd.bind_range("delta gradient")?.word_offset,
        off_go: go.bind_range("offset gradient")?.word_offset,
        ..lm.params(b, &LossWeights::default())
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[("NETGRAD", "1".into())])?;
    batch.dispatch(
        &pipe,
        bytemuck::bytes_of(&p),
        &[
            ("prediction", pred),
            ("VJP", vjp),
            ("direct gradient", direct),
            ("table", table),
            ("seed", seed),
            ("net gradient", &gnet),
            ("delta gradient", &gd),
            ("offset gradient", &go),
        ],
        groups(batch, b),
    )?;
    Ok([gnet, gd, go])
}

/// Records `qpos[b, locked] = qpos0` in place for `qpos [B, nq]`.
pub fn record_lock(batch: &mut Batch, lm: &LossModel, table: &Tensor, qpos: &Tensor) -> Result<(), EngineError> {
    let b = rows("qpos", qpos, lm.nq)?;
    let gpu = batch.gpu().clone();
    let p = DistillParams {
        off_tab: table.bind_range("table")?.word_offset,
        off_pred: qpos.bind_range("qpos")?.word_offset,
        ..lm.params(b, &LossWeights::default())
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[("LOCK", "1".into())])?;
    batch.dispatch(&pipe, bytemuck::bytes_of(&p), &[("table", table), ("qpos", qpos)], groups(batch, b))
}

/// The loss as a tape op: inputs `(net, delta, offsets)` of the head, output the per-person
/// weighted totals `[B, 1]`; its backward runs FK's VJP and [`record_net_grad`] with the seed.
pub struct DistillBackward {
    /// The loss tables.
    pub lm: LossModel,
    /// Their device copy.
    pub table: Tensor,
    /// FK's model.
    pub gm: std::sync::Arc<GpuModel>,
    /// The FK inputs of the forward (qpos after locking, deltas, site offsets).
    pub fk: [Tensor; 3],
    /// The packed prediction rows.
    pub pred: Tensor,
    /// The forward's site and direct gradients.
    pub out: LossOut,
}

impl Backward for DistillBackward {
    fn name(&self) -> &'static str {
        "distill"
    }

    fn backward(
        &self,
        batch: &mut Batch,
        grad: &Tensor,
        _inputs: &[&Tensor],
        _output: &Tensor,
        _needs: &[bool],
    ) -> Result<Vec<Option<Tensor>>, EngineError> {
        let b = self.pred.dim(0);
        let gx = Tensor::from_f32(batch.gpu(), &[b, self.gm.nbody, 3], &vec![0.0; b * self.gm.nbody * 3])?;
        let inp = fkgpu::Inputs { qpos: &self.fk[0], delta: Some(&self.fk[1]), offsets: Some(&self.fk[2]) };
        let vjp = fkgpu::vjp(batch, &self.gm, &inp, &self.out.gsite, &gx).map_err(|e| match e {
            b3d_ik::fk::FkError::Engine(e) => e,
            e => EngineError::Invalid { op: "distill", detail: e.to_string() },
        })?;
        let [gn, gd, go] = record_net_grad(batch, &self.lm, &self.table, &self.pred, &vjp, &self.out.direct, grad)?;
        Ok(vec![Some(gn), Some(gd), Some(go)])
    }
}

/// Plain-Rust references of the three passes (f64 arithmetic on the f32 inputs).
pub mod cpu {
    use super::*;

    type V3 = [f64; 3];

    fn dot(a: V3, b: V3) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }
    fn cross(a: V3, b: V3) -> V3 {
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    }
    fn sc(a: V3, s: f64) -> V3 {
        [a[0] * s, a[1] * s, a[2] * s]
    }
    fn add(a: V3, b: V3) -> V3 {
        [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
    }
    fn sub(a: V3, b: V3) -> V3 {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    fn len(a: V3) -> f64 {
        dot(a, a).sqrt()
    }

    /// ∂/∂ω (body frame) of a function of the unit quaternion `q` with gradient `g` (w, x, y, z).
    pub fn tangent_of(q: [f64; 4], g: [f64; 4]) -> V3 {
        let (qv, gv) = ([q[1], q[2], q[3]], [g[1], g[2], g[3]]);
        sc(add(sub(sc(gv, q[0]), sc(qv, g[0])), cross(gv, qv)), 0.5)
    }

    /// One person's terms `[NTERMS]`, site gradient `[nsite·3]` and direct gradient `[dir_w]`.
    pub fn loss(
        lm: &LossModel,
        w: &LossWeights,
        sites: &[f64],
        pred: &[f64],
        lab: &[f64],
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let f = |x: &[f64], i: usize| x[i];
        let (nq, nv, net, ng, nm) = (lm.nq, lm.nv, lm.net, lm.ng, lm.nm());
        let (sup, lim, six) = lm.counts();
        let (sup, lim, six) = (sup as f64, lim as f64, six as f64);
        let mut gs = vec![0.0; 3 * lm.nsite];
        let mut dir = vec![0.0; lm.dir_w()];
        let wt = |k: usize| f(lab, 3 * nm + k);
        let wsum: f64 = (0..nm).map(wt).filter(|&w| w > 0.0).sum();
        let mut marker = 0.0;
        if wsum > 0.0 {
            for k in (0..nm).filter(|&k| wt(k) > 0.0) {
                let s = lm.marker_sites[k];
                for c in 0..3 {
                    let r = f(sites, 3 * s + c) - f(lab, 3 * k + c);
                    marker += wt(k) * r * r / wsum;
                    gs[3 * s + c] += f64::from(w.marker) * 2.0 * wt(k) * r / wsum;
                }
            }
        }
        let lq = 4 * nm;
        let quat = |x: &[f64], at: usize| [f(x, at), f(x, at + 1), f(x, at + 2), f(x, at + 3)];
        let quat_term = |dir: &mut [f64], q: [f64; 4], ql: [f64; 4], dof: usize, wgt: f64| {
            let d: f64 = (0..4).map(|i| q[i] * ql[i]).sum();
            let g = tangent_of(q, ql.map(|v| -2.0 * d * v));
            for c in 0..3 {
                dir[dof + c] += g[c] * wgt;
            }
            1.0 - d * d
        };
        let (mut joint, mut root, mut limit) = (0.0, 0.0, 0.0);
        for j in lm.joints.iter().filter(|j| !j.locked) {
            let (qa, da) = (j.qpos, j.dof);
            if j.kind == KIND_FREE {
                for c in 0..3 {
                    let r = f(pred, qa + c) - f(lab, lq + qa + c);
                    root += r * r;
                    dir[da + c] += f64::from(w.root) * 2.0 * r;
                }
                root += quat_term(&mut dir, quat(pred, qa + 3), quat(lab, lq + qa + 3), da + 3, f64::from(w.root));
            } else if j.kind == KIND_BALL {
                let q = quat(pred, qa);
                joint += quat_term(&mut dir, q, quat(lab, lq + qa), da, f64::from(w.joint) / sup);
                if j.limited {
                    let sgn = if q[0] < 0.0 { -1.0 } else { 1.0 };
                    let v = [q[1] * sgn, q[2] * sgn, q[3] * sgn];
                    let s = len(v);
                    let angle = 2.0 * s.atan2(q[0].abs());
                    let over = (angle - f64::from(j.hi)).max(0.0);
                    limit += over * over;
                    if over > 0.0 && s > 0.0 {
                        for c in 0..3 {
                            dir[da + c] += f64::from(w.limit) / lim * 2.0 * over * v[c] / s;
                        }
                    }
                }
            } else {
                let q = f(pred, qa);
                let r = q - f(lab, lq + qa);
                joint += r * r;
                let mut g = f64::from(w.joint) / sup * 2.0 * r;
                if j.limited {
                    let over = (q - f64::from(j.hi)).max(0.0) + (q - f64::from(j.lo)).min(0.0);
                    limit += over * over;
                    g += f64::from(w.limit) / lim * 2.0 * over;
                }
                dir[da] += g;
            }
        }
        let mut quat_reg = 0.0;
        for j in lm.joints.iter().filter(|j| j.kind != KIND_PASS) {
            let na = j.net + if j.kind == KIND_FREE { 3 } else { 0 };
            for c in 0..2 {
                let base = na + 3 * c;
                let a = [f(pred, nq + base), f(pred, nq + base + 1), f(pred, nq + base + 2)];
                let l = len(a);
                quat_reg += (l - 1.0) * (l - 1.0);
                if l > 0.0 {
                    for i in 0..3 {
                        dir[nv + base + i] += f64::from(w.quat_reg) / six * 2.0 * (l - 1.0) * a[i] / l;
                    }
                }
            }
        }
        let (mut scale, mut scale_reg) = (0.0, 0.0);
        for g in 0..ng {
            let d = f(pred, nq + net + g);
            let r = d - f(lab, lq + nq + g);
            scale += r * r;
            scale_reg += d * d;
            dir[nv + net + g] += 2.0 / ng as f64 * (f64::from(w.scale) * r + f64::from(w.scale_reg) * d);
        }
        let no = 3 * nm;
        let (mut off_sup, mut off_reg) = (0.0, 0.0);
        for i in 0..no {
            let o = f(pred, nq + net + ng + i);
            let r = o - f(lab, lq + nq + ng + i);
            off_sup += r * r;
            off_reg += o * o;
            dir[nv + net + ng + i] += 2.0 / no as f64 * (f64::from(w.offset_sup) * r + f64::from(w.offset_reg) * o);
        }
        let mut t = vec![
            marker,
            joint / sup,
            root,
            scale / ng as f64,
            off_sup / no as f64,
            limit / lim,
            quat_reg / six,
            scale_reg / ng as f64,
            off_reg / no as f64,
        ];
        let total = t.iter().zip(w.as_array()).map(|(v, w)| v * f64::from(w)).sum();
        t.push(total);
        (t, gs, dir)
    }

    /// Gram–Schmidt's backward for one 6D block: from the body-frame tangent gradient `g` of
    /// R(a1, a2), the gradient with respect to `(a1, a2)`.
    pub fn sixd_backward(a1: V3, a2: V3, g: V3) -> [f64; 6] {
        let l1 = len(a1);
        if l1 <= 0.0 {
            return [0.0; 6];
        }
        let b1 = sc(a1, 1.0 / l1);
        let d = dot(b1, a2);
        let u2 = sub(a2, sc(b1, d));
        let l2 = len(u2);
        if l2 <= f64::from(PARALLEL) * len(a2) {
            return [0.0; 6];
        }
        let b2 = sc(u2, 1.0 / l2);
        let b3 = cross(b1, b2);
        let w = add(add(sc(b1, g[0]), sc(b2, g[1])), sc(b3, g[2]));
        let (g1, g2, g3) = (sc(cross(w, b1), 0.5), sc(cross(w, b2), 0.5), sc(cross(w, b3), 0.5));
        let gb1 = add(g1, cross(b2, g3));
        let gb2 = add(g2, cross(g3, b1));
        let gu2 = sc(sub(gb2, sc(b2, dot(gb2, b2))), 1.0 / l2);
        let ga2 = sub(gu2, sc(b1, dot(b1, gu2)));
        let gb1_all = sub(sub(gb1, sc(gu2, d)), sc(a2, dot(b1, gu2)));
        let ga1 = sc(sub(gb1_all, sc(b1, dot(gb1_all, b1))), 1.0 / l1);
        [ga1[0], ga1[1], ga1[2], ga2[0], ga2[1], ga2[2]]
    }

    /// One person's `(net, delta, offsets)` gradients from FK's VJP row, the direct row and the
    /// seed.
    pub fn net_grad(
        lm: &LossModel,
        pred: &[f64],
        vjp: &[f64],
        dir: &[f64],
        seed: f64,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (nq, nv, net, ng, nm) = (lm.nq, lm.nv, lm.net, lm.ng, lm.nm());
        let tan = |d: usize| vjp[d] + dir[d];
        let mut gn: Vec<f64> = (0..net).map(|i| seed * dir[nv + i]).collect();
        let six = |gn: &mut Vec<f64>, at: usize, dof: usize| {
            let a = |i: usize| pred[nq + at + i];
            let g = [tan(dof) * seed, tan(dof + 1) * seed, tan(dof + 2) * seed];
            let r = sixd_backward([a(0), a(1), a(2)], [a(3), a(4), a(5)], g);
            for i in 0..6 {
                gn[at + i] += r[i];
            }
        };
        for j in &lm.joints {
            match j.kind {
                KIND_FREE => {
                    for c in 0..3 {
                        gn[j.net + c] += seed * tan(j.dof + c);
                    }
                    six(&mut gn, j.net + 3, j.dof + 3);
                }
                KIND_BALL => six(&mut gn, j.net, j.dof),
                _ if !j.locked => gn[j.net] += seed * tan(j.dof),
                _ => {}
            }
        }
        let gd = (0..ng).map(|g| seed * (vjp[nv + g] + dir[nv + net + g])).collect();
        let mut go = vec![0.0; 3 * nm];
        for (k, &s) in lm.marker_sites.iter().enumerate() {
            for c in 0..3 {
                go[3 * k + c] = seed * (vjp[nv + ng + 3 * s + c] + dir[nv + net + ng + 3 * k + c]);
            }
        }
        (gn, gd, go)
    }
}
