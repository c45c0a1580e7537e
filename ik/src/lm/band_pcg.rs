//! Block-Jacobi preconditioned conjugate gradients on the GPU (f32) for batches of
//! block-pentadiagonal SPD systems: the linear solve of the sequence refinement's Gauss–Newton
//! step ([`super::temporal`], `B Δ = [−g | C]`), for many sequences or windows at once.
//! Kernel: `shaders/band_pcg.wgsl`; CPU reference of the same algorithm: [`reference`] (f64).
//!
//! Each system has blocks of one common size p, any number of frames and right-hand-side
//! columns; every column is its own CG. The preconditioner is `M⁻¹ = D⁻¹ + T⁻¹`: D the block
//! diagonal (each frame's p × p block, inverted on the host from an f64 Cholesky) and T the
//! band's diagonal entries, i.e. each coordinate's own banded matrix over time (factored on the
//! host, solved on the device by one invocation per column, system and row). D alone is exact
//! for frames that do not interact, T alone for coordinates that do not; the temporal prior at
//! 100 Hz makes the first fail (docs/fit.md, GPU path). The host records a fixed number of
//! iterations into one submission: per iteration `Q = A·P` (one invocation per column, frame and
//! four rows), `⟨P,Q⟩` per frame then per system, `α`, `X += αP`, `R −= αQ`, `Z = M⁻¹R`,
//! `⟨R,Z⟩`, `β`, `P = Z + βP`. α and β live in a small device buffer, so no iteration waits for the host. A
//! column whose `⟨r,z⟩` fell below [`STOP`] of its start, or whose denominators are not
//! positive, stops moving (α = β = 0) instead of dividing by round-off. See docs/fit.md
//! ("Temporal refinement", GPU path).

// The browser build keeps the systems and the CPU reference (the refinement shares them); the
// device solve, with its blocking read-backs, is native only.
#![cfg_attr(target_arch = "wasm32", allow(dead_code, unused_imports))]
// Blocks are walked by index over several arrays at once (rows, columns, frames).
#![allow(clippy::needless_range_loop)]

use b3d_engine::batch::{grid, Batch};
use b3d_engine::contract::{Contract, WgslStruct};
use b3d_engine::registry::Kernel;
use b3d_engine::{EngineError, Gpu, Tensor};

const KERNEL: Kernel = Kernel {
    name: "band_pcg",
    source: include_str!("../../../shaders/band_pcg.wgsl"),
    includes: &[PCG_WGSL, <PcgParams as WgslStruct>::WGSL],
    unchecked: false,
};

b3d_engine::wgsl_consts! {
    /// The numbers this module and `shaders/band_pcg.wgsl` share, as WGSL constants.
    PCG_WGSL;
    /// Invocations per workgroup.
    WG: u32 = 64;
    /// Words per (column, system) in the scalar buffer: ⟨r,z⟩, its start, α, β.
    STATS: u32 = 4;
    /// A column stops once ⟨r,z⟩ is below this fraction of its start (f32 resolves about
    /// 1e-7 of a residual, so 1e-12 of its square is round-off).
    pub STOP: f32 = 1e-12;
    /// Denominators at or below this count as zero (above f32's subnormals).
    pub TINY: f32 = 1e-30;
    /// Reduce mode: start (⟨r,z⟩ of the initial residual, β = 0).
    MODE_START: u32 = 0;
    /// Reduce mode: α = ⟨r,z⟩ / ⟨p,Ap⟩.
    MODE_ALPHA: u32 = 1;
    /// Reduce mode: β = ⟨r,z⟩ₙₑᵥᵥ / ⟨r,z⟩, then ⟨r,z⟩ = the new one.
    MODE_BETA: u32 = 2;
    /// Vector slot of the solution.
    SLOT_X: u32 = 0;
    /// Vector slot of the residual.
    SLOT_R: u32 = 1;
    /// Vector slot of the preconditioned residual.
    SLOT_Z: u32 = 2;
    /// Vector slot of the search direction.
    SLOT_P: u32 = 3;
    /// Vector slot of A times the direction.
    SLOT_Q: u32 = 4;
}

