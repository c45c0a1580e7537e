//! b3d-web: b3d-wgpu in a browser tab. The wasm build exposes to JavaScript (see `wasm`) the
//! WebGPU device, the embedded B3D-99 model, batched GPU FK and the trajectory fit of
//! `b3d-wgpu fit` (the same [`b3d_ik::fit::fit_trajectory_async`], so a page fit and a native
//! fit of one file give the same angles). This module is the target-independent core under
//! those bindings: marker text in, flat arrays out, testable natively.

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

#[cfg(target_arch = "wasm32")]
mod wasm;

use std::path::Path;

use b3d_engine::{Batch, Gpu, Tensor};
use b3d_ik::b3d99::B3d99;
use b3d_ik::fit::observability::{self, Verdict};
use b3d_ik::fit::setup::CoordinateSetup;
pub use b3d_ik::fit::GpuFrameSolver;
use b3d_ik::fit::{self, FitError, FitOptions, FitResult};
use b3d_ik::fk::{self, gpu::GpuModel, Params};
use b3d_ik::markers::{self, MarkerTrajectory};
use b3d_ik::markerset::{opensim, MarkerSet, MarkerSetError};

/// The shipped example trajectory (`data/walk.trc`), so the page works without a file.
pub const EXAMPLE_TRC: &str = include_str!("../../data/walk.trc");

