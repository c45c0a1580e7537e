//! `fit --solver gpu` against the CPU fit of the same trial: the batched schedule (key frames
//! cold, waves warm from solved neighbours, ik/src/fit/waves.rs) reaches the sequential CPU
//! fit's answer on every coordinate the markers determine, and is as smooth.
//!
//! On lavapipe the GPU fits run with lighter schedules than the defaults (CI time). On the
//! walking example the CPU reference runs the defaults, so the light GPU fit has to reach the
//! fully converged answer; on the 300-frame trial both run the light schedules.

use std::path::Path;
use std::time::Instant;

use b3d_engine::testing::gpu;
use b3d_ik::b3d99::B3d99;
use b3d_ik::fit::{self, FitOptions, FitResult, GpuFrameSolver, MotStyle};
use b3d_ik::lm::Config;
use b3d_ik::markers::{self, MarkerTrajectory};
use b3d_ik::mjcf::JointType;

/// One coordinate of frame `f` in degrees (metres for a slide): an OpenSim name from
/// [`fit::opensim_angles`], else a B3D-99 hinge or slide joint.
fn coordinate(r: &FitResult, f: usize, name: &str) -> f64 {
    let q = &r.frames[f].state.qpos;
    if let Some(i) = fit::opensim_names().iter().position(|n| n == name) {
        return fit::opensim_angles(q, MotStyle::default()).unwrap()[i];
    }
    let b = B3d99::get();
    let j = &b.model.joints[b.model.joint_id(name).unwrap_or_else(|| panic!("no coordinate {name}"))];
    if j.kind == JointType::Slide {
        q[j.qpos_adr]
    } else {
        q[j.qpos_adr].to_degrees()
    }
}

