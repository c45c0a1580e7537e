//! Fused multi-head scaled-dot-product attention (self and cross), flash style: an online
//! softmax over key blocks, so no `N_q × N_k` score matrix ever reaches memory.
//!
//! q, k and v are read through [`HeadView`]s, straight out of a fused qkv tensor; the output is
//! a contiguous `[batch, q_tokens, heads·head_dim]` tensor (channel `h·head_dim + d`), the input
//! layout of the output projection. Each invocation keeps its query rows and output
//! accumulators in registers; the host writes the per-block code out as straight-line WGSL (see
//! `shaders/attention.wgsl`). On adapters with fixed-size subgroups a variant loads each key and
//! value row once per subgroup and shares it by broadcast.

use crate::contract::{Contract, WgslStruct};
use std::fmt::Write as _;

use crate::batch::Batch;
use crate::error::{EngineError, Result};
use crate::gpu::Gpu;
use crate::registry::{Defines, Kernel};
use crate::tensor::{DType, Tensor};

use super::rope::HeadView;
use super::{bytes_of, index_u32};

const KERNEL: Kernel = Kernel {
    name: "attention",
    source: include_str!("../../../shaders/attention.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

/// Largest head_dim the kernel takes (the accumulators live in registers).
pub const MAX_HEAD_DIM: usize = 128;

/// How the kernel splits the work.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Plan {
    /// Query rows per invocation.
    pub rows: u32,
    /// Invocations per workgroup.
    pub wg: u32,
    /// Keys per online-softmax block.
    pub kb: u32,
    /// Share key/value rows across a subgroup by broadcast (needs a fixed subgroup size).
    pub subgroup: bool,
}

impl Plan {
    /// Works everywhere (WebGPU default limits, no subgroups), one query row per invocation.
    pub const PORTABLE: Plan = Plan { rows: 1, wg: 64, kb: 4, subgroup: false };

    /// The fastest plan this device supports.
    pub fn best(gpu: &Gpu) -> Plan {
        let cpu = gpu.info().device_type == wgpu::DeviceType::Cpu;
        match subgroup_size(gpu) {
            // On a CPU (llvmpipe: subgroup = SIMD width) registers spill to cheap stack memory,
            // so more query rows per invocation amortise each broadcast key/value chunk.
            Some(s) if cpu => Plan { rows: 4, wg: (2 * s).max(16), kb: 2, subgroup: true },
            Some(s) => Plan { rows: 1, wg: s.max(64), kb: 4, subgroup: true },
            None => Plan::best_plain(gpu),
        }
    }

    /// The fastest plan that needs no subgroups.
    pub fn best_plain(gpu: &Gpu) -> Plan {
        // Without sharing every lane loads every key row, so on a CPU, where registers spill to
        // cheap stack memory, more query rows per invocation divide the loads.
        if gpu.info().device_type == wgpu::DeviceType::Cpu {
            Plan { rows: 4, wg: 16, kb: 2, subgroup: false }
        } else {
            Plan::PORTABLE
        }
    }

    fn check(&self, gpu: &Gpu) -> Result<()> {
        let bad = |d: String| Err(EngineError::Invalid { op: "attention", detail: d });
        if self.wg == 0
            || self.wg > gpu.limits().max_compute_invocations_per_workgroup
            || self.rows == 0
            || self.rows > 8
            || self.kb == 0
            || self.kb > 16
        {
            return bad(format!(
                "plan {self:?} is outside the device's workgroup limits or the kernel's unroll limits"
            ));
        }
        if self.subgroup {
            match subgroup_size(gpu) {
                None => {
                    let f = gpu.features();
                    if !f.subgroups {
                        return Err(EngineError::MissingFeature {
                            kernel: "attention",
                            feature: "subgroups",
                            adapter: gpu.info().name.clone(),
                        });
                    }
                    return bad(format!(
                        "the subgroup plan needs a fixed subgroup size (device: {}..{})",
                        f.subgroup_min_size, f.subgroup_max_size
                    ));
                }
                Some(s) if !self.wg.is_multiple_of(s) => {
                    return bad(format!("plan {self:?}: workgroup size must be a multiple of the subgroup size {s}"))
                }
                Some(_) => {}
            }
        }
        Ok(())
    }
}

/// Every build the host compiles: the portable plan and the CPU and GPU subgroup plans, for
/// head sizes at the ends and middle of the supported range, aligned and not.
pub(crate) fn contract() -> Contract {
    let plans = [
        (Plan::PORTABLE, None),
        (Plan { rows: 4, wg: 16, kb: 2, subgroup: false }, None),
        (Plan { rows: 4, wg: 16, kb: 2, subgroup: true }, Some(8)),
        (Plan { rows: 1, wg: 64, kb: 4, subgroup: true }, Some(32)),
    ];
    let mut builds = Vec::new();
    for (plan, sg) in plans {
        for dh in [4, 64, MAX_HEAD_DIM] {
            for vec4 in [false, true] {
                let mut d = defines(&plan, dh, sg, vec4);
                d.extend(generated(&plan, dh, sg));
                builds.push(d);
            }
        }
    }
    Contract { kernel: KERNEL, entries: vec!["main"], builds, structs: vec![Params::layout()] }
}

/// The subgroup size when subgroups are on and it cannot vary.
fn subgroup_size(gpu: &Gpu) -> Option<u32> {
    let f = gpu.features();
    (f.subgroups && f.subgroup_min_size == f.subgroup_max_size && f.subgroup_min_size > 0 && f.subgroup_min_size <= 128)
        .then_some(f.subgroup_min_size)
}

crate::gpu_struct! {
    struct Params {
        nq: u32,
        nk: u32,
        heads: u32,
        _p0: u32,
        off_q: u32,
        q_bs: u32,
        q_ts: u32,
        q_hs: u32,
        off_k: u32,
        k_bs: u32,
        k_ts: u32,
        k_hs: u32,
        off_v: u32,
        v_bs: u32,
        v_ts: u32,
        v_hs: u32,
        off_o: u32,
        scale: f32,
        _p1: u32,
        _p2: u32,
    }
}

/// The unrolled code: declarations, one block of `kb` keys, the stores.
/// `sg` is the subgroup size for the broadcast variant.
fn generate(plan: &Plan, dh: usize, sg: Option<u32>) -> [String; 3] {
    let rows = plan.rows as usize;
    let nch = dh / 4;
    let mut decl = String::new();
    let mut store = String::new();
    for r in 0..rows {
        let _ = writeln!(decl, "    let qa{r} = qbase + min(q0 + {}u, qlast) * p.q_ts;", r * plan.wg as usize);
        for c in 0..nch {
            let _ = writeln!(decl, "    let q{r}_{c} = ldq(qa{r} + {}u) * sc;", 4 * c);
            let _ = writeln!(decl, "    var a{r}_{c} = vec4<f32>(0.0);");
        }
        // Finite start so the first block's correction is exp(-huge) = 0, never inf − inf.
        let _ = writeln!(decl, "    var m{r} = -3.0e38;");
        let _ = writeln!(decl, "    var l{r} = 0.0;");
    }
    let slots = sg.map(|s| nch.div_ceil(s as usize)).unwrap_or(0);
    if let Some(s) = sg {
        for sl in 0..slots {
            // Lanes past the row's last chunk load a duplicate (never broadcast) to stay in bounds.
            let _ = writeln!(decl, "    let ko{sl} = 4u * min({}u + lane, {}u);", sl * s as usize, nch - 1);
        }
    }
    let block = |kb: usize| -> String {
        let mut o = String::new();
        // Keys past the end (the last block) read the last key and get weight exp(-huge) = 0.
        for jj in 0..kb {
            let _ = writeln!(o, "        let kj{jj} = min(j + {jj}u, nk - 1u);");
            let _ = writeln!(o, "        let kr{jj} = kbase + kj{jj} * p.k_ts;");
            let _ = writeln!(o, "        let vr{jj} = vbase + kj{jj} * p.v_ts;");
        }
        let chunk = |o: &mut String, name: &str, ld: &str, row: &str, jj: usize, c: usize| match sg {
            Some(s) => {
                let _ = writeln!(
                    o,
                    "        let {name}{jj}_{c} = subgroupBroadcast({name}l{jj}_{}, {}u);",
                    c / s as usize,
                    c % s as usize
                );
            }
            None => {
                let _ = writeln!(o, "        let {name}{jj}_{c} = {ld}({row}{jj} + {}u);", 4 * c);
            }
        };
        if sg.is_some() {
            for jj in 0..kb {
                for sl in 0..slots {
                    let _ = writeln!(o, "        let kl{jj}_{sl} = ldk(kr{jj} + ko{sl});");
                }
            }
        }
        for r in 0..rows {
            for jj in 0..kb {
                let _ = writeln!(o, "        var s{r}_{jj} = 0.0;");
            }
        }
        for c in 0..nch {
            for jj in 0..kb {
                chunk(&mut o, "k", "ldk", "kr", jj, c);
                for r in 0..rows {
                    let _ = writeln!(o, "        s{r}_{jj} += dot(q{r}_{c}, k{jj}_{c});");
                }
            }
        }
        for r in 0..rows {
            for jj in 1..kb {
                let _ = writeln!(o, "        s{r}_{jj} = select(s{r}_{jj}, -3.0e38, j + {jj}u >= nk);");
            }
        }
        for r in 0..rows {
            let mut mx = format!("s{r}_0");
            for jj in 1..kb {
                mx = format!("max({mx}, s{r}_{jj})");
            }
            let _ = writeln!(o, "        let mx{r} = max(m{r}, {mx});");
            let _ = writeln!(o, "        let cr{r} = exp(m{r} - mx{r});");
            let _ = writeln!(o, "        m{r} = mx{r};");
            let mut sum = String::new();
            for jj in 0..kb {
                let _ = writeln!(o, "        let p{r}_{jj} = exp(s{r}_{jj} - mx{r});");
                sum.push_str(&format!(" + p{r}_{jj}"));
            }
            let _ = writeln!(o, "        l{r} = l{r} * cr{r}{sum};");
        }
        if sg.is_some() {
            for jj in 0..kb {
                for sl in 0..slots {
                    let _ = writeln!(o, "        let vl{jj}_{sl} = ldv(vr{jj} + ko{sl});");
                }
            }
        }
        for c in 0..nch {
            for jj in 0..kb {
                chunk(&mut o, "v", "ldv", "vr", jj, c);
            }
            for r in 0..rows {
                let mut e = format!("a{r}_{c} * cr{r}");
                for jj in 0..kb {
                    e = format!("fma(vec4<f32>(p{r}_{jj}), v{jj}_{c}, {e})");
                }
                let _ = writeln!(o, "        a{r}_{c} = {e};");
            }
        }
        o
    };
    for r in 0..rows {
        let _ = writeln!(store, "    if (q0 + {}u < p.nq) {{", r * plan.wg as usize);
        let _ = writeln!(store, "        let inv{r} = 1.0 / l{r};");
        let _ = writeln!(store, "        let ob{r} = obase + (q0 + {}u) * p.heads * {dh}u;", r * plan.wg as usize);
        for c in 0..nch {
            let _ = writeln!(store, "        let w{r}_{c} = a{r}_{c} * inv{r};");
            for (i, comp) in ["x", "y", "z", "w"].iter().enumerate() {
                let _ = writeln!(store, "        o[ob{r} + {}u] = w{r}_{c}.{comp};", 4 * c + i);
            }
        }
        let _ = writeln!(store, "    }}");
    }
    [decl, block(plan.kb as usize), store]
}

/// The generated WGSL values; only built when the pipeline is not cached yet.
fn generated(plan: &Plan, dh: usize, sg: Option<u32>) -> Defines {
    let [decl, blk, store] = generate(plan, dh, sg);
    vec![("DECL", decl), ("BLOCK", blk), ("STORE", store)]
}

/// The values that identify one build (they decide the generated code too).
fn defines(plan: &Plan, dh: usize, sg: Option<u32>, vec4: bool) -> Defines {
    vec![
        ("WG", plan.wg.to_string()),
        ("ROWS_PER_WG", (plan.wg * plan.rows).to_string()),
        ("KB", plan.kb.to_string()),
        ("DH", dh.to_string()),
        ("SUBGROUP", (sg.is_some() as u32).to_string()),
        ("SUBGROUP_SIZE", sg.unwrap_or(0).to_string()),
        ("ROWS", plan.rows.to_string()),
        ("VEC4", (vec4 as u32).to_string()),
    ]
}

fn bad_shape(detail: String) -> EngineError {
    EngineError::Shape { op: "attention", detail }
}

/// `softmax(scale·q·kᵀ)·v` for every batch item and head; returns `[batch, q_tokens, heads·head_dim]`.
/// q, k and v must agree on batch, heads and head_dim (a multiple of 4, at most 128), k and v on tokens.
pub fn attention(
    batch: &mut Batch,
    q: (&Tensor, HeadView),
    k: (&Tensor, HeadView),
    v: (&Tensor, HeadView),
    scale: f32,
) -> Result<Tensor> {
    attention_with(batch, q, k, v, scale, None)
}

/// [`attention`] with an explicit plan (`None` = [`Plan::best`]).
pub fn attention_with(
    batch: &mut Batch,
    q: (&Tensor, HeadView),
    k: (&Tensor, HeadView),
    v: (&Tensor, HeadView),
    scale: f32,
    plan: Option<Plan>,
) -> Result<Tensor> {
    let gpu = batch.gpu().clone();
    let ((tq, vq), (tk, vk), (tv, vv)) = (q, k, v);
    vq.check("attention", "q", tq)?;
    vk.check("attention", "k", tk)?;
    vv.check("attention", "v", tv)?;
    for (what, w) in [("k", &vk), ("v", &vv)] {
        if (w.batch, w.heads, w.head_dim) != (vq.batch, vq.heads, vq.head_dim) {
            return Err(bad_shape(format!(
                "{what} view has [batch {}, heads {}, head_dim {}], expected q's [batch {}, heads {}, head_dim {}]",
                w.batch, w.heads, w.head_dim, vq.batch, vq.heads, vq.head_dim
            )));
        }
    }
    if vv.tokens != vk.tokens {
        return Err(bad_shape(format!("v view has {} tokens, expected k's {}", vv.tokens, vk.tokens)));
    }
    let dh = vq.head_dim;
    if dh == 0 || !dh.is_multiple_of(4) || dh > MAX_HEAD_DIM {
        return Err(EngineError::Invalid {
            op: "attention",
            detail: format!("head_dim {dh} must be a positive multiple of 4 and at most {MAX_HEAD_DIM}"),
        });
    }
    if vk.tokens == 0 && vq.tokens > 0 {
        return Err(bad_shape("k and v views have 0 tokens; attention needs at least one key".into()));
    }
    let out = Tensor::empty(&gpu, &[vq.batch, vq.tokens, vq.heads * dh], DType::F32)?;
    if vq.batch == 0 || vq.tokens == 0 || vq.heads == 0 {
        return Ok(out);
    }
    let plan = plan.unwrap_or_else(|| Plan::best(&gpu));
    plan.check(&gpu)?;
    let sg = if plan.subgroup { subgroup_size(&gpu) } else { None };
    let (bq, bk, bv, bo) = (tq.bind_range("q")?, tk.bind_range("k")?, tv.bind_range("v")?, out.bind_range("out")?);
    let (off_q, off_k, off_v) =
        (bq.word_offset as usize + vq.offset, bk.word_offset as usize + vk.offset, bv.word_offset as usize + vv.offset);
    let aligned = [
        off_q,
        vq.batch_stride,
        vq.token_stride,
        vq.head_stride,
        off_k,
        vk.batch_stride,
        vk.token_stride,
        vk.head_stride,
        off_v,
        vv.batch_stride,
        vv.token_stride,
        vv.head_stride,
    ]
    .iter()
    .all(|s| s.is_multiple_of(4));
    let pipe =
        gpu.pipeline_generated(&KERNEL, "main", &defines(&plan, dh, sg, aligned), || generated(&plan, dh, sg))?;
    let p = Params {
        nq: index_u32("attention", "q tokens", vq.tokens)?,
        nk: index_u32("attention", "k tokens", vk.tokens)?,
        heads: index_u32("attention", "heads", vq.heads)?,
        _p0: 0,
        off_q: index_u32("attention", "q offset", off_q)?,
        q_bs: index_u32("attention", "q batch stride", vq.batch_stride)?,
        q_ts: index_u32("attention", "q token stride", vq.token_stride)?,
        q_hs: index_u32("attention", "q head stride", vq.head_stride)?,
        off_k: index_u32("attention", "k offset", off_k)?,
        k_bs: index_u32("attention", "k batch stride", vk.batch_stride)?,
        k_ts: index_u32("attention", "k token stride", vk.token_stride)?,
        k_hs: index_u32("attention", "k head stride", vk.head_stride)?,
        off_v: index_u32("attention", "v offset", off_v)?,
        v_bs: index_u32("attention", "v batch stride", vv.batch_stride)?,
        v_ts: index_u32("attention", "v token stride", vv.token_stride)?,
        v_hs: index_u32("attention", "v head stride", vv.head_stride)?,
        off_o: bo.word_offset,
        scale,
        _p1: 0,
        _p2: 0,
    };
    index_u32("attention", "output elements", out.numel())?;
    let groups = [
        index_u32("attention", "query blocks", vq.tokens.div_ceil((plan.wg * plan.rows) as usize))?,
        p.heads,
        index_u32("attention", "batch", vq.batch)?,
    ];
    batch.dispatch(&pipe, bytes_of(&p), &[("q", tq), ("k", tk), ("v", tv), ("out", &out)], groups)?;
    Ok(out)
}

/// Plain-Rust reference.
pub mod cpu {
    use super::HeadView;

    /// [`super::attention`] on host data (whole tensors plus views), in f64 with the max subtracted.
    pub fn attention(q: (&[f32], &HeadView), k: (&[f32], &HeadView), v: (&[f32], &HeadView), scale: f32) -> Vec<f32> {
        let ((qd, vq), (kd, vk), (vd, vv)) = (q, k, v);
        let (dh, heads, nq, nk) = (vq.head_dim, vq.heads, vq.tokens, vk.tokens);
        let mut out = vec![0.0f32; vq.batch * nq * heads * dh];
        let mut s = vec![0.0f64; nk];
        let mut acc = vec![0.0f64; dh];
        for b in 0..vq.batch {
            for h in 0..heads {
                for i in 0..nq {
                    let qi = vq.index(b, i, h, 0);
                    for (j, sj) in s.iter_mut().enumerate() {
                        let kj = vk.index(b, j, h, 0);
                        *sj = scale as f64 * (0..dh).map(|d| qd[qi + d] as f64 * kd[kj + d] as f64).sum::<f64>();
                    }
                    let m = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    acc.iter_mut().for_each(|a| *a = 0.0);
                    let mut l = 0.0;
                    for (j, &sj) in s.iter().enumerate() {
                        let pj = (sj - m).exp();
                        l += pj;
                        let vj = vv.index(b, j, h, 0);
                        for (d, a) in acc.iter_mut().enumerate() {
                            *a += pj * vd[vj + d] as f64;
                        }
                    }
                    let o = ((b * nq + i) * heads + h) * dh;
                    for d in 0..dh {
                        out[o + d] = (acc[d] / l) as f32;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, gpu, Rng};

    /// The device's two best plans (subgroup and plain) and two odd ones for the generator's corners.
    fn plans(gpu: &Gpu) -> Vec<Plan> {
        let mut p = vec![
            Plan::best_plain(gpu),
            Plan { rows: 3, wg: 16, kb: 5, subgroup: false },
            Plan { rows: 1, wg: 32, kb: 1, subgroup: false },
        ];
        if Plan::best(gpu).subgroup {
            p.push(Plan::best(gpu));
            p.push(Plan { rows: 1, wg: 16, kb: 3, subgroup: true });
        }
        p
    }

    #[test]
    fn attention_self_from_one_qkv_tensor_matches_cpu() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(31);
        let (bsz, n, heads, dh) = (2usize, 7usize, 3usize, 16usize);
        let data = rng.vec(bsz * n * 3 * heads * dh, -2.0, 2.0);
        let t = Tensor::from_f32(&gpu, &[bsz, n, 3 * heads * dh], &data).unwrap();
        let [vq, vk, vv] = [0, 1, 2].map(|w| HeadView::qkv(bsz, n, heads, dh, w));
        let scale = 1.0 / (dh as f32).sqrt();
        let want = cpu::attention((&data, &vq), (&data, &vk), (&data, &vv), scale);
        for plan in plans(&gpu) {
            let mut b = Batch::new(&gpu);
            let o = attention_with(&mut b, (&t, vq), (&t, vk), (&t, vv), scale, Some(plan)).unwrap();
            b.submit();
            assert_eq!(o.shape(), &[bsz, n, heads * dh]);
            assert_close(&format!("self attention {plan:?}"), &o.read_f32().unwrap(), &want, 1e-5, 1e-4);
        }
    }

    #[test]
    fn attention_cross_matches_cpu_for_several_head_dims_and_unaligned_views() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(32);
        let best = [Plan::best(&gpu), Plan::best_plain(&gpu)];
        let sg_small = if best[0].subgroup { Plan { rows: 1, wg: 16, kb: 3, subgroup: true } } else { Plan::PORTABLE };
        let all = plans(&gpu);
        // (batch, q tokens, kv tokens, heads, head_dim, q view offset, plans): offset 1 takes the
        // scalar-load path. Big head dims get few plans: llvmpipe compiles unrolled code slowly.
        type Case<'a> = (usize, usize, usize, usize, usize, usize, &'a [Plan]);
        let cases: &[Case] = &[
            (1, 5, 257, 2, 64, 0, &best),
            (2, 5, 257, 2, 64, 1, &[sg_small]),
            (1, 9, 33, 1, 128, 0, &[sg_small, Plan { rows: 1, wg: 32, kb: 1, subgroup: false }]),
            (2, 3, 17, 2, 8, 0, &all),
            (1, 1, 1, 1, 32, 0, &best),
            (1, 70, 11, 1, 4, 0, &all),
        ];
        for &(bsz, nq, nk, heads, dh, pad, ps) in cases {
            let c = heads * dh;
            let qd = rng.vec(pad + bsz * nq * c, -2.0, 2.0);
            // One spare element: a binding whose length is not a whole number of vec4 words.
            let kvd = rng.vec(bsz * nk * 2 * c + 1, -2.0, 2.0);
            let tq = Tensor::from_f32(&gpu, &[pad + bsz * nq * c], &qd).unwrap();
            let tkv = Tensor::from_f32(&gpu, &[kvd.len()], &kvd).unwrap();
            let vq = HeadView { offset: pad, ..HeadView::contiguous(bsz, nq, heads, dh) };
            let kv = |which: usize| HeadView {
                batch: bsz,
                tokens: nk,
                heads,
                head_dim: dh,
                offset: which * c,
                batch_stride: nk * 2 * c,
                token_stride: 2 * c,
                head_stride: dh,
            };
            let (vk, vv) = (kv(0), kv(1));
            let scale = 1.0 / (dh as f32).sqrt();
            let want = cpu::attention((&qd, &vq), (&kvd, &vk), (&kvd, &vv), scale);
            for &plan in ps {
                let mut b = Batch::new(&gpu);
                let o = attention_with(&mut b, (&tq, vq), (&tkv, vk), (&tkv, vv), scale, Some(plan)).unwrap();
                b.submit();
                let what = format!("cross attention b{bsz} q{nq} kv{nk} h{heads} dh{dh} pad{pad} {plan:?}");
                assert_close(&what, &o.read_f32().unwrap(), &want, 1e-5, 1e-4);
            }
        }
    }

    #[test]
    fn attention_long_sequence_matches_cpu() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(33);
        let (n, dh) = (1029usize, 64usize);
        let data = rng.normal(n * 3 * dh);
        let t = Tensor::from_f32(&gpu, &[1, n, 3 * dh], &data).unwrap();
        let [vq, vk, vv] = [0, 1, 2].map(|w| HeadView::qkv(1, n, 1, dh, w));
        // A large scale makes the softmax peaked, so a wrong running max or rescale shows.
        let scale = 0.5;
        let want = cpu::attention((&data, &vq), (&data, &vk), (&data, &vv), scale);
        let mut ps = vec![Plan::best_plain(&gpu)];
        if Plan::best(&gpu).subgroup {
            ps.push(Plan::best(&gpu));
        }
        for plan in ps {
            let mut b = Batch::new(&gpu);
            let o = attention_with(&mut b, (&t, vq), (&t, vk), (&t, vv), scale, Some(plan)).unwrap();
            b.submit();
            assert_close(&format!("attention n={n} {plan:?}"), &o.read_f32().unwrap(), &want, 1e-5, 1e-4);
        }
    }

    #[test]
    fn attention_refuses_mismatched_views() {
        let (_g, gpu) = gpu();
        let t = Tensor::from_f32(&gpu, &[1, 4, 3 * 2 * 8], &[0.0; 4 * 48]).unwrap();
        let [vq, vk, vv] = [0, 1, 2].map(|w| HeadView::qkv(1, 4, 2, 8, w));
        let mut b = Batch::new(&gpu);
        let e = attention(&mut b, (&t, vq), (&t, HeadView { heads: 1, ..vk }), (&t, vv), 1.0).unwrap_err().to_string();
        assert!(
            e.contains("k view has [batch 1, heads 1, head_dim 8], expected q's [batch 1, heads 2, head_dim 8]"),
            "{e}"
        );
        let e = attention(&mut b, (&t, vq), (&t, vk), (&t, HeadView { tokens: 3, ..vv }), 1.0).unwrap_err().to_string();
        assert!(e.contains("v view has 3 tokens, expected k's 4"), "{e}");
        let e = attention(&mut b, (&t, HeadView { tokens: 5, ..vq }), (&t, vk), (&t, vv), 1.0).unwrap_err().to_string();
        assert!(e.contains("q view") && e.contains("holds 192"), "{e}");
        let odd = [0, 1, 2].map(|w| HeadView::qkv(1, 4, 2, 6, w));
        let e = attention(&mut b, (&t, odd[0]), (&t, odd[1]), (&t, odd[2]), 1.0).unwrap_err().to_string();
        assert!(e.contains("head_dim 6"), "{e}");
        assert!(b.is_empty());
    }

    /// Throughput probe at the DINOv3 ViT-H shape; run with `--ignored --nocapture`.
    #[test]
    #[ignore]
    fn attention_timing_probe() {
        let (_g, gpu) = gpu();
        let (n, heads, dh) = (1029usize, 20usize, 64usize);
        let data = Rng::new(34).vec(n * 3 * heads * dh, -1.0, 1.0);
        let t = Tensor::from_f32(&gpu, &[1, n, 3 * heads * dh], &data).unwrap();
        let [vq, vk, vv] = [0, 1, 2].map(|w| HeadView::qkv(1, n, heads, dh, w));
        let flops = 4.0 * (n * n * dh * heads) as f64;
        let mut ps = plans(&gpu);
        if let Ok(s) = std::env::var("B3D_ATTN_PLANS") {
            // rows,wg,kb,sg;...
            ps = s
                .split(';')
                .map(|p| {
                    let v: Vec<u32> = p.split(',').map(|x| x.parse().unwrap()).collect();
                    Plan { rows: v[0], wg: v[1], kb: v[2], subgroup: v[3] != 0 }
                })
                .collect();
        }
        eprintln!("device: {}", gpu.info());
        let x = Tensor::from_f32(&gpu, &[16384], &Rng::new(1).vec(16384, -0.5, 0.5)).unwrap();
        let peak = |nacc: u32| {
            let mut best = f64::INFINITY;
            for _ in 0..3 {
                let t0 = std::time::Instant::now();
                let mut b = Batch::new(&gpu);
                drop(crate::ops::peak::fma_peak(&mut b, &x, nacc, 1024).unwrap());
                b.submit();
                gpu.sync().unwrap();
                best = best.min(t0.elapsed().as_secs_f64());
            }
            8.0 * nacc as f64 * 1024.0 * 16384.0 / best / 1e9
        };
        for nacc in [4, 8, 16] {
            eprintln!("fma peak vec4x{nacc}: {:.2} GFLOP/s", peak(nacc));
        }
        for plan in ps {
            let run = || {
                let mut b = Batch::new(&gpu);
                drop(attention_with(&mut b, (&t, vq), (&t, vk), (&t, vv), 0.125, Some(plan)).unwrap());
                b.submit();
                gpu.sync().unwrap();
            };
            let t0 = std::time::Instant::now();
            run();
            eprintln!("{plan:?}: first run (with the pipeline build) {:.3} s", t0.elapsed().as_secs_f64());
            let mut best = f64::INFINITY;
            for _ in 0..3 {
                let t0 = std::time::Instant::now();
                run();
                best = best.min(t0.elapsed().as_secs_f64());
            }
            let pk = peak(8);
            eprintln!(
                "{plan:?}: {:.3} s, {:.2} GFLOP/s ({:.0}% of the vec4x8 peak {pk:.2} measured right after)",
                best,
                flops / best / 1e9,
                100.0 * flops / best / 1e9 / pk
            );
        }
    }
}
