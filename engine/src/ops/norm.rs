//! Row-wise kernels over the last axis: LayerNorm (with eps) and softmax.

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32};

const REDUCE: &str = include_str!("../../../shaders/reduce.wgsl");
const KERNEL: Kernel = Kernel {
    name: "norm",
    source: include_str!("../../../shaders/norm.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL, REDUCE],
    unchecked: false,
};

crate::gpu_struct! {
    struct Params {
        rows: u32,
        cols: u32,
        off_x: u32,
        off_y: u32,
        off_g: u32,
        off_b: u32,
        eps: f32,
        _pad: u32,
    }
}

/// Layer norm and softmax, scalar and vec4.
pub(crate) fn contract() -> Contract {
    let mut builds = Vec::new();
    for vec4 in ["0", "1"] {
        builds.push(vec![("LAYERNORM", "1".into()), ("VEC4", vec4.into())]);
        builds.push(vec![("VEC4", vec4.into())]);
    }
    Contract { kernel: KERNEL, entries: vec!["main"], builds, structs: vec![Params::layout()] }
}

fn rows_cols(op: &'static str, x: &Tensor) -> Result<(u32, u32)> {
    x.expect_dtype(op, "x", DType::F32)?;
    let cols = *x.shape().last().ok_or_else(|| EngineError::Shape { op, detail: "x is a scalar".into() })?;
    if cols == 0 {
        return Err(EngineError::Shape { op, detail: format!("x {:?} has an empty last axis", x.shape()) });
    }
    let rows = x.numel() / cols;
    Ok((index_u32(op, "rows", rows)?, index_u32(op, "columns", cols)?))
}

/// LayerNorm over the last axis: `(x − mean)/sqrt(var + eps)·gamma + beta`.
pub fn layer_norm(batch: &mut Batch, x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
    let (rows, cols) = rows_cols("layer_norm", x)?;
    gamma.expect_shape("layer_norm", "gamma", &[cols as usize])?;
    beta.expect_shape("layer_norm", "beta", &[cols as usize])?;
    gamma.expect_dtype("layer_norm", "gamma", DType::F32)?;
    beta.expect_dtype("layer_norm", "beta", DType::F32)?;
    let gpu = batch.gpu().clone();
    let y = Tensor::empty(&gpu, x.shape(), DType::F32)?;
    let p = Params {
        rows,
        cols,
        off_x: x.bind_range("x")?.word_offset,
        off_y: y.bind_range("y")?.word_offset,
        off_g: gamma.bind_range("gamma")?.word_offset,
        off_b: beta.bind_range("beta")?.word_offset,
        eps,
        _pad: 0,
    };
    let vec4 = cols % 4 == 0 && [p.off_x, p.off_y, p.off_g, p.off_b].iter().all(|o| o % 4 == 0);
    let pipe = gpu.pipeline(&KERNEL, "main", &[("LAYERNORM", "1".into()), ("VEC4", (vec4 as u32).to_string())])?;
    batch.dispatch(&pipe, bytes_of(&p), &[("x", x), ("y", &y), ("gamma", gamma), ("beta", beta)], grid(&gpu, rows))?;
    Ok(y)
}

/// Softmax over the last axis (max-subtracted, so large logits do not overflow).
pub fn softmax(batch: &mut Batch, x: &Tensor) -> Result<Tensor> {
    let (rows, cols) = rows_cols("softmax", x)?;
    let gpu = batch.gpu().clone();
    let y = Tensor::empty(&gpu, x.shape(), DType::F32)?;
    let p = Params {
        rows,
        cols,
        off_x: x.bind_range("x")?.word_offset,
        off_y: y.bind_range("y")?.word_offset,
        off_g: 0,
        off_b: 0,
        eps: 0.0,
        _pad: 0,
    };
    let vec4 = cols.is_multiple_of(4) && p.off_x.is_multiple_of(4) && p.off_y.is_multiple_of(4);
    let pipe = gpu.pipeline(&KERNEL, "main", &[("VEC4", (vec4 as u32).to_string())])?;
    batch.dispatch(&pipe, bytes_of(&p), &[("x", x), ("y", &y)], grid(&gpu, rows))?;
    Ok(y)
}

/// Plain-Rust references (f64 accumulation).
pub mod cpu {
    /// LayerNorm of `rows × cols`.
    pub fn layer_norm(x: &[f32], cols: usize, gamma: &[f32], beta: &[f32], eps: f32) -> Vec<f32> {
        let mut y = Vec::with_capacity(x.len());
        for row in x.chunks(cols) {
            let mean = row.iter().map(|&v| v as f64).sum::<f64>() / cols as f64;
            let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / cols as f64;
            let inv = 1.0 / (var + eps as f64).sqrt();
            y.extend(
                row.iter()
                    .enumerate()
                    .map(|(c, &v)| ((v as f64 - mean) * inv * gamma[c] as f64 + beta[c] as f64) as f32),
            );
        }
        y
    }

    /// Softmax of `rows × cols`.
    pub fn softmax(x: &[f32], cols: usize) -> Vec<f32> {
        let mut y = Vec::with_capacity(x.len());
        for row in x.chunks(cols) {
            let m = row.iter().fold(f64::NEG_INFINITY, |a, &v| a.max(v as f64));
            let s: f64 = row.iter().map(|&v| (v as f64 - m).exp()).sum();
            y.extend(row.iter().map(|&v| ((v as f64 - m).exp() / s) as f32));
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, gpu, Rng};

    #[test]
    fn layer_norm_matches_cpu_at_awkward_sizes() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(21);
        for &(rows, cols) in &[(1usize, 1usize), (7, 3), (3, 257), (5, 1029), (257, 64), (2, 1280)] {
            // An offset mean makes a one-pass variance formula visibly wrong.
            let x: Vec<f32> = rng.vec(rows * cols, -3.0, 3.0).iter().map(|v| v + 100.0).collect();
            let g = rng.vec(cols, 0.5, 1.5);
            let b = rng.vec(cols, -1.0, 1.0);
            let tx = Tensor::from_f32(&gpu, &[rows, cols], &x).unwrap();
            let tg = Tensor::from_f32(&gpu, &[cols], &g).unwrap();
            let tb = Tensor::from_f32(&gpu, &[cols], &b).unwrap();
            for eps in [1e-6f32, 1e-5] {
                let mut bt = Batch::new(&gpu);
                let y = layer_norm(&mut bt, &tx, &tg, &tb, eps).unwrap();
                bt.submit();
                assert_close(
                    &format!("layer_norm {rows}x{cols} eps {eps}"),
                    &y.read_f32().unwrap(),
                    &cpu::layer_norm(&x, cols, &g, &b, eps),
                    2e-4,
                    2e-4,
                );
            }
        }
    }

    #[test]
    fn unaligned_views_take_the_scalar_path_and_agree() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(23);
        let (rows, cols) = (9usize, 64usize);
        let x = rng.vec((rows * cols) + 1, -2.0, 2.0);
        let g = rng.vec(cols, 0.5, 1.5);
        let b = rng.vec(cols, -1.0, 1.0);
        // One extra leading element makes the view start off a vec4 boundary.
        let tx = Tensor::from_f32(&gpu, &[rows * cols + 1], &x)
            .unwrap()
            .reshape(&[rows * cols + 1, 1])
            .unwrap()
            .narrow(1, rows * cols)
            .unwrap()
            .reshape(&[rows, cols])
            .unwrap();
        let tg = Tensor::from_f32(&gpu, &[cols], &g).unwrap();
        let tb = Tensor::from_f32(&gpu, &[cols], &b).unwrap();
        let mut bt = Batch::new(&gpu);
        let y = layer_norm(&mut bt, &tx, &tg, &tb, 1e-6).unwrap();
        let s = softmax(&mut bt, &tx).unwrap();
        bt.submit();
        assert_close(
            "layer_norm view",
            &y.read_f32().unwrap(),
            &cpu::layer_norm(&x[1..], cols, &g, &b, 1e-6),
            2e-4,
            2e-4,
        );
        assert_close("softmax view", &s.read_f32().unwrap(), &cpu::softmax(&x[1..], cols), 1e-6, 1e-4);
    }

    #[test]
    fn eps_is_applied() {
        let (_g, gpu) = gpu();
        // Variance 1e-4: eps 1e-2 shrinks the output by sqrt(1e-4/(1e-4+1e-2)) ≈ 0.0995.
        let x = [0.01f32, -0.01];
        let tx = Tensor::from_f32(&gpu, &[1, 2], &x).unwrap();
        let one = Tensor::from_f32(&gpu, &[2], &[1.0, 1.0]).unwrap();
        let zero = Tensor::from_f32(&gpu, &[2], &[0.0, 0.0]).unwrap();
        let mut bt = Batch::new(&gpu);
        let y = layer_norm(&mut bt, &tx, &one, &zero, 1e-2).unwrap();
        bt.submit();
        assert_close(
            "eps",
            &y.read_f32().unwrap(),
            &cpu::layer_norm(&x, 2, &[1.0, 1.0], &[0.0, 0.0], 1e-2),
            1e-5,
            1e-4,
        );
    }

    #[test]
    fn softmax_matches_cpu_and_survives_large_logits() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(22);
        for &(rows, cols) in &[(1usize, 1usize), (7, 7), (3, 257), (2, 1029), (70, 5)] {
            let x: Vec<f32> = rng.vec(rows * cols, -20.0, 20.0).iter().map(|v| v + 500.0).collect();
            let tx = Tensor::from_f32(&gpu, &[rows, cols], &x).unwrap();
            let mut bt = Batch::new(&gpu);
            let y = softmax(&mut bt, &tx).unwrap();
            bt.submit();
            assert_close(
                &format!("softmax {rows}x{cols}"),
                &y.read_f32().unwrap(),
                &cpu::softmax(&x, cols),
                1e-6,
                1e-4,
            );
        }
    }

    #[test]
    fn layer_norm_names_the_bad_operand() {
        let (_g, gpu) = gpu();
        let x = Tensor::from_f32(&gpu, &[2, 4], &[0.0; 8]).unwrap();
        let g = Tensor::from_f32(&gpu, &[3], &[0.0; 3]).unwrap();
        let mut bt = Batch::new(&gpu);
        let e = layer_norm(&mut bt, &x, &g, &g, 1e-6).unwrap_err().to_string();
        assert!(e.contains("gamma") && e.contains("[4]"), "{e}");
    }
}
