//! The two quaternion orders meet at one boundary: MHR's (x, y, z, w) helpers and B3D-99's
//! (w, x, y, z) helpers agree on every rotation and product once converted through
//! `b3d_ik::mjcf::orient::{wxyz_from_xyzw, xyzw_from_wxyz}`.

use b3d_ik::mjcf::orient::{quat_mul_wxyz, quat_rotate_wxyz, wxyz_from_xyzw, xyzw_from_wxyz};
use b3d_model::engine::rng::Rng;
use b3d_model::mhr::cpu::{euler_xyz_to_quat_xyzw, quat_mul_xyzw, quat_normalize_xyzw, quat_rotate_xyzw};

fn random_xyzw(rng: &mut Rng) -> [f64; 4] {
    quat_normalize_xyzw([0; 4].map(|_| rng.uniform_f64(-1.0, 1.0)))
}

#[test]
fn mhr_and_b3d99_quaternion_helpers_agree_through_the_boundary() {
    let mut rng = Rng::new(11);
    for _ in 0..100 {
        let (a, b) = (random_xyzw(&mut rng), random_xyzw(&mut rng));
        let v = [0; 3].map(|_| rng.uniform_f64(-2.0, 2.0));
        let r_mhr = quat_rotate_xyzw(a, v);
        let r_b3d = quat_rotate_wxyz(&wxyz_from_xyzw(a), &v);
        let p_mhr = quat_mul_xyzw(a, b);
        let p_b3d = xyzw_from_wxyz(&quat_mul_wxyz(&wxyz_from_xyzw(a), &wxyz_from_xyzw(b)));
        for k in 0..3 {
            assert!((r_mhr[k] - r_b3d[k]).abs() < 1e-12, "rotation {r_mhr:?} vs {r_b3d:?}");
        }
        for k in 0..4 {
            assert!((p_mhr[k] - p_b3d[k]).abs() < 1e-12, "product {p_mhr:?} vs {p_b3d:?}");
        }
    }
}

#[test]
fn reading_an_xyzw_quaternion_as_wxyz_is_a_different_rotation() {
    // Why the orders carry names: Rz(90°)·… read in the wrong order is not a small error.
    let q = euler_xyz_to_quat_xyzw([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
    let right = quat_rotate_wxyz(&wxyz_from_xyzw(q), &[1.0, 0.0, 0.0]);
    let wrong = quat_rotate_wxyz(&q, &[1.0, 0.0, 0.0]);
    assert!((right[1] - 1.0).abs() < 1e-12, "{right:?}");
    assert!((wrong[1] - 1.0).abs() > 0.5, "{wrong:?}");
}
