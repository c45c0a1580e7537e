//! Image-side conditioning between the backbone and the decoder (docs/architecture.md#data-flow): the
//! `no_mask_embed` added to the features, the per-pixel camera-ray map of each crop, its
//! antialiased ×1/16 bilinear downsample, the 99 ray Fourier channels, the 1×1 conv over
//! `[features; Fourier]` with its channel LayerNorm (the decoder context and the map the keypoint
//! tokens sample), and the random-Fourier positional encoding of the context grid and of points.
//!
//! The ray, Fourier and positional-encoding tensors depend only on the crop geometry and a
//! stored 2×F matrix (about 10⁵ numbers), so they are computed on the host, in f32 with the
//! reference's operation order, and uploaded; the 1.8-GMAC conv and the LayerNorm run on the
//! device through the engine's matmul and LayerNorm kernels. [`cpu`] is the plain-Rust reference
//! of the device part.

use b3d_engine::ops::{self, Epilogue};
use b3d_engine::{Batch, Gpu, Tensor};

use super::error::Sam3dError;
use super::weights::{Sam3dWeights, RAY_FOURIER};

/// Frequency bands per ray coordinate.
pub const FOURIER_BANDS: usize = 16;
/// `max_resolution` of the Fourier encoding: the bands run over `linspace(1, 64/2, 16)`.
pub const FOURIER_MAX_RES: f32 = 64.0;
/// Crop pixels per feature cell along each axis (the backbone's patch size).
pub const DOWNSAMPLE: usize = 16;
/// LayerNorm2d epsilon of `ray_cond_emb.norm`.
pub const LN_EPS: f32 = 1e-6;

/// What one crop's ray map needs: its crop matrix and the image intrinsics (both f32, as the
/// network receives `affine_trans` and `cam_int`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayCamera {
    /// Full image → crop, 2×3.
    pub affine: [[f32; 3]; 2],
    /// Intrinsics K, 3×3.
    pub k: [[f32; 3]; 3],
}

/// Which decoder's copies of the conditioning weights to read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Branch {
    /// The body decoder (`ray_cond_emb`, `prompt_encoder.pe_layer`).
    Body,
    /// The hand decoder (`ray_cond_emb_hand`, `hand_pe_layer`).
    Hand,
}

impl Branch {
    fn ray_cond(self) -> &'static str {
        match self {
            Branch::Body => "ray_cond_emb",
            Branch::Hand => "ray_cond_emb_hand",
        }
    }

    fn pe_matrix(self) -> &'static str {
        match self {
            Branch::Body => "prompt_encoder.pe_layer.positional_encoding_gaussian_matrix",
            Branch::Hand => "hand_pe_layer.positional_encoding_gaussian_matrix",
        }
    }
}

/// Ray map of a crop of `h × w` pixels, channel-first `[2, h, w]`: for crop pixel index (x, y)
/// (integers, no half-pixel offset) the full-image position `X = x/M00 − M02/M00`,
/// `Y = y/M11 − M12/M11` and the ray `((X − K02)/K00, (Y − K12)/K11)`, in f32 as upstream.
pub fn ray_map(cam: &RayCamera, h: usize, w: usize) -> Vec<f32> {
    let (rx, ry) = ray_axes(cam, h, w);
    let mut out = Vec::with_capacity(2 * h * w);
    for _ in 0..h {
        out.extend_from_slice(&rx);
    }
    for &v in &ry {
        out.extend(std::iter::repeat_n(v, w));
    }
    out
}

/// The two factors of the separable ray map: x-rays per column `[w]`, y-rays per row `[h]`.
pub fn ray_axes(cam: &RayCamera, h: usize, w: usize) -> (Vec<f32>, Vec<f32>) {
    let [[m00, _, m02], [_, m11, m12]] = cam.affine;
    let k = &cam.k;
    let (ox, oy) = (m02 / m00, m12 / m11);
    let rx = (0..w).map(|x| (x as f32 / m00 - ox - k[0][2]) / k[0][0]).collect();
    let ry = (0..h).map(|y| (y as f32 / m11 - oy - k[1][2]) / k[1][1]).collect();
    (rx, ry)
}

