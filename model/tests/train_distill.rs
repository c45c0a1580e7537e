//! The distillation loss kernel (`shaders/distill.wgsl`) against its CPU reference at awkward
//! batch sizes, and the reference's gradients against central differences.

use b3d_engine::rng::Rng;
use b3d_engine::testing::{assert_close, gpu};
use b3d_engine::{Batch, Tensor};
use b3d_ik::lm::cpu::IkModel;
use b3d_model::biomech_head::NetLayout;
use b3d_model::train::distill::{self, cpu, LossModel, LossWeights, KIND_BALL, KIND_FREE, KIND_PASS, NTERMS};

fn model() -> LossModel {
    let ik = IkModel::b3d99();
    LossModel::new(&ik, &NetLayout::of(&ik.model)).unwrap()
}

fn unit_quat(rng: &mut Rng) -> [f32; 4] {
    let q = rng.normal(4);
    let l = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    [q[0] / l, q[1] / l, q[2] / l, q[3] / l]
}

/// A qpos row with unit quaternions and hinges spread past their limits.
fn qpos_row(lm: &LossModel, rng: &mut Rng) -> Vec<f32> {
    let mut q = vec![0.0f32; lm.nq];
    for j in &lm.joints {
        match j.kind {
            KIND_FREE => {
                q[j.qpos..j.qpos + 3].copy_from_slice(&rng.vec(3, -1.0, 1.0));
                q[j.qpos + 3..j.qpos + 7].copy_from_slice(&unit_quat(rng));
            }
            KIND_BALL => q[j.qpos..j.qpos + 4].copy_from_slice(&unit_quat(rng)),
            _ => q[j.qpos] = rng.uniform(-2.5, 2.5),
        }
    }
    q
}

fn pred_row(lm: &LossModel, rng: &mut Rng) -> Vec<f32> {
    let mut p = qpos_row(lm, rng);
    p.extend(rng.vec(lm.net, -1.5, 1.5));
    p.extend(rng.vec(lm.ng, -0.1, 0.1));
    p.extend(rng.vec(3 * lm.nm(), -0.03, 0.03));
    p
}

fn label_row(lm: &LossModel, rng: &mut Rng) -> Vec<f32> {
    let nm = lm.nm();
    let mut l = rng.vec(3 * nm, -1.0, 1.0);
    l.extend((0..nm).map(|_| if rng.uniform(0.0, 1.0) < 0.2 { 0.0 } else { rng.uniform(0.1, 2.0) }));
    l.extend(qpos_row(lm, rng));
    l.extend(rng.vec(lm.ng, -0.1, 0.1));
    l.extend(rng.vec(3 * nm, -0.03, 0.03));
    l
}

fn f64s(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| f64::from(v)).collect()
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

