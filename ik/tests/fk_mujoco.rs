//! CPU f64 FK and site Jacobians against MuJoCo 4.0.1 (tools/fixtures/mujoco_fk.py) on B3D-99
//! and every hand-written and random test model.

mod common;

use b3d_ik::fk::{self, Params};
use common::{flat3, max_diff, Fixture};

#[test]
fn fk_and_jacobians_match_mujoco_on_every_model() {
    let models = common::models();
    assert!(models.len() >= 10, "expected the B3D-99 and test-model fixtures");
    for (name, m) in models {
        let fx = Fixture::load(&name);
        for i in 0..fx.poses() {
            let q = fx.row("qpos", i);
            let out = fk::forward(&m, q, &Params::default()).unwrap();
            let ex = max_diff(&flat3(&out.xpos), fx.row("xpos", i));
            assert!(ex < 1e-10, "{name} pose {i}: xpos off by {ex:e}");
            let es = max_diff(&flat3(&out.site_xpos), fx.row("site_xpos", i));
            assert!(es < 1e-10, "{name} pose {i}: site_xpos off by {es:e}");
            let want = fx.row("xquat", i);
            for b in 0..m.bodies.len() {
                let (got, w) = (&out.xquat[b], &want[4 * b..4 * b + 4]);
                let sign = if got.iter().zip(w).map(|(a, b)| a * b).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
                let e = (0..4).map(|k| (sign * got[k] - w[k]).abs()).fold(0.0, f64::max);
                assert!(e < 1e-10, "{name} pose {i} body {b}: xquat off by {e:e}");
            }
            let jac = fx.row("site_jacp", i);
            let w = 3 * m.nv;
            for s in 0..m.sites.len() {
                let e = max_diff(&fk::jac_site(&m, &out, s), &jac[s * w..(s + 1) * w]);
                // The fixture stores Jacobians in f32 (entries up to a few metres).
                assert!(e < 1e-5, "{name} pose {i} site {s}: jacobian off by {e:e}");
            }
        }
    }
}

#[test]
fn scaled_b3d99_matches_mujoco_with_scaled_model_arrays() {
    let b = b3d_ik::b3d99::B3d99::get();
    let fx = Fixture::load("b3d99");
    let (shape, want_m) = fx.get("group_matrix");
    assert_eq!(shape, &[b.model.bodies.len(), 14]);
    assert_eq!(&b.scale.dense(), want_m, "group table differs from the one re-derived from body names");
    for i in 0..fx.poses() {
        let scales = b.scale.body_scales(fx.row("delta", i)).unwrap();
        let p = Params { scales: Some(&scales), offsets: Some(fx.row("offsets", i)) };
        let out = fk::forward(&b.model, fx.row("qpos", i), &p).unwrap();
        let ex = max_diff(&flat3(&out.xpos), fx.row("scaled_xpos", i));
        let es = max_diff(&flat3(&out.site_xpos), fx.row("scaled_site_xpos", i));
        assert!(ex < 1e-10 && es < 1e-10, "pose {i}: xpos {ex:e}, site_xpos {es:e}");
    }
}
