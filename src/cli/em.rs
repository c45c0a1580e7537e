//! `b3d-wgpu em`: EM refinement of the marker map from cached shards (docs/em.md).

use std::path::PathBuf;

use anyhow::{bail, Context};
use b3d_wgpu::charts::{em_markers, Format};
use b3d_wgpu::ik::lm::Config;
use b3d_wgpu::model::em::{refine, refine_cpu, subjects_from_shard, EmOptions};
use b3d_wgpu::model::marker_map::MarkerMap;
use b3d_wgpu::model::shards::read_dir_merged;

use super::LmSolverArg;

/// Arguments of `em`.
#[derive(clap::Args)]
pub struct Args {
    /// Folder of shards written by `b3d-wgpu cache`.
    #[arg(long)]
    data: PathBuf,
    /// The marker map to refine.
    #[arg(long)]
    mapping: PathBuf,
    /// The refined map (its `version` one higher); a PNG of the per-marker residuals and
    /// weights before and after is written beside it (`.png` for `.json`).
    #[arg(long)]
    out: PathBuf,
    /// EM rounds.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Where the E-step's pose solves run.
    #[arg(long, value_enum, default_value_t = LmSolverArg::Gpu)]
    solver: LmSolverArg,
    /// At most this many frames per subject, evenly spaced (0: all).
    #[arg(long, default_value_t = 0)]
    max_frames: usize,
    /// Iterations of the three cold LM stages of the E-step (default the paper's 133,133,134).
    #[arg(long, value_name = "A,B,C")]
    iterations: Option<String>,
}

/// Read the shards, run EM, write the map and the chart.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    let map = MarkerMap::load(&args.mapping)?;
    let (shard, masked) = read_dir_merged(&args.data)?;
    for m in &masked {
        println!("{m}");
    }
    let all = subjects_from_shard(&shard);
    let unknown: usize = all.iter().filter(|s| s.id < 0).map(|s| s.frames.len()).sum();
    if unknown > 0 {
        println!("{unknown} row(s) without a subject (id < 0) are left out");
    }
    let subjects: Vec<_> = all.into_iter().filter(|s| s.id >= 0).collect();
    if subjects.is_empty() {
        bail!("{}: no rows with a subject id ≥ 0 (cache with --subject-from dir or file)", args.data.display());
    }
    let mut opts = EmOptions { rounds: args.rounds, max_frames: args.max_frames, ..Default::default() };
    if let Some(s) = &args.iterations {
        let it = super::numbers::<3>("--iterations", s)?;
        if it.iter().any(|v| *v < 0.0 || v.fract() != 0.0) {
            bail!("--iterations `{s}`: three whole numbers ≥ 0");
        }
        opts.lm = Config::cold().with_iterations(&it.map(|v| v as usize));
    }
    let frames: usize = subjects.iter().map(|s| s.frames.len()).sum();
    println!("{} subject(s), {frames} frame(s), {} masked row(s)", subjects.len(), masked.len());
    let bar = super::progress_bar(0, "frame solves", false);
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let result = match args.solver {
        LmSolverArg::Cpu => refine_cpu(&map, &subjects, &opts, progress)?,
        LmSolverArg::Gpu => {
            let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU")?;
            let solver = b3d_wgpu::fit::GpuFrameSolver::new(&gpu);
            pollster::block_on(refine(&map, &subjects, &opts, &solver, progress))?
        }
    };
    bar.finish_and_clear();
    for r in &result.rounds {
        println!(
            "round {}: median marker residual {:.1} mm, largest template move {:.1} mm",
            r.round,
            r.median_residual_m * 1e3,
            r.max_shift_m * 1e3
        );
    }
    println!(
        "median marker residual {:.1} mm -> {:.1} mm",
        result.before.overall_m() * 1e3,
        result.after.overall_m() * 1e3
    );
    result.map.save(&args.out)?;
    let png = args.out.with_extension("png");
    let names = map.names();
    let mm = |v: &[f64]| v.iter().map(|x| x * 1e3).collect::<Vec<_>>();
    let chart = em_markers(
        &names,
        [&mm(&result.before.median_residual_m), &mm(&result.after.median_residual_m)],
        [&result.before.weights, &result.after.weights],
        Format::Png,
    )?;
    b3d_wgpu::ik::io::write_atomic(&png, &chart).with_context(|| format!("writing {}", png.display()))?;
    println!("wrote {} (version {}) and {}", args.out.display(), result.map.version, png.display());
    Ok(())
}