/// Taps of PyTorch's antialiased bilinear resampling (`F.interpolate(mode="bilinear",
/// align_corners=False, antialias=True)`) from `n_in` to `n_out` samples along one axis: for
/// output i, the first input index and the normalised triangle weights. When downscaling by s
/// the triangle is s wide on each side and truncated at the borders, which biases the first
/// and last outputs inwards.
pub fn aa_bilinear_taps(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = n_in as f32 / n_out as f32;
    let support = if scale >= 1.0 { scale } else { 1.0 };
    let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    (0..n_out)
        .map(|i| {
            let center = scale * (i as f32 + 0.5);
            // Truncation toward zero, as the reference's int64 cast.
            let lo = ((center - support + 0.5) as i64).max(0) as usize;
            let hi = ((center + support + 0.5) as i64).min(n_in as i64).max(lo as i64) as usize;
            let mut w: Vec<f32> =
                (lo..hi).map(|j| (1.0 - ((j as f32 - center + 0.5) * invscale).abs()).max(0.0)).collect();
            let total: f32 = w.iter().sum();
            if total != 0.0 {
                w.iter_mut().for_each(|v| *v /= total);
            }
            (lo, w)
        })
        .collect()
}

/// Antialiased bilinear resize of a channel-first `[c, h, w]` map to `[c, ho, wo]`: the width
/// pass first, then the height pass, accumulating in f32 like the reference's CPU kernel.
pub fn downsample_aa(x: &[f32], c: usize, h: usize, w: usize, ho: usize, wo: usize) -> Vec<f32> {
    let tx = aa_bilinear_taps(w, wo);
    let ty = aa_bilinear_taps(h, ho);
    let mut out = vec![0.0f32; c * ho * wo];
    let mut tmp = vec![0.0f32; h * wo];
    for ch in 0..c {
        let src = &x[ch * h * w..(ch + 1) * h * w];
        for r in 0..h {
            for (o, (lo, wt)) in tx.iter().enumerate() {
                tmp[r * wo + o] = wt.iter().zip(&src[r * w + lo..]).fold(0.0f32, |a, (wv, sv)| a + wv * sv);
            }
        }
        for (o, (lo, wt)) in ty.iter().enumerate() {
            for col in 0..wo {
                out[(ch * ho + o) * wo + col] =
                    wt.iter().enumerate().fold(0.0f32, |a, (j, wv)| a + wv * tmp[(lo + j) * wo + col]);
            }
        }
    }
    out
}

/// `torch.linspace(start, end, steps)` in f32, bit for bit: the first half counts up from
/// `start`, the second half down from `end`.
pub fn linspace_f32(start: f32, end: f32, steps: usize) -> Vec<f32> {
    if steps == 1 {
        return vec![start];
    }
    let step = (end - start) / (steps - 1) as f32;
    let half = steps / 2;
    (0..steps).map(|i| if i < half { start + step * i as f32 } else { end - step * (steps - i - 1) as f32 }).collect()
}

/// Fourier features of a downsampled ray map `[2, n]` (channel-first): with p = (rx, ry, 1) and
/// f = linspace(1, 32, 16), `v[d·16 + k] = p_d·f_k` and the 99 channels are `[p, sin(πv), cos(πv)]`,
/// channel-first `[99, n]`.
pub fn fourier_features(rays: &[f32], n: usize) -> Vec<f32> {
    let bands = linspace_f32(1.0, FOURIER_MAX_RES / 2.0, FOURIER_BANDS);
    let pi = std::f32::consts::PI;
    let nv = 3 * FOURIER_BANDS;
    let mut out = vec![0.0f32; RAY_FOURIER * n];
    for i in 0..n {
        let p = [rays[i], rays[n + i], 1.0f32];
        for c in 0..3 {
            out[c * n + i] = p[c];
        }
        for (d, &pd) in p.iter().enumerate() {
            for (k, &f) in bands.iter().enumerate() {
                let a = (pi * (pd * f)) as f64;
                let ch = d * FOURIER_BANDS + k;
                out[(3 + ch) * n + i] = a.sin() as f32;
                out[(3 + nv + ch) * n + i] = a.cos() as f32;
            }
        }
    }
    out
}