#[test]
fn loss_and_backward_kernels_match_the_cpu_at_awkward_batches() {
    let (_g, gpu) = gpu();
    let lm = model();
    let w = LossWeights { offset_reg: 0.3, ..LossWeights::default() };
    let table = Tensor::from_u32(&gpu, &[lm.table().len()], &lm.table()).unwrap();
    let mut rng = Rng::new(5);
    for b in [1usize, 7, 257] {
        let sites = rng.vec(b * 3 * lm.nsite, -1.0, 1.0);
        let pred: Vec<f32> = (0..b).flat_map(|_| pred_row(&lm, &mut rng)).collect();
        let labels: Vec<f32> = (0..b).flat_map(|_| label_row(&lm, &mut rng)).collect();
        let vjp = rng.vec(b * lm.vjp_w(), -1.0, 1.0);
        let seed = rng.vec(b, 0.1, 1.0);
        let ts = Tensor::from_f32(&gpu, &[b, lm.nsite, 3], &sites).unwrap();
        let tp = Tensor::from_f32(&gpu, &[b, lm.pred_w()], &pred).unwrap();
        let tl = Tensor::from_f32(&gpu, &[b, lm.lab_w()], &labels).unwrap();
        let tv = Tensor::from_f32(&gpu, &[b, lm.vjp_w()], &vjp).unwrap();
        let tseed = Tensor::from_f32(&gpu, &[b, 1], &seed).unwrap();
        let qpos: Vec<f32> = (0..b).flat_map(|_| qpos_row(&lm, &mut rng)).collect();
        let tq = Tensor::from_f32(&gpu, &[b, lm.nq], &qpos).unwrap();
        let mut batch = Batch::new(&gpu);
        let out = distill::record_loss(&mut batch, &lm, &w, &table, &ts, &tp, &tl).unwrap();
        let [gn, gd, go] = distill::record_net_grad(&mut batch, &lm, &table, &tp, &tv, &out.direct, &tseed).unwrap();
        distill::record_lock(&mut batch, &lm, &table, &tq).unwrap();
        batch.submit();
        let (mut t_ref, mut gs_ref, mut dir_ref) = (Vec::new(), Vec::new(), Vec::new());
        let (mut gn_ref, mut gd_ref, mut go_ref) = (Vec::new(), Vec::new(), Vec::new());
        let direct_gpu = out.direct.read_f32().unwrap();
        for i in 0..b {
            let p = f64s(&pred[i * lm.pred_w()..(i + 1) * lm.pred_w()]);
            let (t, gs, dir) = cpu::loss(
                &lm,
                &w,
                &f64s(&sites[i * 3 * lm.nsite..(i + 1) * 3 * lm.nsite]),
                &p,
                &f64s(&labels[i * lm.lab_w()..(i + 1) * lm.lab_w()]),
            );
            // The backward's reference reads the kernel's own direct row, so the two checks are
            // independent.
            let d_gpu = f64s(&direct_gpu[i * lm.dir_w()..(i + 1) * lm.dir_w()]);
            let (n, d, o) =
                cpu::net_grad(&lm, &p, &f64s(&vjp[i * lm.vjp_w()..(i + 1) * lm.vjp_w()]), &d_gpu, f64::from(seed[i]));
            t_ref.extend(f32s(&t));
            gs_ref.extend(f32s(&gs));
            dir_ref.extend(f32s(&dir));
            gn_ref.extend(f32s(&n));
            gd_ref.extend(f32s(&d));
            go_ref.extend(f32s(&o));
        }
        assert_close(&format!("terms b={b}"), &out.terms.read_f32().unwrap(), &t_ref, 1e-5, 1e-4);
        assert_close(&format!("site gradient b={b}"), &out.gsite.read_f32().unwrap(), &gs_ref, 1e-5, 1e-4);
        assert_close(&format!("direct gradient b={b}"), &direct_gpu, &dir_ref, 1e-4, 1e-4);
        assert_close(&format!("net gradient b={b}"), &gn.read_f32().unwrap(), &gn_ref, 1e-4, 1e-3);
        assert_close(&format!("delta gradient b={b}"), &gd.read_f32().unwrap(), &gd_ref, 1e-5, 1e-4);
        assert_close(&format!("offset gradient b={b}"), &go.read_f32().unwrap(), &go_ref, 1e-5, 1e-4);
        let locked = tq.read_f32().unwrap();
        for i in 0..b {
            for j in &lm.joints {
                let want = if j.locked { j.qpos0 } else { qpos[i * lm.nq + j.qpos] };
                assert_eq!(locked[i * lm.nq + j.qpos], want, "person {i}, joint at qpos {}", j.qpos);
            }
        }
        assert_eq!(out.terms.shape(), &[b, NTERMS as usize]);
    }
}

/// q ⊗ exp(ω/2) for a tangent step ω.
fn retract(q: [f64; 4], w: [f64; 3]) -> [f64; 4] {
    let a = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let (c, s) = ((a / 2.0).cos(), if a > 0.0 { (a / 2.0).sin() / a } else { 0.5 });
    let e = [c, w[0] * s, w[1] * s, w[2] * s];
    [
        q[0] * e[0] - q[1] * e[1] - q[2] * e[2] - q[3] * e[3],
        q[0] * e[1] + q[1] * e[0] + q[2] * e[3] - q[3] * e[2],
        q[0] * e[2] - q[1] * e[3] + q[2] * e[0] + q[3] * e[1],
        q[0] * e[3] + q[1] * e[2] - q[2] * e[1] + q[3] * e[0],
    ]
}

