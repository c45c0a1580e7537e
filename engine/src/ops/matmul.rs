//! Batched matmul `C = A·Bᵀ` (Linear weights `[out, in]`) and `C = A·B`, with a fused epilogue:
//! bias, activation (ReLU, exact GELU, SiLU), per-channel scale (LayerScale) and residual add.
//!
//! The kernel is a register tile per invocation whose inner product the host writes out as
//! straight-line WGSL (see `shaders/matmul.wgsl`). On adapters whose subgroups are exactly as
//! wide as a workgroup row, a subgroup variant shares the A rows by broadcast instead of loading
//! them in every lane.

use crate::contract::{Contract, WgslStruct};
use std::fmt::Write as _;

use crate::batch::Batch;
use crate::error::{EngineError, Result};
use crate::gpu::Gpu;
use crate::registry::{Defines, Kernel};
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32, ACTIVATIONS};

const KERNEL: Kernel = Kernel {
    name: "matmul",
    source: include_str!("../../../shaders/matmul.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL, ACTIVATIONS],
    unchecked: true,
};

/// Activation applied in the epilogue.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Act {
    /// Identity.
    #[default]
    None,
    /// max(x, 0).
    Relu,
    /// Exact (erf) GELU.
    Gelu,
    /// x·sigmoid(x).
    Silu,
}

impl Act {
    fn expr(self) -> &'static str {
        match self {
            Act::None => "v",
            Act::Relu => "relu(v)",
            Act::Gelu => "gelu(v)",
            Act::Silu => "silu(v)",
        }
    }
}

/// What happens to each output after the inner product: `res + scale ⊙ act(acc + bias)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    /// Per-output-channel bias `[N]`.
    pub bias: Option<&'a Tensor>,
    /// Activation.
    pub act: Act,
    /// Per-output-channel scale `[N]` (LayerScale gamma).
    pub scale: Option<&'a Tensor>,
    /// Tensor of the output's shape added at the end.
    pub residual: Option<&'a Tensor>,
}

/// Memory layout of the B operand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Layout {
    /// B is `[N, K]` (a Linear weight): C = A·Bᵀ.
    Bt,
    /// B is `[K, N]`: C = A·B.
    Nn,
}

/// Register-tile configuration of the kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Tile {
    /// Output rows per invocation.
    pub tm: u32,
    /// Output columns per invocation.
    pub tn: u32,
    /// Workgroup width (invocations along N).
    pub wgx: u32,
    /// Workgroup height (invocations along M).
    pub wgy: u32,
    /// Share A rows across a subgroup by broadcast (needs subgroup size == `wgx`).
    pub subgroup: bool,
}

impl Tile {
    /// Plain register tile, works everywhere (WebGPU default limits).
    pub const PORTABLE: Tile = Tile { tm: 8, tn: 8, wgx: 8, wgy: 8, subgroup: false };

    /// The fastest tile this device supports.
    pub fn best(gpu: &Gpu) -> Tile {
        let f = gpu.features();
        if f.subgroups && f.subgroup_min_size == 8 && f.subgroup_max_size == 8 {
            // Measured on lavapipe (benches/RESULTS.md): 16×8 and 24×8 lead; 16×8 compiles faster.
            Tile { tm: 16, tn: 8, wgx: 8, wgy: 8, subgroup: true }
        } else {
            Tile::PORTABLE
        }
    }

    fn check(&self, gpu: &Gpu) -> Result<()> {
        let inv = self.wgx * self.wgy;
        let bad = |d: String| Err(EngineError::Invalid { op: "matmul", detail: d });
        if inv == 0
            || inv > gpu.limits().max_compute_invocations_per_workgroup
            || self.tm == 0
            || self.tn == 0
            || self.tm * self.tn > 256
        {
            return bad(format!("tile {self:?} is outside the device's workgroup limits"));
        }
        if self.subgroup {
            let f = gpu.features();
            if !f.subgroups {
                return Err(EngineError::MissingFeature {
                    kernel: "matmul",
                    feature: "subgroups",
                    adapter: gpu.info().name.clone(),
                });
            }
            if f.subgroup_min_size != self.wgx || f.subgroup_max_size != self.wgx || !self.tm.is_multiple_of(self.wgx) {
                return bad(format!(
                    "subgroup tile {self:?} needs subgroups of exactly {} lanes and tm a multiple of it (device: {}..{})",
                    self.wgx, f.subgroup_min_size, f.subgroup_max_size
                ));
            }
        }
        Ok(())
    }
}

