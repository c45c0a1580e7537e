//! FK derivatives against central finite differences: site Jacobians through the tangent
//! space, the scale and offset Jacobians, the group-δ chain rule (clip included), and the
//! reverse-mode VJP, on B3D-99 and on the test model with ball + hinge + slide in one body.

mod common;

use b3d_ik::fk::{self, integrate, Params};
use b3d_ik::mjcf::Model;
use common::{flat3, Fixture};

fn loss(m: &Model, q: &[f64], scales: &[f64], offsets: &[f64], gs: &[f64], gx: &[f64]) -> f64 {
    let out = fk::forward(m, q, &Params { scales: Some(scales), offsets: Some(offsets) }).unwrap();
    let a: f64 = flat3(&out.site_xpos).iter().zip(gs).map(|(x, g)| x * g).sum();
    let b: f64 = flat3(&out.xpos).iter().zip(gx).map(|(x, g)| x * g).sum();
    a + b
}

fn pseudo(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

fn cases() -> Vec<(String, Model, Vec<f64>)> {
    let mut v = Vec::new();
    for name in ["b3d99", "joints", "random_7"] {
        let m = common::models().into_iter().find(|(n, _)| n == name).unwrap().1;
        let q = Fixture::load(name).row("qpos", 2).to_vec();
        v.push((name.to_string(), m, q));
    }
    v
}

#[test]
fn vjp_matches_finite_differences() {
    for (name, m, q) in cases() {
        let (nb, ns) = (m.bodies.len(), m.sites.len());
        let scales: Vec<f64> = pseudo(nb, 1).iter().map(|x| 1.0 + 0.2 * x).collect();
        let offsets: Vec<f64> = pseudo(3 * ns, 2).iter().map(|x| 0.01 * x).collect();
        let gs = pseudo(3 * ns, 3);
        let gx = pseudo(3 * nb, 4);
        let p = Params { scales: Some(&scales), offsets: Some(&offsets) };
        let out = fk::forward(&m, &q, &p).unwrap();
        let g = fk::vjp(&m, &out, &gs, &gx).unwrap();
        let h = 1e-6;
        for d in 0..m.nv {
            let mut e = vec![0.0; m.nv];
            e[d] = 1.0;
            let (mut qp, mut qm) = (q.clone(), q.clone());
            integrate(&m, &mut qp, &e, h);
            integrate(&m, &mut qm, &e, -h);
            let fd =
                (loss(&m, &qp, &scales, &offsets, &gs, &gx) - loss(&m, &qm, &scales, &offsets, &gs, &gx)) / (2.0 * h);
            assert!((fd - g.qvel[d]).abs() < 1e-6 * (1.0 + fd.abs()), "{name} dof {d}: fd {fd} vjp {}", g.qvel[d]);
        }
        for b in 0..nb {
            let (mut sp, mut sm) = (scales.clone(), scales.clone());
            sp[b] += h;
            sm[b] -= h;
            let fd = (loss(&m, &q, &sp, &offsets, &gs, &gx) - loss(&m, &q, &sm, &offsets, &gs, &gx)) / (2.0 * h);
            assert!(
                (fd - g.scales[b]).abs() < 1e-6 * (1.0 + fd.abs()),
                "{name} scale {b}: fd {fd} vjp {}",
                g.scales[b]
            );
        }
        for k in 0..3 * ns {
            let (mut op, mut om) = (offsets.clone(), offsets.clone());
            op[k] += h;
            om[k] -= h;
            let fd = (loss(&m, &q, &scales, &op, &gs, &gx) - loss(&m, &q, &scales, &om, &gs, &gx)) / (2.0 * h);
            assert!(
                (fd - g.offsets[k]).abs() < 1e-6 * (1.0 + fd.abs()),
                "{name} offset {k}: fd {fd} vjp {}",
                g.offsets[k]
            );
        }
    }
}

#[test]
fn site_jacobians_match_finite_differences() {
    for (name, m, q) in cases() {
        let (nb, ns) = (m.bodies.len(), m.sites.len());
        let scales: Vec<f64> = pseudo(nb, 5).iter().map(|x| 1.0 + 0.1 * x).collect();
        let offsets: Vec<f64> = pseudo(3 * ns, 6).iter().map(|x| 0.02 * x).collect();
        let p = Params { scales: Some(&scales), offsets: Some(&offsets) };
        let out = fk::forward(&m, &q, &p).unwrap();
        let h = 1e-6;
        let site_at = |q: &[f64], s: &[f64], o: &[f64], k: usize| {
            fk::forward(&m, q, &Params { scales: Some(s), offsets: Some(o) }).unwrap().site_xpos[k]
        };
        for k in 0..ns {
            let jq = fk::jac_site(&m, &out, k);
            for d in 0..m.nv {
                let mut e = vec![0.0; m.nv];
                e[d] = 1.0;
                let (mut qp, mut qm) = (q.clone(), q.clone());
                integrate(&m, &mut qp, &e, h);
                integrate(&m, &mut qm, &e, -h);
                let (a, b) = (site_at(&qp, &scales, &offsets, k), site_at(&qm, &scales, &offsets, k));
                for r in 0..3 {
                    let fd = (a[r] - b[r]) / (2.0 * h);
                    assert!(
                        (fd - jq[r * m.nv + d]).abs() < 1e-6,
                        "{name} site {k} dof {d} row {r}: fd {fd} jac {}",
                        jq[r * m.nv + d]
                    );
                }
            }
            let (js, jo) = fk::site_param_jacobian(&m, &out, k);
            for b in 0..nb {
                let (mut sp, mut sm) = (scales.clone(), scales.clone());
                sp[b] += h;
                sm[b] -= h;
                let (a, c) = (site_at(&q, &sp, &offsets, k), site_at(&q, &sm, &offsets, k));
                for r in 0..3 {
                    let fd = (a[r] - c[r]) / (2.0 * h);
                    assert!(
                        (fd - js[r * nb + b]).abs() < 1e-6,
                        "{name} site {k} scale {b}: fd {fd} jac {}",
                        js[r * nb + b]
                    );
                }
            }
            for c in 0..3 {
                let (mut op, mut om) = (offsets.clone(), offsets.clone());
                op[3 * k + c] += h;
                om[3 * k + c] -= h;
                let (a, b) = (site_at(&q, &scales, &op, k), site_at(&q, &scales, &om, k));
                for r in 0..3 {
                    let fd = (a[r] - b[r]) / (2.0 * h);
                    assert!((fd - jo[3 * r + c]).abs() < 1e-8, "{name} site {k} offset {c}");
                }
            }
        }
    }
}

#[test]
fn group_delta_gradient_matches_finite_differences_and_vanishes_when_clipped() {
    let b = b3d_ik::b3d99::B3d99::get();
    let m = &b.model;
    let fx = Fixture::load("b3d99");
    let q = fx.row("qpos", 3);
    let delta = fx.row("delta", 3).to_vec();
    let offsets = fx.row("offsets", 3).to_vec();
    let gs = pseudo(3 * m.sites.len(), 7);
    let gx = vec![0.0; 3 * m.bodies.len()];
    let scales = b.scale.body_scales(&delta).unwrap();
    let out = fk::forward(m, q, &Params { scales: Some(&scales), offsets: Some(&offsets) }).unwrap();
    let g = fk::vjp(m, &out, &gs, &gx).unwrap();
    let gd = b.scale.group_grad(&delta, &g.scales).unwrap();
    let h = 1e-6;
    for k in 0..delta.len() {
        let (mut dp, mut dm) = (delta.clone(), delta.clone());
        dp[k] += h;
        dm[k] -= h;
        let l = |d: &[f64]| loss(m, q, &b.scale.body_scales(d).unwrap(), &offsets, &gs, &gx);
        let fd = (l(&dp) - l(&dm)) / (2.0 * h);
        assert!((fd - gd[k]).abs() < 1e-6 * (1.0 + fd.abs()), "group {k}: fd {fd} grad {}", gd[k]);
    }
    // Pose 3 drives the right shank (group 3) below the clip: no gradient flows to it.
    let tibia = m.body_id("tibia_r").unwrap();
    assert_eq!(scales[tibia], b3d_ik::scale::MIN_SCALE);
    assert!(g.scales[tibia].abs() > 1e-3, "the body gradient itself is not zero");
    assert_eq!(gd[3], 0.0);
}