/// Vector slots in the `vecs` buffer.
const SLOTS: usize = 5;

/// Most frames one system may have: the per-system reduction and the temporal preconditioner
/// (two passes) loop over them in one invocation, well inside llvmpipe's 65 535-iteration cap (docs/kernels.md).
pub const MAX_FRAMES: usize = 16384;

b3d_engine::gpu_struct! {
    struct PcgParams {
        frames: u32,
        systems: u32,
        cols: u32,
        q4: u32,
        n: u32,
        va: u32,
        vb: u32,
        mode: u32,
        off_band: u32,
        off_minv: u32,
        off_tab: u32,
        off_vec: u32,
        off_scal: u32,
        off_tchol: u32,
        _p1: u32,
        _p2: u32,
    }
}

const ENTRIES: [&str; 7] = ["matvec", "dot_frames", "reduce", "axpy", "precond", "direction", "temporal"];

/// The kernel, its entry points, build and struct, for the crate's contract test.
pub fn contract() -> Contract {
    Contract { kernel: KERNEL, entries: ENTRIES.to_vec(), builds: vec![Vec::new()], structs: vec![PcgParams::layout()] }
}

/// Errors of the batched PCG.
#[derive(Debug, thiserror::Error)]
pub enum BandPcgError {
    /// A system's arrays do not have the sizes its `p` and frame count imply.
    #[error("band PCG: system {system}: {what} has {got} entries, expected {expected}")]
    Shape {
        /// The system (index in the batch).
        system: usize,
        /// Which array.
        what: String,
        /// Its length.
        got: usize,
        /// The length expected.
        expected: usize,
    },
    /// One system's device arrays alone exceed one storage binding of this device.
    #[error("band PCG: system {system} ({frames} frames, p = {p}, {cols} columns) needs {bytes} bytes for {what}, more than the device's {limit}-byte storage binding")]
    TooLarge {
        /// The system.
        system: usize,
        /// Its frames.
        frames: usize,
        /// Its block size.
        p: usize,
        /// Its right-hand sides.
        cols: usize,
        /// Which array.
        what: &'static str,
        /// Bytes needed.
        bytes: u64,
        /// The device limit.
        limit: u64,
    },
    /// The device refused or failed.
    #[error(transparent)]
    Engine(#[from] EngineError),
}

/// Vectors of one system by column, frame and row (right-hand sides, solutions).
pub type Columns = Vec<Vec<Vec<f64>>>;

/// One block-pentadiagonal SPD system with its right-hand sides.
#[derive(Debug, Clone, PartialEq)]
pub struct BandSystem {
    /// Block size.
    pub p: usize,
    /// Per frame t the blocks (t,t), (t,t−1), (t,t−2), each p × p row-major; the (t,t) block is
    /// read from its lower triangle (as the banded Cholesky does), blocks reaching before frame
    /// 0 are ignored. The layout of `ik/src/lm/temporal.rs`.
    pub band: Vec<[Vec<f64>; 3]>,
    /// Right-hand sides: column, frame, p.
    pub rhs: Columns,
}

impl BandSystem {
    fn frames(&self) -> usize {
        self.band.len()
    }

    fn check(&self, system: usize, p: usize) -> Result<(), BandPcgError> {
        let shape = |what: String, got: usize, expected: usize| {
            if got == expected {
                Ok(())
            } else {
                Err(BandPcgError::Shape { system, what, got, expected })
            }
        };
        shape("block size p (common to the batch)".into(), self.p, p)?;
        shape("frames".into(), self.band.len().min(MAX_FRAMES), self.band.len())?;
        for (t, b) in self.band.iter().enumerate() {
            for k in 0..3 {
                shape(format!("band[{t}][{k}]"), b[k].len(), p * p)?;
            }
        }
        for (c, col) in self.rhs.iter().enumerate() {
            shape(format!("rhs[{c}] frames"), col.len(), self.frames())?;
            for (t, v) in col.iter().enumerate() {
                shape(format!("rhs[{c}][{t}]"), v.len(), p)?;
            }
        }
        Ok(())
    }