/// The 99 Fourier channels of one crop at the feature grid `gh × gw` (crop = 16× larger):
/// ray map → antialiased downsample → [`fourier_features`]. Channel-first `[99, gh·gw]`.
pub fn ray_fourier(cam: &RayCamera, gh: usize, gw: usize) -> Vec<f32> {
    let (h, w) = (gh * DOWNSAMPLE, gw * DOWNSAMPLE);
    let ds = downsample_aa(&ray_map(cam, h, w), 2, h, w, gh, gw);
    fourier_features(&ds, gh * gw)
}

/// Random-Fourier positional encoding of points `xy` in [0, 1]² with the stored Gaussian matrix
/// `g [2, F]`: `a = 2π·((2·xy − 1)·g)`, `[sin a, cos a]` → `[n, 2F]`.
pub fn pe_encode(g: &[f32], feats: usize, xy: &[[f32; 2]]) -> Vec<f32> {
    let two_pi = (2.0 * std::f64::consts::PI) as f32;
    let mut out = vec![0.0f32; xy.len() * 2 * feats];
    for (i, p) in xy.iter().enumerate() {
        let c = [2.0 * p[0] - 1.0, 2.0 * p[1] - 1.0];
        let row = &mut out[i * 2 * feats..(i + 1) * 2 * feats];
        for j in 0..feats {
            let proj = (c[0] as f64 * g[j] as f64 + c[1] as f64 * g[feats + j] as f64) as f32;
            let a = (two_pi * proj) as f64;
            row[j] = a.sin() as f32;
            row[feats + j] = a.cos() as f32;
        }
    }
    out
}

/// Dense positional encoding of an `h × w` grid (cell centres ((j+0.5)/w, (i+0.5)/h)), token-major
/// `[h·w, 2F]` (row-major cells), the layout the decoder's cross-attention keys use.
pub fn dense_pe(g: &[f32], feats: usize, h: usize, w: usize) -> Vec<f32> {
    let pts: Vec<[f32; 2]> =
        (0..h * w).map(|t| [((t % w) as f32 + 0.5) / w as f32, ((t / w) as f32 + 0.5) / h as f32]).collect();
    pe_encode(g, feats, &pts)
}

/// Host copies of the conditioning weights, shapes checked.
#[derive(Clone, Debug)]
pub struct ConditionWeights {
    /// Context width Dc (1280 in the release).
    pub dim: usize,
    /// `prompt_encoder.no_mask_embed.weight` `[Dc]`.
    pub no_mask_embed: Vec<f32>,
    /// `ray_cond_emb.conv.weight` as `[Dc, Dc + 99]` (input channels: features, then Fourier).
    pub conv: Vec<f32>,
    /// `ray_cond_emb.norm.weight` `[Dc]`.
    pub norm_weight: Vec<f32>,
    /// `ray_cond_emb.norm.bias` `[Dc]`.
    pub norm_bias: Vec<f32>,
    /// The PE Gaussian matrix `[2, Dc/2]`.
    pub pe_gaussian: Vec<f32>,
}

impl ConditionWeights {
    /// Read one branch's conditioning weights from an opened checkpoint.
    pub fn load(w: &Sam3dWeights, branch: Branch) -> Result<ConditionWeights, Sam3dError> {
        let dim = w.config().context_dim;
        let rc = branch.ray_cond();
        let cw = ConditionWeights {
            dim,
            no_mask_embed: w.tensor("prompt_encoder.no_mask_embed.weight", &[1, dim])?,
            conv: w.tensor(&format!("{rc}.conv.weight"), &[dim, dim + RAY_FOURIER, 1, 1])?,
            norm_weight: w.tensor(&format!("{rc}.norm.weight"), &[dim])?,
            norm_bias: w.tensor(&format!("{rc}.norm.bias"), &[dim])?,
            pe_gaussian: w.tensor(branch.pe_matrix(), &[2, dim / 2])?,
        };
        cw.check()?;
        Ok(cw)
    }

