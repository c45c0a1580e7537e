//! The DINOv3 ViT forward pass on the device: patch embedding, CLS + registers, pre-norm blocks
//! (fused qkv, 2-D RoPE on the patch tokens, flash attention, LayerScale + residual in the matmul
//! epilogue, GELU MLP or SwiGLU) and the final LayerNorm.
//!
//! Each block is one submission, so the buffers of a finished block go back to the engine's
//! pool and the next block reuses them: device memory stays at the weights plus about one
//! block's activations, whatever the depth.

use std::collections::HashMap;
#[cfg(not(target_arch = "wasm32"))]
use std::path::Path;
use std::sync::Mutex;

use b3d_engine::ops::{self, Act, Epilogue, HeadView};
use b3d_engine::{Batch, DType, Gpu, Tensor};

use super::config::Config;
use super::error::Dinov3Error;
use super::hf_config::HfConfig;
use super::weights::{self, BlockWeights, FfnWeights, LoadInfo, LoadOptions, Weights};
use crate::weights::WeightsFile;

/// A DINOv3 ViT backbone with its weights on one device.
pub struct Dinov3 {
    gpu: Gpu,
    info: LoadInfo,
    weights: Weights,
    // cos/sin per patch grid (h, w): they depend only on the grid.
    rope: Mutex<HashMap<(usize, usize), (Tensor, Tensor)>>,
}

/// What [`Dinov3::forward_with`] returns besides the final tokens.
#[derive(Clone, Copy, Debug, Default)]
pub struct ForwardOptions {
    /// Keep the un-normed input of the first block and the output of every block.
    pub hidden_states: bool,
}

/// Outputs of one forward pass (device tensors).
pub struct Output {
    /// `[B, N, D]`, final-normed `[CLS, registers, patches]` (transformers' `last_hidden_state`).
    pub last_hidden_state: Tensor,
    /// `[B, N, D]` each: index 0 the embeddings, index i the output of block i, un-normed
    /// (transformers' `hidden_states`); empty unless asked for.
    pub hidden_states: Vec<Tensor>,
    /// `[B, D, h, w]`: the final-normed patch tokens as a map (SAM-3D-Body's image features).
    pub patch_grid: Tensor,
    /// Patch grid (h, w) = (H / 16, W / 16).
    pub grid: (usize, usize),
}

/// Largest input side (pixels) a forward pass takes: 8192 (a 512 × 512 patch grid). Larger
/// requests are refused before anything is allocated; the device's buffer limit usually binds
/// first (see [`Dinov3::check_run`]).
pub const MAX_INPUT_SIDE: usize = 8192;

impl Dinov3 {
    /// Checks, before anything is allocated, that a forward pass over `[b, 3, h, w]` stays
    /// within [`MAX_INPUT_SIDE`] and that every activation it allocates (pixels, tokens, fused
    /// qkv, FFN hidden) fits one device buffer; the error names the tensor, its size and the limit.
    pub fn check_run(&self, b: usize, h: usize, w: usize) -> Result<(), Dinov3Error> {
        check_run(&self.gpu, &self.info.config, b, h, w)
    }

