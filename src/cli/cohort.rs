//! The cohort options every batch command shares (`--manifest`, `--shard`, `--shards`,
//! `--redo`) and the loop that runs one shard of a manifest with status records
//! (docs/cohorts.md).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use b3d_wgpu::cohort::{self, Manifest, Row, Shard, StatusDir};

/// Options of a command that can run a cohort.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct CohortArgs {
    /// Manifest of inputs: one per line, or a CSV with a header (input, name, subject,
    /// reference, boxes, fps, markerset, static); docs/cohorts.md.
    #[arg(long)]
    pub manifest: Option<PathBuf>,
    /// This process's shard `I/N` (0-based; default: the Slurm array task or Kubernetes index).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Shard count for a Kubernetes Indexed Job (its index comes from JOB_COMPLETION_INDEX).
    #[arg(long, value_name = "N")]
    pub shards: Option<usize>,
    /// Process every input of the shard again, even those recorded done.
    #[arg(long)]
    pub redo: bool,
}

impl CohortArgs {
    /// Refuses the cohort options without a manifest (they would be silently ignored).
    pub fn check_single(&self) -> anyhow::Result<()> {
        for (set, flag) in
            [(self.shard.is_some(), "--shard"), (self.shards.is_some(), "--shards"), (self.redo, "--redo")]
        {
            if set && self.manifest.is_none() {
                bail!("{flag} applies to a --manifest run; one input is always processed");
            }
        }
        Ok(())
    }
}

/// Run `one` on every row of this process's shard that is not done, recording each in
/// `<out>/.b3d-status/`; `one` returns the files it published. Fails at the end, with the list,
/// if any row failed.
pub fn run(
    args: &CohortArgs,
    manifest: &Path,
    out: &Path,
    mut one: impl FnMut(&Row) -> anyhow::Result<Vec<PathBuf>>,
) -> anyhow::Result<()> {
    let m = Manifest::read(manifest)?;
    let shard = Shard::resolve(args.shard.as_deref(), args.shards)?;
    let status = StatusDir::new(out);
    let plan = cohort::plan(&m, shard, &status, args.redo);
    println!(
        "{}: {} input(s); shard {shard}: {} to process, {} done before",
        manifest.display(),
        m.rows.len(),
        plan.todo.len(),
        plan.skipped.len()
    );
    for r in &plan.skipped {
        println!("skipped {} (done, as {})", r.input.display(), r.name);
    }
    let mut failed: Vec<String> = Vec::new();
    for r in &plan.todo {
        let s = status.start(r, shard).with_context(|| format!("recording the start of {}", r.name))?;
        match one(r) {
            Ok(files) => {
                status.finish(s, &files).with_context(|| format!("recording {} as done", r.name))?;
                println!("done {} as {} ({} file(s))", r.input.display(), r.name, files.len());
            }
            Err(e) => {
                let msg = format!("{e:#}");
                status.fail(s, &msg).with_context(|| format!("recording {} as failed", r.name))?;
                eprintln!("failed {} ({}): {msg}", r.input.display(), r.name);
                failed.push(format!("  {} (line {}): {msg}", r.input.display(), r.line));
            }
        }
    }
    if !failed.is_empty() {
        bail!("{} of {} input(s) of shard {shard} failed:\n{}", failed.len(), plan.todo.len(), failed.join("\n"));
    }
    Ok(())
}
