//! Exports of a fit (docs/fit.md#exports) on the first frames of the shipped example
//! `data/walk.trc`: the fitted-marker TRC reads back as FK of the fit, and the scaled-model MJCF
//! loads in our loader and in stock MuJoCo 4.0.1 (tools/fixtures/export_model.py), where FK of
//! the fitted qpos puts the sites on the fitted markers.
//!
//! The MuJoCo side runs on the committed `tests/fixtures/export/walk4.scaled.xml`; the test
//! checks the exporter still writes that file, so MuJoCo's verdict applies to what we write now.
//! `B3D_BLESS=1` rewrites it and the fitted qpos next to it; then rerun the generator.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use b3d_ik::export::{self, ExportError};
use b3d_ik::fit::{self, FitOptions, FitResult};
use b3d_ik::io::OutputSet;
use b3d_ik::lm::IkModel;
use b3d_ik::markers::{self, MarkerTrajectory, Units};

/// Frames of the example fitted for the fixture.
const FRAMES: usize = 4;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/export")
}

/// The fit of the first [`FRAMES`] frames of data/walk.trc (shared scale, CPU), once per run.
fn fitted() -> &'static (FitResult, IkModel, MarkerTrajectory) {
    static FIT: OnceLock<(FitResult, IkModel, MarkerTrajectory)> = OnceLock::new();
    FIT.get_or_init(|| {
        let mut t = markers::read(&root().join("data/walk.trc"), None).unwrap();
        t.times.truncate(FRAMES);
        t.frames.truncate(FRAMES);
        let opts = FitOptions { scale_frames: FRAMES, ..FitOptions::default() };
        let fit = fit::fit_trajectory(&t, &opts, |_, _| {}).unwrap();
        let ik = opts.markerset.ik_model().unwrap();
        (fit, ik, t)
    })
}

/// Site names of the fit's markers in the fitted model.
fn marker_site_names(fit: &FitResult, ik: &IkModel) -> Vec<String> {
    fit.marker_sites.iter().map(|&s| ik.model.sites[s].name.clone().unwrap()).collect()
}

/// Equal text, or (another platform's last-bit rounding) the same tokens with numbers within 1e-12.
fn assert_same_mjcf(got: &str, want: &str) {
    if got == want {
        return;
    }
    let split = |s: &str| -> Vec<String> {
        s.split(|c: char| c.is_whitespace() || c == '"').filter(|t| !t.is_empty()).map(str::to_string).collect()
    };
    let (a, b) = (split(got), split(want));
    let stale = "the exporter no longer writes tests/fixtures/export/walk4.scaled.xml: rerun with B3D_BLESS=1, \
                 then tools/fixtures/export_model.py";
    assert_eq!(a.len(), b.len(), "{stale}");
    for (x, y) in a.iter().zip(&b) {
        if x == y {
            continue;
        }
        match (x.parse::<f64>(), y.parse::<f64>()) {
            (Ok(p), Ok(q)) => assert!((p - q).abs() <= 1e-12 * q.abs().max(1.0), "{stale}: {x} vs {y}"),
            _ => panic!("{stale}: `{x}` vs `{y}`"),
        }
    }
}

