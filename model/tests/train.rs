//! Training the biomechanical head (docs/train.md): the full loss's gradient with respect to
//! every parameter of a tiny head against central differences of an independent f64 pipeline,
//! a CI-sized distillation run on a synthetic set with a known answer (and its SPIN-off
//! ablation), exact resume, and refusals of bad data and checkpoints.

use b3d_engine::rng::Rng;
use b3d_engine::testing::gpu;
use b3d_ik::fk;
use b3d_ik::lm::cpu::IkModel;
use b3d_ik::lm::State;
use b3d_model::biomech_head::{BlockKind, HeadConfig, HeadWeights, Linear, NetLayout, MHR_POSE};
use b3d_model::train::distill::{cpu as dcpu, LossModel, NTERMS};
use b3d_model::train::{synthetic, DistillSet, IkSolver, LossWeights, TrainConfig, Trainer};

fn linear(x: &[f64], l: &Linear, relu: bool) -> Vec<f64> {
    (0..l.out)
        .map(|o| {
            let v = f64::from(l.bias[o]) + (0..l.inp).map(|i| f64::from(l.weight[o * l.inp + i]) * x[i]).sum::<f64>();
            if relu {
                v.max(0.0)
            } else {
                v
            }
        })
        .collect()
}

fn quat_of_6d(v: &[f64]) -> [f64; 4] {
    let n1 = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let b1 = [v[0] / n1, v[1] / n1, v[2] / n1];
    let d = b1[0] * v[3] + b1[1] * v[4] + b1[2] * v[5];
    let u = [v[3] - d * b1[0], v[4] - d * b1[1], v[5] - d * b1[2]];
    let n2 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    let b2 = u.map(|x| x / n2);
    let b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]];
    // Entry (r, c) of R = column c's component r.
    let m = |r: usize, c: usize| [b1, b2, b3][c][r];
    let t = m(0, 0) + m(1, 1) + m(2, 2);
    let q = if t > 0.0 {
        let s = (t + 1.0).sqrt() * 2.0;
        [0.25 * s, (m(2, 1) - m(1, 2)) / s, (m(0, 2) - m(2, 0)) / s, (m(1, 0) - m(0, 1)) / s]
    } else if m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2) {
        let s = (1.0 + m(0, 0) - m(1, 1) - m(2, 2)).sqrt() * 2.0;
        [(m(2, 1) - m(1, 2)) / s, 0.25 * s, (m(0, 1) + m(1, 0)) / s, (m(0, 2) + m(2, 0)) / s]
    } else if m(1, 1) > m(2, 2) {
        let s = (1.0 + m(1, 1) - m(0, 0) - m(2, 2)).sqrt() * 2.0;
        [(m(0, 2) - m(2, 0)) / s, (m(0, 1) + m(1, 0)) / s, 0.25 * s, (m(1, 2) + m(2, 1)) / s]
    } else {
        let s = (1.0 + m(2, 2) - m(0, 0) - m(1, 1)).sqrt() * 2.0;
        [(m(1, 0) - m(0, 1)) / s, (m(0, 2) + m(2, 0)) / s, (m(1, 2) + m(2, 1)) / s, 0.25 * s]
    };
    let l = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    let sg = if q[0] < 0.0 { -1.0 } else { 1.0 };
    q.map(|x| sg * x / l)
}

