//! One module per subcommand: its clap arguments and its `run`.

use anyhow::{bail, Context};

pub mod backbone;
pub mod cache;
pub mod cohort;
pub mod em;
pub mod eval;
pub mod fit;
pub mod fk;
pub mod head;
pub mod infer;
pub mod info;
pub mod merge;
pub mod mhr;
pub mod train;

/// `--precision` of the commands that load a backbone: a typo is a usage error, never "auto".
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PrecisionArg {
    /// f16 matrices when the file stores 16-bit ones (f16 or bf16), else f32.
    Auto,
    /// f32 matrices.
    F32,
    /// IEEE half matrices (packed two per word): half the memory.
    F16,
}

impl From<PrecisionArg> for b3d_wgpu::model::dinov3::Precision {
    fn from(p: PrecisionArg) -> Self {
        match p {
            PrecisionArg::Auto => Self::Auto,
            PrecisionArg::F32 => Self::F32,
            PrecisionArg::F16 => Self::F16,
        }
    }
}

/// `n` comma-separated finite numbers.
pub fn numbers<const N: usize>(what: &str, s: &str) -> anyhow::Result<[f32; N]> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>().with_context(|| format!("{what} `{s}`: `{p}` is not a number")))
        .collect::<anyhow::Result<_>>()?;
    let arr: [f32; N] = v
        .as_slice()
        .try_into()
        .map_err(|_| anyhow::anyhow!("{what} `{s}`: expected {N} comma-separated numbers, got {}", v.len()))?;
    if arr.iter().any(|x| !x.is_finite()) {
        bail!("{what} `{s}`: every number must be finite");
    }
    Ok(arr)
}

/// The joint-angle filter and the filters' shared settings (`fit`, `infer`; docs/filters.md).
#[derive(clap::Args, Clone)]
pub struct FilterArgs {
    /// Low-pass the fitted joint angles at HZ (zero-lag Butterworth; after --temporal, if
    /// given): hinges as they are, rotations as continuous unit quaternions; marker errors are
    /// evaluated again on the filtered poses (docs/filters.md#angles). Default: no filtering.
    #[arg(long = "filter-angles", value_name = "HZ")]
    pub angles_hz: Option<f64>,
    /// Design order of the Butterworth filters (each runs forward and backward, so the
    /// magnitude response is squared).
    #[arg(long = "filter-order", default_value_t = 4)]
    pub order: usize,
    /// Gaps of at most this many seconds are bridged (linearly) for the filters, so the runs on
    /// both sides are filtered as one; the bridged samples stay missing. Longer gaps split the
    /// runs. Default 0: no gap is filtered across.
    #[arg(long = "filter-max-gap", value_name = "SECONDS", default_value_t = 0.0)]
    pub max_gap: f64,
}

impl FilterArgs {
    /// Refuse filter settings without a filter to apply them to (`other`: another filter of the
    /// command is on).
    pub fn check(&self, other: bool) -> anyhow::Result<()> {
        if self.angles_hz.is_none() && !other && (self.order != 4 || self.max_gap != 0.0) {
            anyhow::bail!(
                "--filter-order and --filter-max-gap set a filter: give the filter's cut-off (e.g. --filter-angles HZ)"
            );
        }
        Ok(())
    }

    /// The angle filter, if asked for.
    pub fn angles(&self) -> Option<b3d_wgpu::fit::smooth::AngleFilter> {
        self.angles_hz.map(|hz| b3d_wgpu::fit::smooth::AngleFilter {
            order: self.order,
            cutoff_hz: hz,
            max_gap_s: self.max_gap,
        })
    }

    /// One line saying what the angle filter did.
    pub fn summary(f: &b3d_wgpu::fit::smooth::AngleFilter, r: &b3d_wgpu::ik::filter::CoordFilterReport) -> String {
        format!(
            "joint angles low-passed at {} Hz (Butterworth order {}, zero lag, {:.3} Hz frames): {} joints{}",
            f.cutoff_hz,
            f.order,
            r.rate_hz,
            r.joints,
            if r.gaps > 0 { format!(", {} unsolved frame(s) left as they are", r.gaps) } else { String::new() }
        )
    }
}

