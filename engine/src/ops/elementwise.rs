//! Element-wise add/mul (with broadcast), scale, GELU (exact erf), SiLU, ReLU and the SwiGLU gate.

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32, ACTIVATIONS};

const KERNEL: Kernel = Kernel {
    name: "elementwise",
    source: include_str!("../../../shaders/elementwise.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL, ACTIVATIONS],
    unchecked: false,
};

crate::gpu_struct! {
    struct Params {
        n: u32,
        nb: u32,
        off_x: u32,
        off_y: u32,
        off_o: u32,
        alpha: f32,
        beta: f32,
        _pad: u32,
    }
}

/// One-input element-wise operations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Unary {
    /// Exact (erf) GELU.
    Gelu,
    /// x·sigmoid(x).
    Silu,
    /// max(x, 0).
    Relu,
    /// alpha·x + beta.
    Scale {
        /// Multiplier.
        alpha: f32,
        /// Offset.
        beta: f32,
    },
}

/// Two-input element-wise operations; the second input repeats to the first's length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binary {
    /// x + y.
    Add,
    /// x · y.
    Mul,
    /// SiLU(x) · y (the SwiGLU gate).
    SwiGlu,
    /// x where y > 0, else 0: ReLU's backward (x = ∂L/∂out, y = the ReLU's output).
    ReluGrad,
}

impl Unary {
    fn expr(self) -> &'static str {
        match self {
            Unary::Gelu => "gelu(x)",
            Unary::Silu => "silu(x)",
            Unary::Relu => "relu(x)",
            Unary::Scale { .. } => "fma(p.alpha, x, p.beta)",
        }
    }
}

impl Binary {
    fn expr(self) -> &'static str {
        match self {
            Binary::Add => "x + y",
            Binary::Mul => "x * y",
            Binary::SwiGlu => "silu(x) * y",
            Binary::ReluGrad => "select(0.0, x, y > 0.0)",
        }
    }
}

/// Every unary and binary expression the host builds.
pub(crate) fn contract() -> Contract {
    let unary = [Unary::Gelu, Unary::Silu, Unary::Relu, Unary::Scale { alpha: 1.0, beta: 0.0 }];
    let mut builds: Vec<crate::registry::Defines> = unary.iter().map(|op| vec![("EXPR", op.expr().into())]).collect();
    for op in [Binary::Add, Binary::Mul, Binary::SwiGlu, Binary::ReluGrad] {
        builds.push(vec![("BINARY", "1".into()), ("EXPR", op.expr().into())]);
    }
    Contract { kernel: KERNEL, entries: vec!["main"], builds, structs: vec![Params::layout()] }
}

/// Record `op(x)`.
pub fn unary(batch: &mut Batch, x: &Tensor, op: Unary) -> Result<Tensor> {
    x.expect_dtype("unary", "x", DType::F32)?;
    let gpu = batch.gpu().clone();
    let n = index_u32("unary", "elements", x.numel())?;
    let out = Tensor::empty(&gpu, x.shape(), DType::F32)?;
    let (alpha, beta) = match op {
        Unary::Scale { alpha, beta } => (alpha, beta),
        _ => (1.0, 0.0),
    };
    let p = Params {
        n,
        nb: 1,
        off_x: x.bind_range("x")?.word_offset,
        off_y: 0,
        off_o: out.bind_range("out")?.word_offset,
        alpha,
        beta,
        _pad: 0,
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[("EXPR", op.expr().into())])?;
    batch.dispatch(&pipe, bytes_of(&p), &[("x", x), ("out", &out)], grid(&gpu, n.div_ceil(256)))?;
    Ok(out)
}

