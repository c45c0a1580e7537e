//! FMA-peak microkernel: the measured arithmetic peak of an adapter, the yardstick for benches.

use crate::contract::{Contract, WgslStruct};
use std::fmt::Write as _;

use crate::batch::{grid, Batch};
use crate::error::Result;
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::bytes_of;

const KERNEL: Kernel = Kernel {
    name: "fma_peak",
    source: include_str!("../../../shaders/fma_peak.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

crate::gpu_struct! {
    struct Params {
        iters: u32,
        n: u32,
        _p0: u32,
        _p1: u32,
    }
}

/// The accumulator declarations, rounds and final sum for `nacc` accumulators.
fn generated(nacc: u32) -> crate::registry::Defines {
    let mut decl = String::new();
    let mut body = String::new();
    let mut sum = Vec::new();
    for a in 0..nacc {
        let _ = writeln!(decl, "    var acc{a} = vec4<f32>({}.0);", a + 1);
        let _ = writeln!(body, "        acc{a} = fma(acc{a}, x, y);");
        sum.push(format!("acc{a}.x + acc{a}.y + acc{a}.z + acc{a}.w"));
    }
    vec![("DECL", decl), ("BODY", body), ("SUM", sum.join(" + "))]
}

/// The accumulator counts the benches use.
pub(crate) fn contract() -> Contract {
    let builds = [1, 4, 8, 16].into_iter().map(generated).collect();
    Contract { kernel: KERNEL, entries: vec!["main"], builds, structs: vec![Params::layout()] }
}

/// Record `iters` rounds of `acc = fma(acc, x, y)` on `nacc` vec4 accumulators per element of
/// `x`; returns one value per element. FLOPs: `8 · nacc · iters · x.numel()`.
pub fn fma_peak(batch: &mut Batch, x: &Tensor, nacc: u32, iters: u32) -> Result<Tensor> {
    x.expect_dtype("fma_peak", "x", DType::F32)?;
    let gpu = batch.gpu().clone();
    let n = x.numel() as u32;
    let out = Tensor::empty(&gpu, &[x.numel()], DType::F32)?;
    let pipe = gpu.pipeline(&KERNEL, "main", &generated(nacc))?;
    let p = Params { iters, n, _p0: 0, _p1: 0 };
    // x is bound whole: the bench tensor is fresh, so its offset is 0.
    batch.dispatch(&pipe, bytes_of(&p), &[("x", x), ("out", &out)], grid(&gpu, n.div_ceil(256)))?;
    Ok(out)
}

/// Plain-Rust reference of [`fma_peak`].
pub fn fma_peak_cpu(x: &[f32], nacc: u32, iters: u32) -> Vec<f32> {
    x.iter()
        .map(|&x| {
            (0..nacc)
                .map(|a| {
                    let mut acc = (a + 1) as f32;
                    for _ in 0..iters {
                        acc = acc.mul_add(x, 0.5);
                    }
                    4.0 * acc
                })
                .sum()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, gpu, Rng};

    #[test]
    fn fma_peak_matches_cpu() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(5);
        for &(n, nacc, iters) in &[(1usize, 1u32, 1u32), (257, 4, 7), (1029, 8, 33)] {
            let x = rng.vec(n, -0.9, 0.9);
            let t = Tensor::from_f32(&gpu, &[n], &x).unwrap();
            let mut b = Batch::new(&gpu);
            let o = fma_peak(&mut b, &t, nacc, iters).unwrap();
            b.submit();
            assert_close(
                &format!("fma_peak n={n} nacc={nacc}"),
                &o.read_f32().unwrap(),
                &fma_peak_cpu(&x, nacc, iters),
                1e-4,
                1e-4,
            );
        }
    }
}
