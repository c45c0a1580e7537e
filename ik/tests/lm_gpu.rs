//! The batched GPU LM against the f64 CPU reference on the same synthetic problems.

use b3d_engine::testing::{gpu, Rng};
use b3d_ik::angles;
use b3d_ik::b3d99::B3d99;

use b3d_ik::lm::gpu::{GpuSolver, ProblemMapping};
use b3d_ik::lm::{self, Config, IkModel, State, Targets};
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

fn problem(seed: u64, missing: bool) -> (State, Targets) {
    let b = B3d99::get();
    let mut rng = Rng::new(seed);
    let mut q = b.neutral();
    let r = quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], rng.uniform(-3.0, 3.0) as f64), &[q[3], q[4], q[5], q[6]]);
    q[3..7].copy_from_slice(&r);
    q[0] = rng.uniform(-1.0, 1.0) as f64;
    for (j, lo, hi) in [
        ("knee_angle_r", 0.0, 1.2),
        ("knee_angle_l", 0.0, 1.2),
        ("elbow_flex_r", 0.0, 1.5),
        ("elbow_flex_l", 0.0, 1.5),
        ("ankle_angle_r", -0.3, 0.3),
        ("ankle_angle_l", -0.3, 0.3),
    ] {
        q[b.qpos_of(j).unwrap()] = rng.uniform(lo, hi) as f64;
    }
    for ball in ["hip_r", "hip_l", "shoulder_r", "shoulder_l"] {
        let a = b.qpos_of(ball).unwrap();
        let n = rng.normal(3);
        let l = n.iter().map(|x| (x * x) as f64).sum::<f64>().sqrt();
        q[a..a + 4].copy_from_slice(&axis_angle(
            &[n[0] as f64 / l, n[1] as f64 / l, n[2] as f64 / l],
            rng.uniform(0.0, 0.6) as f64,
        ));
    }
    let delta: Vec<f64> = rng.vec(14, -0.05, 0.05).into_iter().map(f64::from).collect();
    let truth = State { qpos: q, delta, offsets: vec![0.0; 306] };
    let mut positions = Targets::synthetic(&IkModel::b3d99(), &truth, 0.005, &mut rng).unwrap().positions;
    if missing {
        for k in (0..102).step_by(5) {
            positions[k] = [f64::NAN; 3];
        }
    }
    (truth, Targets { positions, weights: vec![1.0; 102] })
}

fn start(ik: &IkModel, truth: &State) -> State {
    // The root where a rigid trunk fit would put it; everything else neutral.
    let mut s = ik.neutral();
    s.qpos[..7].copy_from_slice(&truth.qpos[..7]);
    s
}

#[test]
fn gpu_solver_matches_the_cpu_reference() {
    let (_lock, g) = gpu();
    let ik = IkModel::b3d99();
    let cfg = Config {
        stages: Config::cold().stages.iter().map(|s| lm::Stage { iterations: 40, ..*s }).collect(),
        ..Config::cold()
    };
    let problems: Vec<(State, Targets)> = (0..3).map(|i| problem(100 + i, i == 1)).collect();
    let input: Vec<(Targets, State)> = problems.iter().map(|(t, tg)| (tg.clone(), start(&ik, t))).collect();
    let solver = GpuSolver::new(&g, &ik, &cfg).unwrap();
    let gpu_sols = solver.solve(&g, &input).unwrap();
    let b = B3d99::get();
    let names = angles::names();
    for (i, ((truth, tg), gs)) in problems.iter().zip(&gpu_sols).enumerate() {
        let cs = lm::solve(&ik, &cfg, tg, &start(&ik, truth)).unwrap();
        assert!(gs.cost <= cs.cost * 1.05 + 1e-6, "problem {i}: GPU cost {} vs CPU {}", gs.cost, cs.cost);
        let (ag, ac) =
            (angles::clinical_angles(b, &gs.state.qpos).unwrap(), angles::clinical_angles(b, &cs.state.qpos).unwrap());
        for n in ["hip_flexion_r", "knee_flexion_l", "elbow_flexion_r", "ankle_dorsiflexion_l"] {
            let k = names.iter().position(|x| x == n).unwrap();
            assert!(
                (ag[k] - ac[k]).abs().to_degrees() < 1.0,
                "problem {i} {n}: GPU {} CPU {}",
                ag[k].to_degrees(),
                ac[k].to_degrees()
            );
        }
        assert!(gs.rms < 0.01, "problem {i}: rms {}", gs.rms);
    }
}