/// Record `op(x, y)`; `y`'s shape must be a suffix of `x`'s (bias, per-channel scale) or equal.
pub fn binary(batch: &mut Batch, x: &Tensor, y: &Tensor, op: Binary) -> Result<Tensor> {
    x.expect_dtype("binary", "x", DType::F32)?;
    y.expect_dtype("binary", "y", DType::F32)?;
    let xs = x.shape();
    let ys = y.shape();
    if ys.len() > xs.len() || xs[xs.len() - ys.len()..] != *ys || y.numel() == 0 {
        return Err(EngineError::Shape {
            op: "binary",
            detail: format!("y {ys:?} must equal a trailing part of x {xs:?}"),
        });
    }
    let gpu = batch.gpu().clone();
    let n = index_u32("binary", "elements", x.numel())?;
    let out = Tensor::empty(&gpu, xs, DType::F32)?;
    let p = Params {
        n,
        nb: y.numel() as u32,
        off_x: x.bind_range("x")?.word_offset,
        off_y: y.bind_range("y")?.word_offset,
        off_o: out.bind_range("out")?.word_offset,
        alpha: 1.0,
        beta: 0.0,
        _pad: 0,
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[("BINARY", "1".into()), ("EXPR", op.expr().into())])?;
    batch.dispatch(&pipe, bytes_of(&p), &[("x", x), ("y", y), ("out", &out)], grid(&gpu, n.div_ceil(256)))?;
    Ok(out)
}

/// x + y (y broadcast over leading axes).
pub fn add(batch: &mut Batch, x: &Tensor, y: &Tensor) -> Result<Tensor> {
    binary(batch, x, y, Binary::Add)
}

/// x · y (y broadcast over leading axes).
pub fn mul(batch: &mut Batch, x: &Tensor, y: &Tensor) -> Result<Tensor> {
    binary(batch, x, y, Binary::Mul)
}

/// SiLU(x) · y, the SwiGLU gate.
pub fn swiglu(batch: &mut Batch, x: &Tensor, y: &Tensor) -> Result<Tensor> {
    if x.shape() != y.shape() {
        return Err(EngineError::Shape {
            op: "swiglu",
            detail: format!("gate {:?} and value {:?} differ", x.shape(), y.shape()),
        });
    }
    binary(batch, x, y, Binary::SwiGlu)
}

/// alpha·x + beta.
pub fn scale(batch: &mut Batch, x: &Tensor, alpha: f32, beta: f32) -> Result<Tensor> {
    unary(batch, x, Unary::Scale { alpha, beta })
}

/// Exact GELU.
pub fn gelu(batch: &mut Batch, x: &Tensor) -> Result<Tensor> {
    unary(batch, x, Unary::Gelu)
}

/// SiLU.
pub fn silu(batch: &mut Batch, x: &Tensor) -> Result<Tensor> {
    unary(batch, x, Unary::Silu)
}

/// ReLU.
pub fn relu(batch: &mut Batch, x: &Tensor) -> Result<Tensor> {
    unary(batch, x, Unary::Relu)
}

/// Plain-Rust references.
pub mod cpu {
    use super::{Binary, Unary};

    /// erf in f64, accurate to ~1e-15 (series below 2.5, continued fraction above), independent
    /// of the polynomial the kernel uses.
    pub fn erf(x: f64) -> f64 {
        let a = x.abs();
        let r = if a < 2.5 {
            // erf(x) = 2/sqrt(pi) * sum_n (-1)^n x^(2n+1) / (n! (2n+1))
            let mut term = a;
            let mut sum = a;
            let x2 = a * a;
            for n in 1..200 {
                term *= -x2 / n as f64;
                let add = term / (2 * n + 1) as f64;
                sum += add;
                if add.abs() < 1e-17 {
                    break;
                }
            }
            sum * std::f64::consts::FRAC_2_SQRT_PI
        } else {
            // erfc(x) = exp(-x^2)/sqrt(pi) * 1/(x + 1/2/(x + 1/(x + 3/2/(x + ...)))) (Lentz-free backward evaluation)
            let mut f = a;
            for k in (1..60).rev() {
                f = a + (k as f64 / 2.0) / f;
            }
            1.0 - (-a * a).exp() / (std::f64::consts::PI.sqrt() * f)
        };
        if x < 0.0 {
            -r
        } else {
            r
        }
    }

    /// Exact GELU.
    pub fn gelu(x: f32) -> f32 {
        let x = x as f64;
        (0.5 * x * (1.0 + erf(x / std::f64::consts::SQRT_2))) as f32
    }

    /// SiLU.
    pub fn silu(x: f32) -> f32 {
        let x = x as f64;
        (x / (1.0 + (-x).exp())) as f32
    }

