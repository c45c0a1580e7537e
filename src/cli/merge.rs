//! `b3d-wgpu merge`: the cohort after its shards (docs/cohorts.md#merge): every manifest row's
//! standing, the missing and failed inputs, and the cohort tables of `eval` over every done
//! row with a reference.

use std::path::PathBuf;

use anyhow::{bail, Context};
use b3d_wgpu::cohort::merge::{summarize, Standing};
use b3d_wgpu::cohort::{Manifest, StatusDir};
use b3d_wgpu::ik::io::OutputSet;

/// Arguments of `merge`.
#[derive(clap::Args)]
pub struct Args {
    /// The manifest the shards ran.
    #[arg(long)]
    manifest: PathBuf,
    /// The output folder the shards wrote into.
    #[arg(long)]
    out: PathBuf,
    /// Folder of cohort.csv, cohort.json and the tables (default: `<out>/cohort`).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Method label of the tables (the bias offset is pooled per method and joint).
    #[arg(long, default_value = "pred")]
    method: String,
    /// Skip the PNG plots of the tables.
    #[arg(long)]
    no_plots: bool,
}

/// Summarise, score, write; exit non-zero if any input is not done.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let m = Manifest::read(&args.manifest)?;
    let status = StatusDir::new(&args.out);
    let report_dir = args.report.clone().unwrap_or_else(|| args.out.join("cohort"));
    let mut set = OutputSet::begin(&report_dir).with_context(|| format!("--report {}", report_dir.display()))?;
    let summary = summarize(&m, &status);
    set.add("cohort.csv", summary.csv().as_bytes())?;
    set.add("cohort.json", &serde_json::to_vec_pretty(&summary.json())?)?;
    let pairs = summary.eval_pairs(&args.out);
    let report = if pairs.is_empty() {
        None
    } else {
        let (pred, reference): (Vec<PathBuf>, Vec<PathBuf>) = pairs.into_iter().unzip();
        let trials = pred
            .iter()
            .zip(&reference)
            .map(|(p, r)| {
                let name = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                Ok(b3d_wgpu::metrics::Trial {
                    name,
                    pred: b3d_wgpu::metrics::read_recording(p)?,
                    reference: b3d_wgpu::metrics::read_recording(r)?,
                })
            })
            .collect::<Result<Vec<_>, b3d_wgpu::metrics::MetricsError>>()
            .context("reading the cohort's predictions and references")?;
        let opts =
            b3d_wgpu::metrics::EvalOptions { method: args.method.clone(), plots: !args.no_plots, ..Default::default() };
        let report = b3d_wgpu::metrics::evaluate(&trials, &opts).context("scoring the cohort")?;
        report.stage(&mut set, opts.plots)?;
        Some(report)
    };
    let files = set.publish().with_context(|| format!("publishing {}", report_dir.display()))?;
    let count = |k: Standing| summary.with(k).len();
    println!(
        "{}: {} input(s): {} done, {} failed, {} missing, {} running or killed, {} changed since done",
        args.manifest.display(),
        summary.entries.len(),
        count(Standing::Done),
        count(Standing::Failed),
        count(Standing::Missing),
        count(Standing::Running),
        count(Standing::Changed)
    );
    if let Some(r) = &report {
        print!("{}", r.to_text());
    }
    for f in &files {
        println!("wrote {}", f.display());
    }
    let unfinished = summary.unfinished();
    if !unfinished.is_empty() {
        let list: Vec<String> = unfinished
            .iter()
            .map(|e| {
                let why = e.status.as_ref().and_then(|s| s.message.clone()).unwrap_or_default();
                format!(
                    "  {} ({}, line {}){}",
                    e.row.input.display(),
                    e.standing.name(),
                    e.row.line,
                    if why.is_empty() { String::new() } else { format!(": {why}") }
                )
            })
            .collect();
        bail!("{} input(s) not done; re-run their shards:\n{}", unfinished.len(), list.join("\n"));
    }
    Ok(())
}
