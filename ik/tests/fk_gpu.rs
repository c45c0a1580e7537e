//! Batched GPU FK (f32) against MuJoCo's fixtures and the f64 CPU reference: positions,
//! orientations, site Jacobians, scaled B3D-99 and the reverse-mode VJP, at awkward batch sizes
//! and with batches split over several dispatches by the binding limit.

mod common;

use b3d_engine::testing::gpu;
use b3d_engine::{Batch, Gpu, Tensor};
use b3d_ik::b3d99::B3d99;
use b3d_ik::fk::{self, gpu as fkg, Params};
use b3d_ik::scale::ScaleMatrix;
use common::{flat3, Fixture};

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

fn worst(got: &[f32], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    got.iter().zip(want).map(|(&a, &b)| (a as f64 - b).abs()).fold(0.0, f64::max)
}

/// Largest error of quaternions compared up to sign.
fn quat_worst(got: &[f32], want: &[f64]) -> f64 {
    got.chunks(4)
        .zip(want.chunks(4))
        .map(|(g, w)| {
            let s = if g.iter().zip(w).map(|(a, b)| *a as f64 * b).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
            (0..4).map(|k| (s * g[k] as f64 - w[k]).abs()).fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}

/// Fixture poses repeated up to `n` rows.
fn tile(rows: &[f64], width: usize, n: usize) -> Vec<f64> {
    let k = rows.len() / width;
    (0..n).flat_map(|i| rows[(i % k) * width..(i % k + 1) * width].to_vec()).collect()
}

fn run_fk(
    g: &Gpu,
    gm: &fkg::GpuModel,
    q: &Tensor,
    d: Option<&Tensor>,
    o: Option<&Tensor>,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut batch = Batch::new(g);
    let out = fkg::forward(&mut batch, gm, &fkg::Inputs { qpos: q, delta: d, offsets: o }).unwrap();
    batch.submit();
    (out.xpos.read_f32().unwrap(), out.xquat.read_f32().unwrap(), out.site_xpos.read_f32().unwrap())
}

#[test]
fn gpu_fk_and_jacobians_match_mujoco_on_every_model() {
    let (_lock, g) = gpu();
    for (name, m) in common::models() {
        let fx = Fixture::load(&name);
        let n = fx.poses();
        let gm = fkg::GpuModel::new(&g, &m, &ScaleMatrix::none(m.bodies.len())).unwrap();
        let q = Tensor::from_f32(&g, &[n, m.nq], &f32s(fx.f64("qpos"))).unwrap();
        let (xpos, xquat, sites) = run_fk(&g, &gm, &q, None, None);
        // 1e-5 m for bodies within 2 m of the origin (B3D-99, the hand-written models); the
        // seeded random trees reach 100 m, where one f32 ulp is already ~8e-6 m.
        let extent = fx.f64("xpos").iter().chain(fx.f64("site_xpos")).fold(0.0f64, |a, v| a.max(v.abs()));
        let tol = 1e-5 * (extent / 2.0).max(1.0);
        let e = worst(&xpos, fx.f64("xpos"));
        assert!(e < tol, "{name}: xpos off by {e:e} (tolerance {tol:e})");
        let e = worst(&sites, fx.f64("site_xpos"));
        assert!(e < tol, "{name}: site_xpos off by {e:e} (tolerance {tol:e})");
        let e = quat_worst(&xquat, fx.f64("xquat"));
        assert!(e < 1e-5, "{name}: xquat off by {e:e}");
        let mut batch = Batch::new(&g);
        let jac = fkg::jacobian(&mut batch, &gm, &fkg::Inputs { qpos: &q, delta: None, offsets: None }).unwrap();
        batch.submit();
        let e = worst(&jac.read_f32().unwrap(), fx.f64("site_jacp"));
        assert!(e < 1e-4 * (extent / 2.0).max(1.0), "{name}: jacobian off by {e:e}");
    }
}

#[test]
fn gpu_fk_of_scaled_b3d99_at_awkward_batch_sizes() {
    let (_lock, g) = gpu();
    let b = B3d99::get();
    let m = &b.model;
    let fx = Fixture::load("b3d99");
    let gm = fkg::GpuModel::new(&g, m, &b.scale).unwrap();
    for n in [1usize, 7, 257] {
        let q = tile(fx.f64("qpos"), m.nq, n);
        let d = tile(fx.f64("delta"), 14, n);
        let o = tile(fx.f64("offsets"), 3 * m.sites.len(), n);
        let (qt, dt, ot) = (
            Tensor::from_f32(&g, &[n, m.nq], &f32s(&q)).unwrap(),
            Tensor::from_f32(&g, &[n, 14], &f32s(&d)).unwrap(),
            Tensor::from_f32(&g, &[n, m.sites.len(), 3], &f32s(&o)).unwrap(),
        );
        let (xpos, _, sites) = run_fk(&g, &gm, &qt, Some(&dt), Some(&ot));
        let want_x = tile(fx.f64("scaled_xpos"), 3 * m.bodies.len(), n);
        let want_s = tile(fx.f64("scaled_site_xpos"), 3 * m.sites.len(), n);
        let (ex, es) = (worst(&xpos, &want_x), worst(&sites, &want_s));
        assert!(ex < 1e-5 && es < 1e-5, "batch {n}: xpos {ex:e}, sites {es:e}");
    }
}

#[test]
fn sites_only_fk_matches_mujoco_and_the_full_kernel_at_awkward_batch_sizes() {
    let (_lock, g) = gpu();
    let b = B3d99::get();
    let m = &b.model;
    let fx = Fixture::load("b3d99");
    let gm = fkg::GpuModel::new(&g, m, &b.scale).unwrap();
    for n in [1usize, 7, 257, 1029] {
        let q = tile(fx.f64("qpos"), m.nq, n);
        let d = tile(fx.f64("delta"), 14, n);
        let o = tile(fx.f64("offsets"), 3 * m.sites.len(), n);
        let (qt, dt, ot) = (
            Tensor::from_f32(&g, &[n, m.nq], &f32s(&q)).unwrap(),
            Tensor::from_f32(&g, &[n, 14], &f32s(&d)).unwrap(),
            Tensor::from_f32(&g, &[n, m.sites.len(), 3], &f32s(&o)).unwrap(),
        );
        let mut batch = Batch::new(&g);
        let inp = fkg::Inputs { qpos: &qt, delta: Some(&dt), offsets: Some(&ot) };
        let sites = fkg::forward_sites(&mut batch, &gm, &inp).unwrap();
        batch.submit();
        assert_eq!(sites.shape(), &[n, m.sites.len(), 3]);
        let got = sites.read_f32().unwrap();
        let want = tile(fx.f64("scaled_site_xpos"), 3 * m.sites.len(), n);
        let e = worst(&got, &want);
        assert!(e < 1e-5, "batch {n}: sites off MuJoCo by {e:e}");
        // The same f32 arithmetic as the full kernel: equal to the last bit.
        let (_, _, full) = run_fk(&g, &gm, &qt, Some(&dt), Some(&ot));
        assert_eq!(got, full, "batch {n}: sites-only and full FK differ");
    }
    // Models with an odd site count take the full kernel's sites.
    for (name, m) in common::models() {
        let fx = Fixture::load(&name);
        let n = fx.poses();
        let gm = fkg::GpuModel::new(&g, &m, &ScaleMatrix::none(m.bodies.len())).unwrap();
        let q = Tensor::from_f32(&g, &[n, m.nq], &f32s(fx.f64("qpos"))).unwrap();
        let mut batch = Batch::new(&g);
        let sites = fkg::forward_sites(&mut batch, &gm, &fkg::Inputs { qpos: &q, delta: None, offsets: None }).unwrap();
        batch.submit();
        let extent = fx.f64("site_xpos").iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let e = worst(&sites.read_f32().unwrap(), fx.f64("site_xpos"));
        assert!(e < 1e-5 * (extent / 2.0).max(1.0), "{name} ({} sites): sites off by {e:e}", m.sites.len());
    }
}

#[test]
fn batches_larger_than_a_binding_are_split_over_dispatches() {
    let opts = b3d_engine::GpuOptions { max_binding: Some(256 * 1024), ..Default::default() }.with_env();
    let _lock = gpu().0;
    let g = Gpu::new(opts).unwrap();
    let b = B3d99::get();
    let m = &b.model;
    let fx = Fixture::load("b3d99");
    let gm = fkg::GpuModel::new(&g, m, &b.scale).unwrap();
    // 102 sites × 3 × 4 B = 1224 B per pose: 256 KiB holds 214 poses, so 500 take 3 dispatches.
    let n = 500;
    let q = tile(fx.f64("qpos"), m.nq, n);
    let d = tile(fx.f64("delta"), 14, n);
    let qt = Tensor::from_f32(&g, &[n, m.nq], &f32s(&q)).unwrap();
    let dt = Tensor::from_f32(&g, &[n, 14], &f32s(&d)).unwrap();
    let (_, _, sites) = run_fk(&g, &gm, &qt, Some(&dt), None);
    for i in [0, 213, 214, 428, 499] {
        let scales = b.scale.body_scales(&d[i * 14..(i + 1) * 14]).unwrap();
        let cpu =
            fk::forward(m, &q[i * m.nq..(i + 1) * m.nq], &Params { scales: Some(&scales), offsets: None }).unwrap();
        let w = 3 * m.sites.len();
        let e = worst(&sites[i * w..(i + 1) * w], &flat3(&cpu.site_xpos));
        assert!(e < 1e-5, "pose {i}: {e:e}");
    }
    // A Jacobian is 115 KB per pose: two poses per dispatch.
    let n = 5;
    let qt = qt.narrow(0, n).unwrap();
    let dt = dt.narrow(0, n).unwrap();
    let mut batch = Batch::new(&g);
    let jac = fkg::jacobian(&mut batch, &gm, &fkg::Inputs { qpos: &qt, delta: Some(&dt), offsets: None }).unwrap();
    batch.submit();
    let jac = jac.read_f32().unwrap();
    let i = 4;
    let scales = b.scale.body_scales(&d[i * 14..(i + 1) * 14]).unwrap();
    let cpu = fk::forward(m, &q[i * m.nq..(i + 1) * m.nq], &Params { scales: Some(&scales), offsets: None }).unwrap();
    let per = 3 * m.nv;
    for s in [0, 50, 101] {
        let at = (i * m.sites.len() + s) * per;
        let e = worst(&jac[at..at + per], &fk::jac_site(m, &cpu, s));
        assert!(e < 1e-4, "site {s}: {e:e}");
    }
}

#[test]
fn gpu_vjp_matches_the_cpu_reference() {
    let (_lock, g) = gpu();
    let b = B3d99::get();
    let fx = Fixture::load("b3d99");
    let mut cases: Vec<(String, b3d_ik::mjcf::Model, ScaleMatrix)> =
        vec![("b3d99".into(), b.model.clone(), b.scale.clone())];
    for (name, m) in common::models().into_iter().filter(|(n, _)| n == "joints" || n == "random_7") {
        let nb = m.bodies.len();
        // Two made-up groups so the δ path runs on these models too.
        let entries: Vec<(usize, usize)> = (1..nb).map(|b| (b, b % 2)).collect();
        let sm = ScaleMatrix::new(nb, vec!["odd".into(), "even".into()], &entries).unwrap();
        cases.push((name, m, sm));
    }
    let mut rng = b3d_engine::testing::Rng::new(7);
    for (name, m, sm) in cases {
        let other = (name != "b3d99").then(|| Fixture::load(&name));
        let fxm = other.as_ref().unwrap_or(&fx);
        let (nb, ns, ng) = (m.bodies.len(), m.sites.len(), sm.ngroups());
        let n = 7;
        let q = tile(fxm.f64("qpos"), m.nq, n);
        let d: Vec<f64> = rng.vec(n * ng, -0.1, 0.1).iter().map(|&x| x as f64).collect();
        let o: Vec<f64> = rng.vec(n * ns * 3, -0.01, 0.01).iter().map(|&x| x as f64).collect();
        let gs: Vec<f64> = rng.vec(n * ns * 3, -1.0, 1.0).iter().map(|&x| x as f64).collect();
        let gx: Vec<f64> = rng.vec(n * nb * 3, -1.0, 1.0).iter().map(|&x| x as f64).collect();
        let gm = fkg::GpuModel::new(&g, &m, &sm).unwrap();
        let t = |shape: &[usize], v: &[f64]| Tensor::from_f32(&g, shape, &f32s(v)).unwrap();
        let (qt, dt, ot) = (t(&[n, m.nq], &q), t(&[n, ng], &d), t(&[n, ns, 3], &o));
        let (gst, gxt) = (t(&[n, ns, 3], &gs), t(&[n, nb, 3], &gx));
        let mut batch = Batch::new(&g);
        let packed =
            fkg::vjp(&mut batch, &gm, &fkg::Inputs { qpos: &qt, delta: Some(&dt), offsets: Some(&ot) }, &gst, &gxt)
                .unwrap();
        batch.submit();
        let got = gm.split_grad(&packed.read_f32().unwrap());
        for i in 0..n {
            let dl = &d[i * ng..(i + 1) * ng];
            let scales = sm.body_scales(dl).unwrap();
            let p = Params { scales: Some(&scales), offsets: Some(&o[i * ns * 3..(i + 1) * ns * 3]) };
            let cpu = fk::forward(&m, &q[i * m.nq..(i + 1) * m.nq], &p).unwrap();
            let want = fk::vjp(&m, &cpu, &gs[i * ns * 3..(i + 1) * ns * 3], &gx[i * nb * 3..(i + 1) * nb * 3]).unwrap();
            let wd = sm.group_grad(dl, &want.scales).unwrap();
            let scale = want.qvel.iter().chain(&wd).map(|v| v.abs()).fold(1.0, f64::max);
            let (eq, ed, eo) =
                (worst(&got[i].qvel, &want.qvel), worst(&got[i].delta, &wd), worst(&got[i].offsets, &want.offsets));
            assert!(
                eq < 2e-5 * scale && ed < 2e-5 * scale && eo < 1e-5,
                "{name} pose {i}: qvel {eq:e}, delta {ed:e}, offsets {eo:e} (scale {scale})"
            );
        }
    }
}

#[test]
fn bad_shapes_are_named() {
    let (_lock, g) = gpu();
    let b = B3d99::get();
    let gm = fkg::GpuModel::new(&g, &b.model, &b.scale).unwrap();
    let q = Tensor::from_f32(&g, &[2, 98], &vec![0.0; 196]).unwrap();
    let mut batch = Batch::new(&g);
    let e =
        fkg::forward(&mut batch, &gm, &fkg::Inputs { qpos: &q, delta: None, offsets: None }).err().unwrap().to_string();
    assert!(e.contains("qpos") && e.contains("99"), "{e}");
    let q = Tensor::from_f32(&g, &[2, 99], &[0.0; 198]).unwrap();
    let d = Tensor::from_f32(&g, &[2, 13], &[0.0; 26]).unwrap();
    let e = fkg::forward(&mut batch, &gm, &fkg::Inputs { qpos: &q, delta: Some(&d), offsets: None })
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("delta") && e.contains("14"), "{e}");
}

#[test]
fn a_pose_larger_than_one_binding_is_refused_by_name() {
    let opts = b3d_engine::GpuOptions { max_binding: Some(64 * 1024), ..Default::default() }.with_env();
    let _lock = gpu().0;
    let g = Gpu::new(opts).unwrap();
    let b = B3d99::get();
    let gm = fkg::GpuModel::new(&g, &b.model, &b.scale).unwrap();
    let q = Tensor::from_f32(&g, &[1, 99], &f32s(&b.neutral())).unwrap();
    let mut batch = Batch::new(&g);
    let e = fkg::jacobian(&mut batch, &gm, &fkg::Inputs { qpos: &q, delta: None, offsets: None })
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("jacobian") && e.contains("115056") && e.contains("65536"), "{e}");
}
