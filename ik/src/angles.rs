//! Named clinical angles of B3D-99 from a qpos (docs/conventions.md#clinical-angles), in radians.
//!
//! Hinges read directly. Ball joints are decomposed from their quaternion (the child relative
//! to the parent, both frames OpenSim-style: +X anterior, +Y up, +Z right); left-side joints are
//! first mirrored through the sagittal plane (quaternion (w, x, y, z) → (w, −x, −y, z)), so one
//! sign convention serves both sides.
//!
//! | angle | sequence | + means |
//! |---|---|---|
//! | `hip_flexion`, `hip_adduction`, `hip_rotation` | Cardan Z→X→Y (intrinsic) of the femur in the pelvis | flexion, adduction, internal rotation |
//! | `knee_flexion` | hinge `knee_angle` (about −Z) | flexion |
//! | `ankle_dorsiflexion` | hinge `ankle_angle` | dorsiflexion (− plantarflexion) |
//! | `subtalar_inversion` | hinge `subtalar_angle` | inversion |
//! | `shoulder_elevation_plane`, `shoulder_elevation`, `shoulder_rotation` | ISB-style Y→X→Y of the humerus in the thorax | plane 0° = abduction in the frontal plane, 90° = forward flexion; elevation ≥ 0 = arm raised; internal rotation |
//! | `arm_flex`, `arm_add`, `arm_rot` | Cardan Z→X→Y of the humerus in the thorax (OpenSim Rajagopal-style) | flexion, adduction, internal rotation |
//! | `elbow_flexion` | hinge `elbow_flex` | flexion |
//! | `pro_sup` | hinge | pronation from the supinated anatomical position |
//! | `wrist_flexion`, `wrist_deviation` | hinges | palmar flexion, ulnar deviation |
//! | `pelvis_tilt`, `pelvis_list`, `pelvis_rotation` | Cardan Z→X→Y of the pelvis in a Y-up lab frame (world Z up turned to Y) | posterior tilt, list to the right (right side down), rotation to the left |
//! | `lumbar_extension`, `lumbar_bending`, `lumbar_rotation` | sums over the five lumbar levels | extension, bending to the right, rotation to the left |
//! | `neck_extension`, `neck_bending`, `neck_rotation` | hinges | extension, bending to the right, rotation to the left |
//!
//! Per-side angles carry the `_r` / `_l` suffix.

use crate::b3d99::B3d99;
use crate::fk::FkError;
use crate::mjcf::orient::QuatWxyz;

/// Cardan angles (a, b, c) of R = Rz(a)·Rx(b)·Ry(c), with b in [−π/2, π/2].
pub fn cardan_zxy(q: &QuatWxyz) -> [f64; 3] {
    let r = crate::fk::cpu::mat_of(q);
    let b = r[7].clamp(-1.0, 1.0).asin();
    if b.cos() < 1e-9 {
        // Gimbal lock: only a ± c is defined; put it all in a.
        return [r[3].atan2(r[0]), b, 0.0];
    }
    [(-r[1]).atan2(r[4]), b, (-r[6]).atan2(r[8])]
}

/// ISB-style angles (plane, elevation, axial) of R = Ry(plane)·Rx(−elevation)·Ry(axial), with
/// elevation in [0, π] (the branch on which a raised arm has positive elevation).
pub fn isb_yxy(q: &QuatWxyz) -> [f64; 3] {
    let r = crate::fk::cpu::mat_of(q);
    let elevation = r[4].clamp(-1.0, 1.0).acos();
    if elevation.sin() < 1e-9 {
        // Arm along the trunk: the plane is undefined; report the whole twist as rotation.
        return [0.0, elevation, r[2].atan2(r[0])];
    }
    [(-r[1]).atan2(-r[7]), elevation, (-r[3]).atan2(r[5])]
}

/// Mirror a left-side joint rotation into the right side's convention.
pub fn mirror(q: &QuatWxyz) -> QuatWxyz {
    [q[0], -q[1], -q[2], q[3]]
}

/// Names of the angles [`clinical_angles`] returns, in order.
pub fn names() -> Vec<String> {
    let mut v = Vec::new();
    for side in ["r", "l"] {
        for n in [
            "hip_flexion",
            "hip_adduction",
            "hip_rotation",
            "knee_flexion",
            "ankle_dorsiflexion",
            "subtalar_inversion",
            "shoulder_elevation_plane",
            "shoulder_elevation",
            "shoulder_rotation",
            "arm_flex",
            "arm_add",
            "arm_rot",
            "elbow_flexion",
            "pro_sup",
            "wrist_flexion",
            "wrist_deviation",
        ] {
            v.push(format!("{n}_{side}"));
        }
    }
    for n in [
        "pelvis_tilt",
        "pelvis_list",
        "pelvis_rotation",
        "lumbar_extension",
        "lumbar_bending",
        "lumbar_rotation",
        "neck_extension",
        "neck_bending",
        "neck_rotation",
    ] {
        v.push(n.to_string());
    }
    v
}

fn quat_at(qpos: &[f64], a: usize) -> QuatWxyz {
    let q = [qpos[a], qpos[a + 1], qpos[a + 2], qpos[a + 3]];
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n < 1e-14 {
        [1.0, 0.0, 0.0, 0.0]
    } else {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    }
}