    /// The (i, j) entry of block (t, t−k) for k ∈ −2..=2 (symmetric), 0 outside the band.
    fn entry(&self, t: usize, k: isize, i: usize, j: usize) -> f64 {
        let p = self.p;
        match k {
            0 => {
                let (a, b) = if j <= i { (i, j) } else { (j, i) };
                self.band[t][0][a * p + b]
            }
            1 | 2 => {
                let k = k as usize;
                if t >= k {
                    self.band[t][k][i * p + j]
                } else {
                    0.0
                }
            }
            _ => {
                let k = (-k) as usize;
                if t + k < self.frames() {
                    self.band[t + k][k][j * p + i]
                } else {
                    0.0
                }
            }
        }
    }

    /// Per frame the inverse of its diagonal block (p × p row-major), from an f64 Cholesky; a
    /// block that is not SPD falls back to the inverse of its diagonal (|d| ≥ 1e-30).
    pub fn block_inverses(&self) -> Vec<Vec<f64>> {
        let p = self.p;
        (0..self.frames())
            .map(|t| {
                let a: Vec<f64> = (0..p * p).map(|x| self.entry(t, 0, x / p, x % p)).collect();
                spd_inverse(&a, p).unwrap_or_else(|| {
                    let mut inv = vec![0.0; p * p];
                    for i in 0..p {
                        inv[i * p + i] = 1.0 / a[i * p + i].abs().max(1e-30);
                    }
                    inv
                })
            })
            .collect()
    }

    /// Per frame and row the scalar banded Cholesky factor `[l(t,t), l(t,t−1), l(t,t−2)]` of that
    /// row's coordinate over time (the band's diagonal entries, an SPD principal submatrix); a
    /// row whose factorisation breaks down gets its diagonal's square root alone.
    pub fn temporal_factors(&self) -> Vec<Vec<[f64; 3]>> {
        let (p, nf) = (self.p, self.frames());
        let mut out = vec![vec![[1.0, 0.0, 0.0]; p]; nf];
        for i in 0..p {
            let a = |t: usize, k: usize| self.band[t][k][i * p + i];
            let mut ok = true;
            for t in 0..nf {
                let l2 = if t >= 2 { a(t, 2) / out[t - 2][i][0] } else { 0.0 };
                let l1 = if t >= 1 { (a(t, 1) - l2 * out[t - 1][i][1]) / out[t - 1][i][0] } else { 0.0 };
                let d = a(t, 0) - l1 * l1 - l2 * l2;
                if !(d > 0.0 && d.is_finite()) {
                    ok = false;
                    break;
                }
                out[t][i] = [d.sqrt(), l1, l2];
            }
            if !ok {
                for t in 0..nf {
                    out[t][i] = [a(t, 0).abs().max(1e-30).sqrt(), 0.0, 0.0];
                }
            }
        }
        out
    }

