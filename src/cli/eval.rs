//! `b3d-wgpu eval`: the paper's metrics for predicted joint angles against references.

use std::path::PathBuf;

use anyhow::Context;

/// Arguments of `eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Predicted series (.mot or .json), one per trial, paired in order with --ref.
    #[arg(long = "pred", num_args = 1.., required = true)]
    pred: Vec<PathBuf>,
    /// Reference series (.mot or .json), one per trial.
    #[arg(long = "ref", num_args = 1.., required = true)]
    reference: Vec<PathBuf>,
    /// Folder for joints.csv, trials.csv, report.md and plots/.
    #[arg(long)]
    out: PathBuf,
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
}

/// Score the trials and write the report folder.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let opts = b3d_wgpu::metrics::EvalOptions {
        method: args.method.clone(),
        joints: args.joints.clone(),
        tolerance: args.tolerance,
        centre_eval: args.centres.clone(),
        plots: !args.no_plots,
        ..Default::default()
    };
    let report = b3d_wgpu::metrics::run_eval(&args.pred, &args.reference, &args.out, &opts)
        .with_context(|| format!("evaluating {} trial(s) into {}", args.pred.len(), args.out.display()))?;
    print!("{}", report.to_text());
    println!("\nwrote {}", args.out.display());
    Ok(())
}