/// Every combination of the stage switches (hands, scale, offsets) steps like the CPU reference:
/// each one exercises different columns, chunks and Schur blocks of the kernel.
#[test]
fn stage_variants_match_the_cpu_reference() {
    let (_lock, g) = gpu();
    stages_match_the_cpu_reference(
        &g,
        ProblemMapping::Invocation,
        &[
            (false, true, false),
            (true, false, false),
            (false, false, true),
            (true, true, false),
            (true, false, true),
            (false, true, true),
            (true, true, true),
        ],
    );
}

/// Five iterations of one stage per (hands, scale, offsets) switch set, from the truth, on the
/// GPU with `mapping` and on the CPU: the same cost, accepted steps and scale.
fn stages_match_the_cpu_reference(g: &b3d_engine::Gpu, mapping: ProblemMapping, switches: &[(bool, bool, bool)]) {
    let ik = IkModel::b3d99();
    let (truth, tg) = problem(100, false);
    let stage = |hands, scale, offsets| lm::Stage { iterations: 5, root: true, body: true, hands, scale, offsets };
    let mut st = start(&ik, &truth);
    st.qpos = truth.qpos.clone();
    for &(hands, scale, offsets) in switches {
        let cfg = Config { stages: vec![stage(hands, scale, offsets)], ..Config::cold() };
        let solver = GpuSolver::new(g, &ik, &cfg).unwrap().with_mapping(mapping);
        let gs = &solver.solve(g, &[(tg.clone(), st.clone())]).unwrap()[0];
        let cs = lm::solve(&ik, &cfg, &tg, &st).unwrap();
        let what = format!("{mapping:?}: hands {hands} scale {scale} offsets {offsets}");
        assert!((gs.cost - cs.cost).abs() <= 1e-3 * cs.cost, "{what}: GPU cost {} vs CPU {}", gs.cost, cs.cost);
        assert_eq!(gs.accepted, cs.accepted, "{what}: accepted steps");
        for (a, b) in gs.state.delta.iter().zip(&cs.state.delta) {
            assert!((a - b).abs() < 1e-4, "{what}: δ GPU {:?} CPU {:?}", gs.state.delta, cs.state.delta);
        }
    }
}

/// The discrete-GPU variant (one workgroup per problem for the assembly and the factorisation)
/// steps like the CPU reference in every stage combination, and like the one-invocation variant
/// on a batch that is not a whole number of either variant's workgroups.
#[test]
fn workgroup_mapping_matches_the_cpu_reference_and_the_invocation_mapping() {
    let (_lock, g) = gpu();
    stages_match_the_cpu_reference(
        &g,
        ProblemMapping::Workgroup,
        &[(false, false, false), (false, true, false), (true, false, true), (true, true, true)],
    );
    let ik = IkModel::b3d99();
    let cfg = Config {
        stages: Config::cold().stages.iter().map(|s| lm::Stage { iterations: 6, ..*s }).collect(),
        ..Config::cold()
    };
    let input: Vec<(Targets, State)> = (0..17)
        .map(|i| {
            let (t, tg) = problem(300 + i, i % 4 == 1);
            (tg, start(&ik, &t))
        })
        .collect();
    let lanes = GpuSolver::new(&g, &ik, &cfg).unwrap().with_mapping(ProblemMapping::Invocation);
    let coop = GpuSolver::new(&g, &ik, &cfg).unwrap().with_mapping(ProblemMapping::Workgroup);
    for n in [1, 17] {
        let a = lanes.solve(&g, &input[..n]).unwrap();
        let b = coop.solve(&g, &input[..n]).unwrap();
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!(
                (x.cost - y.cost).abs() <= 1e-3 * x.cost.max(1e-9),
                "batch {n} problem {i}: cost {} (invocation) vs {} (workgroup)",
                x.cost,
                y.cost
            );
        }
    }
}