/// The batch-mean loss in f64 from scratch: head, 6D → quaternions, locks, FK, loss terms.
fn reference_loss(head: &HeadWeights, data: &DistillSet, rows: &[usize], labels: &[Vec<f64>], w: &LossWeights) -> f64 {
    let ik = IkModel::b3d99();
    let layout = NetLayout::of(&ik.model);
    let lm = LossModel::new(&ik, &layout).unwrap();
    let d = data.token_width;
    let mut total = 0.0;
    for (i, &r) in rows.iter().enumerate() {
        let tok: Vec<f64> = data.pose_token[r * d..(r + 1) * d].iter().map(|&v| f64::from(v)).collect();
        let mp: Vec<f64> = data.mhr_pose[r * MHR_POSE..(r + 1) * MHR_POSE].iter().map(|&v| f64::from(v)).collect();
        let mut z = tok.clone();
        z.extend(linear(&mp, &head.mhr_proj, false));
        let outs: Vec<Vec<f64>> =
            head.mlps().iter().map(|(_, m)| linear(&linear(&z, &m.l0, true), &m.l2, false)).collect();
        let (net, delta, offsets) = (&outs[0], &outs[1], &outs[2]);
        let mut qpos = vec![0.0; layout.nq];
        for b in &layout.blocks {
            match b.kind {
                BlockKind::Pass => qpos[b.qpos] = net[b.net],
                BlockKind::Ball => qpos[b.qpos..b.qpos + 4].copy_from_slice(&quat_of_6d(&net[b.net..b.net + 6])),
                BlockKind::Free => {
                    qpos[b.qpos..b.qpos + 3].copy_from_slice(&net[b.net..b.net + 3]);
                    qpos[b.qpos + 3..b.qpos + 7].copy_from_slice(&quat_of_6d(&net[b.net + 3..b.net + 9]));
                }
            }
        }
        for j in lm.joints.iter().filter(|j| j.locked) {
            qpos[j.qpos] = f64::from(j.qpos0);
        }
        // The GPU path runs FK in f32: its inputs are the f32 roundings of these values.
        let scales = ik.scale.body_scales(delta).unwrap();
        let mut site_offsets = vec![0.0; 3 * ik.model.sites.len()];
        for (k, &s) in ik.marker_sites.iter().enumerate() {
            site_offsets[3 * s..3 * s + 3].copy_from_slice(&offsets[3 * k..3 * k + 3]);
        }
        let out =
            fk::forward(&ik.model, &qpos, &fk::Params { scales: Some(&scales), offsets: Some(&site_offsets) }).unwrap();
        let sites: Vec<f64> = out.site_xpos.iter().flat_map(|s| s.iter().copied()).collect();
        let mut pred = qpos.clone();
        pred.extend(net);
        pred.extend(delta);
        pred.extend(offsets);
        total += dcpu::loss(&lm, w, &sites, &pred, &labels[i]).0[NTERMS as usize - 1];
    }
    total / rows.len() as f64
}

/// Parameter `i` of the tensor `name` (head-file names).
fn at<'a>(hw: &'a mut HeadWeights, name: &str, i: usize) -> &'a mut f32 {
    let (lin, part) = name.rsplit_once('.').unwrap();
    let l = match lin {
        "mhr_proj" => &mut hw.mhr_proj,
        "qpos.0" => &mut hw.qpos.l0,
        "qpos.2" => &mut hw.qpos.l2,
        "scale.0" => &mut hw.scale.l0,
        "scale.2" => &mut hw.scale.l2,
        "offset.0" => &mut hw.offset.l0,
        "offset.2" => &mut hw.offset.l2,
        other => panic!("unknown tensor {other}"),
    };
    if part == "weight" {
        &mut l.weight[i]
    } else {
        &mut l.bias[i]
    }
}

fn tiny_config() -> TrainConfig {
    TrainConfig {
        solver: IkSolver::Cpu,
        weights: LossWeights { offset_reg: 0.3, ..LossWeights::default() },
        ..TrainConfig::paper(100)
    }
}

