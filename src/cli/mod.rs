//! One module per subcommand: its clap arguments and its `run`.

use anyhow::{bail, Context};

pub mod backbone;
pub mod eval;
pub mod fit;
pub mod fk;
pub mod head;
pub mod info;
pub mod mhr;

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
