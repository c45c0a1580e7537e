//! Gradients of a Linear layer `y = x·Wᵀ + b` (docs/autodiff.md#linear): the weight gradient
//! `dW = dYᵀ·X` and the bias gradient `db = Σ_rows dY`, read from the row-major operands the
//! forward used (no transposed copy), deterministic (one invocation per output element, summed in
//! row order). The input gradient `dX = dY·W` is the ordinary matmul ([`super::matmul`]).

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32};

const KERNEL: Kernel = Kernel {
    name: "linear_grad",
    source: include_str!("../../../shaders/linear_grad.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

crate::gpu_struct! {
    struct Params {
        m: u32,
        n: u32,
        k: u32,
        off_dy: u32,
        off_x: u32,
        off_o: u32,
        acc: u32,
        _pad: u32,
    }
}

/// Rows summed per dispatch: llvmpipe ends every loop of an invocation after 65 535 iterations
/// in total, and the weight kernel runs about `rows · 1.6` of them (staging, products, rows/16).
const ROWS_PER_DISPATCH: usize = 16_384;

pub(crate) fn contract() -> Contract {
    Contract {
        kernel: KERNEL,
        entries: vec!["main"],
        builds: vec![vec![("WEIGHT", "1".into())], vec![]],
        structs: vec![Params::layout()],
    }
}

fn rows_cols(op: &'static str, what: &str, t: &Tensor) -> Result<(usize, usize)> {
    t.expect_dtype(op, "operand", DType::F32)?;
    let c = *t.shape().last().ok_or_else(|| EngineError::Shape { op, detail: format!("{what} is a scalar") })?;
    Ok((t.numel() / c.max(1), c))
}

/// `out = dYᵀ·X` (`[N, K]`) for `dy: [..., N]` and `x: [..., K]` with the same rows; with
/// `accumulate` the product is added to `out` instead (which must then be given).
pub fn weight_grad(batch: &mut Batch, dy: &Tensor, x: &Tensor, accumulate: Option<&Tensor>) -> Result<Tensor> {
    let (m, n) = rows_cols("linear_grad", "dY", dy)?;
    let (mx, k) = rows_cols("linear_grad", "X", x)?;
    if m != mx {
        return Err(EngineError::Shape {
            op: "linear_grad",
            detail: format!("dY {:?} and X {:?} have different row counts ({m} vs {mx})", dy.shape(), x.shape()),
        });
    }
    let gpu = batch.gpu().clone();
    let out = match accumulate {
        Some(o) => {
            o.expect_shape("linear_grad", "accumulated weight gradient", &[n, k])?;
            o.clone()
        }
        None => Tensor::empty(&gpu, &[n, k], DType::F32)?,
    };
    let tiles = index_u32("linear_grad", "weight tiles", n.div_ceil(64) * k.div_ceil(64))?;
    let pipe = gpu.pipeline(&KERNEL, "main", &[("WEIGHT", "1".into())])?;
    let (dy2, x2) = (dy.reshape(&[m, n])?, x.reshape(&[m, k])?);
    let mut start = 0;
    // An empty M still writes zeros (one pass over no rows).
    loop {
        let len = ROWS_PER_DISPATCH.min(m - start);
        let (dyc, xc) = (dy2.narrow(start, len)?, x2.narrow(start, len)?);
        let p = Params {
            m: len as u32,
            n: index_u32("linear_grad", "N", n)?,
            k: index_u32("linear_grad", "K", k)?,
            off_dy: dyc.bind_range("dY")?.word_offset,
            off_x: xc.bind_range("X")?.word_offset,
            off_o: out.bind_range("dW")?.word_offset,
            acc: u32::from(accumulate.is_some() || start > 0),
            _pad: 0,
        };
        batch.dispatch(&pipe, bytes_of(&p), &[("dY", &dyc), ("X", &xc), ("dW", &out)], grid(&gpu, tiles))?;
        start += len;
        if start >= m {
            break;
        }
    }
    Ok(out)
}

/// `out = Σ_rows dY` (`[N]`) for `dy: [..., N]`; with `accumulate` added to `out`.
pub fn bias_grad(batch: &mut Batch, dy: &Tensor, accumulate: Option<&Tensor>) -> Result<Tensor> {
    let (m, n) = rows_cols("bias_grad", "dY", dy)?;
    let gpu = batch.gpu().clone();
    let out = match accumulate {
        Some(o) => {
            o.expect_shape("bias_grad", "accumulated bias gradient", &[n])?;
            o.clone()
        }
        None => Tensor::empty(&gpu, &[n], DType::F32)?,
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[])?;
    let dy2 = dy.reshape(&[m, n])?;
    let mut start = 0;
    loop {
        let len = ROWS_PER_DISPATCH.min(m - start);
        let dyc = dy2.narrow(start, len)?;
        let nn = index_u32("bias_grad", "N", n)?;
        let p = Params {
            m: len as u32,
            n: nn,
            k: 1,
            off_dy: dyc.bind_range("dY")?.word_offset,
            off_x: 0,
            off_o: out.bind_range("db")?.word_offset,
            acc: u32::from(accumulate.is_some() || start > 0),
            _pad: 0,
        };
        batch.dispatch(&pipe, bytes_of(&p), &[("dY", &dyc), ("db", &out)], grid(&gpu, nn.div_ceil(256)))?;
        start += len;
        if start >= m {
            break;
        }
    }
    Ok(out)
}

/// Plain-Rust references (f64 accumulation).
pub mod cpu {
    /// `dYᵀ·X` for row-major `dy [m, n]`, `x [m, k]` → `[n, k]`.
    pub fn weight_grad(dy: &[f32], x: &[f32], m: usize, n: usize, k: usize) -> Vec<f32> {
        let mut out = vec![0.0f64; n * k];
        for r in 0..m {
            for (a, o) in out.chunks_exact_mut(k).enumerate() {
                let d = f64::from(dy[r * n + a]);
                for (c, v) in o.iter_mut().enumerate() {
                    *v += d * f64::from(x[r * k + c]);
                }
            }
        }
        out.into_iter().map(|v| v as f32).collect()
    }

    /// Column sums of row-major `dy [m, n]`.
    pub fn bias_grad(dy: &[f32], m: usize, n: usize) -> Vec<f32> {
        (0..n).map(|c| (0..m).map(|r| f64::from(dy[r * n + c])).sum::<f64>() as f32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::matmul::{cpu as mm, matmul};
    use crate::testing::{assert_close, gpu, Rng};

    #[test]
    fn weight_and_bias_gradients_match_cpu_at_awkward_sizes() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(11);
        for &(m, n, k) in
            &[(1usize, 1usize, 1usize), (7, 3, 5), (16, 257, 7), (33, 17, 1029), (257, 1, 20), (20, 130, 67)]
        {
            let dy = rng.vec(m * n, -1.0, 1.0);
            let x = rng.vec(m * k, -1.0, 1.0);
            let tdy = Tensor::from_f32(&gpu, &[m, n], &dy).unwrap();
            let tx = Tensor::from_f32(&gpu, &[m, k], &x).unwrap();
            let mut b = Batch::new(&gpu);
            let dw = weight_grad(&mut b, &tdy, &tx, None).unwrap();
            let db = bias_grad(&mut b, &tdy, None).unwrap();
            b.submit();
            let what = format!("m={m} n={n} k={k}");
            assert_close(
                &format!("dW {what}"),
                &dw.read_f32().unwrap(),
                &cpu::weight_grad(&dy, &x, m, n, k),
                1e-5,
                1e-5,
            );
            assert_close(&format!("db {what}"), &db.read_f32().unwrap(), &cpu::bias_grad(&dy, m, n), 1e-5, 1e-5);
        }
    }

    #[test]
    fn accumulation_adds_and_views_are_respected() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(12);
        let (m, n, k) = (9, 5, 6);
        let dy = rng.vec((m + 1) * n, -1.0, 1.0);
        let x = rng.vec(m * k, -1.0, 1.0);
        let base = rng.vec(n * k, -1.0, 1.0);
        let bias0 = rng.vec(n, -1.0, 1.0);
        // dY is a view one row into its buffer.
        let tdy = Tensor::from_f32(&gpu, &[m + 1, n], &dy).unwrap().narrow(1, m).unwrap();
        let tx = Tensor::from_f32(&gpu, &[m, k], &x).unwrap();
        let acc = Tensor::from_f32(&gpu, &[n, k], &base).unwrap();
        let accb = Tensor::from_f32(&gpu, &[n], &bias0).unwrap();
        let mut b = Batch::new(&gpu);
        weight_grad(&mut b, &tdy, &tx, Some(&acc)).unwrap();
        bias_grad(&mut b, &tdy, Some(&accb)).unwrap();
        b.submit();
        let want: Vec<f32> = cpu::weight_grad(&dy[n..], &x, m, n, k).iter().zip(&base).map(|(a, b)| a + b).collect();
        assert_close("accumulated dW", &acc.read_f32().unwrap(), &want, 1e-5, 1e-5);
        let wantb: Vec<f32> = cpu::bias_grad(&dy[n..], m, n).iter().zip(&bias0).map(|(a, b)| a + b).collect();
        assert_close("accumulated db", &accb.read_f32().unwrap(), &wantb, 1e-5, 1e-5);
    }

    #[test]
    fn linear_gradients_match_finite_differences() {
        // L = Σ c ⊙ (x·Wᵀ + b): dW = cᵀ·x, db = Σ c, dx = c·W, checked against central
        // differences of the CPU forward.
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(13);
        let (m, n, k) = (4, 3, 5);
        let x = rng.vec(m * k, -1.0, 1.0);
        let w = rng.vec(n * k, -1.0, 1.0);
        let c = rng.vec(m * n, -1.0, 1.0);
        let loss = |x: &[f32], w: &[f32]| -> f64 {
            let y = mm::matmul(x, w, 1, false, m, k, n, crate::ops::Layout::Bt, Default::default());
            y.iter().zip(&c).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
        };
        let (tc, tx, tw) = (
            Tensor::from_f32(&gpu, &[m, n], &c).unwrap(),
            Tensor::from_f32(&gpu, &[m, k], &x).unwrap(),
            Tensor::from_f32(&gpu, &[n, k], &w).unwrap(),
        );
        let mut b = Batch::new(&gpu);
        let dw = weight_grad(&mut b, &tc, &tx, None).unwrap();
        let dx = matmul(&mut b, &tc, &tw, Default::default()).unwrap();
        b.submit();
        let (dw, dx) = (dw.read_f32().unwrap(), dx.read_f32().unwrap());
        let h = 1e-2f32;
        for i in 0..w.len() {
            let (mut wp, mut wm) = (w.clone(), w.clone());
            wp[i] += h;
            wm[i] -= h;
            let fd = (loss(&x, &wp) - loss(&x, &wm)) / (2.0 * f64::from(h));
            assert!((fd - f64::from(dw[i])).abs() < 1e-3, "dW[{i}]: {} vs fd {fd}", dw[i]);
        }
        for i in 0..x.len() {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[i] += h;
            xm[i] -= h;
            let fd = (loss(&xp, &w) - loss(&xm, &w)) / (2.0 * f64::from(h));
            assert!((fd - f64::from(dx[i])).abs() < 1e-3, "dX[{i}]: {} vs fd {fd}", dx[i]);
        }
    }
}
