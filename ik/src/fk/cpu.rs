//! The f64 CPU reference: FK, site/point Jacobians (MuJoCo `mj_jacSite` convention), the
//! Jacobian of sites with respect to body scales and offsets, and the reverse-mode VJP.

use super::{joint_label, FkError};
use crate::mjcf::orient::{axis_angle, quat_mul_wxyz, QuatWxyz, Vec3};
use crate::mjcf::{JointType, Model};

/// Optional per-pose model parameters.
#[derive(Debug, Clone, Copy, Default)]
pub struct Params<'a> {
    /// Per-body isotropic scales (nbody, world included); `None` = all 1.
    pub scales: Option<&'a [f64]>,
    /// Marker offsets (nsite × 3, body frame, metres, added after scaling); `None` = 0.
    pub offsets: Option<&'a [f64]>,
}

/// FK result of one pose, in MuJoCo's body, site and DOF order.
#[derive(Debug, Clone, PartialEq)]
pub struct Fk {
    /// Body origins (world), `xpos`.
    pub xpos: Vec<Vec3>,
    /// Body orientations (w, x, y, z), `xquat`.
    pub xquat: Vec<QuatWxyz>,
    /// Body rotation matrices, row-major, `xmat`.
    pub xmat: Vec<[f64; 9]>,
    /// Site positions (world), `site_xpos`.
    pub site_xpos: Vec<Vec3>,
    /// World axis of each velocity DOF (free translations: world unit vectors).
    pub dof_axis: Vec<Vec3>,
    /// World anchor of each DOF's joint.
    pub dof_anchor: Vec<Vec3>,
    /// Whether the DOF rotates (hinge, ball, free rotation) or translates.
    pub dof_rot: Vec<bool>,
    /// Body of each DOF.
    pub dof_body: Vec<usize>,
}

/// Gradients of a scalar loss through FK (reverse mode).
#[derive(Debug, Clone, PartialEq)]
pub struct FkGrad {
    /// ∂L/∂q in the tangent space (nv; free: world linear, body angular; ball: body angular).
    pub qvel: Vec<f64>,
    /// ∂L/∂s_b per body scale.
    pub scales: Vec<f64>,
    /// ∂L/∂offsets (nsite × 3).
    pub offsets: Vec<f64>,
}