crate::gpu_struct! {
    struct Params {
        m: u32,
        n: u32,
        k: u32,
        k4: u32,
        off_a: u32,
        off_b: u32,
        off_c: u32,
        off_bias: u32,
        off_scale: u32,
        off_res: u32,
        stride_a: u32,
        stride_b: u32,
        stride_c: u32,
        _p0: u32,
        _p1: u32,
        _p2: u32,
    }
}

/// The unrolled inner product for one tile: declarations, a 4-wide k step, a 1-wide k step, stores.
fn generate(t: &Tile, layout: Layout) -> [String; 4] {
    let (tm, tn, s) = (t.tm, t.tn, t.wgx);
    let mut decl = String::new();
    let mut body4 = String::new();
    let mut body1 = String::new();
    let mut store = String::new();
    if t.subgroup {
        for j in 0..tm / s {
            let _ = writeln!(decl, "    let rs{j} = min(m0 + {}u + lane, mlast) * ck + a_base;", j * s);
        }
    } else {
        for r in 0..tm {
            let _ = writeln!(decl, "    let ra{r} = min(m0 + {r}u, mlast) * ck + a_base;");
        }
    }
    for c in 0..tn {
        match layout {
            Layout::Bt => {
                let _ = writeln!(decl, "    let rb{c} = min(n0 + {c}u, nlast) * ck + b_base;");
            }
            Layout::Nn => {
                let _ = writeln!(decl, "    let cb{c} = min(n0 + {c}u, nlast) + b_base;");
            }
        }
    }
    for r in 0..tm {
        for c in 0..tn {
            let _ = writeln!(decl, "    var acc{r}_{c} = 0.0;");
        }
    }
    // A operand: 4-wide and 1-wide.
    if t.subgroup {
        for j in 0..tm / s {
            let _ = writeln!(body4, "        let s{j} = aload4(rs{j} + k);");
            let _ = writeln!(body1, "        let s{j} = aload(rs{j} + k);");
        }
        for r in 0..tm {
            let _ = writeln!(body4, "        let a{r} = subgroupBroadcast(s{}, {}u);", r / s, r % s);
            let _ = writeln!(body1, "        let a{r} = subgroupBroadcast(s{}, {}u);", r / s, r % s);
        }
    } else {
        for r in 0..tm {
            let _ = writeln!(body4, "        let a{r} = aload4(ra{r} + k);");
            let _ = writeln!(body1, "        let a{r} = aload(ra{r} + k);");
        }
    }
    // B operand and the FMAs.
    match layout {
        Layout::Bt => {
            for c in 0..tn {
                let _ = writeln!(body4, "        let b{c} = bload4(rb{c} + k);");
                let _ = writeln!(body1, "        let b{c} = bload(rb{c} + k);");
            }
            for r in 0..tm {
                for c in 0..tn {
                    let _ = writeln!(body4, "        acc{r}_{c} += dot(a{r}, b{c});");
                    let _ = writeln!(body1, "        acc{r}_{c} = fma(a{r}, b{c}, acc{r}_{c});");
                }
            }
        }
        Layout::Nn => {
            for c in 0..tn {
                let _ = writeln!(body1, "        let b{c} = bload(k * p.n + cb{c});");
                let _ = writeln!(body4, "        let b{c} = vec4<f32>(bload(k * p.n + cb{c}), bload((k + 1u) * p.n + cb{c}), bload((k + 2u) * p.n + cb{c}), bload((k + 3u) * p.n + cb{c}));");
            }
            for r in 0..tm {
                for c in 0..tn {
                    let _ = writeln!(body4, "        acc{r}_{c} += dot(a{r}, b{c});");
                    let _ = writeln!(body1, "        acc{r}_{c} = fma(a{r}, b{c}, acc{r}_{c});");
                }
            }
        }
    }
    for r in 0..tm {
        for c in 0..tn {
            let _ = writeln!(store, "    epilogue(batch, m0 + {r}u, n0 + {c}u, acc{r}_{c});");
        }
    }
    [decl, body4, body1, store]
}

