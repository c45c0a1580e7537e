//! `b3d-wgpu fit`: marker trajectories in, B3D-99 joint angles out.

use std::path::PathBuf;

use anyhow::{bail, Context};
use b3d_wgpu::fit::{self, FitOptions};
use b3d_wgpu::ik::lm::{Config, Stage};
use b3d_wgpu::markers::{self, Units};

/// Arguments of `fit`.
#[derive(clap::Args)]
pub struct Args {
    /// Marker file: OpenSim .trc (mm/cm/m, any lab orientation), .csv (time, <marker>_x/_y/_z)
    /// or .json; BML-MoVi / B3D-99 marker names.
    markers: PathBuf,
    /// Output folder for <name>.mot, <name>.json and <name>.png.
    #[arg(long)]
    out: PathBuf,
    /// Override the file's length units (m, cm, mm).
    #[arg(long)]
    units: Option<Units>,
    /// Fit scales and offsets per frame instead of once for the file.
    #[arg(long)]
    per_frame_scale: bool,
    /// Cold-start iterations of the three stages (root; pose + scale; full pose + offsets).
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [133usize, 133, 134])]
    cold_iterations: Vec<usize>,
    /// Warm-start iterations of the three stages (frame to frame).
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [100usize, 100, 100])]
    warm_iterations: Vec<usize>,
    /// Frames used to fit the shared scale.
    #[arg(long, default_value_t = 8)]
    scale_frames: usize,
    /// Skip the PNG plot.
    #[arg(long)]
    no_plot: bool,
}

fn with_iterations(cfg: Config, iters: &[usize]) -> Config {
    let stages = cfg.stages.iter().zip(iters).map(|(s, &n)| Stage { iterations: n, ..*s }).collect();
    Config { stages, ..cfg }
}

/// Fit every frame and write the outputs.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let traj = markers::read(&args.markers, args.units).with_context(|| format!("reading {}", args.markers.display()))?;
    if traj.is_empty() {
        bail!("{}: no frames", args.markers.display());
    }
    let map = markers::names::map_b3d99(&traj.names);
    eprintln!("{}: {} frames; {}", args.markers.display(), traj.len(), map.summary());
    let opts = FitOptions {
        shared_scale: !args.per_frame_scale,
        cold: with_iterations(Config::cold(), &args.cold_iterations),
        warm: with_iterations(Config::warm(), &args.warm_iterations),
        scale_frames: args.scale_frames,
        ..FitOptions::default()
    };
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames ({eta})").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let result = fit::fit_trajectory(&traj, &opts, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("fitting {}", args.markers.display()))?;
    bar.finish_and_clear();
    let stem = args.markers.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "fit".into());
    let files = fit::write_outputs(&result, &args.out, &stem, !args.no_plot)?;
    let mut rms: Vec<f64> = result.frames.iter().map(|s| s.rms).filter(|v| v.is_finite()).collect();
    rms.sort_by(f64::total_cmp);
    let flagged: Vec<String> = result
        .frames
        .iter()
        .zip(&result.times)
        .filter_map(|(s, t)| s.flag.as_ref().map(|f| format!("t={t:.3}s: {f}")))
        .collect();
    println!(
        "{} frames fitted; marker RMS median {:.1} mm (max {:.1} mm){}",
        result.frames.len(),
        1e3 * rms.get(rms.len() / 2).copied().unwrap_or(f64::NAN),
        1e3 * rms.last().copied().unwrap_or(f64::NAN),
        if flagged.is_empty() { String::new() } else { format!("; {} flagged:\n  {}", flagged.len(), flagged.join("\n  ")) }
    );
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