    /// `A x` (x per frame p numbers), f64.
    pub fn apply(&self, x: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let (p, nf) = (self.p, self.frames());
        (0..nf)
            .map(|t| {
                (0..p)
                    .map(|i| {
                        let mut s = 0.0;
                        for k in -2isize..=2 {
                            let u = t as isize - k;
                            if u < 0 || u >= nf as isize {
                                continue;
                            }
                            for j in 0..p {
                                s += self.entry(t, k, i, j) * x[u as usize][j];
                            }
                        }
                        s
                    })
                    .collect()
            })
            .collect()
    }
}

/// Inverse of the n × n SPD `a` (lower triangle read) via Cholesky; `None` if not SPD.
fn spd_inverse(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let l = crate::lm::cpu::cholesky(a, n)?;
    let mut inv = vec![0.0; n * n];
    for c in 0..n {
        let mut y = vec![0.0; n];
        for i in 0..n {
            let b = if i == c { 1.0 } else { 0.0 };
            y[i] = (b - (0..i).map(|k| l[i * n + k] * y[k]).sum::<f64>()) / l[i * n + i];
        }
        for i in (0..n).rev() {
            y[i] = (y[i] - (i + 1..n).map(|k| l[k * n + i] * y[k]).sum::<f64>()) / l[i * n + i];
        }
        for i in 0..n {
            inv[i * n + c] = y[i];
        }
    }
    Some(inv)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The CPU reference: the kernel's algorithm in f64 (same preconditioner, guards, order of
/// steps), `iterations` iterations from x = 0; per column per frame p numbers.
pub fn reference(sys: &BandSystem, iterations: usize) -> Columns {
    let minv = sys.block_inverses();
    let tf = sys.temporal_factors();
    let (p, nf) = (sys.p, sys.frames());
    let (stop, tiny) = (STOP as f64, TINY as f64);
    let pre = |r: &[Vec<f64>]| -> Vec<Vec<f64>> {
        let mut z: Vec<Vec<f64>> =
            (0..nf).map(|t| (0..p).map(|i| dot(&minv[t][i * p..i * p + p], &r[t])).collect()).collect();
        for i in 0..p {
            let mut y = vec![0.0; nf];
            for t in 0..nf {
                let l = tf[t][i];
                let (y1, y2) = (if t >= 1 { y[t - 1] } else { 0.0 }, if t >= 2 { y[t - 2] } else { 0.0 });
                y[t] = (r[t][i] - l[1] * y1 - l[2] * y2) / l[0];
            }
            let mut x = vec![0.0; nf];
            for t in (0..nf).rev() {
                let x1 = if t + 1 < nf { tf[t + 1][i][1] * x[t + 1] } else { 0.0 };
                let x2 = if t + 2 < nf { tf[t + 2][i][2] * x[t + 2] } else { 0.0 };
                x[t] = (y[t] - x1 - x2) / tf[t][i][0];
                z[t][i] += x[t];
            }
        }
        z
    };
    let vdot = |a: &[Vec<f64>], b: &[Vec<f64>]| -> f64 { a.iter().zip(b).map(|(x, y)| dot(x, y)).sum() };
    sys.rhs
        .iter()
        .map(|b| {
            let mut x = vec![vec![0.0; p]; nf];
            let mut r = b.clone();
            let mut z = pre(&r);
            let mut rz = vdot(&r, &z);
            let rz0 = rz;
            let mut d = z.clone();
            for _ in 0..iterations {
                let q = sys.apply(&d);
                let pq = vdot(&d, &q);
                let alpha = if rz > stop * rz0 && pq > tiny { rz / pq } else { 0.0 };
                for t in 0..nf {
                    for i in 0..p {
                        x[t][i] += alpha * d[t][i];
                        r[t][i] -= alpha * q[t][i];
                    }
                }
                z = pre(&r);
                let rzn = vdot(&r, &z);
                let beta = if rz > tiny && rzn > stop * rz0 { rzn / rz } else { 0.0 };
                rz = rzn;
                for t in 0..nf {
                    for i in 0..p {
                        d[t][i] = z[t][i] + beta * d[t][i];
                    }
                }
            }
            x
        })
        .collect()
}

fn u32_of(v: usize) -> Result<u32, BandPcgError> {
    u32::try_from(v).map_err(|_| {
        EngineError::Invalid { op: "band_pcg", detail: format!("{v} does not fit the kernel's 32-bit indices") }.into()
    })
}

/// The batched solver on one device (its pipelines are built on creation).
pub struct BandPcg {
    gpu: Gpu,
    pipes: Vec<std::sync::Arc<b3d_engine::wgpu::ComputePipeline>>,
}

impl BandPcg {
    /// Build the kernel's pipelines on `gpu`.
    pub fn new(gpu: &Gpu) -> Result<Self, BandPcgError> {
        let pipes = ENTRIES.iter().map(|e| gpu.pipeline(&KERNEL, e, &[])).collect::<Result<Vec<_>, _>>()?;
        Ok(BandPcg { gpu: gpu.clone(), pipes })
    }

    /// The device this solver runs on.
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// Run `iterations` PCG iterations from x = 0 on every column of every system; returns per
    /// system, per column, per frame p numbers (f64 in and out, f32 on the device). Systems
    /// share p; their frame and column counts may differ. The batch is split into submissions
    /// whose arrays fit one storage binding each; a system that alone does not fit is refused
    /// ([`BandPcgError::TooLarge`]).
    // Blocking read-backs: native only (the browser build has no synchronous map).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn solve(&self, systems: &[BandSystem], iterations: usize) -> Result<Vec<Columns>, BandPcgError> {
        let Some(p) = systems.first().map(|s| s.p) else { return Ok(Vec::new()) };
        for (i, s) in systems.iter().enumerate() {
            s.check(i, p)?;
        }
        let pp = p.div_ceil(4) * 4;
        let limit = self.gpu.max_binding();
        let cols = systems.iter().map(|s| s.rhs.len()).max().unwrap_or(0);
        // Device bytes of `frames` frames: band, inverses, vectors.
        let sizes = |frames: usize| {
            [("the band", 4 * (5 * frames * pp * pp) as u64), ("the vectors", 4 * (SLOTS * cols * frames * pp) as u64)]
        };
        let mut groups: Vec<std::ops::Range<usize>> = Vec::new();
        let mut lo = 0;
        let mut frames = 0;
        for (i, s) in systems.iter().enumerate() {
            for (what, bytes) in sizes(s.frames()) {
                if bytes > limit {
                    return Err(BandPcgError::TooLarge {
                        system: i,
                        frames: s.frames(),
                        p,
                        cols: s.rhs.len(),
                        what,
                        bytes,
                        limit,
                    });
                }
            }
            if i > lo && sizes(frames + s.frames()).iter().any(|(_, b)| *b > limit) {
                groups.push(lo..i);
                lo = i;
                frames = 0;
            }
            frames += s.frames();
        }
        groups.push(lo..systems.len());
        let mut out = Vec::with_capacity(systems.len());
        for g in groups {
            out.extend(self.solve_group(&systems[g], pp, cols, iterations)?);
        }
        Ok(out)
    }

    // Blocking read-backs: native only (the browser build has no synchronous map).
    #[cfg(not(target_arch = "wasm32"))]
    fn solve_group(
        &self,
        systems: &[BandSystem],
        pp: usize,
        cols: usize,
        iterations: usize,
    ) -> Result<Vec<Columns>, BandPcgError> {
        let gpu = &self.gpu;
        let p = systems[0].p;
        let nf: usize = systems.iter().map(|s| s.frames()).sum();
        let ns = systems.len();
        if nf == 0 || cols == 0 {
            return Ok(systems.iter().map(|s| vec![vec![Vec::new(); s.frames()]; s.rhs.len()]).collect());
        }
        let blk = pp * pp;
        let mut band = vec![0.0f32; 5 * nf * blk];
        let mut minv = vec![0.0f32; nf * blk];
        let mut tab = vec![0u32; 4 * nf + 2 * ns];
        let mut vecs = vec![0.0f32; SLOTS * cols * nf * pp];
        let mut tchol = vec![0.0f32; nf * pp * 4];
        for f in 0..nf {
            for i in 0..pp {
                tchol[(f * pp + i) * 4] = 1.0;
            }
        }
        let mut f0 = 0;
        for (si, s) in systems.iter().enumerate() {
            let inv = s.block_inverses();
            let tf = s.temporal_factors();
            for t in 0..s.frames() {
                for i in 0..p {
                    for k in 0..3 {
                        tchol[((f0 + t) * pp + i) * 4 + k] = tf[t][i][k] as f32;
                    }
                }
            }
            for t in 0..s.frames() {
                let f = f0 + t;
                for k in 0..5 {
                    // Block k couples frame t to t + k − 2, i.e. block (t, t − (2 − k)).
                    let kk = 2 - k as isize;
                    let base = (5 * f + k) * blk;
                    for i in 0..p {
                        for j in 0..p {
                            band[base + i * pp + j] = s.entry(t, kk, i, j) as f32;
                        }
                    }
                }
                for i in 0..p {
                    for j in 0..p {
                        minv[f * blk + i * pp + j] = inv[t][i * p + j] as f32;
                    }
                }
                tab[4 * f..4 * f + 4].copy_from_slice(&[u32_of(si)?, u32_of(t)?, u32_of(s.frames())?, u32_of(f0)?]);
            }
            tab[4 * nf + 2 * si] = u32_of(f0)?;
            tab[4 * nf + 2 * si + 1] = u32_of(s.frames())?;
            for (c, col) in s.rhs.iter().enumerate() {
                for t in 0..s.frames() {
                    let base = ((SLOT_R as usize * cols + c) * nf + f0 + t) * pp;
                    for i in 0..p {
                        vecs[base + i] = col[t][i] as f32;
                    }
                }
            }
            f0 += s.frames();
        }
        let scal = vec![0.0f32; cols * nf + cols * ns * STATS as usize];
        let tb = Tensor::from_f32(gpu, &[band.len()], &band)?;
        let tm = Tensor::from_f32(gpu, &[minv.len()], &minv)?;
        let tt = Tensor::from_u32(gpu, &[tab.len()], &tab)?;
        let tv = Tensor::from_f32(gpu, &[vecs.len()], &vecs)?;
        let ts = Tensor::from_f32(gpu, &[scal.len()], &scal)?;
        let tc = Tensor::from_f32(gpu, &[tchol.len()], &tchol)?;
        let word4 = |t: &Tensor, what: &str| -> Result<u32, BandPcgError> {
            let w = t.bind_range(what)?.word_offset;
            if w % 4 != 0 {
                return Err(
                    EngineError::Invalid { op: "band_pcg", detail: format!("{what} view not vec4-aligned") }.into()
                );
            }
            Ok(w / 4)
        };
        let base = PcgParams {
            frames: u32_of(nf)?,
            systems: u32_of(ns)?,
            cols: u32_of(cols)?,
            q4: u32_of(pp / 4)?,
            n: 0,
            va: 0,
            vb: 0,
            mode: 0,
            off_band: word4(&tb, "band")?,
            off_minv: word4(&tm, "minv")?,
            off_tab: tt.bind_range("tab")?.word_offset,
            off_vec: word4(&tv, "vecs")?,
            off_scal: ts.bind_range("scal")?.word_offset,
            off_tchol: word4(&tc, "tchol")?,
            _p1: 0,
            _p2: 0,
        };
        let quads = u32_of(cols * nf * pp / 4)?;
        let per_frame = u32_of(cols * nf)?;
        let per_sys = u32_of(cols * ns)?;
        let bind = [("band", &tb), ("minv", &tm), ("tab", &tt), ("vecs", &tv), ("scal", &ts), ("tchol", &tc)];
        let per_row = u32_of(cols * ns * pp)?;
        let mut batch = Batch::new(gpu);
        let run = |batch: &mut Batch, e: usize, n: u32, va: u32, vb: u32, mode: u32| -> Result<(), BandPcgError> {
            let prm = PcgParams { n, va, vb, mode, ..base };
            batch.dispatch(&self.pipes[e], bytemuck::bytes_of(&prm), &bind, grid(gpu, n.div_ceil(WG)))?;
            Ok(())
        };
        let (matvec, dotf, reduce, axpy, precond, direction, temporal) = (0, 1, 2, 3, 4, 5, 6);
        run(&mut batch, precond, quads, 0, 0, 0)?;
        run(&mut batch, temporal, per_row, 0, 0, 0)?;
        run(&mut batch, dotf, per_frame, SLOT_R, SLOT_Z, 0)?;
        run(&mut batch, reduce, per_sys, 0, 0, MODE_START)?;
        run(&mut batch, direction, quads, 0, 0, 0)?;
        for _ in 0..iterations {
            run(&mut batch, matvec, quads, SLOT_P, SLOT_Q, 0)?;
            run(&mut batch, dotf, per_frame, SLOT_P, SLOT_Q, 0)?;
            run(&mut batch, reduce, per_sys, 0, 0, MODE_ALPHA)?;
            run(&mut batch, axpy, quads, 0, 0, 0)?;
            run(&mut batch, precond, quads, 0, 0, 0)?;
            run(&mut batch, temporal, per_row, 0, 0, 0)?;
            run(&mut batch, dotf, per_frame, SLOT_R, SLOT_Z, 0)?;
            run(&mut batch, reduce, per_sys, 0, 0, MODE_BETA)?;
            run(&mut batch, direction, quads, 0, 0, 0)?;
        }
        batch.submit();
        let x = tv.narrow(0, cols * nf * pp)?.read_f32()?;
        let mut out = Vec::with_capacity(ns);
        let mut f0 = 0;
        for s in systems {
            out.push(
                (0..s.rhs.len())
                    .map(|c| {
                        (0..s.frames())
                            .map(|t| {
                                let b = (c * nf + f0 + t) * pp;
                                x[b..b + p].iter().map(|&v| v as f64).collect()
                            })
                            .collect()
                    })
                    .collect(),
            );
            f0 += s.frames();
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use b3d_engine::testing::{gpu, Rng};

    /// A random SPD block-pentadiagonal system: a random band made diagonally dominant.
    pub(crate) fn random_system(rng: &mut Rng, nf: usize, p: usize, cols: usize, coupling: f64) -> BandSystem {
        let mut band: Vec<[Vec<f64>; 3]> = (0..nf)
            .map(|_| {
                let mut b = [vec![0.0; p * p], vec![0.0; p * p], vec![0.0; p * p]];
                for k in 1..3 {
                    b[k] = rng.vec(p * p, -1.0, 1.0).iter().map(|&v| coupling * v as f64).collect();
                }
                let d: Vec<f64> = rng.vec(p * p, -1.0, 1.0).iter().map(|&v| v as f64).collect();
                for i in 0..p {
                    for j in 0..=i {
                        let v = 0.5 * (d[i * p + j] + d[j * p + i]);
                        b[0][i * p + j] = v;
                        b[0][j * p + i] = v;
                    }
                }
                b
            })
            .collect();
        // Row sums of |entries| (band symmetric) bound the off-diagonal mass: dominance.
        for t in 0..nf {
            for i in 0..p {
                let mut s = 0.0;
                for k in -2isize..=2 {
                    let u = t as isize - k;
                    if u < 0 || u >= nf as isize {
                        continue;
                    }
                    for j in 0..p {
                        let e = match k {
                            0 => band[t][0][i * p + j],
                            1 | 2 => band[t][k as usize][i * p + j],
                            _ => band[u as usize][(-k) as usize][j * p + i],
                        };
                        if !(k == 0 && j == i) {
                            s += e.abs();
                        }
                    }
                }
                band[t][0][i * p + i] = s + 0.5 + rng.uniform(0.0, 1.0) as f64;
            }
        }
        let rhs = (0..cols)
            .map(|_| (0..nf).map(|_| rng.vec(p, -1.0, 1.0).iter().map(|&v| v as f64).collect()).collect())
            .collect();
        BandSystem { p, band, rhs }
    }

    fn flat(x: &[Vec<Vec<f64>>]) -> Vec<f32> {
        x.iter().flatten().flatten().map(|&v| v as f32).collect()
    }

    #[test]
    fn the_kernel_matches_the_cpu_reference_at_awkward_sizes_in_one_batch() {
        let (_g, gpu) = gpu();
        let pcg = BandPcg::new(&gpu).unwrap();
        let mut rng = Rng::new(181);
        // Awkward frame counts, block sizes and column counts, batched together per p.
        for (p, shapes) in [
            (1usize, vec![(1usize, 1usize), (7, 3), (257, 2), (1029, 1)]),
            (5, vec![(7, 2), (1, 3), (257, 1)]),
            (33, vec![(7, 3), (1, 1)]),
        ] {
            let systems: Vec<BandSystem> =
                shapes.iter().map(|&(nf, c)| random_system(&mut rng, nf, p, c, 0.4)).collect();
            for iterations in [0usize, 1, 6] {
                let got = pcg.solve(&systems, iterations).unwrap();
                for (i, s) in systems.iter().enumerate() {
                    let want = reference(s, iterations);
                    // f32 storage and sums: a few hundred units of f32 rounding of |x| ≲ 1
                    // after a handful of iterations of a well-conditioned system.
                    b3d_engine::testing::assert_close(
                        &format!("p {p} system {i} ({} frames) after {iterations}", s.frames()),
                        &flat(&got[i]),
                        &flat(&want),
                        2e-5,
                        2e-4,
                    );
                }
            }
        }
    }

    #[test]
    fn a_converged_column_stays_finite_and_a_zero_column_stays_zero() {
        let (_g, gpu) = gpu();
        let pcg = BandPcg::new(&gpu).unwrap();
        let mut rng = Rng::new(5);
        let mut s = random_system(&mut rng, 7, 5, 2, 0.2);
        s.rhs[1] = vec![vec![0.0; 5]; 7];
        // Far more iterations than the 35 unknowns need: ⟨r,z⟩ reaches round-off and stops.
        let got = pcg.solve(&[s.clone()], 200).unwrap();
        assert!(got[0][1].iter().flatten().all(|&v| v == 0.0));
        let ax = s.apply(&got[0][0]);
        let res: f64 = ax.iter().flatten().zip(s.rhs[0].iter().flatten()).map(|(a, b)| (a - b).powi(2)).sum();
        let nb: f64 = s.rhs[0].iter().flatten().map(|b| b * b).sum();
        assert!((res / nb).sqrt() < 1e-5, "relative residual {}", (res / nb).sqrt());
    }

    #[test]
    fn a_system_over_the_binding_limit_is_refused_by_index_and_a_batch_is_split() {
        let _g = gpu();
        let small = Gpu::new(b3d_engine::GpuOptions {
            max_binding: Some(65536),
            ..b3d_engine::GpuOptions::default().with_env()
        })
        .unwrap();
        let pcg = BandPcg::new(&small).unwrap();
        let mut rng = Rng::new(9);
        // p = 5 pads to 8: 5 · 64 · 4 = 1280 bytes of band per frame, so 40 frames fit.
        let a = random_system(&mut rng, 30, 5, 1, 0.3);
        let b = random_system(&mut rng, 30, 5, 2, 0.3);
        let got = pcg.solve(&[a.clone(), b.clone()], 4).unwrap();
        for (s, g) in [&a, &b].iter().zip(&got) {
            b3d_engine::testing::assert_close("split batch", &flat(g), &flat(&reference(s, 4)), 2e-5, 2e-4);
        }
        let big = random_system(&mut rng, 60, 5, 1, 0.3);
        let e = pcg.solve(&[a, big], 4).unwrap_err();
        assert!(matches!(e, BandPcgError::TooLarge { system: 1, frames: 60, .. }), "{e}");
        assert!(e.to_string().contains("system 1"), "{e}");
        let mut bad = random_system(&mut rng, 3, 5, 1, 0.3);
        bad.rhs[0][2].pop();
        let e = pcg.solve(&[bad], 1).unwrap_err();
        assert!(e.to_string().contains("rhs[0][2]"), "{e}");
    }
}
