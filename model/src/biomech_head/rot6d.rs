//! The network space of the head (docs/head.md#network-space) and the 6D ↔ quaternion
//! conversions: B3D-99's qpos in qpos order with the root position kept, every quaternion (root
//! and ball joints) replaced by a 6D block `(a1, a2)` = the first two columns of its rotation
//! (Zhou et al. 2019), hinges and slides passed through.
//!
//! [`sixd_to_quat`] is the f32 reference of the GPU kernel `shaders/rot6d.wgsl` and does the same
//! operations in the same order. Degenerate blocks never give NaN (docs/head.md#degenerate-blocks):
//!
//! - each column is first divided by its largest |component|, so 1e-30 or 1e30 inputs neither
//!   underflow nor overflow when squared;
//! - a column whose largest |component| is below [`TINY`] (or, on the CPU, that holds a
//!   non-finite value) counts as zero: a zero `a1` becomes the x axis (the identity's first
//!   column);
//! - when `a2` is zero or parallel to `b1` (the rejection `a2 − (b1·a2) b1` of the rescaled `a2`
//!   is shorter than [`PARALLEL`]) `b2` is built from the coordinate axis with the smallest
//!   |component| of `b1` (the first such axis on ties) instead; `a1 = a2 = 0` is the identity.

use std::sync::OnceLock;

use b3d_ik::b3d99::B3d99;
use b3d_ik::mjcf::{JointType, Model};

b3d_engine::wgsl_consts! {
    /// The numbers this module and `shaders/rot6d.wgsl` share, as WGSL constants.
    pub ROT6D_WGSL;
    /// A column whose largest |component| is below this counts as zero (above f32's subnormals,
    /// so adapters that flush them to zero agree with the CPU).
    pub TINY: f32 = 1e-36;
    /// Rejection length (of `a2` rescaled to a largest |component| of 1) below which `a2` counts
    /// as parallel to `a1`; well above the f32 rounding of an exactly parallel pair.
    pub PARALLEL: f32 = 1e-5;
    /// Kernel table kind of a free joint (3 positions + 6D).
    pub KIND_FREE: u32 = 0;
    /// Kernel table kind of a ball joint (6D).
    pub KIND_BALL: u32 = 1;
    /// Kernel table kind of a hinge or slide (one value).
    pub KIND_PASS: u32 = 2;
}

/// What one joint of the model occupies in the network space.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlockKind {
    /// Free joint: 3 positions passed through, then a 6D block for its quaternion (9 → 7).
    Free,
    /// Ball joint: a 6D block for its quaternion (6 → 4).
    Ball,
    /// Hinge or slide: one value passed through (1 → 1).
    Pass,
}

impl BlockKind {
    /// Width in the network space.
    pub fn net_width(self) -> usize {
        match self {
            BlockKind::Free => 9,
            BlockKind::Ball => 6,
            BlockKind::Pass => 1,
        }
    }

    /// Width in qpos.
    pub fn qpos_width(self) -> usize {
        match self {
            BlockKind::Free => 7,
            BlockKind::Ball => 4,
            BlockKind::Pass => 1,
        }
    }
}

/// One joint's place in both spaces.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetBlock {
    /// The joint's name (`joint{i}` when unnamed).
    pub joint: String,
    /// Its kind.
    pub kind: BlockKind,
    /// First index in the network space.
    pub net: usize,
    /// First index in qpos.
    pub qpos: usize,
}

/// The network-space layout of a model, one block per joint in qpos order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetLayout {
    /// The blocks in qpos order.
    pub blocks: Vec<NetBlock>,
    /// Network-space size.
    pub net: usize,
    /// qpos size.
    pub nq: usize,
}

impl NetLayout {
    /// The layout of any MJCF model's joints (in qpos order).
    pub fn of(model: &Model) -> NetLayout {
        let mut joints: Vec<_> = model.joints.iter().enumerate().collect();
        joints.sort_by_key(|(_, j)| j.qpos_adr);
        let (mut net, mut blocks) = (0, Vec::with_capacity(joints.len()));
        for (i, j) in joints {
            let kind = match j.kind {
                JointType::Free => BlockKind::Free,
                JointType::Ball => BlockKind::Ball,
                JointType::Hinge | JointType::Slide => BlockKind::Pass,
            };
            let joint = j.name.clone().unwrap_or_else(|| format!("joint{i}"));
            blocks.push(NetBlock { joint, kind, net, qpos: j.qpos_adr });
            net += kind.net_width();
        }
        NetLayout { blocks, net, nq: model.nq }
    }

