//! Training the biomechanical head (docs/train.md): the full loss's gradient with respect to
//! every parameter of a tiny head against central differences of an independent f64 pipeline,
//! a CI-sized distillation run on a synthetic set with a known answer (and its SPIN-off
//! ablation), exact resume, and refusals of bad data and checkpoints.

use b3d_engine::rng::Rng;
use b3d_engine::testing::gpu;
use b3d_ik::fk;
use b3d_ik::lm::cpu::IkModel;
use b3d_ik::lm::State;
use b3d_model::biomech_head::{HeadConfig, HeadWeights, Linear, NetLayout, BlockKind, MHR_POSE};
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
            let fd = (reference_loss(&p, &syn.set, &rows, &labels, &w) - reference_loss(&m, &syn.set, &rows, &labels, &w)) / dh;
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
