//! `b3d-wgpu fit`: marker trajectories in, B3D-99 joint angles out; the markers are those of
//! the built-in MoVi set or of an OpenSim marker set (`--markerset`, weights from `--weights`).

use std::path::PathBuf;

use anyhow::{bail, Context};
use b3d_wgpu::fit::placement::{Placement, StaticTrial};
use b3d_wgpu::fit::setup::CoordinateSetup;
use b3d_wgpu::fit::{self, FitOptions, MotStyle};
use b3d_wgpu::ik::export;
use b3d_wgpu::ik::io::OutputSet;
use b3d_wgpu::ik::lm::temporal::{TemporalOptions, W_ACC_DEFAULT};
use b3d_wgpu::ik::lm::Config;
use b3d_wgpu::ik::markerset::{opensim, MarkerSet};
use b3d_wgpu::ik::text::{escape_controls, sanitize};
use b3d_wgpu::markers::{self, Units};

/// Arguments of `fit`.
#[derive(clap::Args, Clone)]
pub struct Args {
    /// Marker file: OpenSim .trc (mm/cm/m, any lab orientation), .c3d (Vicon, Qualisys, Motion
    /// Analysis: float or integer points, residual flags as gaps), .csv (time,
    /// <marker>_x/_y/_z) or .json; columns are matched by name against the marker set.
    #[arg(required_unless_present = "manifest", conflicts_with = "manifest")]
    markers: Option<PathBuf>,
    #[command(flatten)]
    cohort: super::cohort::CohortArgs,
    /// Low-pass the marker coordinates at HZ before fitting (zero-lag Butterworth as SciPy's
    /// filtfilt, each run between gaps on its own; docs/filters.md). Default: no filtering.
    #[arg(long, value_name = "HZ")]
    filter_markers: Option<f64>,
    #[command(flatten)]
    filter: super::FilterArgs,
    /// Also write `<name>.glb`: the fitted skeleton as an animated glTF binary (bodies as a node
    /// hierarchy, markers as child nodes, one keyframe per solved frame, metres, Y up;
    /// docs/fit.md#animation).
    #[arg(long)]
    export_glb: bool,
    /// Also write `<name>.bvh`: the fitted skeleton as BVH (rotation channels, metres, Y up).
    #[arg(long)]
    export_bvh: bool,
    /// Output stem (a manifest row's name; default the marker file's stem).
    #[arg(skip)]
    name: Option<String>,
    /// OpenSim marker set (.xml, 3.x or 4.x) or model (.osim) whose <MarkerSet> replaces the
    /// built-in BML-MoVi / B3D-99 set.
    #[arg(long)]
    markerset: Option<PathBuf>,
    /// OpenSim IK setup or IK task-set file: marker weights from its <IKMarkerTask>s, coordinate
    /// holds from its <IKCoordinateTask>s (coordinates an .osim --markerset locks are locked).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Static (standing) trial: fit the subject's scales and marker offsets on it first (markers
    /// the set marks <fixed>true</fixed> keep their place, the others are placed), then fit the
    /// trial with them frozen; writes <name>_markers.xml, the placed OpenSim marker set.
    #[arg(long = "static", value_name = "FILE", conflicts_with_all = ["static_frames", "per_frame_scale"])]
    static_trial: Option<PathBuf>,
    /// Like --static, with frames of the trial itself: `A:B` (0-based frame numbers, both
    /// included) or `1.0s:2.5s` (times in seconds, both included).
    #[arg(long, value_name = "A:B", conflicts_with = "per_frame_scale")]
    static_frames: Option<String>,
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
    /// Write the raw B3D-99 coordinate set to the .mot (every hinge, clinical-angle aliases,
    /// locked DOFs) instead of one column per coordinate under its OpenSim name.
    #[arg(long)]
    all_coordinates: bool,
    /// Output folder for <name>.mot, <name>.json and <name>.png.
    #[arg(long)]
    out: PathBuf,
    /// Override the file's length units (m, cm, mm).
    #[arg(long)]
    units: Option<Units>,
    /// Fit scales and offsets per frame instead of once for the file.
    #[arg(long)]
    per_frame_scale: bool,
    /// After the per-frame fit, refine the whole trajectory at once: one scale and one set of
    /// marker offsets for all frames and a prior `W · Σ‖acceleration‖²` on every coordinate
    /// (rad/s², m/s²; W in m²·s⁴/rad², default 5e-7: a ≈ 6 Hz low-pass on a well-seen joint at
    /// any frame rate; docs/fit.md). With --static the placed scales and offsets stay frozen.
    #[arg(long, value_name = "W", num_args = 0..=1, conflicts_with = "per_frame_scale")]
    temporal: Option<Option<f64>>,
    /// Cold-start iterations of the three stages (root; pose + scale; full pose + offsets).
    #[arg(long, value_delimiter = ',', default_values_t = [133usize, 133, 134])]
    cold_iterations: Vec<usize>,
    /// Warm-start iterations of the three stages (frame to frame).
    #[arg(long, value_delimiter = ',', default_values_t = [100usize, 100, 100])]
    warm_iterations: Vec<usize>,
    /// Frames used to fit the shared scale.
    #[arg(long, default_value_t = 8)]
    scale_frames: usize,
    /// Fit every coordinate freely, also those the markers do not determine (by default they
    /// are held at neutral, coupled or pulled toward neutral, and listed; docs/fit.md).
    #[arg(long)]
    fit_undetermined: bool,
    /// Skip the PNG plot.
    #[arg(long)]
    no_plot: bool,
    /// Also draw `<name>.cycles.png`: the angles as mean ± SD over gait cycles, cut at heel
    /// strikes from the file's events (C3D `Foot Strike`/`Heel Strike`, `Left`/`Right`) or,
    /// without them, detected from the fitted heel's speed (docs/plots.md#gait-cycles).
    #[arg(long, conflicts_with = "no_plot")]
    cycles: bool,
    /// Also write <name>.fitted.trc: the fitted (virtual) markers of the marker set, FK of each
    /// frame's fit, in the file's lab frame, in millimetres (or --units); unsolved frames are
    /// gaps (docs/fit.md#exports).
    #[arg(long)]
    export_trc: bool,
    /// Also write <name>.fitted.c3d: the observed markers (as fitted) and the fitted ones
    /// (labelled <marker>_fit) as a float C3D, millimetres (or --units) (docs/fit.md#exports).
    #[arg(long)]
    export_c3d: bool,
    /// Also write <name>.scaled.xml: the subject's scaled B3D-99 as MJCF (scales and marker
    /// offsets baked in), on which the .mot/JSON qpos replays in MuJoCo; needs the shared scale
    /// (docs/fit.md#exports).
    #[arg(long, conflicts_with = "per_frame_scale")]
    export_model: bool,
    /// Where the LM runs: `auto` (the default: whichever is faster for the trial's length on
    /// this adapter, printed with the reason; docs/fit.md), `cpu` (f64, frame after frame, each
    /// warm from the one before) or
    /// `gpu` (f32 batches on the adapter: key frames every 8 cold from their root fit, then
    /// waves of their neighbours, each warm from a solved neighbour; frames far above their
    /// neighbours' RMS re-solved from them, else flagged; each answer polished by 100 f64
    /// iterations on the CPU). Both reach the same answers (within 0.12° on every determined
    /// coordinate of the example).
    #[arg(long, value_enum, default_value_t = Solver::Auto)]
    solver: Solver,
}