#[test]
fn exported_model_is_the_committed_one_and_replays_the_fit_in_our_loader_and_mujoco() {
    let (fit, ik, t) = fitted();
    let rate = &t.rate;
    let xml = export::scaled_model(fit, ik, "walk4").unwrap();
    let qpos: Vec<&Vec<f64>> = fit.frames.iter().map(|s| &s.state.qpos).collect();
    let (xml_path, qpos_path) = (fixtures().join("walk4.scaled.xml"), fixtures().join("walk4.qpos.json"));
    if std::env::var_os("B3D_BLESS").is_some() {
        std::fs::write(&xml_path, &xml).unwrap();
        std::fs::write(&qpos_path, serde_json::to_string(&serde_json::json!({ "qpos": qpos })).unwrap()).unwrap();
    }
    assert_same_mjcf(&xml, &std::fs::read_to_string(&xml_path).unwrap());
    let committed: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&qpos_path).unwrap()).unwrap();
    let committed: Vec<Vec<f64>> = serde_json::from_value(committed["qpos"].clone()).unwrap();
    assert_eq!(committed.len(), FRAMES);
    for (f, (a, b)) in committed.iter().zip(&qpos).enumerate() {
        let e = a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(a.len() == b.len() && e < 1e-9, "frame {f}: the fit moved by {e:e}: rerun with B3D_BLESS=1");
    }

    let want = export::fitted_markers(fit, ik, *rate).unwrap();
    let names = marker_site_names(fit, ik);
    assert!(fit.frames.iter().all(|s| s.flag.is_none()), "every frame of the example is solved");

    // Our loader: the export compiles to B3D-99's qpos layout, and FK with no scaling puts the
    // sites on the fitted markers.
    let back = b3d_ik::mjcf::from_str(&xml).unwrap();
    assert_eq!((back.nq, back.nv, back.bodies.len()), (ik.model.nq, ik.model.nv, ik.model.bodies.len()));
    for (f, q) in qpos.iter().enumerate() {
        let out = b3d_ik::fk::forward(&back, q, &Default::default()).unwrap();
        for (k, n) in names.iter().enumerate() {
            let p = out.site_xpos[back.site_id(n).unwrap()];
            let e = (0..3).map(|i| (p[i] - want.frames[f][k][i]).abs()).fold(0.0, f64::max);
            assert!(e < 1e-9, "frame {f}, marker {n}: our loader's FK is {e:e} m off");
        }
    }

    // Stock MuJoCo on the committed file and qpos.
    let mj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("walk4.mujoco.json")).unwrap()).unwrap();
    assert_eq!(mj["nq"].as_u64(), Some(ik.model.nq as u64));
    let site_names: Vec<String> = serde_json::from_value(mj["site_names"].clone()).unwrap();
    let site_xpos: Vec<Vec<[f64; 3]>> = serde_json::from_value(mj["site_xpos"].clone()).unwrap();
    assert_eq!(site_xpos.len(), FRAMES);
    let mut worst = 0.0f64;
    for (f, frame) in site_xpos.iter().enumerate() {
        for (k, n) in names.iter().enumerate() {
            let s = site_names.iter().position(|x| x == n).unwrap_or_else(|| panic!("MuJoCo has no site {n}"));
            let e = (0..3).map(|i| (frame[s][i] - want.frames[f][k][i]).abs()).fold(0.0, f64::max);
            assert!(e < 1e-6, "frame {f}, marker {n}: MuJoCo's site is {e:e} m from the fitted marker");
            worst = worst.max(e);
        }
    }
    eprintln!("MuJoCo sites vs fitted markers: worst {worst:e} m");
}