/// The coordinates compared: the OpenSim-named columns the fit did not hold at neutral, and
/// every hinge the fit's observability test calls determined (fitted, or coupled: a coupled
/// level's value is its share of a determined total), docs/fit.md#undetermined-coordinates.
fn determined(cpu: &FitResult) -> Vec<String> {
    let obs = &cpu.observability;
    let b = B3d99::get();
    let mut names: Vec<String> = fit::opensim_names().into_iter().filter(|n| !obs.column_held(n)).collect();
    for c in &obs.coordinates {
        let hinge = b.model.joint_id(&c.name).is_some_and(|j| b.model.joints[j].kind == JointType::Hinge);
        if hinge && c.treatment.determined() && !names.contains(&c.name) {
            names.push(c.name.clone());
        }
    }
    names
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// Per coordinate in `names`: (name, max |GPU − CPU|, median |GPU − CPU|, median |second
/// difference| of the GPU fit, of the CPU fit), degrees; angle differences wrapped to ±180°.
fn compare(cpu: &FitResult, gpu: &FitResult, names: &[String]) -> Vec<(String, f64, f64, f64, f64)> {
    let n = cpu.frames.len();
    let wrap = |d: f64| (d + 180.0).rem_euclid(360.0) - 180.0;
    names
        .iter()
        .map(|name| {
            let c: Vec<f64> = (0..n).map(|f| coordinate(cpu, f, name)).collect();
            let g: Vec<f64> = (0..n).map(|f| coordinate(gpu, f, name)).collect();
            let d: Vec<f64> = c.iter().zip(&g).map(|(a, b)| wrap(a - b).abs()).collect();
            let dd = |x: &[f64]| median(x.windows(3).map(|w| wrap(w[2] - 2.0 * w[1] + w[0]).abs()).collect());
            (name.clone(), d.iter().copied().fold(0.0, f64::max), median(d), dd(&g), dd(&c))
        })
        .collect()
}

/// Fits `traj` on the CPU (`cpu_opts`) and on the GPU (`light` schedules), prints the comparison
/// and the time per frame, and asserts agreement within `tol_deg` on the determined
/// coordinates, smoothness like the CPU's, and no frame flagged on the GPU that is not flagged
/// on the CPU.
fn check(what: &str, traj: &MarkerTrajectory, cpu_opts: &FitOptions, light: &FitOptions, polish: usize, tol_deg: f64) {
    let (_lock, g) = gpu();
    let t0 = Instant::now();
    let cpu = fit::fit_trajectory(traj, cpu_opts, |_, _| {}).unwrap();
    let tc = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let gpu = pollster::block_on(fit::fit_trajectory_async(
        traj,
        light,
        &GpuFrameSolver::new(&g).with_polish(polish),
        |_, _| {},
    ))
    .unwrap();
    let tg = t0.elapsed().as_secs_f64();
    let n = traj.len() as f64;
    eprintln!(
        "{what} on {}: CPU {:.1} ms/frame, GPU {:.1} ms/frame ({} frames)",
        g.info(),
        1e3 * tc / n,
        1e3 * tg / n,
        traj.len()
    );
    let names = determined(&cpu);
    let rows = compare(&cpu, &gpu, &names);
    eprintln!("{:<24} {:>8} {:>8} {:>9} {:>9}", "coordinate", "max °", "median °", "d² GPU", "d² CPU");
    for (name, max, med, dg, dc) in &rows {
        eprintln!("{name:<24} {max:>8.3} {med:>8.3} {dg:>9.3} {dc:>9.3}");
    }
    for (f, (c, gs)) in cpu.frames.iter().zip(&gpu.frames).enumerate() {
        assert!(gs.flag.is_none() || c.flag.is_some(), "{what} frame {f}: GPU flagged ({:?}), CPU not", gs.flag);
    }
    // As smooth as the CPU fit (a cold solve per frame jittered by degrees).
    for (name, _, _, dg, dc) in &rows {
        assert!(*dg <= 1.5 * dc + 0.05, "{what} {name}: GPU median second difference {dg:.3}° vs CPU {dc:.3}°");
    }
    let bad: Vec<String> =
        rows.iter().filter(|r| r.1.is_nan() || r.1 > tol_deg).map(|(n, max, ..)| format!("{n} {max:.2}°")).collect();
    assert!(bad.is_empty(), "{what}: GPU and CPU fits differ by more than {tol_deg}°: {}", bad.join(", "));
}

/// Schedules light enough for lavapipe in CI: fewer cold iterations (keys and the shared-scale
/// E-step start near the answer after the rigid root fit) and warm ones (each frame starts
/// from a solved neighbour); the f64 polish of [`fit::GpuFrameSolver`] finishes each frame.
fn light() -> FitOptions {
    FitOptions {
        cold: Config::cold().with_iterations(&[40, 60, 60]),
        warm: Config::warm().with_iterations(&[10, 20, 20]),
        ..FitOptions::default()
    }
}

#[test]
fn gpu_fit_of_the_walking_example_matches_the_cpu_fit() {
    let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/walk.trc"));
    let traj = markers::read(path, None).unwrap();
    check("data/walk.trc", &traj, &FitOptions::default(), &light(), fit::POLISH_ITERATIONS, 0.5);
}

/// A 300-frame trial: the example's gait (`fit::example`) at 100 Hz, three cycles, its marker gap recurring every two seconds.
fn long_trial() -> MarkerTrajectory {
    let short = fit::example::trajectory();
    let rate = 100.0;
    let n = 300;
    // The example's frames are two cycles at 20 Hz; the long one resamples them (linear in the
    // markers between the example's frames, cycle-periodic).
    let m = short.len();
    let frames = (0..n)
        .map(|f| {
            let s = (f as f64 / rate * fit::example::RATE).rem_euclid(m as f64);
            let (i, u) = (s.floor() as usize % m, s.fract());
            let j = (i + 1) % m;
            let lap = if j == 0 { 1.1 * m as f64 / fit::example::RATE } else { 0.0 };
            let cycle = 1.1 * (f as f64 / rate - s / fit::example::RATE);
            short.frames[i]
                .iter()
                .zip(&short.frames[j])
                .map(|(a, b)| {
                    let mut p = [0.0; 3];
                    for k in 0..3 {
                        let (a, b) = (a[k], b[k] + if k == 0 { lap } else { 0.0 });
                        p[k] = if a.is_nan() || b.is_nan() { a.max(b) } else { a + u * (b - a) };
                    }
                    p[0] += cycle;
                    p
                })
                .collect()
        })
        .collect();
    MarkerTrajectory {
        names: short.names.clone(),
        times: (0..n).map(|f| f as f64 / rate).collect(),
        rate: Some(rate),
        frames,
        meta: None,
    }
}

#[test]
fn gpu_fit_of_a_300_frame_trial_matches_the_cpu_fit() {
    let traj = long_trial();
    // The CPU fit with the light schedules too (with the defaults it alone would take
    // minutes), so both solvers run the same iterations and the GPU's f32 answers are compared
    // unpolished: the polish would take them past the light CPU fit's end point.
    check("300-frame trial", &traj, &light(), &light(), 0, 0.5);
}