    /// One unary op.
    pub fn unary(x: &[f32], op: Unary) -> Vec<f32> {
        x.iter()
            .map(|&v| match op {
                Unary::Gelu => gelu(v),
                Unary::Silu => silu(v),
                Unary::Relu => v.max(0.0),
                Unary::Scale { alpha, beta } => alpha * v + beta,
            })
            .collect()
    }

    /// One binary op with `y` repeating.
    pub fn binary(x: &[f32], y: &[f32], op: Binary) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(i, &a)| {
                let b = y[i % y.len()];
                match op {
                    Binary::Add => a + b,
                    Binary::Mul => a * b,
                    Binary::SwiGlu => silu(a) * b,
                    Binary::ReluGrad => {
                        if b > 0.0 {
                            a
                        } else {
                            0.0
                        }
                    }
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, gpu, Rng};

    #[test]
    fn erf_reference_matches_known_values() {
        // Values from tables of erf (A&S Table 7.1).
        for (x, e) in [
            (0.5, 0.520_499_877_813_046_5),
            (1.0, 0.842_700_792_949_714_9),
            (2.0, 0.995_322_265_018_952_7),
            (3.0, 0.999_977_909_503_001_4),
        ] {
            assert!((cpu::erf(x) - e).abs() < 1e-13, "erf({x}) = {}", cpu::erf(x));
            assert!((cpu::erf(-x) + e).abs() < 1e-13);
        }
    }

    #[test]
    fn unary_ops_match_cpu_at_awkward_sizes() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(1);
        for &n in &[1usize, 7, 257, 1029, 70_001] {
            let x = rng.vec(n, -8.0, 8.0);
            let t = Tensor::from_f32(&gpu, &[n], &x).unwrap();
            for op in [Unary::Gelu, Unary::Silu, Unary::Relu, Unary::Scale { alpha: -1.5, beta: 0.25 }] {
                let mut b = Batch::new(&gpu);
                let o = unary(&mut b, &t, op).unwrap();
                b.submit();
                assert_close(&format!("{op:?} n={n}"), &o.read_f32().unwrap(), &cpu::unary(&x, op), 1e-6, 1e-5);
            }
        }
    }

    #[test]
    fn binary_ops_broadcast_and_respect_views() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(2);
        for &(rows, cols) in &[(1usize, 1usize), (7, 3), (257, 5), (3, 1029)] {
            let x = rng.vec(rows * cols, -3.0, 3.0);
            let y = rng.vec(cols, -3.0, 3.0);
            let tx = Tensor::from_f32(&gpu, &[rows, cols], &x).unwrap();
            let ty = Tensor::from_f32(&gpu, &[cols], &y).unwrap();
            for op in [Binary::Add, Binary::Mul, Binary::ReluGrad] {
                let mut b = Batch::new(&gpu);
                let o = binary(&mut b, &tx, &ty, op).unwrap();
                b.submit();
                assert_close(
                    &format!("{op:?} {rows}x{cols}"),
                    &o.read_f32().unwrap(),
                    &cpu::binary(&x, &y, op),
                    1e-6,
                    1e-6,
                );
            }
        }
        // A view that starts mid-buffer (not binding-aligned) must read from its own offset.
        let x = rng.vec(300 * 3, -2.0, 2.0);
        let g = rng.vec(299 * 3, -2.0, 2.0);
        let big = Tensor::from_f32(&gpu, &[300, 3], &x).unwrap();
        let view = big.narrow(1, 299).unwrap();
        let tg = Tensor::from_f32(&gpu, &[299, 3], &g).unwrap();
        let mut b = Batch::new(&gpu);
        let o = swiglu(&mut b, &tg, &view).unwrap();
        b.submit();
        assert_close("swiglu on a view", &o.read_f32().unwrap(), &cpu::binary(&g, &x[3..], Binary::SwiGlu), 1e-6, 1e-5);
    }

    #[test]
    fn binary_refuses_mismatched_shapes() {
        let (_g, gpu) = gpu();
        let a = Tensor::from_f32(&gpu, &[2, 3], &[0.0; 6]).unwrap();
        let c = Tensor::from_f32(&gpu, &[2], &[0.0; 2]).unwrap();
        let mut b = Batch::new(&gpu);
        let e = add(&mut b, &a, &c).unwrap_err().to_string();
        assert!(e.contains("[2]") && e.contains("[2, 3]"), "{e}");
    }
}
