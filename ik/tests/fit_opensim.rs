//! The OpenSim-named `.mot` columns of a fit ([`b3d_ik::fit::opensim_angles`]) follow OpenSim's
//! joint axes, rotation orders and signs.

use b3d_ik::b3d99::B3d99;
use b3d_ik::fit::{opensim_angles, opensim_names, MotStyle};
use b3d_ik::fk::{self, Params};
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

#[test]
fn opensim_columns_follow_opensims_axes_and_signs() {
    let b = B3d99::get();
    let names = opensim_names();
    let at = |n: &str| names.iter().position(|x| x == n).unwrap();
    let lab_neutral = || {
        let mut q = b.neutral();
        // The neutral pelvis is Z-up; in the OpenSim lab (Y up) it is the identity.
        q[3..7].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
        q
    };
    let style = MotStyle::default();
    let zero = opensim_angles(&lab_neutral(), style).unwrap();
    assert!(zero.iter().all(|v| v.abs() < 1e-12), "{zero:?}");
    // ground_pelvis: tilt about Z, list about X, rotation about Y, in that order.
    let mut q = lab_neutral();
    let r = quat_mul_wxyz(
        &quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], 0.2), &axis_angle(&[1.0, 0.0, 0.0], -0.1)),
        &axis_angle(&[0.0, 1.0, 0.0], 0.3),
    );
    q[3..7].copy_from_slice(&r);
    let a = opensim_angles(&q, style).unwrap();
    for (n, v) in [("pelvis_tilt", 0.2), ("pelvis_list", -0.1), ("pelvis_rotation", 0.3)] {
        assert!((a[at(n)] - v).abs() < 1e-12, "{n}: {}", a[at(n)]);
    }
    // back joint: the torso (thorax) in the pelvis, Z then X then Y, across the lumbar levels.
    let mut q = lab_neutral();
    q[b.qpos_of("l3l4_extension").unwrap()] = 0.1;
    q[b.qpos_of("l5s1_extension").unwrap()] = 0.05;
    q[b.qpos_of("l1l2_bending").unwrap()] = -0.04;
    let a = opensim_angles(&q, style).unwrap();
    assert!(
        (a[at("lumbar_extension")] - 0.15).abs() < 1e-12 && (a[at("lumbar_bending")] + 0.04).abs() < 1e-12,
        "{a:?}"
    );
    // Knee: + flexion by default (Rajagopal), − flexion for gait2392.
    let mut q = lab_neutral();
    q[b.qpos_of("knee_angle_l").unwrap()] = 0.7;
    q[b.qpos_of("elbow_flex_r").unwrap()] = 0.4;
    let a = opensim_angles(&q, style).unwrap();
    let g = opensim_angles(&q, MotStyle { knee_flexion_negative: true, ..MotStyle::default() }).unwrap();
    assert_eq!((a[at("knee_angle_l")], g[at("knee_angle_l")]), (0.7, -0.7));
    assert_eq!(a[at("elbow_flex_r")], 0.4);
    // Hip: flexion is about the pelvis's +Z on both sides; adduction moves the knee medially.
    let mut q = lab_neutral();
    let hip_l = b.qpos_of("hip_l").unwrap();
    let add_l = axis_angle(&[-1.0, 0.0, 0.0], 0.2); // OpenSim's hip_adduction_l axis is −X
    q[hip_l..hip_l + 4].copy_from_slice(&add_l);
    let a = opensim_angles(&q, style).unwrap();
    assert!((a[at("hip_adduction_l")] - 0.2).abs() < 1e-12, "{}", a[at("hip_adduction_l")]);
    let out = fk::forward(&b.model, &q, &Params::default()).unwrap();
    let knee = b.model.body_id("tibia_l").unwrap();
    let z0 = fk::forward(&b.model, &lab_neutral(), &Params::default()).unwrap().xpos[knee][2];
    assert!(out.xpos[knee][2] > z0, "left hip adduction must move the left knee toward +Z (medial)");
}