/// The LM solver of `fit`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Solver {
    /// Whichever is faster here (b3d_ik::fit::solver_choice).
    Auto,
    /// The f64 CPU reference.
    Cpu,
    /// The batched GPU solver.
    Gpu,
}

/// `--solver auto` resolved (b3d_ik::fit::solver_choice) and said on stderr, with the adapter
/// it opened when it picked the GPU; `cpu` and `gpu` pass through.
fn pick_solver(asked: Solver, frames: usize, adapter: &Option<String>) -> (Solver, Option<b3d_wgpu::engine::Gpu>) {
    use b3d_wgpu::ik::fit::solver_choice::{choose, Solver as Pick};
    if asked != Solver::Auto {
        return (asked, None);
    }
    let gpu = b3d_wgpu::open_gpu(adapter.clone()).ok();
    let c = choose(frames, gpu.as_ref().map(|g| g.info()));
    let solver = if c.solver == Pick::Gpu { Solver::Gpu } else { Solver::Cpu };
    eprintln!("--solver auto: {} ({})", if solver == Solver::Gpu { "gpu" } else { "cpu" }, c.why);
    (solver, gpu.filter(|_| solver == Solver::Gpu))
}

/// `--static-frames A:B` (frame numbers, or times with an `s`) as a frame range of `traj`.
fn static_frames(spec: &str, traj: &markers::MarkerTrajectory) -> anyhow::Result<std::ops::Range<usize>> {
    let usage = "--static-frames: expected `A:B` (frame numbers, e.g. 0:30) or `A s:B s` (times, e.g. 0.0s:1.5s)";
    let Some((a, b)) = spec.split_once(':') else { bail!("{usage}, got `{spec}`") };
    let (a, b) = (a.trim(), b.trim());
    let n = traj.len();
    let range = match (a.strip_suffix('s'), b.strip_suffix('s')) {
        (Some(ta), Some(tb)) => {
            let (ta, tb): (f64, f64) = match (ta.trim().parse(), tb.trim().parse()) {
                (Ok(x), Ok(y)) => (x, y),
                _ => bail!("{usage}, got `{spec}`"),
            };
            let inside: Vec<usize> = (0..n).filter(|&f| traj.times[f] >= ta && traj.times[f] <= tb).collect();
            match (inside.first(), inside.last()) {
                (Some(&f), Some(&l)) => f..l + 1,
                _ => bail!(
                    "--static-frames {spec}: no frame between {ta} s and {tb} s (the trial runs {:.3}–{:.3} s)",
                    traj.times.first().copied().unwrap_or(0.0),
                    traj.times.last().copied().unwrap_or(0.0)
                ),
            }
        }
        (None, None) => {
            let (fa, fb): (usize, usize) = match (a.parse(), b.parse()) {
                (Ok(x), Ok(y)) => (x, y),
                _ => bail!("{usage}, got `{spec}`"),
            };
            if fa > fb || fb >= n {
                bail!("--static-frames {spec}: frames must satisfy A ≤ B < {n} (the trial has {n} frames)");
            }
            fa..fb + 1
        }
        _ => bail!("{usage}: both ends frame numbers or both times, got `{spec}`"),
    };
    Ok(range)
}

