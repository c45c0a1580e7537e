//! One module per subcommand: its clap arguments and its `run`.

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
