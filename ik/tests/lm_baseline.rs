//! The staged LM solver held to the scipy + MuJoCo baseline (tools/fixtures/lm_baseline.py) on
//! the committed problems of ik/tests/fixtures/lm_problems.safetensors: synthetic B3D-99 markers
//! from known (q, δ) with 5 mm noise, some missing, from the same trunk-fitted starts.

use std::time::Instant;

use b3d_engine::testing::Fixture;
use b3d_ik::angles;
use b3d_ik::b3d99::B3d99;
use b3d_ik::lm::{self, Config, IkModel, State, Targets};

/// The committed problems, one row each (the engine's fixture reader).
fn problems() -> Fixture {
    Fixture::load(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/lm_problems.safetensors"))
}

/// How many problems the fixture holds.
fn count(p: &Fixture) -> usize {
    p.shape("base_cost")[0]
}

/// The fixture stores per-site arrays in MuJoCo site order; the solver takes marker order.
fn targets(p: &Fixture, i: usize) -> Targets {
    let b = B3d99::get();
    let (pos, w) = (p.row("targets", i), p.row("weights", i));
    Targets {
        positions: b.marker_sites.iter().map(|&s| [pos[3 * s], pos[3 * s + 1], pos[3 * s + 2]]).collect(),
        weights: b.marker_sites.iter().map(|&s| w[s]).collect(),
    }
}

fn flexion_errors(fit: &[f64], truth: &[f64]) -> Vec<(String, f64)> {
    let b = B3d99::get();
    let names = angles::names();
    let (a, t) = (angles::clinical_angles(b, fit).unwrap(), angles::clinical_angles(b, truth).unwrap());
    ["hip_flexion", "knee_flexion", "ankle_dorsiflexion", "elbow_flexion"]
        .iter()
        .flat_map(|n| ["r", "l"].map(|s| format!("{n}_{s}")))
        .map(|n| {
            let i = names.iter().position(|x| *x == n).unwrap();
            (n, (a[i] - t[i]).abs().to_degrees())
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

#[test]
fn cold_staged_lm_matches_the_scipy_baseline() {
    let ik = IkModel::b3d99();
    let b = B3d99::get();
    let mut sites = b.marker_sites.clone();
    sites.sort();
    assert_eq!(sites, (0..b.model.sites.len()).collect::<Vec<_>>(), "markers are a permutation of the sites");
    let p = problems();
    let n = count(&p);
    assert!(n >= 8, "{n} problems");
    let cfg = Config::cold();
    let mut failures = Vec::new();
    let mut times = Vec::new();
    eprintln!(
        "problem  used  baseline Σr²   ours Σr²      ratio   flexion median/max (°)  ours s   baseline s  accepted"
    );
    for i in 0..n {
        let t = targets(&p, i);
        let start = State { qpos: p.row("start_qpos", i).to_vec(), ..ik.neutral() };
        // The baseline's own result, re-scored by our objective: the two costs are the same function.
        let base = State {
            qpos: p.row("base_qpos", i).to_vec(),
            delta: p.row("base_delta", i).to_vec(),
            offsets: p.row("base_offsets", i).to_vec(),
        };
        let rescored = lm::solve(&ik, &Config { stages: vec![], ..cfg.clone() }, &t, &base).unwrap().cost;
        let base_cost = p.row("base_cost", i)[0];
        assert!(
            (rescored - base_cost).abs() <= 1e-6 * base_cost,
            "problem {i}: the baseline's solution scores {rescored:.9} here but {base_cost:.9} in Python"
        );
        let t0 = Instant::now();
        let sol = lm::solve(&ik, &cfg, &t, &start).unwrap();
        let dt = t0.elapsed().as_secs_f64();
        times.push(dt);
        assert!(sol.flag.is_none(), "problem {i}: {:?}", sol.flag);
        let errs = flexion_errors(&sol.state.qpos, p.row("true_qpos", i));
        let med = median(errs.iter().map(|e| e.1).collect());
        let max = errs.iter().map(|e| e.1).fold(0.0, f64::max);
        let ratio = sol.cost / base_cost;
        eprintln!(
            "{i:7}  {:4}  {base_cost:12.6}  {:12.6}  {ratio:7.4}   {med:6.2} / {max:6.2}            {dt:7.2}  {:10.2}  {:?}",
            sol.used_markers,
            sol.cost,
            p.row("base_time", i)[0],
            sol.accepted
        );
        if ratio > 1.05 {
            // The worst-fitted markers say which part of the body went astray.
            let mut worst: Vec<(f64, &str)> = sol
                .residuals
                .iter()
                .zip(&b.marker_names)
                .filter(|r| r.0.is_finite())
                .map(|(r, n)| (*r, n.as_str()))
                .collect();
            worst.sort_by(|a, c| c.0.total_cmp(&a.0));
            let worst: Vec<String> = worst.iter().take(6).map(|(r, n)| format!("{n} {:.1} mm", r * 1e3)).collect();
            failures.push(format!(
                "problem {i}: cost {:.6} > 1.05 × baseline {base_cost:.6} (ratio {ratio:.4}); worst markers {worst:?}; flexion errors {errs:?}",
                sol.cost
            ));
        }
        if med >= 2.0 {
            failures.push(format!("problem {i}: median flexion error {med:.2}° ({errs:?})"));
        }
    }
    let mean = times.iter().sum::<f64>() / n as f64;
    let base_mean = (0..n).map(|i| p.row("base_time", i)[0]).sum::<f64>() / n as f64;
    eprintln!(
        "CPU f64 solver (this test's build profile): {mean:.3} s per problem, {:.2} frames/s; scipy baseline when the fixture was made: {base_mean:.2} s per problem",
        1.0 / mean
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The batched GPU solver on the same problems, all in one batch: the same cost bound and
/// flexion accuracy as the CPU reference.
#[test]
fn batched_gpu_lm_matches_the_scipy_baseline() {
    let (_lock, g) = b3d_engine::testing::gpu();
    let ik = IkModel::b3d99();
    let p = problems();
    let n = count(&p);
    let cfg = Config::cold();
    let solver = lm::gpu::GpuSolver::new(&g, &ik, &cfg).unwrap();
    let batch: Vec<(Targets, State)> =
        (0..n).map(|i| (targets(&p, i), State { qpos: p.row("start_qpos", i).to_vec(), ..ik.neutral() })).collect();
    let t0 = Instant::now();
    let sols = solver.solve(&g, &batch).unwrap();
    let dt = t0.elapsed().as_secs_f64();
    let mut failures = Vec::new();
    for (i, sol) in sols.iter().enumerate() {
        let base_cost = p.row("base_cost", i)[0];
        let errs = flexion_errors(&sol.state.qpos, p.row("true_qpos", i));
        let med = median(errs.iter().map(|e| e.1).collect());
        eprintln!(
            "{i:3}: baseline {base_cost:.6}  GPU {:.6}  ratio {:.4}  flexion median {med:.2}°",
            sol.cost,
            sol.cost / base_cost
        );
        if sol.cost > 1.05 * base_cost {
            failures.push(format!("problem {i}: GPU cost {:.6} > 1.05 × baseline {base_cost:.6}", sol.cost));
        }
        if med >= 2.0 {
            failures.push(format!("problem {i}: median flexion error {med:.2}° ({errs:?})"));
        }
    }
    eprintln!("GPU batch of {n} (shader compile included): {dt:.1} s, {:.2} frames/s", n as f64 / dt);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Diagnostics (`P=1 cargo test -p b3d-ik --test lm_baseline -- --ignored --nocapture stages`):
/// one problem's left arm after each cold stage, beside the truth and the baseline, and where
/// further solves from other starts end.
#[test]
#[ignore = "diagnostics"]
fn stages_of_one_problem() {
    let i: usize = std::env::var("P").map(|v| v.parse().unwrap()).unwrap_or(1);
    let ik = IkModel::b3d99();
    let b = B3d99::get();
    let p = problems();
    let t = targets(&p, i);
    let start = State { qpos: p.row("start_qpos", i).to_vec(), ..ik.neutral() };
    let truth = p.row("true_qpos", i);
    let show = |name: &str, q: &[f64]| {
        let s = b.qpos_of("shoulder_l").unwrap();
        let e = b.qpos_of("elbow_flex_l").unwrap();
        let ps = b.qpos_of("pro_sup_l").unwrap();
        let a = angles::clinical_angles(b, q).unwrap();
        let names = angles::names();
        let g = |n: &str| a[names.iter().position(|x| x == n).unwrap()].to_degrees();
        eprintln!(
            "{name:>10}: shoulder_l {:?} elbow_l {:.1} pro_sup_l {:.1} arm_flex/add/rot_l {:.1} {:.1} {:.1}",
            &q[s..s + 4].iter().map(|v| (v * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
            q[e].to_degrees(),
            q[ps].to_degrees(),
            g("arm_flex_l"),
            g("arm_add_l"),
            g("arm_rot_l")
        );
    };
    show("truth", truth);
    show("scipy", p.row("base_qpos", i));
    let cold = Config::cold();
    let mut st = start.clone();
    for (k, stage) in cold.stages.iter().enumerate() {
        let sol = lm::solve(&ik, &Config { stages: vec![*stage], ..cold.clone() }, &t, &st).unwrap();
        eprintln!("stage {k}: cost {:.6} accepted {:?}", sol.cost, sol.accepted);
        st = sol.state;
        show(&format!("stage {k}"), &st.qpos);
    }
    // More iterations of the last stage.
    let sol = lm::solve(
        &ik,
        &Config { stages: vec![lm::Stage { iterations: 2000, ..cold.stages[2] }], ..cold.clone() },
        &t,
        &st,
    )
    .unwrap();
    eprintln!("+2000 full: cost {:.6} accepted {:?}", sol.cost, sol.accepted);
    // Single full stage from the start (scipy's schedule).
    let sol = lm::solve(
        &ik,
        &Config { stages: vec![lm::Stage { iterations: 400, ..cold.stages[2] }], ..cold.clone() },
        &t,
        &start,
    )
    .unwrap();
    eprintln!("one full stage 400: cost {:.6} accepted {:?}", sol.cost, sol.accepted);
    show("onestage", &sol.state.qpos);
    let base = State {
        qpos: p.row("base_qpos", i).to_vec(),
        delta: p.row("base_delta", i).to_vec(),
        offsets: p.row("base_offsets", i).to_vec(),
    };
    let sol = lm::solve(&ik, &Config { stages: vec![cold.stages[2]], ..cold.clone() }, &t, &base).unwrap();
    eprintln!("from scipy: cost {:.6} accepted {:?}", sol.cost, sol.accepted);
    let tr = State { qpos: truth.to_vec(), delta: p.row("true_delta", i).to_vec(), ..ik.neutral() };
    let sol = lm::solve(&ik, &Config { stages: vec![cold.stages[2]], ..cold.clone() }, &t, &tr).unwrap();
    eprintln!("from truth: cost {:.6} accepted {:?}", sol.cost, sol.accepted);
}

/// Diagnostics: the cold schedule with the hand markers masked in the stages that freeze the
/// hands (A), and with the hands free from stage 2 on (B), against the baseline.
#[test]
#[ignore = "diagnostics"]
fn staging_variants() {
    let ik = IkModel::b3d99();
    let b = B3d99::get();
    let p = problems();
    let cold = Config::cold();
    let on_hand: Vec<bool> = b
        .marker_sites
        .iter()
        .map(|&s| b.scale.groups_of(ik.model.sites[s].body).iter().any(|g| *g == 11 || *g == 12))
        .collect();
    eprintln!("hand markers: {}", on_hand.iter().filter(|x| **x).count());
    for i in 0..count(&p) {
        let t = targets(&p, i);
        let start = State { qpos: p.row("start_qpos", i).to_vec(), ..ik.neutral() };
        let base = p.row("base_cost", i)[0];
        // A: mask the hand markers in the stages that do not move the hands.
        let mut st = start.clone();
        for stage in &cold.stages {
            let mut ts = t.clone();
            if !stage.hands {
                for (w, _) in ts.weights.iter_mut().zip(&on_hand).filter(|(_, hand)| **hand) {
                    *w = 0.0;
                }
            }
            st = lm::solve(&ik, &Config { stages: vec![*stage], ..cold.clone() }, &ts, &st).unwrap().state;
        }
        let a = lm::solve(&ik, &Config { stages: vec![], ..cold.clone() }, &t, &st).unwrap();
        // B: hands move in stage 2 as well.
        let mut cfg = cold.clone();
        cfg.stages[1].hands = true;
        let bsol = lm::solve(&ik, &cfg, &t, &start).unwrap();
        let fa = flexion_errors(&a.state.qpos, p.row("true_qpos", i));
        let fb = flexion_errors(&bsol.state.qpos, p.row("true_qpos", i));
        let med = |e: &Vec<(String, f64)>| median(e.iter().map(|x| x.1).collect());
        eprintln!(
            "{i:3} base {base:.6}  A(mask hands) {:.6} ({:.4}, flex med {:.2})  B(hands in stage 2) {:.6} ({:.4}, flex med {:.2}) {:?}",
            a.cost,
            a.cost / base,
            med(&fa),
            bsol.cost,
            bsol.cost / base,
            med(&fb),
            bsol.accepted
        );
    }
}