    /// B3D-99's layout (derived once per process from the built-in model).
    pub fn b3d99() -> &'static NetLayout {
        static LAYOUT: OnceLock<NetLayout> = OnceLock::new();
        LAYOUT.get_or_init(|| NetLayout::of(&B3d99::get().model))
    }

    /// One network-space row → qpos; missing entries of a short row read as 0 (a zero 6D block
    /// is the identity), extra ones are ignored.
    pub fn to_qpos(&self, net: &[f32]) -> Vec<f32> {
        let at = |i: usize| net.get(i).copied().unwrap_or(0.0);
        let mut q = vec![0.0f32; self.nq];
        for b in &self.blocks {
            let (n, o) = (b.net, b.qpos);
            match b.kind {
                BlockKind::Pass => q[o] = at(n),
                BlockKind::Ball | BlockKind::Free => {
                    let r = if b.kind == BlockKind::Free {
                        for k in 0..3 {
                            q[o + k] = at(n + k);
                        }
                        3
                    } else {
                        0
                    };
                    let s: [f32; 6] = std::array::from_fn(|k| at(n + r + k));
                    q[o + r..o + r + 4].copy_from_slice(&sixd_to_quat(&s));
                }
            }
        }
        q
    }

    /// One qpos row → the network space; missing entries read as 0 (a zero quaternion is the
    /// identity).
    pub fn to_net(&self, qpos: &[f64]) -> Vec<f32> {
        let at = |i: usize| qpos.get(i).copied().unwrap_or(0.0);
        let mut z = vec![0.0f32; self.net];
        for b in &self.blocks {
            let (n, o) = (b.net, b.qpos);
            match b.kind {
                BlockKind::Pass => z[n] = at(o) as f32,
                BlockKind::Ball | BlockKind::Free => {
                    let r = if b.kind == BlockKind::Free {
                        for k in 0..3 {
                            z[n + k] = at(o + k) as f32;
                        }
                        3
                    } else {
                        0
                    };
                    let s = quat_to_sixd(&[at(o + r), at(o + r + 1), at(o + r + 2), at(o + r + 3)]);
                    z[n + r..n + r + 6].copy_from_slice(&s);
                }
            }
        }
        z
    }
}

/// One network-space row of B3D-99 (109) → its qpos (99); see [`NetLayout::to_qpos`].
pub fn net_to_qpos(net: &[f32]) -> Vec<f32> {
    NetLayout::b3d99().to_qpos(net)
}

/// One B3D-99 qpos row (99) → the network space (109), for training targets and tests.
pub fn qpos_to_net(qpos: &[f64]) -> Vec<f32> {
    NetLayout::b3d99().to_net(qpos)
}