#[test]
fn fitted_trc_reads_back_as_fk_with_unsolved_frames_missing() {
    let (fit, ik, t) = fitted();
    let rate = &t.rate;
    let mut fit = fit.clone();
    fit.frames[1].flag = Some("not solved (test)".into());
    let dir = std::env::temp_dir().join(format!("b3d-export-trc-{}", std::process::id()));
    let mut set = OutputSet::begin(&dir).unwrap();
    let path = export::stage_trc(&fit, ik, &mut set, "walk4", Units::Millimetres, *rate).unwrap();
    assert_eq!(path.file_name().unwrap(), "walk4.fitted.trc");
    set.publish().unwrap();
    let back = markers::read(&path, None).unwrap();
    let want = export::fitted_markers(&fit, ik, *rate).unwrap();
    assert_eq!(back.names, fit.marker_names);
    assert_eq!(back.times, fit.times);
    for f in 0..FRAMES {
        for (k, n) in fit.marker_names.iter().enumerate() {
            let (p, q) = (back.frames[f][k], want.frames[f][k]);
            if f == 1 {
                assert!(p.iter().all(|v| v.is_nan()), "unsolved frame 1, marker {n}: {p:?} is not missing");
                continue;
            }
            // Fresh FK, not the exporter's own numbers.
            let s = &fit.frames[f].state;
            let scales = ik.scale.body_scales(&s.delta).unwrap();
            let params = b3d_ik::fk::Params { scales: Some(&scales), offsets: Some(&s.offsets) };
            let fk = b3d_ik::fk::forward(&ik.model, &s.qpos, &params).unwrap();
            let r = fk.site_xpos[fit.marker_sites[k]];
            let e = (0..3).map(|i| (p[i] - r[i]).abs().max((q[i] - r[i]).abs())).fold(0.0, f64::max);
            assert!(e < 1e-9, "frame {f}, marker {n}: the TRC reads back {e:e} m from FK");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn per_frame_scale_fit_is_refused_and_the_model_is_staged() {
    let (fit, ik, _) = fitted();
    let dir = std::env::temp_dir().join(format!("b3d-export-model-{}", std::process::id()));
    let mut set = OutputSet::begin(&dir).unwrap();
    let path = export::stage_model(fit, ik, &mut set, "walk4").unwrap();
    set.publish().unwrap();
    assert_eq!(path.file_name().unwrap(), "walk4.scaled.xml");
    assert!(b3d_ik::mjcf::from_file(&path).is_ok());
    std::fs::remove_dir_all(&dir).unwrap();
    let mut per_frame = fit.clone();
    per_frame.shared = None;
    let e = export::scaled_model(&per_frame, ik, "walk4").unwrap_err();
    assert!(matches!(e, ExportError::NoSharedScale), "{e}");
    assert!(e.to_string().contains("per-frame scales"), "{e}");
    let other = IkModel::b3d99();
    let mut moved = fit.clone();
    moved.marker_sites.pop();
    assert!(matches!(export::scaled_model(&moved, &other, "x"), Err(ExportError::Mismatch(_))));
}

#[test]
fn fitted_c3d_reads_back_as_the_observed_and_fitted_markers() {
    let (fit, ik, t) = fitted();
    let mut fit = fit.clone();
    fit.frames[2].flag = Some("not solved (test)".into());
    let dir = std::env::temp_dir().join(format!("b3d-export-c3d-{}", std::process::id()));
    let mut set = OutputSet::begin(&dir).unwrap();
    let path = export::stage_c3d(&fit, ik, t, &mut set, "walk4", Units::Millimetres).unwrap();
    set.publish().unwrap();
    assert_eq!(path.file_name().unwrap(), "walk4.fitted.c3d");
    let back = markers::read(&path, None).unwrap();
    let fitted = export::fitted_markers(&fit, ik, t.rate).unwrap();
    let n_obs = t.n_markers();
    assert_eq!(back.names.len(), n_obs + fit.marker_names.len());
    assert_eq!(&back.names[..n_obs], &t.names[..]);
    for (k, n) in fit.marker_names.iter().enumerate() {
        assert_eq!(back.names[n_obs + k], format!("{n}{}", export::FITTED_SUFFIX));
    }
    assert_eq!(back.rate, t.rate);
    for f in 0..FRAMES {
        assert!((back.times[f] - t.times[f]).abs() < 1e-9, "frame {f}: time {} vs {}", back.times[f], t.times[f]);
        let want = t.frames[f].iter().chain(&fitted.frames[f]);
        for (m, (p, q)) in back.frames[f].iter().zip(want).enumerate() {
            for i in 0..3 {
                // f32 millimetres: 2^-24 relative, 0.1 µm at the example's 1.5 m.
                let ok = (p[i].is_nan() && q[i].is_nan()) || (p[i] - q[i]).abs() <= 1e-7 * q[i].abs().max(1.0);
                assert!(ok, "frame {f}, point {}: {p:?} vs {q:?}", back.names[m]);
            }
        }
        if f == 2 {
            assert!(back.frames[f][n_obs..].iter().all(|p| p[0].is_nan()), "unsolved frame 2 is missing");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