/// The generated WGSL values; only built when the pipeline is not cached yet.
fn generated(tile: &Tile, layout: Layout) -> Defines {
    let [decl, body4, body1, store] = generate(tile, layout);
    vec![("DECL", decl), ("BODY4", body4), ("BODY1", body1), ("STORE", store)]
}

/// The values that identify one build (tile, layout and epilogue decide the generated code).
/// `present` says which of bias, scale and residual the epilogue reads.
fn defines(tile: &Tile, layout: Layout, b_f16: bool, vec4: bool, act: Act, present: [bool; 3]) -> Defines {
    let mut d: Defines = vec![
        ("TM", tile.tm.to_string()),
        ("TN", tile.tn.to_string()),
        ("WGX", tile.wgx.to_string()),
        ("WGY", tile.wgy.to_string()),
        ("WG", (tile.wgx * tile.wgy).to_string()),
        ("ACT", act.expr().to_string()),
        ("SUBGROUP", (tile.subgroup as u32).to_string()),
        ("B_F16", (b_f16 as u32).to_string()),
        ("VEC4", (vec4 as u32).to_string()),
        ("LAYOUT", format!("{layout:?}")),
    ];
    let mut next = 4;
    for ((name, bind), present) in
        [("HAS_BIAS", "BIND_BIAS"), ("HAS_SCALE", "BIND_SCALE"), ("HAS_RES", "BIND_RES")].into_iter().zip(present)
    {
        d.push((name, (present as u32).to_string()));
        if present {
            d.push((bind, next.to_string()));
            next += 1;
        }
    }
    d
}

/// The tiles the host picks (portable, the lavapipe subgroup tile, the MHR small-batch tiles)
/// with both layouts, f32 and f16 B, scalar and vec4 loads; every activation and epilogue
/// combination on the portable tile.
pub(crate) fn contract() -> Contract {
    let tiles = [
        Tile::PORTABLE,
        Tile { tm: 16, tn: 8, wgx: 8, wgy: 8, subgroup: true },
        Tile { tm: 3, tn: 4, wgx: 64, wgy: 1, subgroup: false },
        Tile { tm: 4, tn: 5, wgx: 1, wgy: 64, subgroup: false },
    ];
    let acts = [Act::None, Act::Relu, Act::Gelu, Act::Silu];
    let mut builds = Vec::new();
    let mut add = |tile: &Tile, layout, b_f16, vec4, act, present| {
        let mut d = defines(tile, layout, b_f16, vec4, act, present);
        d.extend(generated(tile, layout));
        builds.push(d);
    };
    for tile in &tiles {
        for layout in [Layout::Bt, Layout::Nn] {
            for b_f16 in [false, true] {
                for vec4 in [false, true] {
                    add(tile, layout, b_f16, vec4, Act::None, [false; 3]);
                    add(tile, layout, b_f16, vec4, Act::Gelu, [true; 3]);
                }
            }
        }
    }
    for act in acts {
        for mask in 0..8 {
            add(&Tile::PORTABLE, Layout::Bt, false, true, act, [mask & 1 != 0, mask & 2 != 0, mask & 4 != 0]);
        }
    }
    Contract { kernel: KERNEL, entries: vec!["main"], builds, structs: vec![Params::layout()] }
}

fn bad_shape(detail: String) -> EngineError {
    EngineError::Shape { op: "matmul", detail }
}