    /// Check the vector lengths agree with `dim` (for weights built by hand).
    pub fn check(&self) -> Result<(), Sam3dError> {
        let d = self.dim;
        let bad = |what: &'static str, got: usize, want: usize| {
            Err(Sam3dError::input(what, format!("has {got} values, expected {want} for context width {d}")))
        };
        if d == 0 || !d.is_multiple_of(2) {
            return Err(Sam3dError::input(
                "condition.dim",
                format!("context width {d} must be even and positive (the PE has sin and cos halves)"),
            ));
        }
        if self.no_mask_embed.len() != d {
            return bad("no_mask_embed", self.no_mask_embed.len(), d);
        }
        if self.conv.len() != d * (d + RAY_FOURIER) {
            return bad("ray_cond_emb.conv", self.conv.len(), d * (d + RAY_FOURIER));
        }
        if self.norm_weight.len() != d {
            return bad("ray_cond_emb.norm.weight", self.norm_weight.len(), d);
        }
        if self.norm_bias.len() != d {
            return bad("ray_cond_emb.norm.bias", self.norm_bias.len(), d);
        }
        if self.pe_gaussian.len() != d {
            return bad("pe_gaussian", self.pe_gaussian.len(), d);
        }
        Ok(())
    }

    /// Dense PE of the `h × w` feature grid, token-major `[h·w, Dc]`.
    pub fn dense_pe(&self, h: usize, w: usize) -> Vec<f32> {
        dense_pe(&self.pe_gaussian, self.dim / 2, h, w)
    }

    /// Dense PE of the `h × w` feature grid, channel-first `[Dc, h, w]` (the host decoder's layout).
    pub fn dense_pe_planes(&self, h: usize, w: usize) -> Vec<f32> {
        let (n, d) = (h * w, self.dim);
        let tokens = self.dense_pe(h, w);
        let mut out = vec![0.0f32; d * n];
        for t in 0..n {
            for c in 0..d {
                out[c * n + t] = tokens[t * d + c];
            }
        }
        out
    }
}

/// Plain-Rust reference of the device part (channel-first like the reference, f64 sums).
pub mod cpu {
    use super::{ConditionWeights, LN_EPS, RAY_FOURIER};

    /// `features [Dc, n] + no_mask_embed` (broadcast over the n cells).
    pub fn add_no_mask(w: &ConditionWeights, features: &[f32], n: usize) -> Vec<f32> {
        features.iter().enumerate().map(|(i, &v)| v + w.no_mask_embed[i / n]).collect()
    }

    /// LayerNorm2d(Conv1×1([features; fourier])) → `[Dc, n]`, from `features [Dc, n]` (with
    /// the mask embedding already added) and `fourier [99, n]`.
    pub fn context(w: &ConditionWeights, features: &[f32], fourier: &[f32], n: usize) -> Vec<f32> {
        let d = w.dim;
        let k = d + RAY_FOURIER;
        let mut out = vec![0.0f32; d * n];
        let mut col = vec![0.0f64; d];
        for cell in 0..n {
            for (o, acc) in col.iter_mut().enumerate() {
                let row = &w.conv[o * k..(o + 1) * k];
                let mut s = 0.0f64;
                for c in 0..d {
                    s += row[c] as f64 * features[c * n + cell] as f64;
                }
                for c in 0..RAY_FOURIER {
                    s += row[d + c] as f64 * fourier[c * n + cell] as f64;
                }
                *acc = s;
            }
            let mean = col.iter().sum::<f64>() / d as f64;
            let var = col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d as f64;
            let inv = 1.0 / (var + LN_EPS as f64).sqrt();
            for o in 0..d {
                out[o * n + cell] = ((col[o] - mean) * inv * w.norm_weight[o] as f64 + w.norm_bias[o] as f64) as f32;
            }
        }
        out
    }
}