    /// Load a checkpoint in any supported layout and dtype with default options.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load(gpu: &Gpu, path: impl AsRef<Path>) -> Result<Dinov3, Dinov3Error> {
        Self::load_with(gpu, path, &LoadOptions::default())
    }

    /// Load a checkpoint with explicit options (heads, device precision, config); a
    /// transformers-layout file reads the `config.json` beside it unless `opts` gives a config.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load_with(gpu: &Gpu, path: impl AsRef<Path>, opts: &LoadOptions) -> Result<Dinov3, Dinov3Error> {
        let path = path.as_ref();
        let r = WeightsFile::open(path)?;
        Self::build(gpu, &r, opts, || HfConfig::beside(path))
    }

    /// Load from safetensors bytes; `file` names the source in errors. No config file is looked
    /// for (give one in `opts`).
    pub fn from_bytes(gpu: &Gpu, bytes: &[u8], file: &str, opts: &LoadOptions) -> Result<Dinov3, Dinov3Error> {
        Self::from_weights(gpu, &WeightsFile::from_slice(bytes, file)?, opts)
    }

    /// Load from an opened weights file (which may hold other networks too).
    pub fn from_weights(gpu: &Gpu, weights: &WeightsFile<'_>, opts: &LoadOptions) -> Result<Dinov3, Dinov3Error> {
        Self::build(gpu, weights, opts, || Ok(None))
    }

    fn build(
        gpu: &Gpu,
        r: &WeightsFile<'_>,
        opts: &LoadOptions,
        find_config: impl FnOnce() -> Result<Option<HfConfig>, Dinov3Error>,
    ) -> Result<Dinov3, Dinov3Error> {
        let (weights, info) = weights::load(gpu, r, opts, find_config)?;
        Ok(Dinov3 { gpu: gpu.clone(), info, weights, rope: Mutex::new(HashMap::new()) })
    }

    /// A backbone of `config` with random weights (benches, smoke tests); `f16` stores the
    /// matrices as halves.
    pub fn random(gpu: &Gpu, config: &Config, seed: u64, f16: bool) -> Result<Dinov3, Dinov3Error> {
        config.validate().map_err(|detail| Dinov3Error::Invalid { file: "(random weights)".into(), detail })?;
        let weights = weights::random(gpu, config, seed, f16)?;
        let info = LoadInfo {
            layout: super::Layout::Hf,
            prefix: String::new(),
            config: config.clone(),
            f16,
            stored_periods: false,
            config_file: None,
            assumed: Vec::new(),
        };
        Ok(Dinov3 { gpu: gpu.clone(), info, weights, rope: Mutex::new(HashMap::new()) })
    }

    /// The configuration inferred from the checkpoint (and its config, when there is one).
    pub fn config(&self) -> &Config {
        &self.info.config
    }

    /// Layout, prefix and storage of the loaded checkpoint.
    pub fn info(&self) -> &LoadInfo {
        &self.info
    }

    /// The device the weights live on.
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// Run the backbone on `images` `[B, 3, H, W]` (f32, normalised; H and W multiples of 16).
    pub fn forward(&self, images: &Tensor) -> Result<Output, Dinov3Error> {
        self.forward_with(images, &ForwardOptions::default())
    }

    /// Upload host pixels `[B, 3, H, W]` (row-major) and run [`Dinov3::forward_with`].
    pub fn forward_host(
        &self,
        pixels: &[f32],
        shape: [usize; 4],
        opts: &ForwardOptions,
    ) -> Result<Output, Dinov3Error> {
        self.check_run(shape[0], shape[2], shape[3])?;
        let n: usize = shape.iter().product();
        if pixels.len() != n {
            return Err(Dinov3Error::Input(format!(
                "{} pixel values given for shape {shape:?} ({n} values)",
                pixels.len()
            )));
        }
        let t = Tensor::from_f32(&self.gpu, &shape, pixels)?;
        self.forward_with(&t, opts)
    }

    /// [`Dinov3::forward`] with options (per-layer hidden states).
    pub fn forward_with(&self, images: &Tensor, opts: &ForwardOptions) -> Result<Output, Dinov3Error> {
        let cfg = &self.info.config;
        let (b, h, w) = self.check_input(images)?;
        self.check_run(b, h, w)?;
        let (hp, wp) = (h / cfg.patch, w / cfg.patch);
        let (hw, prefix, d) = (hp * wp, cfg.prefix(), cfg.hidden);
        let n = prefix + hw;
        let wts = &self.weights;

        let mut batch = Batch::new(&self.gpu);
        let patches = ops::patch_embed(&mut batch, images, &wts.patch_w, Some(&wts.patch_b), cfg.patch)?;
        let copies: Vec<&Tensor> = (0..b).map(|_| &wts.prefix_tokens).collect();
        let prefix_b = ops::concat(&mut batch, &copies, 0)?;
        let mut x = ops::concat(&mut batch, &[&prefix_b, &patches], 1)?;
        batch.submit();
        drop((patches, prefix_b));

        let mut hidden = Vec::new();
        if opts.hidden_states {
            hidden.push(x.clone());
        }
        let (cos, sin) = self.rope_tables(hp, wp)?;
        for blk in &wts.blocks {
            let mut batch = Batch::new(&self.gpu);
            x = self.block(&mut batch, blk, &x, (b, n), (&cos, &sin))?;
            batch.submit();
            if opts.hidden_states {
                hidden.push(x.clone());
            }
        }

        let mut batch = Batch::new(&self.gpu);
        let y = ops::layer_norm(&mut batch, &x, &wts.norm.0, &wts.norm.1, cfg.eps)?;
        let tokens = ops::slice(&mut batch, &y, 1, prefix, hw)?;
        let patch_grid = ops::permute(&mut batch, &tokens.reshape(&[b, hp, wp, d])?, &[0, 3, 1, 2])?;
        batch.submit();
        Ok(Output { last_hidden_state: y, hidden_states: hidden, patch_grid, grid: (hp, wp) })
    }

    /// `(B, H, W)` of a valid input, or why it is refused.
    fn check_input(&self, images: &Tensor) -> Result<(usize, usize, usize), Dinov3Error> {
        let cfg = &self.info.config;
        let &[b, c, h, w] = images.shape() else {
            return Err(Dinov3Error::Input(format!(
                "images have shape {:?}, expected [B, {}, H, W]",
                images.shape(),
                cfg.channels
            )));
        };
        if images.dtype() != DType::F32 {
            return Err(Dinov3Error::Input(format!("images have dtype {:?}, expected F32", images.dtype())));
        }
        if c != cfg.channels
            || b == 0
            || h == 0
            || w == 0
            || !h.is_multiple_of(cfg.patch)
            || !w.is_multiple_of(cfg.patch)
        {
            return Err(Dinov3Error::Input(format!(
                "images have shape {:?}; expected [B ≥ 1, {}, H, W] with H and W positive multiples of the patch size {}",
                images.shape(),
                cfg.channels,
                cfg.patch
            )));
        }
        Ok((b, h, w))
    }

    fn rope_tables(&self, hp: usize, wp: usize) -> Result<(Tensor, Tensor), Dinov3Error> {
        let mut cache = self.rope.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(t) = cache.get(&(hp, wp)) {
            return Ok(t.clone());
        }
        let dh = self.info.config.head_dim();
        let (c, s) = rope_tables(hp, wp, dh, &self.weights.periods);
        let t = (Tensor::from_f32(&self.gpu, &[hp * wp, dh], &c)?, Tensor::from_f32(&self.gpu, &[hp * wp, dh], &s)?);
        cache.insert((hp, wp), t.clone());
        Ok(t)
    }

    fn block(
        &self,
        batch: &mut Batch,
        blk: &BlockWeights,
        x: &Tensor,
        (b, n): (usize, usize),
        (cos, sin): (&Tensor, &Tensor),
    ) -> Result<Tensor, Dinov3Error> {
        let cfg = &self.info.config;
        let (heads, dh) = (cfg.heads, cfg.head_dim());
        let h1 = ops::layer_norm(batch, x, &blk.norm1.0, &blk.norm1.1, cfg.eps)?;
        let qkv = ops::linear(batch, &h1, &blk.qkv_w, Epilogue { bias: blk.qkv_b.as_ref(), ..Default::default() })?;
        let view = |which| HeadView::qkv(b, n, heads, dh, which);
        // RoPE rotates the patch tokens of q and k in place inside the fused tensor.
        ops::rope(batch, &qkv, view(0), cos, sin, cfg.prefix())?;
        ops::rope(batch, &qkv, view(1), cos, sin, cfg.prefix())?;
        let att = ops::attention(batch, (&qkv, view(0)), (&qkv, view(1)), (&qkv, view(2)), 1.0 / (dh as f32).sqrt())?;
        let x1 = ops::linear(
            batch,
            &att,
            &blk.o.0,
            Epilogue { bias: Some(&blk.o.1), scale: Some(&blk.ls1), residual: Some(x), ..Default::default() },
        )?;
        let h2 = ops::layer_norm(batch, &x1, &blk.norm2.0, &blk.norm2.1, cfg.eps)?;
        let x2 = match &blk.ffn {
            FfnWeights::Mlp { fc1, fc2 } => {
                let a = ops::linear(
                    batch,
                    &h2,
                    &fc1.0,
                    Epilogue { bias: Some(&fc1.1), act: Act::Gelu, ..Default::default() },
                )?;
                ops::linear(
                    batch,
                    &a,
                    &fc2.0,
                    Epilogue { bias: Some(&fc2.1), scale: Some(&blk.ls2), residual: Some(&x1), act: Act::None },
                )?
            }
            FfnWeights::SwiGlu { w1, w2, w3 } => {
                let g = ops::linear(batch, &h2, &w1.0, Epilogue { bias: Some(&w1.1), ..Default::default() })?;
                let u = ops::linear(batch, &h2, &w2.0, Epilogue { bias: Some(&w2.1), ..Default::default() })?;
                let a = ops::swiglu(batch, &g, &u)?;
                ops::linear(
                    batch,
                    &a,
                    &w3.0,
                    Epilogue { bias: Some(&w3.1), scale: Some(&blk.ls2), residual: Some(&x1), act: Act::None },
                )?
            }
        };
        Ok(x2)
    }
}