#[test]
fn full_loss_gradient_matches_central_differences_for_every_parameter_of_a_tiny_head() {
    let (_g, gpu) = gpu();
    let ik = IkModel::b3d99();
    let syn = synthetic(&ik, 3, 4, 3.0, 0.01, 9).unwrap();
    let mut head = HeadWeights::random(HeadConfig { token: 4, hidden: 6 }, 3);
    // Larger output weights so that every term (limits, cone) is active somewhere.
    head.qpos.l2.weight.iter_mut().for_each(|v| *v *= 4.0);
    let cfg = tiny_config();
    let trainer = Trainer::new(&gpu, &head, cfg.clone(), syn.set.n).unwrap();
    let rows = [0usize, 2];
    // Pseudo-labels: the true states moved a little (stand-ins for an LM solution).
    let mut rng = Rng::new(4);
    let states: Vec<State> = rows
        .iter()
        .map(|&r| {
            let mut s = syn.truth[r].clone();
            s.qpos.iter_mut().skip(7).for_each(|q| *q += f64::from(rng.uniform(-0.1, 0.1)));
            b3d_ik::lm::cpu::normalize_quats(&ik.model, &mut s.qpos);
            s.offsets.iter_mut().for_each(|o| *o = f64::from(rng.uniform(-0.01, 0.01)));
            s
        })
        .collect();
    let (loss, grads) = trainer.gradients(&syn.set, &rows, Some(&states)).unwrap();
    // The same label rows in f64 (f32-rounded as the device holds them).
    let nm = ik.nmarkers();
    let labels: Vec<Vec<f64>> = rows
        .iter()
        .zip(&states)
        .map(|(&r, s)| {
            let r32 = |v: f64| f64::from(v as f32);
            let mut l: Vec<f64> = syn.set.targets[r * 3 * nm..(r + 1) * 3 * nm].iter().map(|&v| f64::from(v)).collect();
            l.extend(syn.set.target_weight[r * nm..(r + 1) * nm].iter().map(|&v| f64::from(v)));
            l.extend(s.qpos.iter().map(|&v| r32(v)));
            l.extend(s.delta.iter().map(|&v| r32(v)));
            l.extend(ik.marker_sites.iter().flat_map(|&m| s.offsets[3 * m..3 * m + 3].iter().map(|&v| r32(v))));
            l
        })
        .collect();
    let w = cfg.loss_weights();
    let base = reference_loss(&head, &syn.set, &rows, &labels, &w);
    assert!((loss - base).abs() <= 1e-4 * (1.0 + base.abs()), "device loss {loss} vs f64 reference {base}");
    let h = 1e-4f32;
    let mut checked = 0;
    for (name, g) in &grads {
        let mut worst = (0.0f64, 0usize, 0.0f64);
        let mut scale = 0.0f64;
        let mut fds = Vec::with_capacity(g.len());
        for i in 0..g.len() {
            let (mut p, mut m) = (head.clone(), head.clone());
            let v = *at(&mut p, name, i);
            *at(&mut p, name, i) = v + h;
            *at(&mut m, name, i) = v - h;
            let dh = f64::from(v + h) - f64::from(v - h);
            let fd = (reference_loss(&p, &syn.set, &rows, &labels, &w)
                - reference_loss(&m, &syn.set, &rows, &labels, &w))
                / dh;
            scale = scale.max(fd.abs());
            fds.push(fd);
        }
        for (i, (&gi, &fd)) in g.iter().zip(&fds).enumerate() {
            let err = (f64::from(gi) - fd).abs() - 2e-2 * fd.abs();
            if err > worst.0 {
                worst = (err, i, fd);
            }
        }
        assert!(
            worst.0 <= 2e-3 * scale + 1e-7,
            "{name}[{}]: device {} vs central difference {} (largest |∂L| in the tensor {scale})",
            worst.1,
            g[worst.1],
            worst.2
        );
        checked += g.len();
    }
    assert!(checked > 3000, "only {checked} parameters checked");
}

/// A CI-sized run's settings: a small head, a short schedule, the CPU LM with few iterations
/// (the GPU LM's first compile on a software adapter takes minutes; docs/train.md#tests).
fn ci_config(no_ik: bool) -> TrainConfig {
    TrainConfig {
        steps: 200,
        lr: 3e-3,
        warmup: 20,
        floor: 1e-2,
        cold_warm_step: 150,
        cold_iterations: [8, 8, 8],
        warm_iterations: [8, 8, 8],
        no_ik,
        solver: IkSolver::Cpu,
        ..TrainConfig::paper(200)
    }
}

struct Run {
    before: f64,
    after: f64,
    angles: f64,
    early_ratio: f64,
    late_ratio: f64,
}

/// Mean absolute error (degrees) of the unlocked hinge coordinates against the truth.
fn hinge_error(pred: &[State], truth: &[State]) -> f64 {
    let ik = IkModel::b3d99();
    let hinges: Vec<usize> = ik
        .model
        .joints
        .iter()
        .filter(|j| j.kind == b3d_ik::mjcf::JointType::Hinge && !ik.locked_dofs.contains(&j.dof_adr))
        .map(|j| j.qpos_adr)
        .collect();
    let mut s = 0.0;
    for (p, t) in pred.iter().zip(truth) {
        s += hinges.iter().map(|&a| (p.qpos[a] - t.qpos[a]).abs()).sum::<f64>();
    }
    (s / (hinges.len() * pred.len()) as f64).to_degrees()
}

