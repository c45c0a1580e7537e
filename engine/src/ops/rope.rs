//! DINOv3's 2-D axial rotary position embedding (rotate-half form), applied in place to strided
//! head views, and [`HeadView`], the strided `[batch, tokens, heads, head_dim]` view that the
//! attention kernel reads its operands through (so q, k and v never leave the fused qkv tensor).

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32};

const KERNEL: Kernel = Kernel {
    name: "rope",
    source: include_str!("../../../shaders/rope.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

/// A strided `[batch, tokens, heads, head_dim]` view: element `(b, t, h, d)` lives at element
/// `offset + b·batch_stride + t·token_stride + h·head_stride + d` of the tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeadView {
    /// Batch size.
    pub batch: usize,
    /// Tokens per batch item.
    pub tokens: usize,
    /// Attention heads.
    pub heads: usize,
    /// Channels per head (contiguous).
    pub head_dim: usize,
    /// Element offset of `(0, 0, 0, 0)` inside the tensor.
    pub offset: usize,
    /// Elements between batch items.
    pub batch_stride: usize,
    /// Elements between tokens.
    pub token_stride: usize,
    /// Elements between heads.
    pub head_stride: usize,
}

impl HeadView {
    /// The q (`which` = 0), k (1) or v (2) part of a fused qkv tensor `[batch, tokens, 3·heads·head_dim]`
    /// whose channels are ordered (which, head, d), as DINOv3's qkv Linear produces them.
    pub fn qkv(batch: usize, tokens: usize, heads: usize, head_dim: usize, which: usize) -> HeadView {
        let c = heads * head_dim;
        HeadView {
            batch,
            tokens,
            heads,
            head_dim,
            offset: which * c,
            batch_stride: tokens * 3 * c,
            token_stride: 3 * c,
            head_stride: head_dim,
        }
    }

    /// A contiguous `[batch, tokens, heads·head_dim]` tensor seen as heads.
    pub fn contiguous(batch: usize, tokens: usize, heads: usize, head_dim: usize) -> HeadView {
        let c = heads * head_dim;
        HeadView {
            batch,
            tokens,
            heads,
            head_dim,
            offset: 0,
            batch_stride: tokens * c,
            token_stride: c,
            head_stride: head_dim,
        }
    }

    /// Element index of `(b, t, h, d)` relative to the tensor's start.
    pub fn index(&self, b: usize, t: usize, h: usize, d: usize) -> usize {
        self.offset + b * self.batch_stride + t * self.token_stride + h * self.head_stride + d
    }

    /// One past the largest element index the view touches (0 for an empty view).
    pub fn extent(&self) -> usize {
        if self.batch == 0 || self.tokens == 0 || self.heads == 0 || self.head_dim == 0 {
            return 0;
        }
        self.index(self.batch - 1, self.tokens - 1, self.heads - 1, self.head_dim - 1) + 1
    }

    /// Refuse a view of `t` that is not f32 or reaches past its end, or whose indices overflow 32 bits.
    pub fn check(&self, op: &'static str, what: &'static str, t: &Tensor) -> Result<()> {
        t.expect_dtype(op, what, DType::F32)?;
        let ext = self.extent();
        if ext > t.numel() {
            return Err(EngineError::Shape {
                op,
                detail: format!(
                    "{what} view {self:?} reaches element {} but the tensor {:?} holds {}",
                    ext - 1,
                    t.shape(),
                    t.numel()
                ),
            });
        }
        if (t.offset() + ext) as u64 > u32::MAX as u64 {
            return Err(EngineError::Invalid {
                op,
                detail: format!("{what} view {self:?} exceeds the 32-bit index range"),
            });
        }
        Ok(())
    }
}

/// cos and sin tables, each `[h·w, head_dim]` row-major, computed in f32 as DINOv3's
/// `RopePositionEmbedding` does (coordinates normalised "separate", no augmentation).
pub fn rope_tables(h: usize, w: usize, head_dim: usize, base: f32) -> (Vec<f32>, Vec<f32>) {
    let f = head_dim / 4;
    let half = head_dim / 2;
    // f32 throughout, like the torch module: periods = base ** (2·arange(D/4) / (D/2)).
    let periods: Vec<f32> = (0..f).map(|i| base.powf(2.0 * i as f32 / half as f32)).collect();
    let two_pi = 2.0 * std::f32::consts::PI;
    let mut cos = vec![0.0f32; h * w * head_dim];
    let mut sin = vec![0.0f32; h * w * head_dim];
    for r in 0..h {
        let y = 2.0 * ((r as f32 + 0.5) / h as f32) - 1.0;
        for c in 0..w {
            let x = 2.0 * ((c as f32 + 0.5) / w as f32) - 1.0;
            let row = (r * w + c) * head_dim;
            for (k, &per) in periods.iter().enumerate() {
                for (slot, coord) in [(k, y), (f + k, x)] {
                    let a = (two_pi * coord / per) as f64;
                    let (s, co) = (a.sin() as f32, a.cos() as f32);
                    for tile in [0, half] {
                        if slot + tile < head_dim {
                            cos[row + slot + tile] = co;
                            sin[row + slot + tile] = s;
                        }
                    }
                }
            }
        }
    }
    (cos, sin)
}

crate::gpu_struct! {
    struct Params {
        n: u32,
        hw: u32,
        heads: u32,
        half: u32,
        dh: u32,
        prefix: u32,
        off_x: u32,
        batch_stride: u32,
        token_stride: u32,
        head_stride: u32,
        off_cos: u32,
        off_sin: u32,
    }
}

/// The kernel has one build.
pub(crate) fn contract() -> Contract {
    Contract { kernel: KERNEL, entries: vec!["main"], builds: vec![vec![]], structs: vec![Params::layout()] }
}

/// Rotate, in place, tokens `prefix..prefix + h·w` of every batch item and head of `view` with
/// the `[h·w, head_dim]` tables from [`rope_tables`]; the prefix tokens (CLS, registers) stay as they are.
pub fn rope(batch: &mut Batch, x: &Tensor, view: HeadView, cos: &Tensor, sin: &Tensor, prefix: usize) -> Result<()> {
    view.check("rope", "x", x)?;
    cos.expect_dtype("rope", "cos", DType::F32)?;
    sin.expect_dtype("rope", "sin", DType::F32)?;
    if !view.head_dim.is_multiple_of(2) {
        return Err(EngineError::Invalid { op: "rope", detail: format!("head_dim {} must be even", view.head_dim) });
    }
    let rows = cos.shape().first().copied().unwrap_or(0);
    cos.expect_shape("rope", "cos", &[rows, view.head_dim])?;
    sin.expect_shape("rope", "sin", &[rows, view.head_dim])?;
    if prefix + rows > view.tokens {
        return Err(EngineError::Shape {
            op: "rope",
            detail: format!("{prefix} prefix tokens + {rows} table rows exceed the view's {} tokens", view.tokens),
        });
    }
    let gpu = batch.gpu().clone();
    let half = view.head_dim / 2;
    let n = index_u32("rope", "rotated pairs", view.batch * rows * view.heads * half)?;
    let p = Params {
        n,
        hw: index_u32("rope", "table rows", rows)?,
        heads: index_u32("rope", "heads", view.heads)?,
        half: index_u32("rope", "head_dim / 2", half)?,
        dh: index_u32("rope", "head_dim", view.head_dim)?,
        prefix: index_u32("rope", "prefix", prefix)?,
        off_x: index_u32("rope", "x offset", x.bind_range("x")?.word_offset as usize + view.offset)?,
        batch_stride: index_u32("rope", "batch stride", view.batch_stride)?,
        token_stride: index_u32("rope", "token stride", view.token_stride)?,
        head_stride: index_u32("rope", "head stride", view.head_stride)?,
        off_cos: cos.bind_range("cos")?.word_offset,
        off_sin: sin.bind_range("sin")?.word_offset,
    };
    let pipe = gpu.pipeline(&KERNEL, "main", &[])?;
    batch.dispatch(&pipe, bytes_of(&p), &[("x", x), ("cos", cos), ("sin", sin)], grid(&gpu, n.div_ceil(256)))
}

/// Plain-Rust reference.
pub mod cpu {
    use super::HeadView;

    /// [`super::rope`] on host data: `x` is the whole tensor, `cos`/`sin` are `[rows, head_dim]`.
    pub fn rope(x: &mut [f32], view: &HeadView, cos: &[f32], sin: &[f32], prefix: usize) {
        let dh = view.head_dim;
        let half = dh / 2;
        let rows = cos.len() / dh.max(1);
        for b in 0..view.batch {
            for t in 0..rows {
                for h in 0..view.heads {
                    let base = view.index(b, t + prefix, h, 0);
                    for i in 0..half {
                        let j = i + half;
                        let (a, c) = (x[base + i], x[base + j]);
                        x[base + i] = a * cos[t * dh + i] - c * sin[t * dh + i];
                        x[base + j] = c * cos[t * dh + j] + a * sin[t * dh + j];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, gpu, Rng};

    #[test]
    fn rope_tables_follow_the_dinov3_formula() {
        // h=2, w=4, dh=8, base 100: periods [1, 10]; token (r=1, c=0): y = 0.5, x = -0.75.
        let (cos, sin) = rope_tables(2, 4, 8, 100.0);
        assert_eq!(cos.len(), 2 * 4 * 8);
        let row = 4 * 8;
        let tau = 2.0 * std::f64::consts::PI;
        let want = [tau * 0.5, tau * 0.05, tau * -0.75, tau * -0.075];
        for (k, &a) in want.iter().enumerate() {
            for col in [k, k + 4] {
                assert!(
                    (cos[row + col] as f64 - a.cos()).abs() < 1e-6,
                    "cos col {col}: {} vs {}",
                    cos[row + col],
                    a.cos()
                );
                assert!(
                    (sin[row + col] as f64 - a.sin()).abs() < 1e-6,
                    "sin col {col}: {} vs {}",
                    sin[row + col],
                    a.sin()
                );
            }
        }
        // The last token sits at the mirrored coordinates of the first.
        let (c0, s0) = (&cos[..8], &sin[..8]);
        let (c7, s7) = (&cos[7 * 8..], &sin[7 * 8..]);
        for d in 0..8 {
            assert!((c0[d] - c7[d]).abs() < 1e-6 && (s0[d] + s7[d]).abs() < 1e-6);
        }
    }

    #[test]
    fn rope_matches_cpu_on_qkv_views_and_leaves_the_rest_alone() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(21);
        let (bsz, h, w, dh, heads, prefix) = (2usize, 3usize, 5usize, 8usize, 3usize, 5usize);
        let tokens = prefix + h * w;
        let n = bsz * tokens * 3 * heads * dh;
        let data = rng.vec(n, -2.0, 2.0);
        let (cos, sin) = rope_tables(h, w, dh, 100.0);
        // Leading padding puts the qkv view mid-buffer, off the binding alignment.
        let mut padded = vec![7.0f32; 3];
        padded.extend_from_slice(&data);
        let big = Tensor::from_f32(&gpu, &[padded.len()], &padded).unwrap();
        let x = big.narrow(3, n).unwrap().reshape(&[bsz, tokens, 3 * heads * dh]).unwrap();
        let tc = Tensor::from_f32(&gpu, &[h * w, dh], &cos).unwrap();
        let ts = Tensor::from_f32(&gpu, &[h * w, dh], &sin).unwrap();
        let mut b = Batch::new(&gpu);
        for which in [0, 1] {
            rope(&mut b, &x, HeadView::qkv(bsz, tokens, heads, dh, which), &tc, &ts, prefix).unwrap();
        }
        b.submit();
        let got = x.read_f32().unwrap();
        let mut want = data.clone();
        for which in [0, 1] {
            cpu::rope(&mut want, &HeadView::qkv(bsz, tokens, heads, dh, which), &cos, &sin, prefix);
        }
        assert_close("rope on q and k", &got, &want, 1e-6, 1e-6);
        // Exactly unchanged: the prefix tokens of q and k, all of v, and the padding before the view.
        let q = HeadView::qkv(bsz, tokens, heads, dh, 0);
        let v = HeadView::qkv(bsz, tokens, heads, dh, 2);
        for bi in 0..bsz {
            for t in 0..tokens {
                for hh in 0..heads {
                    for d in 0..dh {
                        let iv = v.index(bi, t, hh, d);
                        assert_eq!(got[iv], data[iv], "v changed at {iv}");
                        if t < prefix {
                            for which in [0, 1] {
                                let i = q.index(bi, t, hh, d) + which * heads * dh;
                                assert_eq!(got[i], data[i], "prefix token {t} changed at {i}");
                            }
                        }
                    }
                }
            }
        }
        assert_ne!(got, data, "rope changed nothing");
        assert_eq!(big.narrow(0, 3).unwrap().read_f32().unwrap(), vec![7.0; 3]);
    }

    #[test]
    fn rope_refuses_views_outside_the_tensor_and_bad_tables() {
        let (_g, gpu) = gpu();
        let x = Tensor::from_f32(&gpu, &[1, 6, 3 * 2 * 8], &[0.0; 6 * 48]).unwrap();
        let (cos, sin) = rope_tables(2, 2, 8, 100.0);
        let tc = Tensor::from_f32(&gpu, &[4, 8], &cos).unwrap();
        let ts = Tensor::from_f32(&gpu, &[4, 8], &sin).unwrap();
        let mut b = Batch::new(&gpu);
        let e = rope(&mut b, &x, HeadView::qkv(1, 7, 2, 8, 0), &tc, &ts, 2).unwrap_err().to_string();
        assert!(e.contains("x view") && e.contains("holds 288"), "{e}");
        let e = rope(&mut b, &x, HeadView::qkv(1, 6, 2, 8, 1), &tc, &ts, 3).unwrap_err().to_string();
        assert!(e.contains("3 prefix tokens + 4 table rows"), "{e}");
        let short = Tensor::from_f32(&gpu, &[4, 4], &[0.0; 16]).unwrap();
        let e = rope(&mut b, &x, HeadView::qkv(1, 6, 2, 8, 1), &short, &ts, 2).unwrap_err().to_string();
        assert!(e.contains("cos has shape [4, 4], expected [4, 8]"), "{e}");
        rope(&mut b, &x, HeadView::qkv(1, 6, 2, 8, 2), &tc, &ts, 2).unwrap();
    }
}