/// A problem with every marker missing, or every weight zero, comes back flagged, and the
/// problems beside it in the batch end exactly where they end alone.
#[test]
fn bad_problems_are_flagged_without_touching_the_batch() {
    let (_lock, g) = gpu();
    let ik = IkModel::b3d99();
    let cfg = Config {
        stages: Config::cold().stages.iter().map(|s| lm::Stage { iterations: 15, ..*s }).collect(),
        ..Config::cold()
    };
    let solver = GpuSolver::new(&g, &ik, &cfg).unwrap();
    let (t0, tg0) = problem(7, false);
    let (t1, tg1) = problem(8, true);
    let nan = Targets { positions: vec![[f64::NAN; 3]; 102], weights: vec![1.0; 102] };
    let zero = Targets { positions: tg0.positions.clone(), weights: vec![0.0; 102] };
    let batch = vec![
        (tg0.clone(), start(&ik, &t0)),
        (nan, start(&ik, &t0)),
        (zero, start(&ik, &t1)),
        (tg1.clone(), start(&ik, &t1)),
    ];
    let sols = solver.solve(&g, &batch).unwrap();
    for i in [1, 2] {
        assert!(sols[i].flag.is_some(), "problem {i} not flagged");
        assert!(sols[i].state.qpos.iter().all(|v| v.is_finite()), "problem {i}: non-finite state");
    }
    let alone = solver.solve(&g, &[batch[0].clone(), batch[3].clone()]).unwrap();
    for (i, a) in [(0, &alone[0]), (3, &alone[1])] {
        assert!(sols[i].flag.is_none(), "problem {i}: {:?}", sols[i].flag);
        assert_eq!(sols[i].state, a.state, "problem {i} changed by its neighbours");
        assert!(sols[i].rms < 0.01, "problem {i}: rms {}", sols[i].rms);
    }
}

/// From the truth perturbed by 10° on every joint, the warm schedule's budget reaches the
/// minimum a full cold solve finds (cost within 5 %, main flexion angles within 2°).
#[test]
fn warm_start_converges_within_the_warm_budget() {
    let (_lock, g) = gpu();
    let ik = IkModel::b3d99();
    let b = B3d99::get();
    let cfg = Config::warm();
    let solver = GpuSolver::new(&g, &ik, &cfg).unwrap();
    let names = angles::names();
    let mut batch = Vec::new();
    let mut truths = Vec::new();
    for seed in 0..4 {
        let (truth, tg) = problem(200 + seed, seed == 1);
        let mut rng = Rng::new(900 + seed);
        let mut q = truth.qpos.clone();
        let ten = 10f64.to_radians();
        for j in &b.model.joints {
            let a = j.qpos_adr;
            if ik.locked_dofs.contains(&j.dof_adr) {
                continue;
            }
            match j.kind {
                b3d_ik::mjcf::JointType::Hinge => q[a] += if rng.uniform(0.0, 1.0) < 0.5 { -ten } else { ten },
                b3d_ik::mjcf::JointType::Ball | b3d_ik::mjcf::JointType::Free => {
                    let o = if j.kind == b3d_ik::mjcf::JointType::Free { 3 } else { 0 };
                    let n = rng.normal(3);
                    let l = n.iter().map(|x| (x * x) as f64).sum::<f64>().sqrt();
                    let r = axis_angle(&[n[0] as f64 / l, n[1] as f64 / l, n[2] as f64 / l], ten);
                    let cur = [q[a + o], q[a + o + 1], q[a + o + 2], q[a + o + 3]];
                    q[a + o..a + o + 4].copy_from_slice(&quat_mul_wxyz(&cur, &r));
                }
                _ => {}
            }
        }
        batch.push((tg, State { qpos: q, ..ik.neutral() }));
        truths.push(truth);
    }
    let sols = solver.solve(&g, &batch).unwrap();
    for (i, (sol, truth)) in sols.iter().zip(&truths).enumerate() {
        let reference = lm::solve(&ik, &Config::cold(), &batch[i].0, &start(&ik, truth)).unwrap();
        assert!(
            sol.cost <= 1.05 * reference.cost,
            "problem {i}: warm GPU cost {} vs cold CPU {}",
            sol.cost,
            reference.cost
        );
        let (a, t) = (
            angles::clinical_angles(b, &sol.state.qpos).unwrap(),
            angles::clinical_angles(b, &reference.state.qpos).unwrap(),
        );
        for n in [
            "hip_flexion_r",
            "hip_flexion_l",
            "knee_flexion_r",
            "knee_flexion_l",
            "ankle_dorsiflexion_r",
            "elbow_flexion_l",
        ] {
            let k = names.iter().position(|x| x == n).unwrap();
            let err = (a[k] - t[k]).abs().to_degrees();
            assert!(err < 2.0, "problem {i} {n}: {err:.2}° from the cold solve");
        }
        assert!(sol.rms < 0.01, "problem {i}: rms {}", sol.rms);
    }
}

