//! A robust cold start: the neutral model moved rigidly onto the observed trunk markers, so a
//! subject recorded in any lab orientation (OpenSim's Y-up, a treadmill's X-forward, …) starts
//! near the right root pose before LM refines it.

use crate::fk;
use crate::lm::{IkModel, State, Targets};
use crate::mjcf::orient::quat_mul_wxyz;

use crate::procrustes::fit_rigid;

/// Bodies whose markers move rigidly enough with the pelvis for the root fit.
const TRUNK: [&str; 7] = ["pelvis", "lumbar5", "lumbar4", "lumbar3", "lumbar2", "lumbar1", "thorax"];

/// Quaternion (w, x, y, z) of a proper rotation matrix (rows), Shepperd's method.
fn quat_of(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let t = r[0][0] + r[1][1] + r[2][2];
    let q = if t > 0.0 {
        let s = (t + 1.0).sqrt() * 2.0;
        [0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [(r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| v / n)
}

/// The neutral state with its root moved by the rigid fit of the model's trunk markers onto
/// the targets (all present markers if fewer than three trunk markers are seen).
pub fn initialise(ik: &IkModel, t: &Targets) -> State {
    let mut st = ik.neutral();
    let m = &ik.model;
    let Ok(out) = fk::forward(m, &st.qpos, &Default::default()) else { return st };
    let present: Vec<usize> =
        (0..ik.nmarkers()).filter(|&k| t.weights[k] > 0.0 && t.positions[k].iter().all(|v| v.is_finite())).collect();
    let on_trunk = |k: &usize| {
        let b = m.sites[ik.marker_sites[*k]].body;
        m.bodies[b].name.as_deref().is_some_and(|n| TRUNK.contains(&n))
    };
    let trunk: Vec<usize> = present.iter().copied().filter(on_trunk).collect();
    let set = if trunk.len() >= 3 { trunk } else { present };
    if set.len() < 3 {
        return st;
    }
    let model_pts: Vec<[f64; 3]> = set.iter().map(|&k| out.site_xpos[ik.marker_sites[k]]).collect();
    let target_pts: Vec<[f64; 3]> = set.iter().map(|&k| t.positions[k]).collect();
    let Ok(tf) = fit_rigid(&model_pts, &target_pts) else { return st };
    let r = tf.rotation;
    let p = [st.qpos[0], st.qpos[1], st.qpos[2]];
    let moved = tf.apply(&p);
    st.qpos[..3].copy_from_slice(&moved);
    let q0 = [st.qpos[3], st.qpos[4], st.qpos[5], st.qpos[6]];
    st.qpos[3..7].copy_from_slice(&quat_mul_wxyz(&quat_of(&r), &q0));
    st
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_of_a_matrix_round_trips() {
        for q in [[0.9f64, 0.1, -0.3, 0.2], [0.1, 0.9, 0.3, -0.2], [0.05, -0.2, 0.95, 0.1], [0.0, 0.1, 0.2, 0.97]] {
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            let q = q.map(|v| v / n);
            let m = crate::fk::cpu::mat_of(&q);
            let r = [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]];
            let back = quat_of(&r);
            let s = if back[0] * q[0] + back[1] * q[1] + back[2] * q[2] + back[3] * q[3] < 0.0 { -1.0 } else { 1.0 };
            for i in 0..4 {
                assert!((s * back[i] - q[i]).abs() < 1e-12, "{q:?} -> {back:?}");
            }
        }
    }
}
