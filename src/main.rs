//! The `b3d-wgpu` command line.

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "b3d-wgpu", version, about = "Photo to clinical biomechanics on any GPU")]
struct Cli {
    /// Adapter to use: a case-insensitive part of its name (default: B3D_ADAPTER, else the best one).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the adapter, its limits and features (and every adapter with --all).
    Info {
        /// List all adapters wgpu can see.
        #[arg(long)]
        all: bool,
    },
    /// Score predicted joint angles (and joint centres) against references, as in the paper.
    Eval {
        /// Predicted series (.mot or .json), one per trial, paired in order with --ref.
        #[arg(long = "pred", num_args = 1.., required = true)]
        pred: Vec<std::path::PathBuf>,
        /// Reference series (.mot or .json), one per trial.
        #[arg(long = "ref", num_args = 1.., required = true)]
        reference: Vec<std::path::PathBuf>,
        /// Folder for joints.csv, trials.csv, report.md and plots/.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Method label (the bias offset is pooled per method and joint).
        #[arg(long, default_value = "pred")]
        method: String,
        /// Joint angles to score, comma-separated (default: every angle both sides name).
        #[arg(long, value_delimiter = ',')]
        joints: Option<Vec<String>>,
        /// Time-matching tolerance in seconds.
        #[arg(long, default_value_t = b3d_wgpu::metrics::DEFAULT_TIME_TOLERANCE)]
        tolerance: f64,
        /// Joint centres PA-MPJPE averages over, comma-separated (default: the paper's 19 where present).
        #[arg(long, value_delimiter = ',')]
        centres: Option<Vec<String>>,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Info { all } => {
            if all {
                let backends = wgpu_backends();
                for a in pollster::block_on(b3d_wgpu::engine::gpu::list_adapters(backends)) {
                    println!("- {} ({:?}, {:?}, driver {} {})", a.name, a.backend, a.device_type, a.driver, a.driver_info);
                }
            }
            let gpu = b3d_wgpu::open_gpu(cli.adapter).context("opening a GPU")?;
            println!("{}", gpu.report());
        }
        Command::Eval { pred, reference, out, method, joints, tolerance, centres, no_plots } => {
            let opts = b3d_wgpu::metrics::EvalOptions { method, joints, tolerance, centre_eval: centres, plots: !no_plots, ..Default::default() };
            let report = b3d_wgpu::metrics::run_eval(&pred, &reference, &out, &opts)
                .with_context(|| format!("evaluating {} trial(s) into {}", pred.len(), out.display()))?;
            print!("{}", report.to_text());
            println!("\nwrote {}", out.display());
        }
    }
    Ok(())
}

fn wgpu_backends() -> b3d_wgpu::engine::wgpu::Backends {
    b3d_wgpu::engine::wgpu::Backends::from_env().unwrap_or(b3d_wgpu::engine::wgpu::Backends::PRIMARY)
}
