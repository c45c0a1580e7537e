//! FK derivatives against central finite differences: site Jacobians through the tangent
//! space, the scale and offset Jacobians, the group-δ chain rule (clip included), and the
//! reverse-mode VJP, on B3D-99 and on the test model with ball + hinge + slide in one body.

mod common;

use b3d_engine::testing::{check_gradient, check_jacobian};
use b3d_ik::fk::{self, integrate, Params};
use b3d_ik::mjcf::Model;
use common::{flat3, Fixture};

fn loss(m: &Model, q: &[f64], scales: &[f64], offsets: &[f64], gs: &[f64], gx: &[f64]) -> f64 {
    let out = fk::forward(m, q, &Params { scales: Some(scales), offsets: Some(offsets) }).unwrap();
    let a: f64 = flat3(&out.site_xpos).iter().zip(gs).map(|(x, g)| x * g).sum();
    let b: f64 = flat3(&out.xpos).iter().zip(gx).map(|(x, g)| x * g).sum();
    a + b
}

/// `n` values uniform in [−1, 1) from the project's seeded generator.
fn pseudo(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = b3d_engine::testing::Rng::new(seed);
    (0..n).map(|_| rng.uniform_f64(-1.0, 1.0)).collect()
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

/// `q` moved by `t` along tangent direction `d` (quaternion coordinates stay unit).
fn step(m: &Model, q: &[f64], d: usize, t: f64) -> Vec<f64> {
    let mut e = vec![0.0; m.nv];
    e[d] = 1.0;
    let mut q = q.to_vec();
    integrate(m, &mut q, &e, t);
    q
}

/// `v` with element `k` moved by `t`.
fn moved(v: &[f64], k: usize, t: f64) -> Vec<f64> {
    let mut v = v.to_vec();
    v[k] += t;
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
        check_gradient(&format!("{name} dof"), &g.qvel, h, 1e-6, |d, t| {
            loss(&m, &step(&m, &q, d, t), &scales, &offsets, &gs, &gx)
        });
        check_gradient(&format!("{name} scale"), &g.scales, h, 1e-6, |b, t| {
            loss(&m, &q, &moved(&scales, b, t), &offsets, &gs, &gx)
        });
        check_gradient(&format!("{name} offset"), &g.offsets, h, 1e-6, |k, t| {
            loss(&m, &q, &scales, &moved(&offsets, k, t), &gs, &gx)
        });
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
            fk::forward(&m, q, &Params { scales: Some(s), offsets: Some(o) }).unwrap().site_xpos[k].to_vec()
        };
        // Row-major 3×n Jacobians: column c is rows (0, 1, 2) at c, n + c, 2n + c.
        let col = |j: &[f64], n: usize, c: usize| (0..3).map(|r| j[r * n + c]).collect::<Vec<f64>>();
        for k in 0..ns {
            let jq = fk::jac_site(&m, &out, k);
            check_jacobian(
                &format!("{name} site {k} dof"),
                m.nv,
                h,
                1e-6,
                |d| col(&jq, m.nv, d),
                |d, t| site_at(&step(&m, &q, d, t), &scales, &offsets, k),
            );
            let (js, jo) = fk::site_param_jacobian(&m, &out, k);
            check_jacobian(
                &format!("{name} site {k} scale"),
                nb,
                h,
                1e-6,
                |b| col(&js, nb, b),
                |b, t| site_at(&q, &moved(&scales, b, t), &offsets, k),
            );
            check_jacobian(
                &format!("{name} site {k} offset"),
                3,
                h,
                1e-8,
                |c| col(&jo, 3, c),
                |c, t| site_at(&q, &scales, &moved(&offsets, 3 * k + c, t), k),
            );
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
    check_gradient("group", &gd, 1e-6, 1e-6, |k, t| {
        loss(m, q, &b.scale.body_scales(&moved(&delta, k, t)).unwrap(), &offsets, &gs, &gx)
    });
    // Pose 3 drives the right shank (group 3) below the clip: no gradient flows to it.
    let tibia = m.body_id("tibia_r").unwrap();
    assert_eq!(scales[tibia], b3d_ik::scale::MIN_SCALE);
    assert!(g.scales[tibia].abs() > 1e-3, "the body gradient itself is not zero");
    assert_eq!(gd[3], 0.0);
}