/// The conditioning weights on the device.
pub struct Conditioner {
    gpu: Gpu,
    weights: ConditionWeights,
    no_mask: Tensor,
    conv: Tensor,
    norm: (Tensor, Tensor),
}

/// Device outputs of [`Conditioner::record`] for B crops on an `h × w` feature grid
/// (valid once the batch is submitted).
pub struct Conditioned {
    /// Backbone features + `no_mask_embed`, token-major `[B, h·w, Dc]`.
    pub features: Tensor,
    /// Ray Fourier channels, token-major `[B, h·w, 99]`.
    pub fourier: Tensor,
    /// The ray-conditioned context, token-major `[B, h·w, Dc]` (cross-attention keys/values).
    pub context: Tensor,
    /// The same context as a map `[B, Dc, h, w]` (what keypoint tokens grid-sample).
    pub context_map: Tensor,
    /// Feature grid (h, w).
    pub grid: (usize, usize),
}

impl Conditioner {
    /// Upload the weights.
    pub fn new(gpu: &Gpu, weights: ConditionWeights) -> Result<Conditioner, Sam3dError> {
        weights.check()?;
        let d = weights.dim;
        let no_mask = Tensor::from_f32(gpu, &[d], &weights.no_mask_embed)?;
        let conv = Tensor::from_f32(gpu, &[d, d + RAY_FOURIER], &weights.conv)?;
        let norm =
            (Tensor::from_f32(gpu, &[d], &weights.norm_weight)?, Tensor::from_f32(gpu, &[d], &weights.norm_bias)?);
        Ok(Conditioner { gpu: gpu.clone(), weights, no_mask, conv, norm })
    }

    /// The host weights (for the dense PE and the CPU reference).
    pub fn weights(&self) -> &ConditionWeights {
        &self.weights
    }

    /// Dense PE of an `h × w` grid uploaded token-major `[h·w, Dc]`.
    pub fn dense_pe(&self, h: usize, w: usize) -> Result<Tensor, Sam3dError> {
        Ok(Tensor::from_f32(&self.gpu, &[h * w, self.weights.dim], &self.weights.dense_pe(h, w))?)
    }

