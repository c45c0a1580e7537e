//! `b3d-wgpu backbone`: run a DINOv3 ViT on an image or on `pixel_values` and write its tokens.
//!
//! Image input (PNG): converted to RGB, resized to `--size` with a triangle (bilinear,
//! antialiased when shrinking) filter, scaled to [0, 1] and normalised with the ImageNet mean
//! and std, as transformers' DINOv3 image processor does (default 224×224; SAM-3D-Body uses
//! 512×512). The resize works on 8-bit pixels, so values match the processor closely but not
//! bit for bit; feed a safetensors `pixel_values [B, 3, H, W]` for exact inputs.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use b3d_wgpu::image_input::{self, ImageLimits};
use b3d_wgpu::model::dinov3::{
    Dinov3, ForwardOptions, LoadOptions, Variant, IMAGENET_MEAN, IMAGENET_STD, MAX_INPUT_SIDE,
};

use super::PrecisionArg;
use b3d_wgpu::tensorio::{check_outputs_finite, write_f32, OutTensor, TensorFile};

/// Arguments of `backbone`.
#[derive(clap::Args)]
pub struct Args {
    /// DINOv3 weights (.safetensors; transformers, Meta or Comfy-Org names; f32, f16 or bf16).
    #[arg(long)]
    weights: PathBuf,
    /// A PNG image, or a .safetensors file holding `pixel_values` [B, 3, H, W] (already normalised).
    #[arg(long)]
    input: PathBuf,
    /// Output .safetensors: last_hidden_state, hidden_state_{i}, pooler_output, patch_grid.
    #[arg(long)]
    out: PathBuf,
    /// Size an image is resized to: `N` (square) or `HxW`, multiples of 16.
    #[arg(long, default_value = "224")]
    size: String,
    /// Attention heads, for checkpoints without a config.json beside them whose head_dim is not the
    /// released variants' 64 (128 for the 7B).
    #[arg(long)]
    heads: Option<usize>,
    /// Weight matrices on the device: auto (f16 for 16-bit files), f32 or f16.
    #[arg(long, value_enum, default_value_t = PrecisionArg::Auto)]
    precision: PrecisionArg,
    /// Skip the per-layer hidden states (smaller output).
    #[arg(long)]
    no_hidden_states: bool,
    /// Largest input image in pixels (width × height), checked from the header before decoding.
    #[arg(long, default_value_t = image_input::DEFAULT_MAX_PIXELS)]
    max_image_pixels: u64,
}

/// Load the backbone, run it once and write its outputs.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    // The cheap checks first: a bad size or image is refused before the weights load.
    let input = Input::open(&args.input, &args.size, &ImageLimits { max_pixels: args.max_image_pixels })
        .with_context(|| format!("reading the input {}", args.input.display()))?;
    let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU")?;
    let precision = args.precision.into();
    let t0 = Instant::now();
    let opts = LoadOptions { heads: args.heads, precision, ..Default::default() };
    let model = Dinov3::load_with(&gpu, &args.weights, &opts)
        .with_context(|| format!("loading DINOv3 weights from {}", args.weights.display()))?;
    let cfg = model.config();
    let info = model.info();
    println!(
        "weights: {} layout (prefix `{}`), {}: D {}, {} layers, {} heads, {:?} FFN {}, {} registers, matrices {} ({:.1} s)",
        info.layout.name(),
        info.prefix,
        Variant::of(cfg).map(|v| v.hub_name()).unwrap_or("custom configuration"),
        cfg.hidden,
        cfg.layers,
        cfg.heads,
        cfg.ffn,
        cfg.intermediate,
        cfg.registers,
        if info.f16 { "f16" } else { "f32" },
        t0.elapsed().as_secs_f64()
    );
    if let Some(c) = &info.config_file {
        println!("config: {c}");
    }
    for a in &info.assumed {
        eprintln!("warning: {a}");
    }
    if info.assumed.iter().any(|a| a.starts_with("num_attention_heads")) {
        eprintln!(
            "warning: pass --heads N or put the checkpoint's config.json beside the weights if the guess is wrong"
        );
    }
    let [b, _, h, w] = input.shape();
    model.check_run(b, h, w).with_context(|| format!("running the backbone on {}", args.input.display()))?;
    let (shape, pixels) = input.pixels();
    let t1 = Instant::now();
    let out = model
        .forward_host(&pixels, shape, &ForwardOptions { hidden_states: !args.no_hidden_states })
        .with_context(|| format!("running the backbone on {shape:?}"))?;
    let last = out.last_hidden_state.read_f32().context("reading last_hidden_state back")?;
    println!(
        "forward {shape:?} on {}: {:.3} s, grid {}x{}",
        gpu.info().name,
        t1.elapsed().as_secs_f64(),
        out.grid.0,
        out.grid.1
    );

    let (b, n, d) = (shape[0], last.len() / (shape[0] * cfg.hidden), cfg.hidden);
    let pooled: Vec<f32> = (0..b).flat_map(|i| last[i * n * d..i * n * d + d].to_vec()).collect();
    let mut tensors = vec![
        OutTensor { name: "last_hidden_state".into(), shape: vec![b, n, d], data: last },
        OutTensor { name: "pooler_output".into(), shape: vec![b, d], data: pooled },
        OutTensor {
            name: "patch_grid".into(),
            shape: out.patch_grid.shape().to_vec(),
            data: out.patch_grid.read_f32().context("reading the patch grid back")?,
        },
    ];
    for (i, h) in out.hidden_states.iter().enumerate() {
        tensors.push(OutTensor {
            name: format!("hidden_state_{i}"),
            shape: h.shape().to_vec(),
            data: h.read_f32().with_context(|| format!("reading hidden_state_{i} back"))?,
        });
    }
    check_outputs_finite(&tensors).context("the backbone produced non-finite outputs; nothing written")?;
    write_f32(&args.out, &tensors).with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {} tensors to {}", tensors.len(), args.out.display());
    Ok(())
}