/// The options of the commands that run SAM-3D-Body on photos (`mhr`, `infer`).
#[derive(clap::Args)]
pub struct SamArgs {
    /// SAM-3D-Body checkpoint (.safetensors: tools/convert_sam3d.py output or Comfy-Org's file).
    #[arg(long)]
    pub weights: std::path::PathBuf,
    /// MHR rig (.safetensors) when the checkpoint has no `mhr.*` tensors.
    #[arg(long)]
    pub rig: Option<std::path::PathBuf>,
    /// Person box `x0,y0,x1,y1` in image pixels; repeat for several persons (default: the whole
    /// image is one person; `infer`: for the images without an entry in --boxes).
    #[arg(long, value_name = "X0,Y0,X1,Y1")]
    pub bbox: Vec<String>,
    /// Intrinsics `fx,fy,cx,cy` in image pixels (default: focal = image diagonal, centred).
    #[arg(long, value_name = "FX,FY,CX,CY")]
    pub intrinsics: Option<String>,
    /// Decoder attention heads, for checkpoints whose head width is not 64.
    #[arg(long)]
    pub heads: Option<usize>,
    /// Backbone weight matrices on the device: auto (f16 for 16-bit files), f32 or f16.
    #[arg(long, value_enum, default_value_t = PrecisionArg::Auto)]
    pub precision: PrecisionArg,
    /// Largest photo in pixels (width × height), checked from the header before decoding.
    #[arg(long, default_value_t = b3d_wgpu::image_input::DEFAULT_MAX_PIXELS)]
    pub max_image_pixels: u64,
}

impl SamArgs {
    /// The `--bbox` boxes, parsed.
    pub fn boxes(&self) -> anyhow::Result<Vec<[f32; 4]>> {
        self.bbox.iter().map(|b| numbers::<4>("--bbox", b)).collect()
    }

    /// `--intrinsics` as K, checked (`None` without the option).
    pub fn intrinsics(&self) -> anyhow::Result<Option<b3d_wgpu::model::sam3d::crop::Intrinsics>> {
        let Some(s) = &self.intrinsics else { return Ok(None) };
        let [fx, fy, cx, cy] = numbers::<4>("--intrinsics", s)?;
        Ok(Some(b3d_wgpu::model::sam3d::crop::Intrinsics::from_matrix([
            [fx, 0.0, cx],
            [0.0, fy, cy],
            [0.0, 0.0, 1.0],
        ])?))
    }

    /// The image reader's limits.
    pub fn limits(&self) -> b3d_wgpu::image_input::ImageLimits {
        b3d_wgpu::image_input::ImageLimits { max_pixels: self.max_image_pixels }
    }

    /// Rig, decoder heads and backbone precision for [`b3d_wgpu::body::BodyEstimator::load`].
    pub fn body_options(&self) -> b3d_wgpu::body::BodyOptions {
        b3d_wgpu::body::BodyOptions {
            rig: self.rig.clone(),
            decoder_heads: self.heads,
            backbone_precision: self.precision.into(),
            ..Default::default()
        }
    }
}

/// Which LM solves a command's batched problems (`em --solver`, `train --ik-solver`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LmSolverArg {
    /// The batched GPU LM (f32).
    Gpu,
    /// The f64 CPU LM.
    Cpu,
}

/// A progress bar of `unit`s ("frames", "crops", …) with the estimated time left; `{msg}` is
/// appended when `message` is set.
pub fn progress_bar(len: u64, unit: &str, message: bool) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    let msg = if message { " {msg}" } else { "" };
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!("{{bar:40}} {{pos}}/{{len}} {unit} ({{eta}}){msg}"))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}