/// `[batch, rows, cols]` of a rank-2 or rank-3 operand.
fn as3(t: &Tensor, what: &str) -> Result<(usize, usize, usize)> {
    match *t.shape() {
        [r, c] => Ok((1, r, c)),
        [b, r, c] => Ok((b, r, c)),
        ref s => Err(bad_shape(format!("{what} must be rank 2 or 3, got {s:?}"))),
    }
}

/// `x · wᵀ` for a Linear weight `w: [N, K]` (f32 or packed f16); `x: [..., K]` → `[..., N]`.
pub fn linear(batch: &mut Batch, x: &Tensor, w: &Tensor, ep: Epilogue) -> Result<Tensor> {
    let k = *x.shape().last().ok_or_else(|| bad_shape("x is a scalar".into()))?;
    let m = x.numel() / k.max(1);
    let x2 = x.reshape(&[m, k])?;
    let mut out_shape = x.shape().to_vec();
    let n = *w.shape().first().ok_or_else(|| bad_shape("w is a scalar".into()))?;
    *out_shape.last_mut().expect("x has rank >= 1") = n;
    let res2 = match ep.residual {
        Some(r) => {
            r.expect_shape("linear", "residual", &out_shape)?;
            Some(r.reshape(&[m, n])?)
        }
        None => None,
    };
    let ep2 = Epilogue { residual: res2.as_ref(), ..ep };
    let out = matmul_with(batch, &x2, w, Layout::Bt, ep2, None)?;
    out.reshape(&out_shape)
}

/// `a · b` with `a: [B?, M, K]`, `b: [B? or 1, K, N]`.
pub fn matmul(batch: &mut Batch, a: &Tensor, b: &Tensor, ep: Epilogue) -> Result<Tensor> {
    matmul_with(batch, a, b, Layout::Nn, ep, None)
}

