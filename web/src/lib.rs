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
pub use b3d_ik::fit::GpuFrameSolver;
use b3d_ik::fit::{self, FitError, FitOptions, FitResult};
use b3d_ik::fk::{self, gpu::GpuModel, Params};
use b3d_ik::markers::{self, MarkerTrajectory};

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

/// Body origins and site positions of every fitted frame with the f64 CPU FK.
fn cpu_fk(fit: &FitResult) -> Result<(Vec<f64>, Vec<f64>), WebError> {
    let b = B3d99::get();
    let (mut xpos, mut sites) = (Vec::new(), Vec::new());
    for (f, sol) in fit.frames.iter().enumerate() {
        let (delta, offsets) = frame_params(fit, f);
        let scales = b.scale.body_scales(delta).map_err(|e| WebError::Input(format!("frame {f}: {e}")))?;
        let out = fk::forward(&b.model, &sol.state.qpos, &Params { scales: Some(&scales), offsets: Some(offsets) })?;
        xpos.extend(out.xpos.iter().flatten());
        sites.extend(out.site_xpos.iter().flatten());
    }
    Ok((xpos, sites))
}

/// Body origins and site positions of every fitted frame in one batched GPU FK dispatch.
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
) -> Result<FitOutput, WebError> {
    let b = B3d99::get();
    let m = &b.model;
    let n = fit.frames.len();
    let (cpu_xpos, cpu_sites) = cpu_fk(fit)?;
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
        fk_max_error,
        solver: solver.to_string(),
        summary: format!(
            "{} frames; {}; marker RMS median {:.1} mm (max {:.1} mm)",
            n,
            fit.names.summary(),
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
        let fit = fit::fit_trajectory(&traj, &quick(), |_, _| {}).expect("fit");
        let out = output(&traj, &fit, None, "cpu").expect("output");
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
}
