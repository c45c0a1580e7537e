//! Patch embedding: a convolution with stride = kernel = P (DINOv3's `patch_embed`), done as an
//! im2col gather (`shaders/patch_embed.wgsl`) followed by one [`linear`] with the weight viewed
//! as `[D, C·P·P]`, so it reuses the tuned matmul and its bias epilogue.

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::ops::matmul::{linear, Epilogue};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32};

const KERNEL: Kernel = Kernel {
    name: "patch_embed",
    source: include_str!("../../../shaders/patch_embed.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

crate::gpu_struct! {
    struct Params {
        n: u32,
        off_x: u32,
        off_o: u32,
        c: u32,
        h: u32,
        w: u32,
        p: u32,
        hp: u32,
        wp: u32,
        k: u32,
        _p0: u32,
        _p1: u32,
    }
}

/// The kernel has one build.
pub(crate) fn contract() -> Contract {
    Contract { kernel: KERNEL, entries: vec!["main"], builds: vec![vec![]], structs: vec![Params::layout()] }
}

fn bad_shape(detail: String) -> EngineError {
    EngineError::Shape { op: "patch_embed", detail }
}

/// Record the patch embedding of an NCHW f32 `image [B, C, H, W]` with `weight [D, C, P, P]`
/// (f32 or packed f16) and optional `bias [D]`; returns tokens `[B, (H/P)·(W/P), D]` in
/// row-major patch order.
pub fn patch_embed(
    batch: &mut Batch,
    image: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    patch: usize,
) -> Result<Tensor> {
    image.expect_dtype("patch_embed", "image", DType::F32)?;
    if weight.dtype() == DType::U32 {
        return Err(EngineError::DType {
            op: "patch_embed",
            what: "weight",
            got: weight.dtype(),
            expected: "F32 or F16Packed",
        });
    }
    if patch == 0 {
        return Err(EngineError::Invalid { op: "patch_embed", detail: "patch size 0".into() });
    }
    let &[b, c, h, w] = image.shape() else {
        return Err(bad_shape(format!("image has shape {:?}, expected [B, C, H, W]", image.shape())));
    };
    if !h.is_multiple_of(patch) || !w.is_multiple_of(patch) {
        return Err(bad_shape(format!(
            "image {:?} has H = {h}, W = {w}, which must be multiples of the patch size {patch}",
            image.shape()
        )));
    }
    let d = weight.shape().first().copied().unwrap_or(0);
    weight.expect_shape("patch_embed", "weight", &[d, c, patch, patch])?;
    if let Some(bias) = bias {
        bias.expect_dtype("patch_embed", "bias", DType::F32)?;
        bias.expect_shape("patch_embed", "bias", &[d])?;
    }
    let (hp, wp) = (h / patch, w / patch);
    let k = c * patch * patch;
    let rows = b * hp * wp;
    let gpu = batch.gpu().clone();
    let cols = Tensor::empty(&gpu, &[rows, k], DType::F32)?;
    let p = Params {
        n: index_u32("patch_embed", "im2col size", rows * k)?,
        off_x: image.bind_range("image")?.word_offset,
        off_o: cols.bind_range("cols")?.word_offset,
        c: index_u32("patch_embed", "C", c)?,
        h: index_u32("patch_embed", "H", h)?,
        w: index_u32("patch_embed", "W", w)?,
        p: index_u32("patch_embed", "P", patch)?,
        hp: index_u32("patch_embed", "H/P", hp)?,
        wp: index_u32("patch_embed", "W/P", wp)?,
        k: index_u32("patch_embed", "C·P·P", k)?,
        _p0: 0,
        _p1: 0,
    };
    index_u32("patch_embed", "image size", image.numel())?;
    let pipe = gpu.pipeline(&KERNEL, "main", &[])?;
    batch.dispatch(&pipe, bytes_of(&p), &[("image", image), ("cols", &cols)], grid(&gpu, p.n.div_ceil(256)))?;
    let tokens = linear(batch, &cols, &weight.reshape(&[d, k])?, Epilogue { bias, ..Default::default() })?;
    tokens.reshape(&[b, hp * wp, d])
}

/// Plain-Rust reference.
pub mod cpu {
    /// Direct convolution with stride = kernel = `patch`, accumulated in f64; `[B, (H/P)·(W/P), D]`.
    #[allow(clippy::too_many_arguments)]
    pub fn patch_embed(
        image: &[f32],
        weight: &[f32],
        bias: Option<&[f32]>,
        b: usize,
        c: usize,
        h: usize,
        w: usize,
        d: usize,
        patch: usize,
    ) -> Vec<f32> {
        let (hp, wp) = (h / patch, w / patch);
        let mut out = vec![0.0f32; b * hp * wp * d];
        for bi in 0..b {
            for py in 0..hp {
                for px in 0..wp {
                    for o in 0..d {
                        let mut s = bias.map_or(0.0, |v| v[o] as f64);
                        for ci in 0..c {
                            for ky in 0..patch {
                                for kx in 0..patch {
                                    let iv = image[((bi * c + ci) * h + py * patch + ky) * w + px * patch + kx];
                                    let wv = weight[((o * c + ci) * patch + ky) * patch + kx];
                                    s += iv as f64 * wv as f64;
                                }
                            }
                        }
                        out[((bi * hp + py) * wp + px) * d + o] = s as f32;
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

    #[test]
    fn patch_embed_matches_direct_convolution() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(31);
        for &(b, c, p, h, w, d, with_bias) in &[
            (2usize, 3usize, 4usize, 8usize, 12usize, 5usize, true),
            (1, 3, 16, 32, 32, 7, false),
            (1, 3, 16, 32, 32, 7, true),
        ] {
            let img = rng.vec(b * c * h * w, -1.0, 1.0);
            let wt = rng.vec(d * c * p * p, -0.5, 0.5);
            let bias = rng.vec(d, -1.0, 1.0);
            let ti = Tensor::from_f32(&gpu, &[b, c, h, w], &img).unwrap();
            let tw = Tensor::from_f32(&gpu, &[d, c, p, p], &wt).unwrap();
            let tb = Tensor::from_f32(&gpu, &[d], &bias).unwrap();
            let mut bt = Batch::new(&gpu);
            let o = patch_embed(&mut bt, &ti, &tw, with_bias.then_some(&tb), p).unwrap();
            bt.submit();
            assert_eq!(o.shape(), &[b, (h / p) * (w / p), d]);
            let want = cpu::patch_embed(&img, &wt, with_bias.then_some(&bias[..]), b, c, h, w, d, p);
            assert_close(
                &format!("patch_embed B{b} C{c} P{p} {h}x{w} D{d} bias {with_bias}"),
                &o.read_f32().unwrap(),
                &want,
                1e-4,
                1e-4,
            );
        }
    }

    #[test]
    fn patch_embed_reads_an_unaligned_image_view() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(32);
        let (c, p, h, w, d) = (3usize, 4usize, 8usize, 12usize, 5usize);
        let img = rng.vec(3 * c * h * w, -1.0, 1.0);
        let wt = rng.vec(d * c * p * p, -0.5, 0.5);
        // A [1, C, H, W] view one image row past the start of the buffer.
        let flat = Tensor::from_f32(&gpu, &[3 * c * h, w], &img).unwrap();
        let view = flat.narrow(1, c * h).unwrap().reshape(&[1, c, h, w]).unwrap();
        let tw = Tensor::from_f32(&gpu, &[d, c, p, p], &wt).unwrap();
        let mut bt = Batch::new(&gpu);
        let o = patch_embed(&mut bt, &view, &tw, None, p).unwrap();
        bt.submit();
        let want = cpu::patch_embed(&img[w..w + c * h * w], &wt, None, 1, c, h, w, d, p);
        assert_close("patch_embed on a view", &o.read_f32().unwrap(), &want, 1e-4, 1e-4);
    }

    #[test]
    fn patch_embed_refuses_bad_shapes() {
        let (_g, gpu) = gpu();
        let img = Tensor::from_f32(&gpu, &[1, 3, 8, 10], &[0.0; 240]).unwrap();
        let wt = Tensor::from_f32(&gpu, &[5, 3, 4, 4], &[0.0; 240]).unwrap();
        let mut b = Batch::new(&gpu);
        let e = patch_embed(&mut b, &img, &wt, None, 4).unwrap_err().to_string();
        assert!(e.contains("W = 10") && e.contains("multiples of the patch size 4"), "{e}");
        let img = Tensor::from_f32(&gpu, &[1, 3, 8, 8], &[0.0; 192]).unwrap();
        let wt2 = Tensor::from_f32(&gpu, &[5, 2, 4, 4], &[0.0; 160]).unwrap();
        let e = patch_embed(&mut b, &img, &wt2, None, 4).unwrap_err().to_string();
        assert!(e.contains("weight") && e.contains("[5, 3, 4, 4]"), "{e}");
        let bias = Tensor::from_f32(&gpu, &[4], &[0.0; 4]).unwrap();
        let e = patch_embed(&mut b, &img, &wt, Some(&bias), 4).unwrap_err().to_string();
        assert!(e.contains("bias") && e.contains("[5]"), "{e}");
        let e = patch_embed(&mut b, &img.reshape(&[3, 8, 8]).unwrap(), &wt, None, 4).unwrap_err().to_string();
        assert!(e.contains("[B, C, H, W]"), "{e}");
        assert!(b.is_empty());
    }
}