/// The general entry: any layout, any tile (`None` = [`Tile::best`]). Splits along M when an
/// operand exceeds one storage binding; refuses (with sizes) what cannot be split.
pub fn matmul_with(
    batch: &mut Batch,
    a: &Tensor,
    b: &Tensor,
    layout: Layout,
    ep: Epilogue,
    tile: Option<Tile>,
) -> Result<Tensor> {
    let gpu = batch.gpu().clone();
    a.expect_dtype("matmul", "A", DType::F32)?;
    if b.dtype() == DType::U32 {
        return Err(EngineError::DType { op: "matmul", what: "B", got: b.dtype(), expected: "F32 or F16Packed" });
    }
    let (ba, m, k) = as3(a, "A")?;
    let (bb, r1, r2) = as3(b, "B")?;
    let (kb, n) = match layout {
        Layout::Bt => (r2, r1),
        Layout::Nn => (r1, r2),
    };
    if kb != k {
        return Err(bad_shape(format!(
            "A {:?} and B {:?} ({layout:?}) disagree on K ({k} vs {kb})",
            a.shape(),
            b.shape()
        )));
    }
    if bb != 1 && bb != ba {
        return Err(bad_shape(format!("B batch {bb} must be 1 or A's batch {ba}")));
    }
    let out_shape: Vec<usize> = if a.shape().len() == 3 { vec![ba, m, n] } else { vec![m, n] };
    for (what, t) in [("bias", ep.bias), ("scale", ep.scale)] {
        if let Some(t) = t {
            t.expect_dtype("matmul", "epilogue vector", DType::F32)?;
            t.expect_shape("matmul", what, &[n])?;
        }
    }
    if let Some(r) = ep.residual {
        r.expect_dtype("matmul", "residual", DType::F32)?;
        r.expect_shape("matmul", "residual", &out_shape)?;
    }
    let out = Tensor::empty(&gpu, &out_shape, DType::F32)?;
    if m == 0 || n == 0 || ba == 0 {
        return Ok(out);
    }
    let tile = tile.unwrap_or_else(|| Tile::best(&gpu));
    tile.check(&gpu)?;
    // B is shared by every row chunk, so it has to fit one binding as it is.
    b.bind_range("B")?;
    // Row chunks so that A, C and the residual each fit one binding (multiples of 64 rows keep
    // every chunk start aligned to 256 bytes).
    let limit = gpu.max_binding();
    let row_bytes = 4 * k.max(n) as u64;
    let whole = ba as u64 * m as u64 * row_bytes;
    let chunk = if whole <= limit {
        m
    } else if ba == 1 {
        let rows = (limit / row_bytes) as usize / 64 * 64;
        if rows == 0 {
            return Err(EngineError::TooLarge {
                what: format!("matmul row of {} floats", k.max(n)),
                bytes: row_bytes * 64,
                limit,
                kind: "storage binding",
            });
        }
        rows
    } else {
        return Err(EngineError::TooLarge {
            what: format!("batched matmul operand {:?}", a.shape()),
            bytes: whole,
            limit,
            kind: "storage binding",
        });
    };
    let b_f16 = b.dtype() == DType::F16Packed;
    // vec4 words need every row start on a 4-element boundary. Binding offsets are multiples of
    // a power-of-two alignment and row chunks start at multiples of 64 rows, so the element
    // offsets decide it.
    let vec4 = k.is_multiple_of(4) && a.offset().is_multiple_of(4) && b.offset().is_multiple_of(4);
    let present = [ep.bias.is_some(), ep.scale.is_some(), ep.residual.is_some()];
    let pipe =
        gpu.pipeline_generated(&KERNEL, "main", &defines(&tile, layout, b_f16, vec4, ep.act, present), || {
            generated(&tile, layout)
        })?;
    let mut start = 0;
    while start < m {
        let rows = chunk.min(m - start);
        let (av, cv, rv) = if chunk == m {
            (a.clone(), out.clone(), ep.residual.cloned())
        } else {
            let a2 = a.reshape(&[m, k])?.narrow(start, rows)?;
            let c2 = out.reshape(&[m, n])?.narrow(start, rows)?;
            let r2 = match ep.residual {
                Some(r) => Some(r.reshape(&[m, n])?.narrow(start, rows)?),
                None => None,
            };
            (a2, c2, r2)
        };
        let mut tensors: Vec<(&str, &Tensor)> = vec![("A", &av), ("B", b), ("C", &cv)];
        if let Some(t) = ep.bias {
            tensors.push(("bias", t));
        }
        if let Some(t) = ep.scale {
            tensors.push(("scale", t));
        }
        if let Some(t) = rv.as_ref() {
            tensors.push(("residual", t));
        }
        let word = |t: Option<&Tensor>, what: &str| -> Result<u32> {
            Ok(match t {
                Some(t) => t.bind_range(what)?.word_offset,
                None => 0,
            })
        };
        let b_word =
            b.bind_range("B")?.word_offset * if b_f16 { 2 } else { 1 } + (b.offset() % 2) as u32 * b_f16 as u32;
        let p = Params {
            m: index_u32("matmul", "M", rows)?,
            n: index_u32("matmul", "N", n)?,
            k: index_u32("matmul", "K", k)?,
            k4: index_u32("matmul", "K", k / 4 * 4)?,
            off_a: av.bind_range("A")?.word_offset,
            off_b: b_word,
            off_c: cv.bind_range("C")?.word_offset,
            off_bias: word(ep.bias, "bias")?,
            off_scale: word(ep.scale, "scale")?,
            off_res: word(rv.as_ref(), "residual")?,
            stride_a: index_u32("matmul", "A batch stride", if ba > 1 { m * k } else { 0 })?,
            stride_b: index_u32("matmul", "B batch stride", if bb > 1 { n * k } else { 0 })?,
            stride_c: index_u32("matmul", "C batch stride", if ba > 1 { m * n } else { 0 })?,
            _p0: 0,
            _p1: 0,
            _p2: 0,
        };
        let gx = n.div_ceil((tile.tn * tile.wgx) as usize);
        let gy = rows.div_ceil((tile.tm * tile.wgy) as usize);
        batch.dispatch(
            &pipe,
            bytes_of(&p),
            &tensors,
            [index_u32("matmul", "grid x", gx)?, index_u32("matmul", "grid y", gy)?, index_u32("matmul", "batch", ba)?],
        )?;
        start += rows;
    }
    Ok(out)
}

