//! `b3d-wgpu fit`: marker trajectories in, B3D-99 joint angles out; the markers are those of
//! the built-in MoVi set or of an OpenSim marker set (`--markerset`, weights from `--weights`).

use std::path::PathBuf;

use anyhow::{bail, Context};
use b3d_wgpu::fit::{self, FitOptions, MotStyle};
use b3d_wgpu::ik::lm::{Config, Stage};
use b3d_wgpu::ik::markerset::{opensim, MarkerSet};
use b3d_wgpu::markers::{self, Units};

/// Arguments of `fit`.
#[derive(clap::Args)]
pub struct Args {
    /// Marker file: OpenSim .trc (mm/cm/m, any lab orientation), .csv (time, <marker>_x/_y/_z)
    /// or .json; columns are matched by name against the marker set.
    markers: PathBuf,
    /// OpenSim marker set (.xml, 3.x or 4.x) or model (.osim) whose <MarkerSet> replaces the
    /// built-in BML-MoVi / B3D-99 set.
    #[arg(long)]
    markerset: Option<PathBuf>,
    /// OpenSim IK setup or IK task-set file: marker weights from its <IKMarkerTask>s.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Skip (and report) marker-set markers on bodies with no B3D-99 counterpart instead of
    /// failing.
    #[arg(long)]
    skip_unknown_bodies: bool,
    /// Add the marker set's markers to the built-in set instead of replacing it.
    #[arg(long)]
    add_to_builtin: bool,
    /// Write knee_angle_* negative in flexion, as OpenSim's gait2392/2354 (default: positive,
    /// as Rajagopal 2015).
    #[arg(long)]
    knee_flexion_negative: bool,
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
    #[arg(long, value_delimiter = ',', default_values_t = [133usize, 133, 134])]
    cold_iterations: Vec<usize>,
    /// Warm-start iterations of the three stages (frame to frame).
    #[arg(long, value_delimiter = ',', default_values_t = [100usize, 100, 100])]
    warm_iterations: Vec<usize>,
    /// Frames used to fit the shared scale.
    #[arg(long, default_value_t = 8)]
    scale_frames: usize,
    /// Skip the PNG plot.
    #[arg(long)]
    no_plot: bool,
    /// Where the LM runs: `cpu` (f64, frame after frame, each warm from the one before) or
    /// `gpu` (f32 batches on the adapter: key frames every 8 cold from their root fit, then
    /// waves of their neighbours, each warm from a solved neighbour; frames far above their
    /// neighbours' RMS re-solved from them, else flagged; each answer polished by 100 f64
    /// iterations on the CPU). Both reach the same answers (within 0.1° on the example).
    #[arg(long, value_enum, default_value_t = Solver::Cpu)]
    solver: Solver,
}

/// The LM solver of `fit`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Solver {
    /// The f64 CPU reference.
    Cpu,
    /// The batched GPU solver.
    Gpu,
}

fn with_iterations(cfg: Config, iters: &[usize]) -> Config {
    let stages = cfg.stages.iter().zip(iters).map(|(s, &n)| Stage { iterations: n, ..*s }).collect();
    Config { stages, ..cfg }
}

/// The marker set the columns are matched against, with its import report on stderr.
fn markerset(args: &Args) -> anyhow::Result<MarkerSet> {
    let mut set = match &args.markerset {
        None => MarkerSet::movi(),
        Some(path) => {
            let opts = opensim::ImportOptions { skip_unknown_bodies: args.skip_unknown_bodies };
            let import = opensim::read_markerset(path, opts)
                .with_context(|| format!("importing the marker set {}", path.display()))?;
            eprint!("{}", import.report);
            if args.add_to_builtin {
                let mut set = MarkerSet::movi();
                let replaced = set.merge(&import.set);
                if !replaced.is_empty() {
                    eprintln!("  replaced built-in markers: {}", replaced.join(", "));
                }
                set
            } else {
                import.set
            }
        }
    };
    if let Some(path) = &args.weights {
        let (tasks, coordinate_tasks) =
            opensim::read_ik_tasks(path).with_context(|| format!("reading IK tasks {}", path.display()))?;
        let notes = opensim::apply_ik_tasks(&mut set, &tasks)
            .with_context(|| format!("applying IK tasks {}", path.display()))?;
        eprintln!("{}:", path.display());
        for n in notes {
            eprintln!("  {n}");
        }
        if coordinate_tasks > 0 {
            eprintln!("  {coordinate_tasks} IKCoordinateTask(s) ignored: B3D-99 has no coordinate tracking");
        }
    }
    set.ik_model().with_context(|| "the marker set cannot be fitted")?;
    Ok(set)
}

/// Fit every frame and write the outputs.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    let traj =
        markers::read(&args.markers, args.units).with_context(|| format!("reading {}", args.markers.display()))?;
    if traj.is_empty() {
        bail!("{}: no frames", args.markers.display());
    }
    for (flag, v) in [("--cold-iterations", &args.cold_iterations), ("--warm-iterations", &args.warm_iterations)] {
        if v.len() != 3 {
            bail!(
                "{flag}: expected three comma-separated counts (root; pose + scale; full pose + offsets), got {}",
                v.len()
            );
        }
    }
    let markerset = markerset(args)?;
    let map = markers::names::map_names(&traj.names, &markerset.names());
    eprintln!("{}: {} frames; {}", args.markers.display(), traj.len(), map.summary());
    let opts = FitOptions {
        markerset,
        mot: MotStyle { knee_flexion_negative: args.knee_flexion_negative },
        shared_scale: !args.per_frame_scale,
        cold: with_iterations(Config::cold(), &args.cold_iterations),
        warm: with_iterations(Config::warm(), &args.warm_iterations),
        scale_frames: args.scale_frames,
        ..FitOptions::default()
    };
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames ({eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let result = match args.solver {
        Solver::Cpu => fit::fit_trajectory(&traj, &opts, progress),
        Solver::Gpu => {
            let gpu = b3d_wgpu::open_gpu(adapter).context("the GPU solver needs an adapter (or use --solver cpu)")?;
            eprintln!("LM on {}", gpu.info());
            pollster::block_on(fit::fit_trajectory_async(&traj, &opts, &fit::GpuFrameSolver::new(&gpu), progress))
        }
    }
    .with_context(|| format!("fitting {}", args.markers.display()))?;
    bar.finish_and_clear();
    let stem = args.markers.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "fit".into());
    let mut files = fit::write_outputs(&result, &args.out, &stem)?;
    if !args.no_plot {
        files.push(b3d_wgpu::fit_plot::write_png(&result, &args.out, &stem)?);
    }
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
        if flagged.is_empty() {
            String::new()
        } else {
            format!("; {} flagged:\n  {}", flagged.len(), flagged.join("\n  "))
        }
    );
    for n in &result.notes {
        eprintln!("note: {n}");
    }
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