/// Batches of awkward sizes (1, 17: across the 16-problem workgroups) solve every problem as it
/// is solved alone.
#[test]
fn awkward_batch_sizes_solve_each_problem_as_alone() {
    let (_lock, g) = gpu();
    let ik = IkModel::b3d99();
    let cfg = Config {
        stages: Config::cold().stages.iter().map(|s| lm::Stage { iterations: 6, ..*s }).collect(),
        ..Config::cold()
    };
    let solver = GpuSolver::new(&g, &ik, &cfg).unwrap();
    let batch: Vec<(Targets, State)> = (0..17)
        .map(|i| {
            let (t, tg) = problem(300 + i, i % 3 == 1);
            (tg, start(&ik, &t))
        })
        .collect();
    let all = solver.solve(&g, &batch).unwrap();
    assert_eq!(all.len(), 17);
    for i in [0usize, 15, 16] {
        let alone = solver.solve(&g, &batch[i..i + 1]).unwrap();
        assert_eq!(alone.len(), 1);
        assert_eq!(all[i].state, alone[0].state, "problem {i} of 17 differs from its solve alone");
        assert!(
            all[i].cost
                < lm::solve(&ik, &Config { stages: vec![], ..cfg.clone() }, &batch[i].0, &batch[i].1).unwrap().cost,
            "problem {i}: no progress"
        );
    }
}

/// The coordinate prior (a strong hold, a two-DOF coupling and the dense lumbar coupling) steps
/// on the GPU as on the CPU, in batches of 1, 7 and 33 (across the 16-problem workgroups); and
/// it matters: without it the CPU lands measurably elsewhere, so a prior missing on either side
/// fails.
#[test]
fn coordinate_prior_matches_the_cpu_reference_at_awkward_batch_sizes() {
    let (_lock, g) = gpu();
    let b = B3d99::get();
    let mut ik = IkModel::b3d99();
    let dof = |n: &str| b.model.joints[b.model.joint_id(n).unwrap()].dof_adr;
    let m = ik.model.clone();
    ik.prior.hold(&m, dof("knee_angle_r"), 1.5, 0.5).unwrap();
    ik.prior.couple(&m, &[dof("knee_angle_l"), dof("ankle_angle_l")], &[1.0, 1.0], 0.5).unwrap();
    let lumbar: Vec<usize> =
        b3d_ik::b3d99::table::LUMBAR_LEVELS.iter().map(|l| dof(&format!("{l}_extension"))).collect();
    ik.prior.couple(&m, &lumbar, &[1.0, 2.0, 1.0, 1.0, 3.0], 10.0).unwrap();
    let free = IkModel { prior: Default::default(), ..ik.clone() };
    let stage =
        |iterations, hands, offsets| lm::Stage { iterations, root: true, body: true, hands, scale: true, offsets };
    let cfg = Config { stages: vec![stage(6, false, false), stage(2, true, true)], ..Config::cold() };
    let solver = GpuSolver::new(&g, &ik, &cfg).unwrap();
    let watched = [dof("knee_angle_r"), dof("knee_angle_l"), dof("ankle_angle_l")];
    let qa = |d: usize| ik.prior.qpos_of[d];
    let mut seed = 500;
    for n in [1usize, 7, 33] {
        let batch: Vec<(Targets, State)> = (0..n)
            .map(|i| {
                seed += 1;
                let (t, tg) = problem(seed, i % 4 == 2);
                (tg, State { qpos: t.qpos.clone(), ..start(&ik, &t) })
            })
            .collect();
        let sols = solver.solve(&g, &batch).unwrap();
        assert_eq!(sols.len(), n);
        for (i, (gs, (tg, st))) in sols.iter().zip(&batch).enumerate() {
            let cs = lm::solve(&ik, &cfg, tg, st).unwrap();
            let without = lm::solve(&free, &cfg, tg, st).unwrap();
            let what = format!("batch {n} problem {i}");
            assert!((gs.cost - cs.cost).abs() <= 2e-3 * cs.cost, "{what}: GPU cost {} vs CPU {}", gs.cost, cs.cost);
            let moved = watched.iter().map(|&d| (cs.state.qpos[qa(d)] - without.state.qpos[qa(d)]).abs());
            let moved = moved.fold(0.0, f64::max);
            assert!(moved > 0.05, "{what}: the prior moved the CPU answer by only {moved} rad");
            for &d in watched.iter().chain(&lumbar) {
                let (x, y) = (gs.state.qpos[qa(d)], cs.state.qpos[qa(d)]);
                assert!((x - y).abs() < 0.01, "{what}: DOF {d} GPU {x} CPU {y}");
            }
        }
    }
}