/// Plain-Rust reference.
pub mod cpu {
    use super::{Act, Layout};
    use crate::ops::elementwise::cpu::{gelu, silu};

    /// Reference epilogue operands (host slices).
    #[derive(Clone, Copy, Default)]
    pub struct Epilogue<'a> {
        /// `[N]` bias.
        pub bias: Option<&'a [f32]>,
        /// Activation.
        pub act: Act,
        /// `[N]` scale.
        pub scale: Option<&'a [f32]>,
        /// Residual of the output's shape.
        pub residual: Option<&'a [f32]>,
    }

    /// `C[b] = res + scale ⊙ act(A[b]·op(B[b]) + bias)`, accumulated in f64.
    #[allow(clippy::too_many_arguments)]
    pub fn matmul(
        a: &[f32],
        b: &[f32],
        batch: usize,
        b_batched: bool,
        m: usize,
        k: usize,
        n: usize,
        layout: Layout,
        ep: Epilogue,
    ) -> Vec<f32> {
        let mut c = vec![0.0f32; batch * m * n];
        for bi in 0..batch {
            let ab = &a[bi * m * k..];
            let bb = if b_batched { &b[bi * n * k..] } else { b };
            for i in 0..m {
                for j in 0..n {
                    let mut s = 0.0f64;
                    for kk in 0..k {
                        let bv = match layout {
                            Layout::Bt => bb[j * k + kk],
                            Layout::Nn => bb[kk * n + j],
                        };
                        s += ab[i * k + kk] as f64 * bv as f64;
                    }
                    let mut v = s as f32;
                    if let Some(bias) = ep.bias {
                        v += bias[j];
                    }
                    v = match ep.act {
                        Act::None => v,
                        Act::Relu => v.max(0.0),
                        Act::Gelu => gelu(v),
                        Act::Silu => silu(v),
                    };
                    if let Some(sc) = ep.scale {
                        v *= sc[j];
                    }
                    let e = bi * m * n + i * n + j;
                    if let Some(r) = ep.residual {
                        v += r[e];
                    }
                    c[e] = v;
                }
            }
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, gpu, Rng};

    fn tiles(gpu: &Gpu) -> Vec<Tile> {
        let mut t = vec![
            Tile::PORTABLE,
            Tile { tm: 4, tn: 4, wgx: 16, wgy: 16, subgroup: false },
            Tile { tm: 1, tn: 1, wgx: 64, wgy: 1, subgroup: false },
        ];
        let best = Tile::best(gpu);
        if best.subgroup {
            t.push(best);
            t.push(Tile { tm: 8, tn: 4, wgx: 8, wgy: 2, subgroup: true });
        }
        t
    }

    #[test]
    fn linear_matches_cpu_at_awkward_sizes_for_every_tile() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(11);
        for tile in tiles(&gpu) {
            for &(m, k, n) in &[(1usize, 1usize, 1usize), (7, 5, 3), (33, 257, 19), (1029, 7, 9), (5, 64, 130)] {
                let a = rng.vec(m * k, -1.0, 1.0);
                let w = rng.vec(n * k, -1.0, 1.0);
                let ta = Tensor::from_f32(&gpu, &[m, k], &a).unwrap();
                let tw = Tensor::from_f32(&gpu, &[n, k], &w).unwrap();
                let mut b = Batch::new(&gpu);
                let c = matmul_with(&mut b, &ta, &tw, Layout::Bt, Epilogue::default(), Some(tile)).unwrap();
                b.submit();
                let want = cpu::matmul(&a, &w, 1, false, m, k, n, Layout::Bt, Default::default());
                assert_close(&format!("A·Bᵀ {m}x{k}x{n} {tile:?}"), &c.read_f32().unwrap(), &want, 1e-5, 1e-4);
            }
        }
    }

    #[test]
    fn batched_nn_with_full_epilogue_matches_cpu() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(12);
        for tile in tiles(&gpu) {
            for &(batch, m, k, n, b_batched) in
                &[(3usize, 7usize, 13usize, 5usize, true), (2, 65, 33, 17, false), (1, 1, 257, 1, false)]
            {
                let a = rng.vec(batch * m * k, -1.0, 1.0);
                let bm = rng.vec(if b_batched { batch } else { 1 } * k * n, -1.0, 1.0);
                let bias = rng.vec(n, -1.0, 1.0);
                let scale = rng.vec(n, -2.0, 2.0);
                let res = rng.vec(batch * m * n, -1.0, 1.0);
                let ta = Tensor::from_f32(&gpu, &[batch, m, k], &a).unwrap();
                let tb = Tensor::from_f32(&gpu, &[if b_batched { batch } else { 1 }, k, n], &bm).unwrap();
                let tbias = Tensor::from_f32(&gpu, &[n], &bias).unwrap();
                let tscale = Tensor::from_f32(&gpu, &[n], &scale).unwrap();
                let tres = Tensor::from_f32(&gpu, &[batch, m, n], &res).unwrap();
                for act in [Act::None, Act::Relu, Act::Gelu, Act::Silu] {
                    let mut b = Batch::new(&gpu);
                    let ep = Epilogue { bias: Some(&tbias), act, scale: Some(&tscale), residual: Some(&tres) };
                    let c = matmul_with(&mut b, &ta, &tb, Layout::Nn, ep, Some(tile)).unwrap();
                    b.submit();
                    let cep = cpu::Epilogue { bias: Some(&bias), act, scale: Some(&scale), residual: Some(&res) };
                    let want = cpu::matmul(&a, &bm, batch, b_batched, m, k, n, Layout::Nn, cep);
                    assert_close(
                        &format!("A·B {batch}x{m}x{k}x{n} {act:?} {tile:?}"),
                        &c.read_f32().unwrap(),
                        &want,
                        1e-5,
                        1e-4,
                    );
                }
            }
        }
    }

    #[test]
    fn f16_weights_match_cpu_on_the_rounded_values() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(13);
        for &(m, k, n) in &[(7usize, 9usize, 5usize), (65, 64, 33)] {
            let a = rng.vec(m * k, -1.0, 1.0);
            let w = rng.vec(n * k, -1.0, 1.0);
            let wr: Vec<f32> = w.iter().map(|&v| half::f16::from_f32(v).to_f32()).collect();
            let ta = Tensor::from_f32(&gpu, &[m, k], &a).unwrap();
            let tw = Tensor::from_f32_as_f16(&gpu, &[n, k], &w).unwrap();
            let mut b = Batch::new(&gpu);
            let c = linear(&mut b, &ta, &tw, Epilogue::default()).unwrap();
            b.submit();
            let want = cpu::matmul(&a, &wr, 1, false, m, k, n, Layout::Bt, Default::default());
            assert_close(&format!("f16 linear {m}x{k}x{n}"), &c.read_f32().unwrap(), &want, 1e-5, 1e-4);
        }
    }

    #[test]
    fn linear_keeps_leading_axes_and_checks_shapes() {
        let (_g, gpu) = gpu();
        let x = Tensor::from_f32(&gpu, &[2, 3, 4], &[0.5; 24]).unwrap();
        let w = Tensor::from_f32(&gpu, &[5, 4], &[1.0; 20]).unwrap();
        let mut b = Batch::new(&gpu);
        let y = linear(&mut b, &x, &w, Epilogue::default()).unwrap();
        b.submit();
        assert_eq!(y.shape(), &[2, 3, 5]);
        assert_close("ones", &y.read_f32().unwrap(), &[2.0; 30], 1e-6, 0.0);
        let bad = Tensor::from_f32(&gpu, &[5, 3], &[1.0; 15]).unwrap();
        let mut b = Batch::new(&gpu);
        let e = linear(&mut b, &x, &bad, Epilogue::default()).unwrap_err().to_string();
        assert!(e.contains("disagree on K"), "{e}");
    }
}