fn run(no_ik: bool, train: &DistillSet, held: &DistillSet, truth: &[State]) -> Run {
    let (_g, gpu) = gpu();
    let cfg = ci_config(no_ik);
    let head = HeadWeights::random(HeadConfig { token: train.token_width, hidden: 128 }, cfg.seed);
    let mut t = Trainer::new(&gpu, &head, cfg.clone(), train.n).unwrap();
    let before = t.marker_rms(held).unwrap();
    let mut logs = Vec::new();
    let t0 = std::time::Instant::now();
    for i in 0..cfg.steps {
        logs.push(t.step(train).unwrap());
        if std::env::var_os("B3D_TRAIN_LOG").is_some() && i % 20 == 19 {
            let l = &logs[i as usize];
            let p = t.predict(held).unwrap();
            let root: f64 = p
                .iter()
                .zip(truth)
                .map(|(a, b)| {
                    ((a.qpos[0] - b.qpos[0]).powi(2)
                        + (a.qpos[1] - b.qpos[1]).powi(2)
                        + (a.qpos[2] - b.qpos[2]).powi(2))
                    .sqrt()
                })
                .sum::<f64>()
                / p.len() as f64;
            let rq: f64 = p
                .iter()
                .zip(truth)
                .map(|(a, b)| {
                    let d: f64 = (3..7).map(|k| a.qpos[k] * b.qpos[k]).sum();
                    2.0 * d.abs().min(1.0).acos()
                })
                .sum::<f64>()
                / p.len() as f64;
            eprintln!("step {} loss {:.4} head {:.1} mm ik {:.1} mm terms {:?} | held root {:.1} mm {:.1} deg hinge {:.2} deg", l.step, l.loss, 1e3*l.head_rms, 1e3*l.ik_rms, l.terms.map(|v| (v*1e4).round()/1e4), 1e3*root, rq.to_degrees(), hinge_error(&p, truth));
        }
    }
    let after = t.marker_rms(held).unwrap();
    let angles = hinge_error(&t.predict(held).unwrap(), truth);
    let mean_ratio = |l: &[b3d_model::train::StepLog]| l.iter().map(|x| x.ratio()).sum::<f64>() / l.len() as f64;
    let n = logs.len();
    eprintln!(
        "no_ik={no_ik}: held-out marker RMS {:.1} → {:.1} mm, hinge error {angles:.2}° in {:.1} s; last loss {:.4}, ik {:.1} mm",
        1e3 * before,
        1e3 * after,
        t0.elapsed().as_secs_f64(),
        logs[n - 1].loss,
        1e3 * logs[n - 1].ik_rms
    );
    Run { before, after, angles, early_ratio: mean_ratio(&logs[..10]), late_ratio: mean_ratio(&logs[n - 20..]) }
}

#[test]
fn distillation_drives_the_held_out_marker_error_down_and_the_spin_off_ablation_ends_worse() {
    let ik = IkModel::b3d99();
    let syn = synthetic(&ik, 576, 32, 1.0, 0.005, 12).unwrap();
    let train = syn.set.subset(&(0..512).collect::<Vec<_>>());
    let held = syn.set.subset(&(512..576).collect::<Vec<_>>());
    let truth = &syn.truth[512..576];
    let spin = run(false, &train, &held, truth);
    eprintln!("head-to-IK ratio {:.2} (first 10 steps) → {:.2} (last 20)", spin.early_ratio, spin.late_ratio);
    assert!(spin.after * 5.0 <= spin.before, "held-out marker RMS {} → {} m: less than 5×", spin.before, spin.after);
    assert!(spin.late_ratio < spin.early_ratio / 3.0, "head-to-IK ratio {} → {}", spin.early_ratio, spin.late_ratio);
    let off = run(true, &train, &held, truth);
    assert!(
        off.angles > 1.2 * spin.angles,
        "the SPIN-off ablation's held-out hinge error is {:.2}°, the full loss's {:.2}°",
        off.angles,
        spin.angles
    );
}