/// The marker set the columns are matched against, with its import report on stderr, and the
/// coordinate tasks and locks of the OpenSim setup.
fn markerset(args: &Args) -> anyhow::Result<(MarkerSet, CoordinateSetup)> {
    let mut setup = CoordinateSetup { knee_flexion_negative: args.knee_flexion_negative, ..CoordinateSetup::default() };
    if let Some(path) =
        args.markerset.as_ref().filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("osim")))
    {
        setup.coordinates = opensim::read_coordinates(path)
            .with_context(|| format!("reading the coordinates of {}", path.display()))?;
    }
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
                    let names: Vec<String> = replaced.iter().map(|n| sanitize(n)).collect();
                    eprintln!("  replaced built-in markers: {}", names.join(", "));
                }
                set
            } else {
                import.set
            }
        }
    };
    if let Some(path) = &args.weights {
        let tasks = opensim::read_ik_setup(path).with_context(|| format!("reading IK tasks {}", path.display()))?;
        eprintln!("{}:", path.display());
        if !tasks.marker_tasks.is_empty() {
            let notes = opensim::apply_ik_tasks(&mut set, &tasks.marker_tasks)
                .with_context(|| format!("applying IK tasks {}", path.display()))?;
            for n in notes {
                eprintln!("  {n}");
            }
        }
        if !tasks.coordinate_tasks.is_empty() {
            eprintln!(
                "  {} IKCoordinateTask(s): applied as coordinate holds (see the notes after the fit)",
                tasks.coordinate_tasks.len()
            );
        }
        setup.tasks = tasks.coordinate_tasks;
    }
    set.ik_model().with_context(|| "the marker set cannot be fitted")?;
    Ok((set, setup))
}