/// A column divided by its largest |component|, `None` when that is below [`TINY`] or the
/// column holds a non-finite value.
fn rescaled(a: [f32; 3]) -> Option<[f32; 3]> {
    if a.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let m = a[0].abs().max(a[1].abs()).max(a[2].abs());
    (m >= TINY).then(|| [a[0] / m, a[1] / m, a[2] / m])
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn unit(a: [f32; 3]) -> [f32; 3] {
    let l = dot(a, a).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

/// `a − (b·a) b` for a unit `b`.
fn reject(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    let d = dot(b, a);
    [a[0] - d * b[0], a[1] - d * b[1], a[2] - d * b[2]]
}

/// A 6D block `(a1, a2)` (the first two columns of a rotation, not necessarily orthonormal) →
/// the unit quaternion (w, x, y, z) with w ≥ 0 of `R = [b1 b2 b3]`; never NaN (module docs).
pub fn sixd_to_quat(s: &[f32; 6]) -> [f32; 4] {
    let b1 = unit(rescaled([s[0], s[1], s[2]]).unwrap_or([1.0, 0.0, 0.0]));
    let v = rescaled([s[3], s[4], s[5]]).map(|a2| reject(a2, b1)).unwrap_or([0.0; 3]);
    let v = if dot(v, v).sqrt() >= PARALLEL {
        v
    } else {
        // The axis least aligned with b1 keeps the rejection well away from zero (≥ √(2/3)).
        let (ax, ay, az) = (b1[0].abs(), b1[1].abs(), b1[2].abs());
        let e = if ax <= ay && ax <= az {
            [1.0, 0.0, 0.0]
        } else if ay <= az {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        reject(e, b1)
    };
    let b2 = unit(v);
    let b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]];
    quat_of_columns(b1, b2, b3)
}

/// The unit quaternion (w, x, y, z), w ≥ 0, of the rotation with columns `c0, c1, c2`
/// (Shepperd's method: the largest of w, x, y, z is computed from the diagonal).
fn quat_of_columns(c0: [f32; 3], c1: [f32; 3], c2: [f32; 3]) -> [f32; 4] {
    // m[i][j] = row i, column j.
    let (m00, m10, m20) = (c0[0], c0[1], c0[2]);
    let (m01, m11, m21) = (c1[0], c1[1], c1[2]);
    let (m02, m12, m22) = (c2[0], c2[1], c2[2]);
    let t = m00 + m11 + m22;
    let q = if t > 0.0 {
        let s = (t + 1.0).sqrt() * 2.0;
        [0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [(m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [(m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [(m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s]
    };
    let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    [sign * q[0] / l, sign * q[1] / l, sign * q[2] / l, sign * q[3] / l]
}

/// A quaternion (w, x, y, z) → the first two columns of its rotation `(a1, a2)`; normalised
/// first, a zero or non-finite quaternion reads as the identity.
pub fn quat_to_sixd(q: &[f64; 4]) -> [f32; 6] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let [w, x, y, z] =
        if n > 0.0 && n.is_finite() { [q[0] / n, q[1] / n, q[2] / n, q[3] / n] } else { [1.0, 0.0, 0.0, 0.0] };
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y + w * z),
        2.0 * (x * z - w * y),
        2.0 * (x * y - w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z + w * x),
    ]
    .map(|v| v as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn b3d99_layout_is_109_to_99() {
        let l = NetLayout::b3d99();
        assert_eq!((l.net, l.nq), (crate::biomech_head::NET, crate::biomech_head::NQ));
        let kinds = |k| l.blocks.iter().filter(|b| b.kind == k).count();
        assert_eq!((kinds(BlockKind::Free), kinds(BlockKind::Ball)), (1, 4));
        assert_eq!(l.blocks[0].kind, BlockKind::Free);
    }

    #[test]
    fn round_trip_qpos_net_qpos() {
        let mut rng = b3d_engine::rng::Rng::new(3);
        let mut q: Vec<f64> = B3d99::get().neutral();
        for v in q.iter_mut() {
            *v += rng.uniform_f64(-0.4, 0.4);
        }
        let back = net_to_qpos(&qpos_to_net(&q));
        for b in &NetLayout::b3d99().blocks {
            let r = if b.kind == BlockKind::Free { 3 } else { 0 };
            for k in 0..b.kind.qpos_width() {
                let i = b.qpos + k;
                let want = if b.kind == BlockKind::Pass || k < r {
                    q[i]
                } else {
                    let o = b.qpos + r;
                    let n = q[o..o + 4].iter().map(|v| v * v).sum::<f64>().sqrt() * q[o].signum();
                    q[i] / n
                };
                assert!((back[i] as f64 - want).abs() < 2e-6, "{} qpos {i}: {} vs {want}", b.joint, back[i]);
            }
        }
    }

    #[test]
    fn degenerate_blocks_are_finite_unit_quaternions() {
        let cases: [[f32; 6]; 6] = [
            [0.0; 6],
            [1.0, 2.0, 3.0, 2.0, 4.0, 6.0],
            [f32::NAN, 0.0, 0.0, 0.0, 1.0, 0.0],
            [f32::INFINITY, 1.0, 0.0, 0.0, 1.0, 0.0],
            [1e-38, 0.0, 0.0, 0.0, 1e30, 0.0],
            [3e38, 3e38, -3e38, 1.0, 0.0, 0.0],
        ];
        for c in cases {
            let q = sixd_to_quat(&c);
            let n: f32 = q.iter().map(|v| v * v).sum();
            assert!(q.iter().all(|v| v.is_finite()) && (n - 1.0).abs() < 1e-6 && q[0] >= 0.0, "{c:?} -> {q:?}");
        }
        assert_eq!(sixd_to_quat(&[0.0; 6]), [1.0, 0.0, 0.0, 0.0]);
    }
}