/// cos and sin tables `[h·w, head_dim]` for DINOv3's axial RoPE with the given periods
/// (`head_dim / 4` of them): patch centres `2(i + 0.5)/n − 1` per axis ("separate"
/// normalisation), angles `2π·y/P_f` then `2π·x/P_f`, tiled twice along head_dim.
pub fn rope_tables(h: usize, w: usize, head_dim: usize, periods: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let f = periods.len();
    let half = head_dim / 2;
    let two_pi = 2.0 * std::f32::consts::PI;
    let mut cos = vec![0.0f32; h * w * head_dim];
    let mut sin = vec![0.0f32; h * w * head_dim];
    for r in 0..h {
        // f32 like the reference; only sin/cos themselves are evaluated wider.
        let y = 2.0 * ((r as f32 + 0.5) / h as f32) - 1.0;
        for c in 0..w {
            let x = 2.0 * ((c as f32 + 0.5) / w as f32) - 1.0;
            let row = (r * w + c) * head_dim;
            for (k, &per) in periods.iter().enumerate() {
                for (slot, coord) in [(k, y), (f + k, x)] {
                    let a = (two_pi * coord / per) as f64;
                    for tile in [0, half] {
                        if slot + tile < head_dim {
                            cos[row + slot + tile] = a.cos() as f32;
                            sin[row + slot + tile] = a.sin() as f32;
                        }
                    }
                }
            }
        }
    }
    (cos, sin)
}