/// `(H, W)` from `N` or `HxW`.
fn parse_size(s: &str) -> anyhow::Result<(usize, usize)> {
    let parse = |v: &str| v.trim().parse::<usize>().with_context(|| format!("--size `{s}`: `{v}` is not a number"));
    let (h, w) = match s.split_once(['x', 'X']) {
        Some((h, w)) => (parse(h)?, parse(w)?),
        None => {
            let n = parse(s)?;
            (n, n)
        }
    };
    if h == 0 || w == 0 || h % 16 != 0 || w % 16 != 0 {
        bail!("--size {s}: height and width must be positive multiples of 16");
    }
    if h > MAX_INPUT_SIDE || w > MAX_INPUT_SIDE {
        bail!("--size {s}: height and width must be at most {MAX_INPUT_SIDE} pixels");
    }
    Ok((h, w))
}

/// The input, read but not yet resized: `pixel_values` or a decoded image and its target size.
enum Input {
    Pixels([usize; 4], Vec<f32>),
    Image(image::RgbImage, (usize, usize)),
}

impl Input {
    /// Reads a safetensors `pixel_values` (every value finite, checked by the reader) or a PNG
    /// image within `limits`; the target size is checked against [`MAX_INPUT_SIDE`] before the
    /// image is read, so an absurd `--size` allocates nothing.
    fn open(path: &Path, size: &str, limits: &ImageLimits) -> anyhow::Result<Input> {
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("safetensors")) {
            let f = TensorFile::open(path)?;
            let t = f.get("pixel_values")?;
            let &[b, c, h, w] = t.shape.as_slice() else {
                bail!("pixel_values has shape {:?}, expected [B, 3, H, W]", t.shape);
            };
            return Ok(Input::Pixels([b, c, h, w], t.data.iter().map(|&v| v as f32).collect()));
        }
        let hw = parse_size(size)?;
        Ok(Input::Image(image_input::read_rgb8(path, limits)?, hw))
    }

    fn shape(&self) -> [usize; 4] {
        match self {
            Input::Pixels(s, _) => *s,
            Input::Image(_, (h, w)) => [1, 3, *h, *w],
        }
    }

    /// Pixels `[B, 3, H, W]`: as given, or the image resized and normalised.
    fn pixels(self) -> ([usize; 4], Vec<f32>) {
        let (img, (h, w)) = match self {
            Input::Pixels(s, p) => return (s, p),
            Input::Image(img, hw) => (img, hw),
        };
        let img = image::imageops::resize(&img, w as u32, h as u32, image::imageops::FilterType::Triangle);
        let mut px = vec![0.0f32; 3 * h * w];
        for (x, y, p) in img.enumerate_pixels() {
            for c in 0..3 {
                px[(c * h + y as usize) * w + x as usize] = (p[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            }
        }
        ([1, 3, h, w], px)
    }
}
