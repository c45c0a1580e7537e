//! Orientation syntaxes of MJCF (`quat`, `axisangle`, `euler`, `xyaxes`, `zaxis`) to unit
//! quaternions (w, x, y, z), following MuJoCo's compiler (`mjs_resolveOrientation`,
//! `mjuu_frame2quat`, `mjuu_z2quat`) so compiled values agree to rounding.

/// Quaternion in MuJoCo's and B3D-99's order (w, x, y, z); every `*_wxyz` helper takes this one.
/// MHR's rig uses (x, y, z, w) (`b3d_model::mhr::cpu::QuatXyzw`); convert only through
/// [`wxyz_from_xyzw`] / [`xyzw_from_wxyz`] (docs/conventions.md).
pub type QuatWxyz = [f64; 4];

/// The same rotation from (x, y, z, w) order: the one boundary where MHR-side quaternions enter.
pub fn wxyz_from_xyzw(q: [f64; 4]) -> QuatWxyz {
    [q[3], q[0], q[1], q[2]]
}

/// The same rotation in (x, y, z, w) order: the one boundary where B3D-99 quaternions leave.
pub fn xyzw_from_wxyz(q: &QuatWxyz) -> [f64; 4] {
    [q[1], q[2], q[3], q[0]]
}
/// 3-vector.
pub type Vec3 = [f64; 3];

/// Identity quaternion.
pub const IDENTITY: QuatWxyz = [1.0, 0.0, 0.0, 0.0];