/// Fit one marker file, or every input of a manifest's shard (docs/cohorts.md).
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    let Some(manifest) = args.cohort.manifest.clone() else {
        args.cohort.check_single()?;
        return fit_one(args, adapter).map(|_| ());
    };
    super::cohort::run(&args.cohort, &manifest, &args.out, |row| {
        let mut a = args.clone();
        a.markers = Some(row.input.clone());
        a.name = Some(row.name.clone());
        if let Some(m) = &row.markerset {
            a.markerset = Some(m.clone());
        }
        if let Some(t) = &row.static_trial {
            a.static_trial = Some(t.clone());
        }
        fit_one(&a, adapter.clone())
    })
}

/// Fit every frame of one marker file and write the outputs; returns the published files.
fn fit_one(args: &Args, adapter: Option<String>) -> anyhow::Result<Vec<PathBuf>> {
    let Some(markers_path) = args.markers.as_ref() else { bail!("no marker file given") };
    // The output folder is checked (and a staging folder made in it) before any work: a bad
    // --out fails now, not after the fit; the files are published together at the end.
    let mut out = OutputSet::begin(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let (mut traj, gaps) = markers::read_with_gaps(markers_path, args.units)
        .with_context(|| format!("reading {}", markers_path.display()))?;
    if traj.is_empty() {
        bail!("{}: no frames", markers_path.display());
    }
    let gap_lines = gaps.lines();
    if !gap_lines.is_empty() {
        // Zero-filled (0,0,0) samples are read as missing, never as points at the lab origin.
        eprintln!("{}: gaps in {} of {} markers:", markers_path.display(), gap_lines.len(), traj.n_markers());
        for l in &gap_lines {
            eprintln!("  {l}");
        }
    }
    args.filter.check(args.filter_markers.is_some())?;
    if let Some(hz) = args.filter_markers {
        let r = b3d_wgpu::ik::filter::filter_markers(&mut traj, args.filter.order, hz, args.filter.max_gap)
            .with_context(|| format!("--filter-markers {hz} on {}", markers_path.display()))?;
        eprintln!(
            "{}: markers low-passed at {hz} Hz (Butterworth order {}, zero lag, at {:.3} Hz sampling)",
            markers_path.display(),
            args.filter.order,
            r.rate_hz
        );
        if !r.unfiltered.is_empty() {
            let shown: Vec<String> =
                r.unfiltered.iter().take(6).map(|(name, n)| format!("{} ({n})", sanitize(name))).collect();
            eprintln!(
                "  {} marker(s) have samples in runs between gaps too short to filter (≤ {} samples), left as \
                 recorded: {}{}",
                r.unfiltered.len(),
                r.padlen,
                shown.join(", "),
                if r.unfiltered.len() > 6 { ", …" } else { "" }
            );
        }
    }
    for (flag, v) in [("--cold-iterations", &args.cold_iterations), ("--warm-iterations", &args.warm_iterations)] {
        if v.len() != 3 {
            bail!(
                "{flag}: expected three comma-separated counts (root; pose + scale; full pose + offsets), got {}",
                v.len()
            );
        }
    }
    let (markerset, coordinates) = markerset(args)?;
    let placement = match (&args.static_trial, &args.static_frames) {
        (Some(path), _) => {
            let t = markers::read(path, args.units)
                .with_context(|| format!("reading the static trial {}", path.display()))?;
            if t.is_empty() {
                bail!("{}: the static trial has no frames", path.display());
            }
            let m = markers::names::map_names(&t.names, &markerset.names());
            eprintln!("static trial {}: {} frames; {}", path.display(), t.len(), m.summary());
            Some(Placement::new(StaticTrial::Trajectory(t)))
        }
        (None, Some(spec)) => Some(Placement::new(StaticTrial::Frames(static_frames(spec, &traj)?))),
        (None, None) => None,
    };
    let map = markers::names::map_names(&traj.names, &markerset.names());
    eprintln!("{}: {} frames; {}", markers_path.display(), traj.len(), map.summary());
    if let Some(w) = fit::observability::check(&markerset, &traj).message() {
        eprintln!("warning: {w}");
    }
    let opts = FitOptions {
        markerset,
        mot: MotStyle { knee_flexion_negative: args.knee_flexion_negative, all_coordinates: args.all_coordinates },
        shared_scale: !args.per_frame_scale,
        cold: Config::cold().with_iterations(&args.cold_iterations),
        warm: Config::warm().with_iterations(&args.warm_iterations),
        scale_frames: args.scale_frames,
        hold_undetermined: !args.fit_undetermined,
        placement,
        coordinates,
        ..FitOptions::default()
    };
    let bar = super::progress_bar(0, "frames", false);
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let (solver, picked_gpu) = pick_solver(args.solver, traj.len(), &adapter);
    let open = |what: &str| match &picked_gpu {
        Some(g) => Ok(g.clone()),
        None => b3d_wgpu::open_gpu(adapter.clone()).with_context(|| what.to_string()),
    };
    let mut result = match solver {
        Solver::Cpu | Solver::Auto => fit::fit_trajectory(&traj, &opts, progress),
        Solver::Gpu => {
            let gpu = open("the GPU solver needs an adapter (or use --solver cpu)")?;
            eprintln!("LM on {}", gpu.info());
            pollster::block_on(fit::fit_trajectory_async(&traj, &opts, &fit::GpuFrameSolver::new(&gpu), progress))
        }
    }
    .with_context(|| format!("fitting {}", markers_path.display()))?;
    bar.finish_and_clear();
    if let Some(w) = args.temporal {
        let topts = TemporalOptions {
            w_acc: w.unwrap_or(W_ACC_DEFAULT),
            fixed_shared: opts.placement.is_some(),
            ..TemporalOptions::default()
        };
        let t0 = std::time::Instant::now();
        // With --solver gpu the banded solves of each Gauss–Newton step run as a batched f32
        // PCG on the adapter (docs/fit.md, "GPU path"); linearisation and steps stay f64.
        let s = match solver {
            Solver::Cpu | Solver::Auto => fit::temporal::apply(&mut result, &traj, &opts, &topts),
            Solver::Gpu => {
                let gpu = open("--temporal with --solver gpu needs an adapter")?;
                let pcg = b3d_wgpu::ik::lm::band_pcg::BandPcg::new(&gpu).context("building the band PCG kernels")?;
                fit::temporal::apply_gpu(&pcg, &mut result, &traj, &opts, &topts)
            }
        }
        .with_context(|| format!("--temporal on {}", markers_path.display()))?;
        eprintln!(
            "temporal refinement (w_acc = {:e}): objective {:.4e} → {:.4e} in {:.1} s",
            s.w_acc,
            s.cost_before,
            s.cost_after,
            t0.elapsed().as_secs_f64()
        );
    }
    if let Some(f) = args.filter.angles() {
        let r = fit::smooth::filter_angles(&mut result, &traj, &opts, &f)
            .with_context(|| format!("--filter-angles {} on {}", f.cutoff_hz, markers_path.display()))?;
        eprintln!("{}", super::FilterArgs::summary(&f, &r));
    }
    let stem = match &args.name {
        Some(n) => n.clone(),
        None => markers_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "fit".into()),
    };
    // Gait cycles first, so their strikes are in the JSON's notes.
    let strikes = if args.cycles {
        use b3d_wgpu::ik::cycles;
        let strikes = match traj.meta.as_deref().and_then(cycles::from_c3d) {
            Some(s) => s,
            None => {
                let (ik, _) = fit::temporal::problem(&result, &traj, &opts)?;
                let states: Vec<_> = result.frames.iter().map(|s| s.state.clone()).collect();
                cycles::from_heel_speed(&ik, &result.times, &states).map_err(|e| anyhow::anyhow!("--cycles: {e}"))?
            }
        };
        let source = match strikes.source {
            cycles::EventSource::File => "the file's events",
            cycles::EventSource::HeelSpeed => "the fitted heel speed",
        };
        let fmt = |v: &[f64]| v.iter().map(|t| format!("{t:.3}")).collect::<Vec<_>>().join(" ");
        let note = format!(
            "gait cycles from {source}: right heel strikes at {} s, left at {} s",
            fmt(&strikes.right),
            fmt(&strikes.left)
        );
        eprintln!("{note}");
        if strikes.right.len() < 2 && strikes.left.len() < 2 {
            eprintln!("  fewer than two strikes on each side: no complete cycle to draw");
        }
        result.notes.push(note);
        Some(strikes)
    } else {
        None
    };
    fit::stage_outputs(&result, &mut out, &stem)?;
    if args.export_glb || args.export_bvh {
        let (ik, _) = fit::temporal::problem(&result, &traj, &opts)?;
        let states: Vec<_> = result.frames.iter().map(|s| s.state.clone()).collect();
        let sk = b3d_wgpu::ik::anim::Skeleton::from_states(&ik, &result.marker_names, &result.times, &states)
            .context("--export-glb/--export-bvh")?;
        eprintln!("animation exports: the lab's vertical is {} (read from the fitted pelvis)", sk.up_axis);
        if args.export_glb {
            out.add(&format!("{stem}.glb"), &b3d_wgpu::ik::anim::glb::write(&sk).context("--export-glb")?)?;
        }
        if args.export_bvh {
            out.add(&format!("{stem}.bvh"), b3d_wgpu::ik::anim::bvh::write(&sk).context("--export-bvh")?.as_bytes())?;
        }
    }
    fit::placement::stage_markerset(&result, &mut out, &stem)?;
    if args.export_trc || args.export_c3d || args.export_model {
        let ik = opts.markerset.ik_model().context("the marker set's model for the exports")?;
        let units = args.units.unwrap_or(markers::Units::Millimetres);
        if args.export_trc {
            export::stage_trc(&result, &ik, &mut out, &stem, units, traj.rate).context("--export-trc")?;
        }
        if args.export_c3d {
            export::stage_c3d(&result, &ik, &traj, &mut out, &stem, units).context("--export-c3d")?;
        }
        if args.export_model {
            export::stage_model(&result, &ik, &mut out, &stem).context("--export-model")?;
        }
    }
    if !args.no_plot {
        b3d_wgpu::fit_plot::stage_png(&result, &mut out, &stem)?;
    }
    if let Some(strikes) = &strikes {
        b3d_wgpu::fit_plot::stage_cycles_png(&result, strikes, &mut out, &stem)?;
    }
    let files = out.publish().with_context(|| format!("publishing the outputs in {}", args.out.display()))?;
    let mut rms: Vec<f64> = result.frames.iter().map(|s| s.rms).filter(|v| v.is_finite()).collect();
    rms.sort_by(f64::total_cmp);
    let flagged: Vec<String> = result
        .frames
        .iter()
        .zip(&result.times)
        .filter_map(|(s, t)| s.flag.as_ref().map(|f| format!("t={t:.3}s: {}", escape_controls(f))))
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
    let outliers = fit::rms_outliers(&result.frames).iter().filter(|o| **o).count();
    if outliers > 0 {
        println!(
            "warning: {outliers} frame(s) with a marker RMS far above the trial's median (more than {}× and {:.0} mm \
             above it); they are listed in the notes and marked `rms_outlier` in the JSON",
            fit::gaps::OUTLIER_RATIO,
            1e3 * fit::gaps::OUTLIER_MARGIN_M
        );
    }
    for n in &result.notes {
        // Notes quote names from the input files: control characters are shown escaped.
        eprintln!("note: {}", escape_controls(n));
    }
    for f in &files {
        println!("wrote {}", f.display());
    }
    Ok(files)
}