/// Errors of the browser API; JavaScript receives their messages.
#[derive(Debug, thiserror::Error)]
pub enum WebError {
    /// The marker file could not be parsed.
    #[error(transparent)]
    Markers(#[from] markers::MarkerError),
    /// The fit failed.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// The marker set or IK task file could not be imported.
    #[error(transparent)]
    MarkerSet(#[from] MarkerSetError),
    /// A coordinate hold or lock of the setup was refused.
    #[error(transparent)]
    Setup(#[from] b3d_ik::fit::setup::SetupError),
    /// Below the observability threshold (docs/fit.md#observability): not fitted.
    #[error("not fitted: {0}")]
    Refused(String),
    /// Forward kinematics refused its input.
    #[error(transparent)]
    Fk(#[from] fk::FkError),
    /// A GPU failure.
    #[error(transparent)]
    Engine(#[from] b3d_engine::EngineError),
    /// Bad input from JavaScript.
    #[error("{0}")]
    Input(String),
}

/// Parse a marker file's bytes by its name's extension (`.trc`, `.c3d`, `.csv`, `.json`; no
/// extension: TRC) in the file's units, through the readers `b3d-wgpu fit` uses.
pub fn parse_markers(name: &str, bytes: &[u8]) -> Result<MarkerTrajectory, WebError> {
    let file = Path::new(name);
    let path = if file.extension().is_some() { file.to_path_buf() } else { file.with_extension("trc") };
    Ok(markers::parse_bytes_with_gaps(bytes, &path, None)?.0)
}

/// The LM solver the page uses unless asked otherwise: the f64 CPU solver on a software or CPU
/// adapter (SwiftShader, llvmpipe/lavapipe, WARP, a browser's fallback adapter), where the
/// batched f32 solver is several times slower (116 s against 15 s on the example under
/// SwiftShader, issue 24), the GPU solver otherwise. `adapter` is the browser's
/// `GPUAdapterInfo` (vendor, architecture, device, description) in one string. Kept in one
/// place so that it can follow `fit --solver auto` of the CLI.
pub fn default_solver(adapter: &str, is_fallback: bool) -> &'static str {
    // The same software-adapter rule as `fit --solver auto` (browsers report no device type).
    if b3d_ik::fit::solver_choice::software(adapter, None, is_fallback) {
        "cpu"
    } else {
        "gpu"
    }
}

/// A lab's marker protocol as `b3d-wgpu fit --markerset FILE --weights FILE` builds it: the
/// marker set (built-in unless a file is given), its coordinate setup, and the import report.
#[derive(Debug, Clone)]
pub struct Protocol {
    /// The markers the file's columns are matched against.
    pub set: MarkerSet,
    /// Coordinate tasks and locks (an `.osim` marker set's locks, the task file's holds).
    pub setup: CoordinateSetup,
    /// What the import did, line by line (the CLI prints the same on stderr).
    pub report: Vec<String>,
}

/// Build the protocol from an optional OpenSim marker set (`.xml` or `.osim`: `name`, text)
/// and an optional IK setup or task-set file, through the importers `fit --markerset` and
/// `--weights` use (`opensim::parse_markerset`, `parse_coordinates`, `parse_ik_setup`,
/// `apply_ik_tasks`), then checked as the CLI checks it (`MarkerSet::ik_model`).
pub fn protocol(markerset: Option<(&str, &str)>, tasks: Option<(&str, &str)>) -> Result<Protocol, WebError> {
    let mut setup = CoordinateSetup::default();
    let mut report = Vec::new();
    let mut set = match markerset {
        None => MarkerSet::movi(),
        Some((name, text)) => {
            if Path::new(name).extension().is_some_and(|e| e.eq_ignore_ascii_case("osim")) {
                setup.coordinates = opensim::parse_coordinates(text, name)?;
            }
            let import = opensim::parse_markerset(text, name, opensim::ImportOptions::default())?;
            report.extend(import.report.to_string().lines().map(str::to_string));
            import.set
        }
    };
    if let Some((name, text)) = tasks {
        let t = opensim::parse_ik_setup(text, name)?;
        if !t.marker_tasks.is_empty() {
            let notes = opensim::apply_ik_tasks(&mut set, &t.marker_tasks)?;
            report.extend(notes.into_iter().map(|n| format!("{name}: {n}")));
        }
        if !t.coordinate_tasks.is_empty() {
            report
                .push(format!("{name}: {} IKCoordinateTask(s) applied as coordinate holds", t.coordinate_tasks.len()));
        }
        setup.tasks = t.coordinate_tasks;
    }
    set.ik_model()?;
    Ok(Protocol { set, setup, report })
}

/// The fit options of the page for `protocol`: those of `b3d-wgpu fit` with its defaults.
pub fn fit_options_for(protocol: &Protocol) -> FitOptions {
    FitOptions { markerset: protocol.set.clone(), coordinates: protocol.setup.clone(), ..FitOptions::default() }
}

/// The observability check of `traj` against the protocol's set; `Err` below the threshold.
pub fn check_observability(protocol: &Protocol, traj: &MarkerTrajectory) -> Result<observability::Report, WebError> {
    let r = observability::check(&protocol.set, traj);
    match (r.verdict, r.message()) {
        (Verdict::Refuse, Some(m)) => Err(WebError::Refused(m)),
        _ => Ok(r),
    }
}

/// Per-frame flags grouped by their reason: `"151/151 frames (t=0.000–1.500 s): reason"`, in
/// the order the reasons first occur.
pub fn group_flags(fit: &FitResult) -> Vec<String> {
    let mut groups: Vec<(String, Vec<f64>)> = Vec::new();
    for (s, &t) in fit.frames.iter().zip(&fit.times) {
        let Some(reason) = &s.flag else { continue };
        match groups.iter_mut().find(|(r, _)| r == reason) {
            Some((_, ts)) => ts.push(t),
            None => groups.push((reason.clone(), vec![t])),
        }
    }
    let n = fit.frames.len();
    groups
        .into_iter()
        .map(|(reason, ts)| {
            let (a, b) = (ts.first().copied().unwrap_or(0.0), ts.last().copied().unwrap_or(0.0));
            let when = if ts.len() == 1 { format!("t={a:.3} s") } else { format!("t={a:.3}–{b:.3} s") };
            format!("{}/{n} frames ({when}): {}", ts.len(), b3d_ik::text::escape_controls(&reason))
        })
        .collect()
}

/// Everything the page draws and the test checks, as flat row-major arrays.
#[derive(Debug, Clone, Default)]
pub struct FitOutput {
    /// Frames.
    pub frames: usize,
    /// Frame times (s).
    pub times: Vec<f64>,
    /// Generalized coordinates per frame [frames × nq].
    pub qpos: Vec<f64>,
    /// Length of one qpos row.
    pub nq: usize,
    /// The `.mot` column names of the native fit (angles in degrees, translations in metres).
    pub columns: Vec<String>,
    /// The `.mot` values [frames × columns], exactly as the native `.mot` holds them.
    pub values: Vec<f64>,
    /// The marker set's names, in the order of `observed` and `fitted`.
    pub marker_names: Vec<String>,
    /// Observed markers [frames × markers × 3] (m); NaN where the file has none.
    pub observed: Vec<f64>,
    /// Fitted marker sites [frames × markers × 3] (m).
    pub fitted: Vec<f64>,
    /// Body names (world first).
    pub body_names: Vec<String>,
    /// Parent body of each body (the world is its own parent).
    pub parents: Vec<u32>,
    /// Body origins [frames × bodies × 3] (m), from the GPU FK when a GPU is present.
    pub body_xpos: Vec<f64>,
    /// Marker RMS per frame (m).
    pub rms: Vec<f64>,
    /// Frames the fit flags, as `t=…: reason`.
    pub flags: Vec<String>,
    /// The flags grouped by reason ([`group_flags`]).
    pub flag_groups: Vec<String>,
    /// Marker-set markers the file supplies.
    pub matched: usize,
    /// File columns that match no marker of the set.
    pub unknown: Vec<String>,
    /// Markers of the set the file does not supply.
    pub absent: Vec<String>,
    /// File columns ignored because another column supplies their marker, as `file → marker`.
    pub duplicates: Vec<String>,
    /// The observability check ([`observability::check`]).
    pub observability: Option<observability::Report>,
    /// The fit's notes (held coordinates, setup), as the CLI prints them.
    pub notes: Vec<String>,
    /// Right and left heel strikes (s) from the fitted heel speed, for the % gait cycle axis.
    pub strikes: (Vec<f64>, Vec<f64>),
    /// `<stem>.mot` as `b3d-wgpu fit` writes it.
    pub mot: String,
    /// `<stem>.json` as `b3d-wgpu fit` writes it.
    pub json: String,
    /// The output stem (the marker file's name without its extension).
    pub stem: String,
    /// Largest |GPU FK − f64 CPU FK| over all body origins and sites (m); NaN without a GPU.
    pub fk_max_error: f64,
    /// Which solver ran the per-frame LM (`cpu` or `gpu`).
    pub solver: String,
    /// One line for the page: frames, markers matched, RMS.
    pub summary: String,
}

/// Per-frame FK parameters of a fitted frame (shared or per-frame scale and offsets).
fn frame_params(fit: &FitResult, f: usize) -> (&[f64], &[f64]) {
    match &fit.shared {
        Some(s) => (&s.delta, &s.offsets),
        None => (&fit.frames[f].state.delta, &fit.frames[f].state.offsets),
    }
}

/// Body origins and site positions of every fitted frame with the f64 CPU FK of `model` (the
/// fit's: B3D-99 with the marker set's sites).
fn cpu_fk(model: &b3d_ik::mjcf::Model, fit: &FitResult) -> Result<(Vec<f64>, Vec<f64>), WebError> {
    let b = B3d99::get();
    let (mut xpos, mut sites) = (Vec::new(), Vec::new());
    for (f, sol) in fit.frames.iter().enumerate() {
        let (delta, offsets) = frame_params(fit, f);
        let scales = b.scale.body_scales(delta).map_err(|e| WebError::Input(format!("frame {f}: {e}")))?;
        let out = fk::forward(model, &sol.state.qpos, &Params { scales: Some(&scales), offsets: Some(offsets) })?;
        xpos.extend(out.xpos.iter().flatten());
        sites.extend(out.site_xpos.iter().flatten());
    }
    Ok((xpos, sites))
}

/// The model of the fit's marker set prepared for the GPU FK: `builtin` (B3D-99's own sites)
/// when the set adds no site, else a new one with the set's sites appended.
pub fn gpu_model_for(gpu: &Gpu, builtin: &GpuModel, opts: &FitOptions) -> Result<Option<GpuModel>, WebError> {
    let ik = opts.markerset.ik_model()?;
    if ik.model.sites.len() == builtin.nsite {
        return Ok(None);
    }
    Ok(Some(GpuModel::new(gpu, &ik.model, &B3d99::get().scale)?))
}

/// Body origins and site positions of every fitted frame in one batched GPU FK dispatch (`gm`
/// from [`gpu_model_for`]).
pub async fn gpu_fk(gpu: &Gpu, gm: &GpuModel, fit: &FitResult) -> Result<(Vec<f32>, Vec<f32>), WebError> {
    let n = fit.frames.len();
    let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let (mut q, mut d, mut o) = (Vec::new(), Vec::new(), Vec::new());
    for (f, sol) in fit.frames.iter().enumerate() {
        let (delta, offsets) = frame_params(fit, f);
        q.extend(f32s(&sol.state.qpos));
        d.extend(f32s(delta));
        o.extend(f32s(offsets));
    }
    let qpos = Tensor::from_f32(gpu, &[n, gm.nq], &q)?;
    let delta = Tensor::from_f32(gpu, &[n, gm.ngroups], &d)?;
    let offsets = Tensor::from_f32(gpu, &[n, gm.nsite, 3], &o)?;
    let mut batch = Batch::new(gpu);
    let out = fk::gpu::forward(
        &mut batch,
        gm,
        &fk::gpu::Inputs { qpos: &qpos, delta: Some(&delta), offsets: Some(&offsets) },
    )?;
    batch.submit();
    Ok((out.xpos.read_f32_async().await?, out.site_xpos.read_f32_async().await?))
}

/// The arrays of a finished fit; `gpu_fk` holds the GPU FK's body origins and sites when a GPU
/// ran it (checked against the f64 FK, and then drawn).
pub fn output(
    traj: &MarkerTrajectory,
    fit: &FitResult,
    gpu_fk: Option<(Vec<f32>, Vec<f32>)>,
    solver: &str,
    stem: &str,
    opts: &FitOptions,
) -> Result<FitOutput, WebError> {
    let ik = opts.markerset.ik_model()?;
    let m = &ik.model;
    let n = fit.frames.len();
    let (cpu_xpos, cpu_sites) = cpu_fk(m, fit)?;
    let (body_xpos, sites, fk_max_error) = match gpu_fk {
        Some((gx, gs)) => {
            if gx.len() != cpu_xpos.len() || gs.len() != cpu_sites.len() {
                return Err(WebError::Input(format!(
                    "GPU FK returned {} body and {} site values, expected {} and {}",
                    gx.len(),
                    gs.len(),
                    cpu_xpos.len(),
                    cpu_sites.len()
                )));
            }
            let err = gx
                .iter()
                .zip(&cpu_xpos)
                .chain(gs.iter().zip(&cpu_sites))
                .map(|(g, c)| (*g as f64 - c).abs())
                .fold(0.0f64, |a, e| if e.is_nan() { f64::INFINITY } else { a.max(e) });
            (gx.iter().map(|&v| v as f64).collect(), gs.iter().map(|&v| v as f64).collect::<Vec<f64>>(), err)
        }
        None => (cpu_xpos, cpu_sites, f64::NAN),
    };
    let ns = m.sites.len();
    let fitted = (0..n)
        .flat_map(|f| fit.marker_sites.iter().flat_map(move |&s| (0..3).map(move |c| (f, s, c))))
        .map(|(f, s, c)| sites[(f * ns + s) * 3 + c])
        .collect();
    let observed = (0..n).flat_map(|f| fit.names.reorder(&traj.frames[f])).flatten().collect();
    let (columns, rows) = fit::mot_columns(fit);
    let mut rms: Vec<f64> = fit.frames.iter().map(|s| s.rms).filter(|v| v.is_finite()).collect();
    rms.sort_by(f64::total_cmp);
    // The % gait cycle axis is optional: a trial the heel-speed detector cannot cut has none.
    let strikes = fit::temporal::problem(fit, traj, opts)
        .ok()
        .and_then(|(ik, _)| {
            let states: Vec<_> = fit.frames.iter().map(|s| s.state.clone()).collect();
            b3d_ik::cycles::from_heel_speed(&ik, &fit.times, &states).ok()
        })
        .map(|s| (s.right, s.left))
        .unwrap_or_default();
    let json = fit::json_text(fit).map_err(|e| WebError::Input(format!("{stem}.json: {e}")))?;
    Ok(FitOutput {
        frames: n,
        times: fit.times.clone(),
        qpos: fit.frames.iter().flat_map(|s| s.state.qpos.iter().copied()).collect(),
        nq: m.nq,
        columns,
        values: rows.into_iter().flatten().collect(),
        marker_names: fit.marker_names.clone(),
        observed,
        fitted,
        body_names: m
            .bodies
            .iter()
            .enumerate()
            .map(|(i, b)| b.name.clone().unwrap_or_else(|| format!("body{i}")))
            .collect(),
        parents: m.bodies.iter().map(|b| b.parent as u32).collect(),
        body_xpos,
        rms: fit.frames.iter().map(|s| s.rms).collect(),
        flags: fit
            .frames
            .iter()
            .zip(&fit.times)
            .filter_map(|(s, t)| s.flag.as_ref().map(|r| format!("t={t:.3}s: {r}")))
            .collect(),
        flag_groups: group_flags(fit),
        matched: fit.names.matched(),
        unknown: fit.names.unknown.clone(),
        absent: fit.names.absent.clone(),
        duplicates: fit.names.duplicates.iter().map(|(f, t)| format!("{f} → {t}")).collect(),
        observability: Some(observability::check(&opts.markerset, traj)),
        notes: fit.notes.clone(),
        strikes,
        mot: fit::mot_text(stem, fit),
        json,
        stem: stem.to_string(),
        fk_max_error,
        solver: solver.to_string(),
        summary: format!(
            "{} frames; {} of {} markers matched; marker RMS median {:.1} mm (max {:.1} mm)",
            n,
            fit.names.matched(),
            fit.names.n_targets,
            1e3 * rms.get(rms.len() / 2).copied().unwrap_or(f64::NAN),
            1e3 * rms.last().copied().unwrap_or(f64::NAN)
        ),
    })
}

/// The fit options of the page: those of `b3d-wgpu fit` with its defaults.
pub fn fit_options() -> FitOptions {
    FitOptions::default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use b3d_ik::lm::{Config, Stage};

    /// A short schedule so the test runs in seconds; the arrays' layout is what is checked.
    fn quick() -> FitOptions {
        let few = |c: Config| Config { stages: c.stages.iter().map(|s| Stage { iterations: 4, ..*s }).collect(), ..c };
        FitOptions {
            cold: few(Config::cold()),
            warm: few(Config::warm()),
            scale_frames: 2,
            rounds: 1,
            ..FitOptions::default()
        }
    }

    #[test]
    fn example_parses_like_the_file_reader() {
        let text = parse_markers("walk.trc", EXAMPLE_TRC.as_bytes()).expect("parse");
        let file =
            markers::read(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/walk.trc")), None).expect("read");
        assert_eq!(text.names, file.names);
        assert_eq!(text.times, file.times);
        assert_eq!(format!("{:?}", text.frames), format!("{:?}", file.frames));
    }

    #[test]
    fn c3d_bytes_parse_like_the_file_reader() {
        let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../ik/tests/fixtures/c3d/walk_float.c3d"));
        let bytes = std::fs::read(path).expect("fixture");
        let page = parse_markers("walk_float.c3d", &bytes).expect("parse");
        let file = markers::read(path, None).expect("read");
        assert_eq!(page.names, file.names);
        assert_eq!(page.times, file.times);
        assert_eq!(format!("{:?}", page.frames), format!("{:?}", file.frames));
    }

    #[test]
    fn unknown_extension_is_an_error() {
        let e = parse_markers("walk.c3x", EXAMPLE_TRC.as_bytes()).expect_err("c3x is no marker format");
        assert!(e.to_string().contains("walk.c3x"), "{e}");
    }

    #[test]
    fn output_arrays_hold_the_fit_in_row_major_order() {
        let mut traj = parse_markers("walk.trc", EXAMPLE_TRC.as_bytes()).expect("parse");
        traj.times.truncate(3);
        traj.frames.truncate(3);
        let opts = quick();
        let fit = fit::fit_trajectory(&traj, &opts, |_, _| {}).expect("fit");
        let out = output(&traj, &fit, None, "cpu", "walk", &opts).expect("output");
        assert_eq!(out.mot, fit::mot_text("walk", &fit));
        assert!(out.json.contains("\"marker_names\"") && out.observability.is_some());
        let b = B3d99::get();
        let (nb, nm) = (b.model.bodies.len(), fit.marker_names.len());
        assert_eq!(
            (out.frames, out.qpos.len(), out.body_xpos.len(), out.fitted.len(), out.observed.len()),
            (3, 3 * b.model.nq, 3 * nb * 3, 3 * nm * 3, 3 * nm * 3)
        );
        let (cols, rows) = fit::mot_columns(&fit);
        assert_eq!(out.columns, cols);
        assert_eq!(out.values[cols.len()..2 * cols.len()], rows[1][..]);
        // Frame 2's fitted sites are its FK with the shared scale and offsets, at the marker sites.
        let s = fit.shared.as_ref().expect("shared mode");
        let scales = b.scale.body_scales(&s.delta).expect("scales");
        let fk2 = fk::forward(
            &b.model,
            &fit.frames[2].state.qpos,
            &Params { scales: Some(&scales), offsets: Some(&s.offsets) },
        )
        .expect("fk");
        for (k, &site) in fit.marker_sites.iter().enumerate() {
            for c in 0..3 {
                assert_eq!(out.fitted[(2 * nm + k) * 3 + c], fk2.site_xpos[site][c]);
            }
        }
        assert_eq!(out.body_xpos[(2 * nb + 5) * 3 + 1], fk2.xpos[5][1]);
        // Observed markers are in marker-set order, NaN where the file misses them.
        let src = fit.names.sources();
        for (k, from) in src.iter().enumerate() {
            let v = out.observed[(nm + k) * 3];
            match from {
                Some(i) => assert_eq!(v.to_bits(), traj.frames[1][*i][0].to_bits()),
                None => assert!(v.is_nan()),
            }
        }
        assert!(out.fk_max_error.is_nan() && out.parents[0] == 0);
    }

    const LAB_TRC: &str = include_str!("../test/lab/gait2392_walk.trc");
    const LAB_XML: &str = include_str!("../test/lab/gait2392_markers.xml");
    const LAB_TASKS: &str = include_str!("../test/lab/gait2392_tasks.xml");

    #[test]
    fn default_solver_is_cpu_on_software_adapters_only() {
        assert_eq!(default_solver("google swiftshader", false), "cpu");
        assert_eq!(default_solver("mesa llvmpipe (LLVM 19)", false), "cpu");
        assert_eq!(default_solver("Microsoft Basic Render Driver", false), "cpu");
        assert_eq!(default_solver("nvidia ampere", true), "cpu");
        assert_eq!(default_solver("nvidia ampere NVIDIA GeForce RTX 3080", false), "gpu");
        assert_eq!(default_solver("apple metal-3", false), "gpu");
    }

    #[test]
    fn protocol_imports_like_the_cli() {
        let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/test/lab"));
        let p =
            protocol(Some(("gait2392_markers.xml", LAB_XML)), Some(("gait2392_tasks.xml", LAB_TASKS))).expect("import");
        // The CLI's path: read the file, then the same task application.
        let mut cli = opensim::read_markerset(&dir.join("gait2392_markers.xml"), Default::default()).expect("read").set;
        let tasks = opensim::read_ik_setup(&dir.join("gait2392_tasks.xml")).expect("tasks");
        opensim::apply_ik_tasks(&mut cli, &tasks.marker_tasks).expect("apply");
        assert_eq!(p.set, cli);
        assert!(p.set.get("R.ASIS").is_some_and(|m| m.effective_weight() == 10.0));
        assert!(!p.report.is_empty());
        let builtin = protocol(None, None).expect("built-in");
        assert_eq!(builtin.set, MarkerSet::movi());
        let bad = protocol(Some(("bad.xml", "<OpenSimDocument/>")), None).expect_err("no MarkerSet");
        assert!(bad.to_string().contains("bad.xml"), "{bad}");
    }

    #[test]
    fn lab_trial_observability_with_and_without_its_marker_set() {
        let traj = parse_markers("gait2392_walk.trc", LAB_TRC.as_bytes()).expect("parse");
        let lab = protocol(Some(("gait2392_markers.xml", LAB_XML)), None).expect("import");
        let r = check_observability(&lab, &traj).expect("observed enough");
        assert_eq!(r.seen, lab.set.len());
        // Gait2392 has no arm markers: the arms are named, the legs are not.
        assert!(r.unobserved.iter().any(|s| s == "right forearm"), "{r:?}");
        assert!(!r.unobserved.iter().any(|s| s.contains("thigh") || s.contains("shank")), "{r:?}");
        // Without it, the alias table finds the shared landmarks; the thighs carry none.
        let movi = protocol(None, None).expect("built-in");
        let r = check_observability(&movi, &traj).expect("warned, not refused");
        assert_eq!(r.verdict, Verdict::Warn);
        assert!(r.seen >= 15 && r.unobserved.iter().any(|s| s == "right thigh"), "{r:?}");
        // A file with one known name is refused with a message naming what is missing.
        let one = "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n100\t100\t1\t2\tmm\t100\t1\t1\nFrame#\tTime\tSternum\t\t\tV.Sacral\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n1\t0\t1\t2\t3\t4\t5\t6\n";
        let traj = parse_markers("x.trc", one.as_bytes()).expect("parse");
        let e = check_observability(&movi, &traj).expect_err("refused");
        assert!(matches!(e, WebError::Refused(_)) && e.to_string().contains("pelvis"), "{e}");
    }

    #[test]
    fn output_of_a_lab_marker_set_holds_its_own_sites() {
        let mut traj = parse_markers("gait2392_walk.trc", LAB_TRC.as_bytes()).expect("parse");
        traj.times.truncate(2);
        traj.frames.truncate(2);
        let p =
            protocol(Some(("gait2392_markers.xml", LAB_XML)), Some(("gait2392_tasks.xml", LAB_TASKS))).expect("import");
        let opts = FitOptions { scale_frames: 2, rounds: 1, ..quick() };
        let opts = FitOptions { markerset: p.set.clone(), coordinates: p.setup.clone(), ..opts };
        let fit = fit::fit_trajectory(&traj, &opts, |_, _| {}).expect("fit");
        let out = output(&traj, &fit, None, "cpu", "gait2392_walk", &opts).expect("output");
        assert_eq!((out.marker_names.len(), out.fitted.len(), out.observed.len()), (35, 2 * 35 * 3, 2 * 35 * 3));
        assert!(out.fitted.iter().all(|v| v.is_finite()));
        assert_eq!(out.mot, fit::mot_text("gait2392_walk", &fit));
        assert!(out.mot.starts_with("gait2392_walk"), "{}", &out.mot[..40]);
    }

    #[test]
    fn flags_are_grouped_by_reason() {
        let mut traj = parse_markers("walk.trc", EXAMPLE_TRC.as_bytes()).expect("parse");
        traj.times.truncate(3);
        traj.frames.truncate(3);
        let mut fit = fit::fit_trajectory(&traj, &quick(), |_, _| {}).expect("fit");
        fit.frames[0].flag = Some("gap".into());
        fit.frames[2].flag = Some("gap".into());
        fit.frames[1].flag = Some("other".into());
        let g = group_flags(&fit);
        assert_eq!(g.len(), 2, "{g:?}");
        assert!(g[0].starts_with("2/3 frames (t=") && g[0].ends_with("): gap"), "{g:?}");
        assert!(g[1].starts_with("1/3 frames (t=") && g[1].ends_with("): other"), "{g:?}");
    }
}