/// [`Dinov3::check_run`] for a configuration on a device.
pub fn check_run(gpu: &Gpu, cfg: &Config, b: usize, h: usize, w: usize) -> Result<(), Dinov3Error> {
    if h > MAX_INPUT_SIDE || w > MAX_INPUT_SIDE {
        return Err(Dinov3Error::Input(format!(
            "input of {h}×{w} pixels exceeds the largest side of {MAX_INPUT_SIDE} pixels"
        )));
    }
    let patch = cfg.patch.max(1);
    let n = cfg.prefix() + (h / patch) * (w / patch);
    let limit = gpu.limits().max_buffer_size;
    let tensors = [
        ("pixel_values [B, 3, H, W]", [b, cfg.channels, h, w].iter().product::<usize>()),
        ("tokens [B, N, D]", b * n * cfg.hidden),
        ("qkv [B, N, 3D]", b * n * 3 * cfg.hidden),
        ("FFN hidden [B, N, intermediate]", b * n * cfg.intermediate),
    ];
    for (what, numel) in tensors {
        let bytes = (numel as u64).saturating_mul(4);
        if bytes > limit {
            return Err(b3d_engine::EngineError::TooLarge {
                what: format!("{what} for a {b}×{h}×{w} input"),
                bytes,
                limit,
                kind: "buffer",
            }
            .into());
        }
    }
    Ok(())
}