    /// Record the conditioning of backbone features `[B, Dc, h, w]` (as the backbone's
    /// `patch_grid`), one [`RayCamera`] per crop.
    pub fn record(&self, batch: &mut Batch, features: &Tensor, cams: &[RayCamera]) -> Result<Conditioned, Sam3dError> {
        let d = self.weights.dim;
        let &[b, c, h, w] = features.shape() else {
            return Err(Sam3dError::input(
                "features",
                format!("has shape {:?}, expected [B, {d}, h, w]", features.shape()),
            ));
        };
        if c != d {
            return Err(Sam3dError::input(
                "features",
                format!("has {c} channels, the checkpoint's context width is {d}"),
            ));
        }
        if cams.len() != b {
            return Err(Sam3dError::input("cameras", format!("{} ray cameras for a batch of {b} crops", cams.len())));
        }
        for (i, cam) in cams.iter().enumerate() {
            let m = cam.affine;
            let k = cam.k;
            if m.iter().flatten().chain(k.iter().flatten()).any(|v| !v.is_finite())
                || m[0][0] == 0.0
                || m[1][1] == 0.0
                || k[0][0] == 0.0
                || k[1][1] == 0.0
            {
                return Err(Sam3dError::input(
                    "cameras",
                    format!("crop {i}: affine {m:?} / K {k:?} must be finite with non-zero scales and focal lengths"),
                ));
            }
        }
        let n = h * w;
        let mut four = Vec::with_capacity(b * n * RAY_FOURIER);
        for cam in cams {
            let f = ray_fourier(cam, h, w);
            for cell in 0..n {
                four.extend((0..RAY_FOURIER).map(|ch| f[ch * n + cell]));
            }
        }
        let fourier = Tensor::from_f32(&self.gpu, &[b, n, RAY_FOURIER], &four)?;
        let tokens = ops::permute(batch, features, &[0, 2, 3, 1])?.reshape(&[b, n, d])?;
        let feats = ops::add(batch, &tokens, &self.no_mask)?;
        let x = ops::concat(batch, &[&feats, &fourier], 2)?;
        let y = ops::linear(batch, &x, &self.conv, Epilogue::default())?;
        let context = ops::layer_norm(batch, &y, &self.norm.0, &self.norm.1, LN_EPS)?;
        let context_map = ops::permute(batch, &context, &[0, 2, 1])?.reshape(&[b, d, h, w])?;
        Ok(Conditioned { features: feats, fourier, context, context_map, grid: (h, w) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Weighted mean input index of each output: where an affine map is effectively sampled.
    fn centres(n_in: usize, n_out: usize) -> Vec<f64> {
        aa_bilinear_taps(n_in, n_out)
            .iter()
            .map(|(lo, w)| w.iter().enumerate().map(|(j, &v)| v as f64 * (lo + j) as f64).sum())
            .collect()
    }

    #[test]
    fn antialias_taps_are_biased_at_the_borders_only() {
        let c = centres(512, 32);
        // As upstream's antialiased resize: interior outputs sit at 16i + 7.5, the truncated border windows at
        // 9.027 and 501.973.
        assert!((c[0] - 9.027).abs() < 1e-3, "{}", c[0]);
        assert!((c[31] - 501.973).abs() < 1e-3, "{}", c[31]);
        for (i, &v) in c.iter().enumerate().take(31).skip(1) {
            assert!((v - (16.0 * i as f64 + 7.5)).abs() < 1e-4, "output {i} centred at {v}");
        }
        for (lo, w) in aa_bilinear_taps(512, 32) {
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6 && lo + w.len() <= 512);
        }
    }

    #[test]
    fn linspace_counts_from_both_ends() {
        let v = linspace_f32(1.0, 32.0, 16);
        assert_eq!((v[0], v[15], v.len()), (1.0, 32.0, 16));
        assert_eq!(linspace_f32(2.0, 5.0, 1), vec![2.0]);
    }

    #[test]
    fn fourier_layout_is_p_then_sin_then_cos() {
        let rays = [0.25f32, -0.5];
        let f = fourier_features(&rays, 1);
        assert_eq!(&f[..3], &[0.25, -0.5, 1.0]);
        // Band 0 (frequency 1) of ry: sin(π·(−0.5)) = −1, cos = 0.
        assert!((f[3 + 16] + 1.0).abs() < 1e-6 && f[3 + 48 + 16].abs() < 1e-6);
        // Constant channel, last band (frequency 32): sin(32π) ≈ 0, cos ≈ 1.
        assert!(f[3 + 47].abs() < 1e-4 && (f[3 + 48 + 47] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn pe_of_the_centre_is_sin_zero_cos_one() {
        let g = [0.3f32, -1.2, 0.7, 2.0];
        let pe = pe_encode(&g, 2, &[[0.5, 0.5]]);
        assert_eq!(pe, vec![0.0, 0.0, 1.0, 1.0]);
    }

    #[test]
    fn hand_built_weights_with_wrong_lengths_are_refused() {
        let w = ConditionWeights {
            dim: 4,
            no_mask_embed: vec![0.0; 4],
            conv: vec![0.0; 4 * 103],
            norm_weight: vec![1.0; 4],
            norm_bias: vec![0.0; 3],
            pe_gaussian: vec![0.0; 4],
        };
        let e = w.check().unwrap_err().to_string();
        assert!(e.contains("ray_cond_emb.norm.bias") && e.contains("expected 4"), "{e}");
    }
}