#[test]
fn resume_reproduces_the_next_step_bit_for_bit() {
    let (_g, gpu) = gpu();
    let ik = IkModel::b3d99();
    let syn = synthetic(&ik, 24, 8, 1.0, 0.005, 3).unwrap();
    let cfg = TrainConfig {
        batch: 4,
        cold_warm_step: 2,
        cold_iterations: [3, 3, 3],
        warm_iterations: [2, 2, 2],
        adam: b3d_engine::ops::adam::AdamConfig { max_norm: Some(1.0), ..Default::default() },
        ..ci_config(false)
    };
    let head = HeadWeights::random(HeadConfig { token: 8, hidden: 16 }, 1);
    let dir = tempdir();
    let ckpt = dir.join("checkpoint.safetensors");
    let mut a = Trainer::new(&gpu, &head, cfg.clone(), syn.set.n).unwrap();
    for _ in 0..3 {
        a.step(&syn.set).unwrap();
    }
    a.save_checkpoint(&ckpt).unwrap();
    let next: Vec<_> = (0..2).map(|_| a.step(&syn.set).unwrap()).collect();
    let mut b = Trainer::resume(&gpu, &ckpt, cfg.clone(), syn.set.n).unwrap();
    assert_eq!(b.step_count(), 3);
    for want in &next {
        let got = b.step(&syn.set).unwrap();
        assert!(want.warm, "the resumed steps should run the warm LM");
        assert_eq!(got.loss.to_bits(), want.loss.to_bits(), "step {}: {} vs {}", want.step, got.loss, want.loss);
        assert_eq!(got.terms.map(f64::to_bits), want.terms.map(f64::to_bits));
    }
    assert_eq!(a.weights().unwrap(), b.weights().unwrap(), "the heads differ after the resumed steps");
    // Other settings, another data size, a damaged file: refused by name.
    let other = TrainConfig { seed: 7, ..cfg.clone() };
    let e = Trainer::resume(&gpu, &ckpt, other, syn.set.n).err().unwrap().to_string();
    assert!(e.contains("checkpoint.safetensors") && e.contains("other settings"), "{e}");
    let e = Trainer::resume(&gpu, &ckpt, cfg.clone(), 10).err().unwrap().to_string();
    assert!(e.contains("24 data rows"), "{e}");
    let bytes = std::fs::read(&ckpt).unwrap();
    let cut = dir.join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = Trainer::resume(&gpu, &cut, cfg, syn.set.n).err().unwrap().to_string();
    assert!(e.contains("cut.safetensors"), "{e}");
}

#[test]
fn bad_rows_and_settings_are_refused_by_name() {
    let ik = IkModel::b3d99();
    let set = synthetic(&ik, 4, 8, 1.0, 0.0, 2).unwrap().set;
    let nm = ik.nmarkers();
    set.check(nm).unwrap();
    let mut nan = set.clone();
    nan.pose_token[2 * 8 + 5] = f32::NAN;
    let e = nan.check(nm).unwrap_err().to_string();
    assert!(e.contains("pose_token") && e.contains("row 2") && e.contains("element 5"), "{e}");
    let mut missing = set.clone();
    missing.targets[3 * (nm + 4)] = f32::NAN;
    let e = missing.check(nm).unwrap_err().to_string();
    assert!(e.contains("row 1") && e.contains("marker 4"), "{e}");
    missing.target_weight[nm + 4] = 0.0;
    missing.check(nm).unwrap();
    let mut short = set.clone();
    short.mhr_pose.pop();
    assert!(short.check(nm).unwrap_err().to_string().contains("mhr_pose"));
    let (_g, gpu) = gpu();
    let head = HeadWeights::random(HeadConfig { token: 8, hidden: 4 }, 1);
    for (cfg, what) in [
        (TrainConfig { batch: 0, ..tiny_config() }, "batch"),
        (TrainConfig { lr: f64::NAN, ..tiny_config() }, "lr"),
        (TrainConfig { floor: 2.0, ..tiny_config() }, "floor"),
    ] {
        let e = Trainer::new(&gpu, &head, cfg, 4).err().unwrap().to_string();
        assert!(e.contains(what), "{e}");
    }
    // A head for other token widths.
    let mut t =
        Trainer::new(&gpu, &HeadWeights::random(HeadConfig { token: 6, hidden: 4 }, 1), tiny_config(), 4).unwrap();
    let e = t.step(&set).unwrap_err().to_string();
    assert!(e.contains("8 wide") && e.contains("reads 6"), "{e}");
}

fn tempdir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-train-{}-{}", std::process::id(), rand_suffix()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn rand_suffix() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}