/// Hamilton product `a ⊗ b` (apply `b` first, then `a`, to vectors).
pub fn quat_mul_wxyz(a: &QuatWxyz, b: &QuatWxyz) -> QuatWxyz {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Rotates `v` by the unit quaternion `q`.
pub fn quat_rotate_wxyz(q: &QuatWxyz, v: &Vec3) -> Vec3 {
    let p = quat_mul_wxyz(&quat_mul_wxyz(q, &[0.0, v[0], v[1], v[2]]), &[q[0], -q[1], -q[2], -q[3]]);
    [p[1], p[2], p[3]]
}

/// Euclidean norm of a slice.
pub fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `v` divided by its largest magnitude when its norm overflows (components near 1e154 and
/// up), so a huge but finite direction still normalises; `v` unchanged otherwise, keeping the
/// results bit for bit what MuJoCo computes for ordinary input. `None` if a component is not
/// finite.
fn rescaled<const N: usize>(v: &[f64; N]) -> Option<[f64; N]> {
    if !v.iter().all(|x| x.is_finite()) {
        return None;
    }
    if norm(v).is_finite() {
        return Some(*v);
    }
    let m = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    Some(v.map(|x| x / m))
}

/// Normalises a quaternion; `None` when it is (numerically) zero or not finite.
pub fn normalize_quat_wxyz(q: &QuatWxyz) -> Option<QuatWxyz> {
    let q = &rescaled(q)?;
    let n = norm(q);
    // MuJoCo's mjEPS: anything smaller cannot be a rotation the author meant.
    if n < 1e-14 || !n.is_finite() {
        return None;
    }
    Some([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

/// Normalises a 3-vector; `None` when it is (numerically) zero or not finite.
pub fn normalize_vec(v: &Vec3) -> Option<Vec3> {
    let v = &rescaled(v)?;
    let n = norm(v);
    if n < 1e-14 || !n.is_finite() {
        return None;
    }
    Some([v[0] / n, v[1] / n, v[2] / n])
}

fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Rotation by `angle` radians about the unit vector `axis`.
pub fn axis_angle(axis: &Vec3, angle: f64) -> QuatWxyz {
    let (s, c) = (0.5 * angle).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

/// Why an orientation could not be converted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OrientError {
    /// A quaternion or axis of (near) zero length.
    ZeroLength(&'static str),
    /// `xyaxes` with parallel (or zero) axes.
    Degenerate,
    /// An `eulerseq` that is not three of `xyzXYZ`.
    BadSequence,
}

/// `axisangle` (angle already in radians) → quaternion.
pub fn from_axisangle(axis: &Vec3, angle: f64) -> Result<QuatWxyz, OrientError> {
    let a = normalize_vec(axis).ok_or(OrientError::ZeroLength("axisangle axis"))?;
    Ok(axis_angle(&a, angle))
}

/// Checks an `eulerseq` value: three letters of `xyzXYZ`.
pub fn check_eulerseq(seq: &str) -> Result<[u8; 3], OrientError> {
    let b = seq.as_bytes();
    if b.len() != 3 || !b.iter().all(|c| b"xyzXYZ".contains(c)) {
        return Err(OrientError::BadSequence);
    }
    Ok([b[0], b[1], b[2]])
}

/// `euler` (angles already in radians) → quaternion. Lower-case letters rotate about the
/// moving (already rotated) axes, i.e. right-multiply; upper-case about the fixed axes,
/// i.e. left-multiply — MuJoCo's documented convention.
pub fn from_euler(angles: &Vec3, seq: &[u8; 3]) -> QuatWxyz {
    let mut q = IDENTITY;
    for (angle, &c) in angles.iter().zip(seq) {
        let axis = match c.to_ascii_lowercase() {
            b'x' => [1.0, 0.0, 0.0],
            b'y' => [0.0, 1.0, 0.0],
            _ => [0.0, 0.0, 1.0],
        };
        let r = axis_angle(&axis, *angle);
        q = if c.is_ascii_lowercase() { quat_mul_wxyz(&q, &r) } else { quat_mul_wxyz(&r, &q) };
    }
    q
}

/// `xyaxes` → quaternion: x normalised, y made orthogonal to x, z = x × y.
pub fn from_xyaxes(v: &[f64; 6]) -> Result<QuatWxyz, OrientError> {
    let x = normalize_vec(&[v[0], v[1], v[2]]).ok_or(OrientError::Degenerate)?;
    let y0 = [v[3], v[4], v[5]];
    let d = x[0] * y0[0] + x[1] * y0[1] + x[2] * y0[2];
    let y = normalize_vec(&[y0[0] - d * x[0], y0[1] - d * x[1], y0[2] - d * x[2]]).ok_or(OrientError::Degenerate)?;
    let z = cross(&x, &y);
    Ok(frame_to_quat(&x, &y, &z))
}

/// `zaxis` → quaternion: the minimal rotation taking +z onto the given direction.
pub fn from_zaxis(v: &Vec3) -> Result<QuatWxyz, OrientError> {
    let z = normalize_vec(v).ok_or(OrientError::ZeroLength("zaxis"))?;
    let mut a = cross(&[0.0, 0.0, 1.0], &z);
    let s = norm(&a);
    if s < 1e-10 {
        // Parallel or antiparallel to +z: any perpendicular axis works; MuJoCo takes x.
        a = [1.0, 0.0, 0.0];
    } else {
        a = [a[0] / s, a[1] / s, a[2] / s];
    }
    Ok(axis_angle(&a, s.atan2(z[2])))
}

/// Rotation matrix given by its columns → quaternion, with MuJoCo's branch choice so the
/// sign of the result matches the reference compiler.
pub fn frame_to_quat(x: &Vec3, y: &Vec3, z: &Vec3) -> QuatWxyz {
    let m = [x, y, z]; // m[column][row]
    let mut q = [0.0; 4];
    if m[0][0] + m[1][1] + m[2][2] > 0.0 {
        q[0] = 0.5 * (1.0 + m[0][0] + m[1][1] + m[2][2]).sqrt();
        q[1] = 0.25 * (m[1][2] - m[2][1]) / q[0];
        q[2] = 0.25 * (m[2][0] - m[0][2]) / q[0];
        q[3] = 0.25 * (m[0][1] - m[1][0]) / q[0];
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        q[1] = 0.5 * (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt();
        q[0] = 0.25 * (m[1][2] - m[2][1]) / q[1];
        q[2] = 0.25 * (m[1][0] + m[0][1]) / q[1];
        q[3] = 0.25 * (m[2][0] + m[0][2]) / q[1];
    } else if m[1][1] > m[2][2] {
        q[2] = 0.5 * (1.0 - m[0][0] + m[1][1] - m[2][2]).sqrt();
        q[0] = 0.25 * (m[2][0] - m[0][2]) / q[2];
        q[1] = 0.25 * (m[1][0] + m[0][1]) / q[2];
        q[3] = 0.25 * (m[2][1] + m[1][2]) / q[2];
    } else {
        q[3] = 0.5 * (1.0 - m[0][0] - m[1][1] + m[2][2]).sqrt();
        q[0] = 0.25 * (m[0][1] - m[1][0]) / q[3];
        q[1] = 0.25 * (m[2][0] + m[0][2]) / q[3];
        q[2] = 0.25 * (m[2][1] + m[1][2]) / q[3];
    }
    normalize_quat_wxyz(&q).unwrap_or(IDENTITY)
}

#[cfg(test)]
mod tests {

    #[test]
    fn order_conversions_round_trip_and_keep_the_rotation() {
        let q = normalize_quat_wxyz(&[0.8, -0.1, 0.5, 0.3]).unwrap();
        let x = xyzw_from_wxyz(&q);
        assert_eq!(x, [q[1], q[2], q[3], q[0]]);
        assert_eq!(wxyz_from_xyzw(x), q);
        // Rotating with the xyzw vector part and scalar last gives what the wxyz helper gives.
        let v = [0.3, -1.0, 2.0];
        let (u, w) = ([x[0], x[1], x[2]], x[3]);
        let t = cross(&u, &v).map(|c| 2.0 * c);
        let ut = cross(&u, &t);
        let by_xyzw = [v[0] + w * t[0] + ut[0], v[1] + w * t[1] + ut[1], v[2] + w * t[2] + ut[2]];
        let by_wxyz = quat_rotate_wxyz(&q, &v);
        for k in 0..3 {
            assert!((by_xyzw[k] - by_wxyz[k]).abs() < 1e-12, "{by_xyzw:?} vs {by_wxyz:?}");
        }
    }
    use super::*;

    fn close(a: &[f64], b: &[f64]) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-12, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn euler_intrinsic_vs_extrinsic() {
        let h = std::f64::consts::FRAC_PI_2;
        let x90 = axis_angle(&[1.0, 0.0, 0.0], h);
        let z90 = axis_angle(&[0.0, 0.0, 1.0], h);
        // Intrinsic x then z: q = qx ⊗ qz; extrinsic X then Z: q = qz ⊗ qx.
        close(&from_euler(&[h, 0.0, h], b"xyz"), &quat_mul_wxyz(&x90, &z90));
        close(&from_euler(&[h, 0.0, h], b"XYZ"), &quat_mul_wxyz(&z90, &x90));
    }

    #[test]
    fn frame_branches_roundtrip() {
        for q in [[0.1, 0.9, 0.3, -0.2], [0.1, 0.2, 0.95, 0.1], [0.05, 0.1, 0.2, 0.97], [0.9, 0.1, 0.2, 0.3]] {
            let q = normalize_quat_wxyz(&q).unwrap();
            let x = quat_rotate_wxyz(&q, &[1.0, 0.0, 0.0]);
            let y = quat_rotate_wxyz(&q, &[0.0, 1.0, 0.0]);
            let z = quat_rotate_wxyz(&q, &[0.0, 0.0, 1.0]);
            let r = frame_to_quat(&x, &y, &z);
            let s = if r[0] * q[0] + r[1] * q[1] + r[2] * q[2] + r[3] * q[3] < 0.0 { -1.0 } else { 1.0 };
            close(&r.map(|v| v * s), &q);
        }
    }
}
