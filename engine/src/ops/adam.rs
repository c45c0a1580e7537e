//! Adam (Kingma & Ba) as one fused in-place kernel, with optional global gradient-norm clipping
//! from a deterministic two-pass sum of squares (docs/autodiff.md#adam).

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use bytemuck::Zeroable;

use super::{bytes_of, index_u32};

const KERNEL: Kernel = Kernel {
    name: "adam",
    source: include_str!("../../../shaders/adam.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

crate::gpu_struct! {
    struct Params {
        n: u32,
        off_g: u32,
        off_p: u32,
        off_w: u32,
        off_m: u32,
        off_v: u32,
        off_o: u32,
        acc: u32,
        lr: f32,
        beta1: f32,
        beta2: f32,
        eps: f32,
        bc1: f32,
        bc2: f32,
        max_norm: f32,
        _pad: u32,
    }
}

/// Partial sums one `total` pass adds (its loop stays far below llvmpipe's 65 535 iterations).
const MAX_PARTIALS: usize = 16_384;

/// One contract per build: each build has its own entry point.
pub(crate) fn contracts() -> Vec<Contract> {
    [("main", vec![]), ("partial", vec![("SUMSQ", "1".into())]), ("total", vec![("TOTAL", "1".into())])]
        .into_iter()
        .map(|(entry, defines)| Contract {
            kernel: KERNEL,
            entries: vec![entry],
            builds: vec![defines],
            structs: vec![Params::layout()],
        })
        .collect()
}

/// Adam's constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// First-moment decay β1.
    pub beta1: f32,
    /// Second-moment decay β2.
    pub beta2: f32,
    /// ε added to √v̂.
    pub eps: f32,
    /// Clip the global gradient norm to this (`None`: no clipping).
    pub max_norm: Option<f32>,
}

impl Default for AdamConfig {
    /// PyTorch's and optax's defaults: β1 0.9, β2 0.999, ε 1e-8, no clipping.
    fn default() -> Self {
        AdamConfig { beta1: 0.9, beta2: 0.999, eps: 1e-8, max_norm: None }
    }
}

/// The squared global norm `Σ_tensors Σ g²` as a one-element tensor, summed in a fixed order.
pub fn norm2(batch: &mut Batch, grads: &[&Tensor]) -> Result<Tensor> {
    let gpu = batch.gpu().clone();
    let out = Tensor::from_f32(&gpu, &[1], &[0.0])?;
    let partial = gpu.pipeline(&KERNEL, "partial", &[("SUMSQ", "1".into())])?;
    let total = gpu.pipeline(&KERNEL, "total", &[("TOTAL", "1".into())])?;
    for (i, g) in grads.iter().enumerate() {
        g.expect_dtype("adam", "gradient", DType::F32)?;
        // Partial sums of 1024 until few enough remain for one ordered pass.
        let mut src = (*g).clone();
        let mut n = g.numel();
        let mut level = 0;
        loop {
            let chunks = n.div_ceil(1024).max(1);
            let part = Tensor::empty(&gpu, &[chunks], DType::F32)?;
            let p = Params {
                n: index_u32("adam", "gradient elements", n)?,
                off_g: src.bind_range("gradient")?.word_offset,
                off_o: part.bind_range("partials")?.word_offset,
                acc: u32::from(level > 0),
                ..Params::zeroed()
            };
            batch.dispatch(
                &partial,
                bytes_of(&p),
                &[("gradient", &src), ("partials", &part)],
                grid(&gpu, index_u32("adam", "chunks", chunks)?),
            )?;
            src = part;
            n = chunks;
            level += 1;
            if n <= MAX_PARTIALS {
                break;
            }
        }
        // `total` reads and writes one buffer: the partials are copied next to the total.
        let both = Tensor::empty(&gpu, &[n + 1], DType::F32)?;
        batch.copy(&src, &both.narrow(1, n)?)?;
        batch.copy(&out, &both.narrow(0, 1)?)?;
        let p = Params {
            n: n as u32,
            off_p: both.bind_range("partials")?.word_offset + 1,
            off_o: both.bind_range("partials")?.word_offset,
            acc: u32::from(i > 0),
            ..Params::zeroed()
        };
        batch.dispatch(&total, bytes_of(&p), &[("partials", &both)], [1, 1, 1])?;
        batch.copy(&both.narrow(0, 1)?, &out)?;
    }
    Ok(out)
}

/// One Adam step in place on `param`, `m`, `v` (all the gradient's shape): `lr` is this step's
/// learning rate, `step` the 1-based step count (for the bias corrections), `norm2` the squared
/// global norm from [`norm2`] (read only when clipping).
#[allow(clippy::too_many_arguments)]
pub fn step(
    batch: &mut Batch,
    cfg: &AdamConfig,
    lr: f32,
    step: u64,
    param: &Tensor,
    grad: &Tensor,
    m: &Tensor,
    v: &Tensor,
    norm2: &Tensor,
) -> Result<()> {
    for (what, t) in [("parameter", param), ("first moment", m), ("second moment", v)] {
        t.expect_dtype("adam", what, DType::F32)?;
        t.expect_shape("adam", what, grad.shape())?;
    }
    grad.expect_dtype("adam", "gradient", DType::F32)?;
    if step == 0 {
        return Err(EngineError::Invalid { op: "adam", detail: "steps count from 1".into() });
    }
    let gpu = batch.gpu().clone();
    let n = index_u32("adam", "parameter elements", param.numel())?;
    let t = step.min(i32::MAX as u64) as i32;
    let p = Params {
        n,
        off_g: grad.bind_range("gradient")?.word_offset,
        off_p: norm2.bind_range("norm")?.word_offset,
        off_w: param.bind_range("parameter")?.word_offset,
        off_m: m.bind_range("first moment")?.word_offset,
        off_v: v.bind_range("second moment")?.word_offset,
        lr,
        beta1: cfg.beta1,
        beta2: cfg.beta2,
        eps: cfg.eps,
        bc1: (1.0 - f64::from(cfg.beta1).powi(t)) as f32,
        bc2: (1.0 - f64::from(cfg.beta2).powi(t)) as f32,
        max_norm: cfg.max_norm.unwrap_or(0.0),
        ..Params::zeroed()
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[])?;
    batch.dispatch(
        &pipe,
        bytes_of(&p),
        &[("gradient", grad), ("norm", norm2), ("parameter", param), ("first moment", m), ("second moment", v)],
        grid(&gpu, n.div_ceil(1024)),
    )
}

/// The learning rate of step `step` (1-based): linear warm-up from `lr / warmup` to `lr` over
/// `warmup` steps, then cosine decay to `floor · lr` at `total` steps (docs/train.md#schedule).
pub fn schedule(lr: f64, warmup: u64, total: u64, floor: f64, step: u64) -> f64 {
    if step <= warmup && warmup > 0 {
        return lr * step as f64 / warmup as f64;
    }
    let span = total.saturating_sub(warmup).max(1) as f64;
    let t = ((step - warmup.min(step)) as f64 / span).min(1.0);
    let cos = 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
    lr * (floor + (1.0 - floor) * cos)
}

/// Plain-Rust references.
pub mod cpu {
    use super::AdamConfig;

    /// Σ g² over every tensor, in f64.
    pub fn norm2(grads: &[&[f32]]) -> f64 {
        grads.iter().flat_map(|g| g.iter()).map(|&g| f64::from(g) * f64::from(g)).sum()
    }

    /// One Adam step in place (f32 arithmetic, the kernel's order).
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        cfg: &AdamConfig,
        lr: f32,
        step: u64,
        norm2: f64,
        w: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
    ) {
        let t = step.min(i32::MAX as u64) as i32;
        let bc1 = (1.0 - f64::from(cfg.beta1).powi(t)) as f32;
        let bc2 = (1.0 - f64::from(cfg.beta2).powi(t)) as f32;
        let norm = (norm2 as f32).sqrt();
        let clip = cfg.max_norm.filter(|&c| c > 0.0 && norm > c).map(|c| c / norm);
        for i in 0..w.len() {
            let gi = clip.map_or(g[i], |s| g[i] * s);
            m[i] = cfg.beta1 * m[i] + (1.0 - cfg.beta1) * gi;
            v[i] = cfg.beta2 * v[i] + (1.0 - cfg.beta2) * gi * gi;
            w[i] -= lr * (m[i] / bc1) / ((v[i] / bc2).sqrt() + cfg.eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, gpu, Rng};

    #[test]
    fn norm_matches_cpu_at_awkward_sizes_and_is_deterministic() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(21);
        for sizes in [vec![1usize], vec![7, 257], vec![1029, 1, 70_001], vec![5_000_000]] {
            let data: Vec<Vec<f32>> = sizes.iter().map(|&n| rng.vec(n, -1.0, 1.0)).collect();
            let ts: Vec<Tensor> = data.iter().map(|d| Tensor::from_f32(&gpu, &[d.len()], d).unwrap()).collect();
            let refs: Vec<&Tensor> = ts.iter().collect();
            let run = || {
                let mut b = Batch::new(&gpu);
                let n = norm2(&mut b, &refs).unwrap();
                b.submit();
                n.read_f32().unwrap()[0]
            };
            let (a, b) = (run(), run());
            assert_eq!(a.to_bits(), b.to_bits(), "two runs of the norm differ");
            let want = cpu::norm2(&data.iter().map(|d| d.as_slice()).collect::<Vec<_>>());
            assert!((f64::from(a) - want).abs() <= 1e-5 * want, "{sizes:?}: {a} vs {want}");
        }
    }

    #[test]
    fn adam_steps_match_cpu_with_and_without_clipping() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(22);
        for (n, max_norm) in [(1usize, None), (7, Some(0.5)), (257, None), (1029, Some(3.0))] {
            let cfg = AdamConfig { max_norm, ..AdamConfig::default() };
            let mut w = rng.vec(n, -1.0, 1.0);
            let (mut m, mut v) = (vec![0.0f32; n], vec![0.0f32; n]);
            let tw = Tensor::from_f32(&gpu, &[n], &w).unwrap();
            let tm = Tensor::from_f32(&gpu, &[n], &m).unwrap();
            let tv = Tensor::from_f32(&gpu, &[n], &v).unwrap();
            for s in 1..=3u64 {
                let g = rng.vec(n, -2.0, 2.0);
                let tg = Tensor::from_f32(&gpu, &[n], &g).unwrap();
                let mut b = Batch::new(&gpu);
                let nrm = norm2(&mut b, &[&tg]).unwrap();
                step(&mut b, &cfg, 1e-2, s, &tw, &tg, &tm, &tv, &nrm).unwrap();
                b.submit();
                let n2 = f64::from(nrm.read_f32().unwrap()[0]);
                cpu::step(&cfg, 1e-2, s, n2, &mut w, &g, &mut m, &mut v);
            }
            assert_close(&format!("w n={n} clip={max_norm:?}"), &tw.read_f32().unwrap(), &w, 1e-6, 1e-5);
            assert_close(&format!("m n={n}"), &tm.read_f32().unwrap(), &m, 1e-6, 1e-5);
            assert_close(&format!("v n={n}"), &tv.read_f32().unwrap(), &v, 1e-6, 1e-5);
        }
    }

    #[test]
    fn adam_minimises_a_quadratic() {
        // f(w) = ½‖w − c‖²: gradient w − c, computed on the host each step.
        let (_g, gpu) = gpu();
        let c = [1.0f32, -2.0, 0.5];
        let tw = Tensor::from_f32(&gpu, &[3], &[0.0; 3]).unwrap();
        let tm = Tensor::from_f32(&gpu, &[3], &[0.0; 3]).unwrap();
        let tv = Tensor::from_f32(&gpu, &[3], &[0.0; 3]).unwrap();
        let cfg = AdamConfig::default();
        for s in 1..=400u64 {
            let w = tw.read_f32().unwrap();
            let g: Vec<f32> = w.iter().zip(&c).map(|(a, b)| a - b).collect();
            let tg = Tensor::from_f32(&gpu, &[3], &g).unwrap();
            let mut b = Batch::new(&gpu);
            let nrm = norm2(&mut b, &[&tg]).unwrap();
            step(&mut b, &cfg, schedule(0.05, 10, 400, 1e-3, s) as f32, s, &tw, &tg, &tm, &tv, &nrm).unwrap();
            b.submit();
        }
        assert_close("argmin", &tw.read_f32().unwrap(), &c, 2e-2, 0.0);
    }

    #[test]
    fn schedule_warms_up_linearly_and_decays_to_the_floor() {
        assert!((schedule(3e-4, 50, 1000, 1e-3, 1) - 3e-4 / 50.0).abs() < 1e-15);
        assert!((schedule(3e-4, 50, 1000, 1e-3, 50) - 3e-4).abs() < 1e-15);
        assert!((schedule(3e-4, 50, 1000, 1e-3, 1000) - 3e-7).abs() < 1e-15);
        let mid = schedule(3e-4, 50, 1050, 1e-3, 550);
        assert!((mid - 3e-4 * (1e-3 + (1.0 - 1e-3) * 0.5)).abs() < 1e-12, "{mid}");
        assert!(schedule(3e-4, 50, 1000, 1e-3, 5000) > 0.0);
    }
}
