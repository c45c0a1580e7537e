//! Bilinear grid sampling with PyTorch's `F.grid_sample(mode='bilinear', padding_mode='zeros',
//! align_corners=False)` semantics (`shaders/grid_sample.wgsl`).

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32};

const KERNEL: Kernel = Kernel {
    name: "grid_sample",
    source: include_str!("../../../shaders/grid_sample.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

crate::gpu_struct! {
    struct Params {
        n: u32,
        off_x: u32,
        off_g: u32,
        off_o: u32,
        c: u32,
        h: u32,
        w: u32,
        hw_out: u32,
    }
}

/// The kernel has one build.
pub(crate) fn contract() -> Contract {
    Contract { kernel: KERNEL, entries: vec!["main"], builds: vec![vec![]], structs: vec![Params::layout()] }
}

/// Record `F.grid_sample(input, grid, mode='bilinear', padding_mode='zeros', align_corners=False)`
/// for f32 `input [B, C, H, W]` and `grid [B, Ho, Wo, 2]` holding (x, y) in [-1, 1]; returns
/// `[B, C, Ho, Wo]`. Neighbours outside the image contribute 0.
pub fn grid_sample(batch: &mut Batch, input: &Tensor, grid_xy: &Tensor) -> Result<Tensor> {
    input.expect_dtype("grid_sample", "input", DType::F32)?;
    grid_xy.expect_dtype("grid_sample", "grid", DType::F32)?;
    let &[b, c, h, w] = input.shape() else {
        return Err(EngineError::Shape {
            op: "grid_sample",
            detail: format!("input has shape {:?}, expected [B, C, H, W]", input.shape()),
        });
    };
    let (ho, wo) = match *grid_xy.shape() {
        [gb, ho, wo, 2] if gb == b => (ho, wo),
        ref s => {
            return Err(EngineError::Shape {
                op: "grid_sample",
                detail: format!("grid has shape {s:?}, expected [{b}, Ho, Wo, 2]"),
            })
        }
    };
    let gpu = batch.gpu().clone();
    let out = Tensor::empty(&gpu, &[b, c, ho, wo], DType::F32)?;
    let n = b * c * ho * wo;
    if n == 0 {
        return Ok(out);
    }
    index_u32("grid_sample", "input size", input.numel())?;
    index_u32("grid_sample", "grid size", grid_xy.numel())?;
    // The kernel compares taps against H and W as i32.
    if h > i32::MAX as usize / 2 || w > i32::MAX as usize / 2 {
        return Err(EngineError::Invalid {
            op: "grid_sample",
            detail: format!("input {:?} is too large for 32-bit pixel coordinates", input.shape()),
        });
    }
    let p = Params {
        n: index_u32("grid_sample", "output size", n)?,
        off_x: input.bind_range("input")?.word_offset,
        off_g: grid_xy.bind_range("grid")?.word_offset,
        off_o: out.bind_range("out")?.word_offset,
        c: index_u32("grid_sample", "C", c)?,
        h: index_u32("grid_sample", "H", h)?,
        w: index_u32("grid_sample", "W", w)?,
        hw_out: index_u32("grid_sample", "Ho·Wo", ho * wo)?,
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[])?;
    batch.dispatch(
        &pipe,
        bytes_of(&p),
        &[("input", input), ("grid", grid_xy), ("out", &out)],
        grid(&gpu, p.n.div_ceil(256)),
    )?;
    Ok(out)
}

/// Plain-Rust reference.
pub mod cpu {
    /// Bilinear, zero padding, align_corners=False, in f64; `input [B, C, H, W]`,
    /// `grid [B, Ho, Wo, 2]` → `[B, C, Ho, Wo]`.
    #[allow(clippy::too_many_arguments)]
    pub fn grid_sample(
        input: &[f32],
        grid: &[f32],
        b: usize,
        c: usize,
        h: usize,
        w: usize,
        ho: usize,
        wo: usize,
    ) -> Vec<f32> {
        let mut out = vec![0.0f32; b * c * ho * wo];
        for bi in 0..b {
            for pt in 0..ho * wo {
                let g = 2 * (bi * ho * wo + pt);
                let ix = ((grid[g] as f64 + 1.0) * w as f64 - 1.0) / 2.0;
                let iy = ((grid[g + 1] as f64 + 1.0) * h as f64 - 1.0) / 2.0;
                let (x0, y0) = (ix.floor(), iy.floor());
                let (fx, fy) = (ix - x0, iy - y0);
                for ci in 0..c {
                    let plane = &input[(bi * c + ci) * h * w..][..h * w];
                    let mut v = 0.0f64;
                    for (dy, wy) in [(0.0, 1.0 - fy), (1.0, fy)] {
                        for (dx, wx) in [(0.0, 1.0 - fx), (1.0, fx)] {
                            let (y, x) = (y0 + dy, x0 + dx);
                            if y >= 0.0 && x >= 0.0 && y < h as f64 && x < w as f64 {
                                v += wy * wx * plane[y as usize * w + x as usize] as f64;
                            }
                        }
                    }
                    out[(bi * c + ci) * ho * wo + pt] = v as f32;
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

    fn sample(gpu: &crate::Gpu, input: &Tensor, g: &Tensor) -> Vec<f32> {
        let mut b = Batch::new(gpu);
        let o = grid_sample(&mut b, input, g).unwrap();
        b.submit();
        o.read_f32().unwrap()
    }

    #[test]
    fn grid_sample_matches_cpu_inside_on_and_outside_the_border() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(41);
        let (b, c, h, w, ho, wo) = (2usize, 3usize, 7usize, 5usize, 4usize, 9usize);
        let img = rng.vec(b * c * h * w, -2.0, 2.0);
        let mut grid = rng.vec(b * ho * wo * 2, -1.3, 1.3);
        // Exact borders, corners, pixel centres and points just outside.
        let special = [
            (-1.0f32, -1.0f32),
            (1.0, 1.0),
            (-1.0, 1.0),
            (1.0, -1.0),
            (1.2, 0.0),
            (0.0, -1.3),
            (1.0 / 5.0 - 1.0, 1.0 / 7.0 - 1.0),
            (0.0, 0.0),
            (-1.3, -1.3),
        ];
        for (k, &(x, y)) in special.iter().enumerate() {
            grid[2 * k] = x;
            grid[2 * k + 1] = y;
        }
        let ti = Tensor::from_f32(&gpu, &[b, c, h, w], &img).unwrap();
        let tg = Tensor::from_f32(&gpu, &[b, ho, wo, 2], &grid).unwrap();
        let got = sample(&gpu, &ti, &tg);
        assert_close(
            "grid_sample 2x3x7x5 -> 4x9",
            &got,
            &cpu::grid_sample(&img, &grid, b, c, h, w, ho, wo),
            1e-5,
            1e-5,
        );

        // Unaligned views of both operands.
        let big_img = Tensor::from_f32(&gpu, &[b * c * h + 1, w], &[vec![0.0; w], img.clone()].concat()).unwrap();
        let vi = big_img.narrow(1, b * c * h).unwrap().reshape(&[b, c, h, w]).unwrap();
        let big_grid = Tensor::from_f32(&gpu, &[b * ho * wo * 2 + 1], &[vec![9.0], grid.clone()].concat()).unwrap();
        let vg = big_grid.narrow(1, b * ho * wo * 2).unwrap().reshape(&[b, ho, wo, 2]).unwrap();
        assert_eq!(sample(&gpu, &vi, &vg), got, "grid_sample on views");
    }

    #[test]
    fn grid_sample_matches_hand_computed_values() {
        let (_g, gpu) = gpu();
        // 2×2 image [[1, 2], [3, 4]]: (-1, -1) lands on ix = iy = -0.5, a quarter of pixel (0, 0);
        // (0, 0) is the centre, the mean; (1, 1) a quarter of pixel (1, 1); (-0.5, -0.5) the
        // centre of pixel (0, 0); (0, -1) half of the top row's mean.
        let img = Tensor::from_f32(&gpu, &[1, 1, 2, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        let pts = [-1.0, -1.0, 0.0, 0.0, 1.0, 1.0, -0.5, -0.5, 0.0, -1.0, 0.5, 0.5];
        let g = Tensor::from_f32(&gpu, &[1, 1, 6, 2], &pts).unwrap();
        assert_close("2x2 hand values", &sample(&gpu, &img, &g), &[0.25, 2.5, 1.0, 1.0, 0.75, 4.0], 1e-6, 1e-6);

        // Every pixel centre x = (2j + 1)/W − 1, y = (2i + 1)/H − 1 returns the pixel itself.
        let (h, w) = (7usize, 5usize);
        let data: Vec<f32> = (0..h * w).map(|v| v as f32 * 0.5 - 3.0).collect();
        let img = Tensor::from_f32(&gpu, &[1, 1, h, w], &data).unwrap();
        let mut pts = Vec::new();
        for i in 0..h {
            for j in 0..w {
                pts.push((2 * j + 1) as f32 / w as f32 - 1.0);
                pts.push((2 * i + 1) as f32 / h as f32 - 1.0);
            }
        }
        let g = Tensor::from_f32(&gpu, &[1, h, w, 2], &pts).unwrap();
        assert_close("pixel centres", &sample(&gpu, &img, &g), &data, 1e-5, 1e-5);
    }

    #[test]
    fn grid_sample_refuses_bad_shapes() {
        let (_g, gpu) = gpu();
        let img = Tensor::from_f32(&gpu, &[2, 1, 2, 2], &[0.0; 8]).unwrap();
        let mut b = Batch::new(&gpu);
        let g = Tensor::from_f32(&gpu, &[1, 1, 1, 2], &[0.0; 2]).unwrap();
        let e = grid_sample(&mut b, &img, &g).unwrap_err().to_string();
        assert!(e.contains("grid") && e.contains("[2, Ho, Wo, 2]"), "{e}");
        let g3 = Tensor::from_f32(&gpu, &[2, 1, 1, 3], &[0.0; 6]).unwrap();
        assert!(grid_sample(&mut b, &img, &g3).is_err());
        let e = grid_sample(&mut b, &img.reshape(&[2, 2, 2]).unwrap(), &g).unwrap_err().to_string();
        assert!(e.contains("input") && e.contains("[B, C, H, W]"), "{e}");
        assert!(b.is_empty());
    }
}