#[test]
fn the_reference_gradients_match_central_differences() {
    let lm = model();
    let w = LossWeights { offset_reg: 0.3, ..LossWeights::default() };
    let mut rng = Rng::new(6);
    let sites = f64s(&rng.vec(3 * lm.nsite, -1.0, 1.0));
    let pred = f64s(&pred_row(&lm, &mut rng));
    let lab = f64s(&label_row(&lm, &mut rng));
    let total = |s: &[f64], p: &[f64]| cpu::loss(&lm, &w, s, p, &lab).0[NTERMS as usize - 1];
    let (_, gs, dir) = cpu::loss(&lm, &w, &sites, &pred, &lab);
    let h = 1e-6;
    let check = |what: String, analytic: f64, fd: f64| {
        assert!(
            (analytic - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
            "{what}: analytic {analytic} vs central difference {fd}"
        );
    };
    for i in 0..sites.len() {
        let (mut a, mut b) = (sites.clone(), sites.clone());
        a[i] += h;
        b[i] -= h;
        check(format!("site coordinate {i}"), gs[i], (total(&a, &pred) - total(&b, &pred)) / (2.0 * h));
    }
    let (nq, nv, net, ng) = (lm.nq, lm.nv, lm.net, lm.ng);
    for j in lm.joints.iter().filter(|j| !j.locked) {
        match j.kind {
            KIND_PASS => {
                let (mut a, mut b) = (pred.clone(), pred.clone());
                a[j.qpos] += h;
                b[j.qpos] -= h;
                check(
                    format!("hinge at qpos {}", j.qpos),
                    dir[j.dof],
                    (total(&sites, &a) - total(&sites, &b)) / (2.0 * h),
                );
            }
            kind => {
                let (qa, da) = if kind == KIND_FREE { (j.qpos + 3, j.dof + 3) } else { (j.qpos, j.dof) };
                if kind == KIND_FREE {
                    for c in 0..3 {
                        let (mut a, mut b) = (pred.clone(), pred.clone());
                        a[j.qpos + c] += h;
                        b[j.qpos + c] -= h;
                        check(
                            format!("root position {c}"),
                            dir[j.dof + c],
                            (total(&sites, &a) - total(&sites, &b)) / (2.0 * h),
                        );
                    }
                }
                let q = [pred[qa], pred[qa + 1], pred[qa + 2], pred[qa + 3]];
                for c in 0..3 {
                    let mut e = [0.0; 3];
                    e[c] = h;
                    let (mut a, mut b) = (pred.clone(), pred.clone());
                    a[qa..qa + 4].copy_from_slice(&retract(q, e));
                    e[c] = -h;
                    b[qa..qa + 4].copy_from_slice(&retract(q, e));
                    check(
                        format!("rotation at qpos {qa}, axis {c}"),
                        dir[da + c],
                        (total(&sites, &a) - total(&sites, &b)) / (2.0 * h),
                    );
                }
            }
        }
    }
    for i in 0..net + ng + 3 * lm.nm() {
        let (mut a, mut b) = (pred.clone(), pred.clone());
        a[nq + i] += h;
        b[nq + i] -= h;
        check(format!("prediction entry {}", nq + i), dir[nv + i], (total(&sites, &a) - total(&sites, &b)) / (2.0 * h));
    }
}

fn rotation(a1: [f64; 3], a2: [f64; 3]) -> [[f64; 3]; 3] {
    let n1 = (a1[0] * a1[0] + a1[1] * a1[1] + a1[2] * a1[2]).sqrt();
    let b1 = a1.map(|v| v / n1);
    let d = b1[0] * a2[0] + b1[1] * a2[1] + b1[2] * a2[2];
    let u = [a2[0] - d * b1[0], a2[1] - d * b1[1], a2[2] - d * b1[2]];
    let n2 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    let b2 = u.map(|v| v / n2);
    let b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]];
    [b1, b2, b3]
}

#[test]
fn sixd_backward_matches_central_differences() {
    // L(R) = ⟨A, R⟩ for a random A: its body-frame tangent gradient is g_i = ⟨A, R[e_i]×⟩, and
    // the 6D gradient from it must match central differences of L through Gram–Schmidt.
    let mut rng = Rng::new(7);
    for case in 0..20 {
        let v = f64s(&rng.vec(6, -2.0, 2.0));
        let (a1, a2) = ([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
        let am = f64s(&rng.vec(9, -1.0, 1.0));
        // Columns of R are b_j; entry (r, j) = cols[j][r].
        let l = |a1: [f64; 3], a2: [f64; 3]| {
            let cols = rotation(a1, a2);
            (0..3).map(|r| (0..3).map(|j| am[r * 3 + j] * cols[j][r]).sum::<f64>()).sum::<f64>()
        };
        let cols = rotation(a1, a2);
        let g: Vec<f64> = (0..3)
            .map(|i| {
                // R [e_i]× column j = R (e_i × e_j) = b_i × b_j.
                let mut s = 0.0;
                for j in 0..3 {
                    let (bi, bj) = (cols[i], cols[j]);
                    let c =
                        [bi[1] * bj[2] - bi[2] * bj[1], bi[2] * bj[0] - bi[0] * bj[2], bi[0] * bj[1] - bi[1] * bj[0]];
                    for r in 0..3 {
                        s += am[r * 3 + j] * c[r];
                    }
                }
                s
            })
            .collect();
        let got = cpu::sixd_backward(a1, a2, [g[0], g[1], g[2]]);
        let h = 1e-6;
        for k in 0..6 {
            let (mut p, mut m) = (v.clone(), v.clone());
            p[k] += h;
            m[k] -= h;
            let fd =
                (l([p[0], p[1], p[2]], [p[3], p[4], p[5]]) - l([m[0], m[1], m[2]], [m[3], m[4], m[5]])) / (2.0 * h);
            assert!((got[k] - fd).abs() < 1e-6 * (1.0 + fd.abs()), "case {case}, entry {k}: {} vs {fd}", got[k]);
        }
    }
}