/// Row-major rotation matrix of a unit quaternion (w, x, y, z).
pub fn mat_of(q: &QuatWxyz) -> [f64; 9] {
    let [w, x, y, z] = *q;
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

pub(crate) fn mat_vec(m: &[f64; 9], v: &Vec3) -> Vec3 {
    [
        m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
        m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
        m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
    ]
}

pub(crate) fn mat_t_vec(m: &[f64; 9], v: &Vec3) -> Vec3 {
    [
        m[0] * v[0] + m[3] * v[1] + m[6] * v[2],
        m[1] * v[0] + m[4] * v[1] + m[7] * v[2],
        m[2] * v[0] + m[5] * v[1] + m[8] * v[2],
    ]
}

pub(crate) fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

pub(crate) fn dot(a: &Vec3, b: &Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn add(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn mul(a: &Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn unit_quat(q: &[f64], index: usize, m: &Model, j: usize) -> Result<QuatWxyz, FkError> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n < super::MIN_QUAT_NORM {
        return Err(FkError::ZeroQuat { index, joint: joint_label(m, j) });
    }
    Ok([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

fn check_params(m: &Model, qpos: &[f64], p: &Params) -> Result<(), FkError> {
    super::check_qpos(m, qpos)?;
    let checks = [("scales", p.scales, m.bodies.len()), ("offsets", p.offsets, 3 * m.sites.len())];
    for (what, v, n) in checks {
        if let Some(v) = v {
            if v.len() != n {
                return Err(FkError::Length { what, expected: n, got: v.len() });
            }
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(FkError::BadParam { what, index, value: v[index] });
            }
        }
    }
    Ok(())
}

/// FK of one pose (MuJoCo `mj_kinematics`, with scales and offsets as in docs/b3d99.md#scale-groups).
pub fn forward(m: &Model, qpos: &[f64], p: &Params) -> Result<Fk, FkError> {
    check_params(m, qpos, p)?;
    let nb = m.bodies.len();
    let scale = |b: usize| p.scales.map_or(1.0, |s| s[b]);
    let mut fk = Fk {
        xpos: vec![[0.0; 3]; nb],
        xquat: vec![[1.0, 0.0, 0.0, 0.0]; nb],
        xmat: vec![mat_of(&[1.0, 0.0, 0.0, 0.0]); nb],
        site_xpos: vec![[0.0; 3]; m.sites.len()],
        dof_axis: vec![[0.0; 3]; m.nv],
        dof_anchor: vec![[0.0; 3]; m.nv],
        dof_rot: vec![false; m.nv],
        dof_body: vec![0; m.nv],
    };
    for b in 1..nb {
        let body = &m.bodies[b];
        let first = body.jnt_adr;
        let joints = &m.joints[first..first + body.jnt_num];
        let (mut pos, mut quat);
        let mut ball_dofs = Vec::new();
        if joints.len() == 1 && joints[0].kind == JointType::Free {
            let a = joints[0].qpos_adr;
            pos = [qpos[a], qpos[a + 1], qpos[a + 2]];
            quat = unit_quat(&qpos[a + 3..a + 7], a + 3, m, first)?;
            let d = joints[0].dof_adr;
            for i in 0..3 {
                let mut e = [0.0; 3];
                e[i] = 1.0;
                fk.dof_axis[d + i] = e;
                fk.dof_anchor[d + i] = pos;
                fk.dof_body[d + i] = b;
            }
            ball_dofs.push((d + 3, pos));
        } else {
            let par = body.parent;
            let rel = mul(&body.pos, scale(par));
            pos = add(&fk.xpos[par], &mat_vec(&fk.xmat[par], &rel));
            quat = quat_mul_wxyz(&fk.xquat[par], &body.quat);
            for (k, j) in joints.iter().enumerate() {
                let r = mat_of(&quat);
                let anchor = add(&pos, &mat_vec(&r, &j.pos));
                let axis = mat_vec(&r, &j.axis);
                let (a, d) = (j.qpos_adr, j.dof_adr);
                match j.kind {
                    JointType::Slide => {
                        pos = add(&pos, &mul(&axis, qpos[a] - j.ref_));
                        fk.dof_axis[d] = axis;
                        fk.dof_anchor[d] = anchor;
                        fk.dof_body[d] = b;
                    }
                    JointType::Hinge => {
                        quat = quat_mul_wxyz(&quat, &axis_angle(&j.axis, qpos[a] - j.ref_));
                        pos = sub(&anchor, &mat_vec(&mat_of(&quat), &j.pos));
                        fk.dof_axis[d] = axis;
                        fk.dof_anchor[d] = anchor;
                        fk.dof_rot[d] = true;
                        fk.dof_body[d] = b;
                    }
                    JointType::Ball => {
                        quat = quat_mul_wxyz(&quat, &unit_quat(&qpos[a..a + 4], a, m, first + k)?);
                        pos = sub(&anchor, &mat_vec(&mat_of(&quat), &j.pos));
                        ball_dofs.push((d, anchor));
                    }
                    // The loader only accepts a free joint as a top-level body's sole joint.
                    JointType::Free => {}
                }
            }
        }
        let n = (quat.iter().map(|v| v * v).sum::<f64>()).sqrt();
        quat = [quat[0] / n, quat[1] / n, quat[2] / n, quat[3] / n];
        let r = mat_of(&quat);
        // Ball and free rotations are angular velocities in the body frame (MuJoCo assumes
        // no rotation follows a ball in its body, and the loader enforces it).
        for (d, anchor) in ball_dofs {
            for i in 0..3 {
                fk.dof_axis[d + i] = [r[i], r[3 + i], r[6 + i]];
                fk.dof_anchor[d + i] = anchor;
                fk.dof_rot[d + i] = true;
                fk.dof_body[d + i] = b;
            }
        }
        fk.xpos[b] = pos;
        fk.xquat[b] = quat;
        fk.xmat[b] = r;
    }
    for (k, site) in m.sites.iter().enumerate() {
        let b = site.body;
        let mut local = mul(&site.pos, scale(b));
        if let Some(o) = p.offsets {
            local = add(&local, &[o[3 * k], o[3 * k + 1], o[3 * k + 2]]);
        }
        fk.site_xpos[k] = add(&fk.xpos[b], &mat_vec(&fk.xmat[b], &local));
    }
    Ok(fk)
}

/// Whether body `a` is `b` or one of its ancestors.
pub(crate) fn is_ancestor(m: &Model, a: usize, mut b: usize) -> bool {
    loop {
        if a == b {
            return true;
        }
        if b == 0 {
            return false;
        }
        b = m.bodies[b].parent;
    }
}

/// Translational Jacobian (3 × nv, row-major) of a world point rigidly attached to `body`.
pub fn jac_point(m: &Model, fk: &Fk, body: usize, point: &Vec3) -> Vec<f64> {
    let nv = m.nv;
    let mut jac = vec![0.0; 3 * nv];
    for d in 0..nv {
        if !is_ancestor(m, fk.dof_body[d], body) {
            continue;
        }
        let col = if fk.dof_rot[d] { cross(&fk.dof_axis[d], &sub(point, &fk.dof_anchor[d])) } else { fk.dof_axis[d] };
        for r in 0..3 {
            jac[r * nv + d] = col[r];
        }
    }
    jac
}

/// `mj_jacSite`'s `jacp` (3 × nv, row-major) of site `site`.
pub fn jac_site(m: &Model, fk: &Fk, site: usize) -> Vec<f64> {
    jac_point(m, fk, m.sites[site].body, &fk.site_xpos[site])
}

/// Jacobian of site `site` with respect to the per-body scales (3 × nbody, row-major) and to
/// its own offset (3 × 3, row-major: the body's rotation); other sites' offsets do not move it.
pub fn site_param_jacobian(m: &Model, fk: &Fk, site: usize) -> (Vec<f64>, [f64; 9]) {
    let nb = m.bodies.len();
    let sb = m.sites[site].body;
    let mut js = vec![0.0; 3 * nb];
    let own = mat_vec(&fk.xmat[sb], &m.sites[site].pos);
    for r in 0..3 {
        js[r * nb + sb] += own[r];
    }
    // Walking up from the site's body: the scale of each parent stretches the link to the child.
    let mut c = sb;
    while c != 0 {
        let par = m.bodies[c].parent;
        let free = m.body_joints(c).first().is_some_and(|j| j.kind == JointType::Free);
        if !free {
            let d = mat_vec(&fk.xmat[par], &m.bodies[c].pos);
            for r in 0..3 {
                js[r * nb + par] += d[r];
            }
        }
        c = par;
    }
    (js, fk.xmat[sb])
}

/// Reverse-mode product through FK: given ∂L/∂site_xpos (nsite × 3) and ∂L/∂xpos (nbody × 3),
/// the gradients with respect to the tangent-space pose, the body scales and the offsets.
pub fn vjp(m: &Model, fk: &Fk, g_site: &[f64], g_xpos: &[f64]) -> Result<FkGrad, FkError> {
    let (nb, ns) = (m.bodies.len(), m.sites.len());
    if g_site.len() != 3 * ns {
        return Err(FkError::Length { what: "site gradient", expected: 3 * ns, got: g_site.len() });
    }
    if g_xpos.len() != 3 * nb {
        return Err(FkError::Length { what: "body gradient", expected: 3 * nb, got: g_xpos.len() });
    }
    let g3 = |v: &[f64], i: usize| [v[3 * i], v[3 * i + 1], v[3 * i + 2]];
    // Per body subtree: S = Σ g (force), T = Σ p × g (moment about the origin).
    let mut s = vec![[0.0; 3]; nb];
    let mut t = vec![[0.0; 3]; nb];
    let mut grad = FkGrad { qvel: vec![0.0; m.nv], scales: vec![0.0; nb], offsets: vec![0.0; 3 * ns] };
    for b in 0..nb {
        let g = g3(g_xpos, b);
        s[b] = g;
        t[b] = cross(&fk.xpos[b], &g);
    }
    for (k, site) in m.sites.iter().enumerate() {
        let b = site.body;
        let g = g3(g_site, k);
        s[b] = add(&s[b], &g);
        t[b] = add(&t[b], &cross(&fk.site_xpos[k], &g));
        let gl = mat_t_vec(&fk.xmat[b], &g);
        grad.offsets[3 * k..3 * k + 3].copy_from_slice(&gl);
        grad.scales[b] += dot(&mat_vec(&fk.xmat[b], &site.pos), &g);
    }
    // Children come after parents in MuJoCo order, so one reverse sweep accumulates subtrees.
    for b in (1..nb).rev() {
        let par = m.bodies[b].parent;
        let free = m.body_joints(b).first().is_some_and(|j| j.kind == JointType::Free);
        if !free {
            grad.scales[par] += dot(&mat_vec(&fk.xmat[par], &m.bodies[b].pos), &s[b]);
        }
        let body = &m.bodies[b];
        for j in &m.joints[body.jnt_adr..body.jnt_adr + body.jnt_num] {
            for d in j.dof_adr..j.dof_adr + j.nv() {
                let a = &fk.dof_axis[d];
                grad.qvel[d] =
                    if fk.dof_rot[d] { dot(a, &sub(&t[b], &cross(&fk.dof_anchor[d], &s[b]))) } else { dot(a, &s[b]) };
            }
        }
        s[par] = add(&s[par], &s[b]);
        t[par] = add(&t[par], &t[b]);
    }
    Ok(grad)
}

/// Moves `qpos` by the tangent vector `v · h` (MuJoCo `mj_integratePos`): hinge/slide add,
/// balls and free rotations right-multiply by the body-frame rotation exp(v·h).
pub fn integrate(m: &Model, qpos: &mut [f64], v: &[f64], h: f64) {
    for j in &m.joints {
        let (a, d) = (j.qpos_adr, j.dof_adr);
        let rotate = |q: &mut [f64], w: &[f64]| {
            let w = [w[0] * h, w[1] * h, w[2] * h];
            let angle = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
            if angle > 0.0 {
                let axis = [w[0] / angle, w[1] / angle, w[2] / angle];
                let r = quat_mul_wxyz(&[q[0], q[1], q[2], q[3]], &axis_angle(&axis, angle));
                let n = r.iter().map(|x| x * x).sum::<f64>().sqrt();
                q.copy_from_slice(&[r[0] / n, r[1] / n, r[2] / n, r[3] / n]);
            }
        };
        match j.kind {
            JointType::Hinge | JointType::Slide => qpos[a] += v[d] * h,
            JointType::Ball => rotate(&mut qpos[a..a + 4], &v[d..d + 3]),
            JointType::Free => {
                for i in 0..3 {
                    qpos[a + i] += v[d + i] * h;
                }
                rotate(&mut qpos[a + 3..a + 7], &v[d + 3..d + 6]);
            }
        }
    }
}