/// The named clinical angles (radians) of a B3D-99 pose, in the order of [`names`].
pub fn clinical_angles(b: &B3d99, qpos: &[f64]) -> Result<Vec<f64>, FkError> {
    let m = &b.model;
    if qpos.len() != m.nq {
        return Err(FkError::Length { what: "qpos", expected: m.nq, got: qpos.len() });
    }
    if let Some(index) = qpos.iter().position(|v| !v.is_finite()) {
        let j = m.joints.iter().rposition(|j| j.qpos_adr <= index).unwrap_or(0);
        return Err(FkError::NotFinite { index, joint: crate::fk::joint_label(m, j), value: qpos[index] });
    }
    let adr = |joint: &str| -> Result<usize, FkError> {
        b.qpos_of(joint).ok_or(FkError::Length { what: "B3D-99 joint table", expected: 1, got: 0 })
    };
    let mut out = Vec::with_capacity(names().len());
    for (side, right) in [("r", true), ("l", false)] {
        let ball = |name: &str| -> Result<QuatWxyz, FkError> {
            let q = quat_at(qpos, adr(&format!("{name}_{side}"))?);
            Ok(if right { q } else { mirror(&q) })
        };
        let hinge = |name: &str| -> Result<f64, FkError> { Ok(qpos[adr(&format!("{name}_{side}"))?]) };
        out.extend(cardan_zxy(&ball("hip")?));
        out.push(hinge("knee_angle")?);
        out.push(hinge("ankle_angle")?);
        out.push(hinge("subtalar_angle")?);
        let shoulder = ball("shoulder")?;
        out.extend(isb_yxy(&shoulder));
        out.extend(cardan_zxy(&shoulder));
        out.push(hinge("elbow_flex")?);
        out.push(hinge("pro_sup")?);
        out.push(hinge("wrist_flex")?);
        out.push(hinge("wrist_dev")?);
    }
    // Pelvis relative to the Y-up lab frame the model's neutral pose is built in.
    let root = quat_at(qpos, adr("root")? + 3);
    let neutral = quat_at(&m.qpos0, adr("root")? + 3);
    let lab = crate::mjcf::orient::quat_mul_wxyz(&[neutral[0], -neutral[1], -neutral[2], -neutral[3]], &root);
    out.extend(cardan_zxy(&lab));
    for dof in ["extension", "bending", "rotation"] {
        let mut sum = 0.0;
        for level in crate::b3d99::table::LUMBAR_LEVELS {
            sum += qpos[adr(&format!("{level}_{dof}"))?];
        }
        out.push(sum);
    }
    for n in ["neck_extension", "neck_bending", "neck_rotation"] {
        out.push(qpos[adr(n)?]);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mjcf::orient::{axis_angle, quat_mul_wxyz};

    fn zxy(a: f64, b: f64, c: f64) -> QuatWxyz {
        quat_mul_wxyz(
            &quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], a), &axis_angle(&[1.0, 0.0, 0.0], b)),
            &axis_angle(&[0.0, 1.0, 0.0], c),
        )
    }

    #[test]
    fn cardan_round_trip() {
        for (a, b, c) in [(0.3, -0.2, 0.5), (-1.2, 0.7, -2.0), (2.5, 1.2, 0.1)] {
            let got = cardan_zxy(&zxy(a, b, c));
            for (g, w) in got.iter().zip([a, b, c]) {
                assert!((g - w).abs() < 1e-12, "{got:?} vs {:?}", (a, b, c));
            }
        }
    }

    #[test]
    fn isb_round_trip_and_meaning() {
        let y = [0.0, 1.0, 0.0];
        let x = [1.0, 0.0, 0.0];
        for (p, e, r) in [(0.4, 1.0, -0.3), (std::f64::consts::FRAC_PI_2, 0.5, 0.2), (-0.7, 2.5, 1.0)] {
            let q = quat_mul_wxyz(&quat_mul_wxyz(&axis_angle(&y, p), &axis_angle(&x, -e)), &axis_angle(&y, r));
            let got = isb_yxy(&q);
            for (g, w) in got.iter().zip([p, e, r]) {
                assert!((g - w).abs() < 1e-12, "{got:?} vs {:?}", (p, e, r));
            }
        }
        // Right arm raised sideways (rotation about −X moves the hand to +Z): plane 0.
        let abd = isb_yxy(&axis_angle(&x, -1.0));
        assert!(abd[0].abs() < 1e-12 && (abd[1] - 1.0).abs() < 1e-12);
        // Forward flexion (about +Z moves the hand anterior): plane 90°, elevation = angle.
        let flex = isb_yxy(&axis_angle(&[0.0, 0.0, 1.0], 1.2));
        assert!((flex[0] - std::f64::consts::FRAC_PI_2).abs() < 1e-12 && (flex[1] - 1.2).abs() < 1e-12, "{flex:?}");
        // Arm down with a twist: all rotation.
        let twist = isb_yxy(&axis_angle(&y, 0.6));
        assert!(twist[1].abs() < 1e-9 && (twist[2] - 0.6).abs() < 1e-9, "{twist:?}");
    }
}
