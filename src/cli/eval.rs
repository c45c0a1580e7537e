//! `b3d-wgpu eval`: the paper's metrics for predicted joint angles against references.

use std::path::PathBuf;

use anyhow::Context;

/// Arguments of `eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Predicted series (.mot or .json), one per trial, paired in order with --ref.
    #[arg(long = "pred", num_args = 1.., required_unless_present = "manifest", conflicts_with = "manifest")]
    pred: Vec<PathBuf>,
    /// Reference series (.mot or .json), one per trial.
    #[arg(long = "ref", num_args = 1.., required_unless_present = "manifest", conflicts_with = "manifest")]
    reference: Vec<PathBuf>,
    /// Manifest whose rows pair a prediction (`input`) with its `reference` (docs/cohorts.md).
    #[arg(long)]
    manifest: Option<PathBuf>,
    /// Refused: eval's bias offsets pool over every trial, so it scores a cohort at once.
    #[arg(long, hide = true, value_name = "I/N")]
    shard: Option<String>,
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
    if args.shard.is_some() {
        anyhow::bail!(
            "--shard: eval scores the whole cohort at once (its bias offsets pool over every trial); \
             shard the fits or inferences, then run eval or merge once"
        );
    }
    let (pred, reference) = match &args.manifest {
        None => (args.pred.clone(), args.reference.clone()),
        Some(m) => pairs(m)?,
    };
    let opts = b3d_wgpu::metrics::EvalOptions {
        method: args.method.clone(),
        joints: args.joints.clone(),
        tolerance: args.tolerance,
        centre_eval: args.centres.clone(),
        plots: !args.no_plots,
        ..Default::default()
    };
    let report = b3d_wgpu::metrics::run_eval(&pred, &reference, &args.out, &opts)
        .with_context(|| format!("evaluating {} trial(s) into {}", pred.len(), args.out.display()))?;
    print!("{}", report.to_text());
    println!("\nwrote {}", args.out.display());
    Ok(())
}

/// The (prediction, reference) pairs of a manifest; every row needs a reference. Trials are
/// named by the rows' names.
fn pairs(manifest: &std::path::Path) -> anyhow::Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let m = b3d_wgpu::cohort::Manifest::read(manifest)?;
    let mut pred = Vec::with_capacity(m.rows.len());
    let mut reference = Vec::with_capacity(m.rows.len());
    for r in &m.rows {
        let Some(rf) = &r.reference else {
            anyhow::bail!("{}:{}: `{}` has no `reference` to score it against", manifest.display(), r.line, r.name);
        };
        pred.push(r.input.clone());
        reference.push(rf.clone());
    }
    Ok((pred, reference))
}
