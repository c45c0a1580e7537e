//! Plain-Rust references of the kernels in `shaders/mhr.wgsl`, on the same layouts, accumulating
//! in f64 (the whole forward's reference is [`crate::mhr::MhrRig::forward_cpu`]).

use super::{Csr, NO_PARENT, SKEL_STRIDE};
use crate::mhr::cpu::{
    corrective_feature, euler_xyz_to_quat_xyzw, quat_mul_xyzw, quat_normalize_xyzw, Ablation, SkelState,
};
use crate::mhr::rig::CORRECTIVE_SKIPPED_JOINTS;

/// `y[b, r] = Σ w · x[b, col]` (`x: [B, cols]`), optional ReLU.
pub fn sparse_rows(csr: &Csr, x: &[f32], cols: usize, batch: usize, relu: bool) -> Vec<f32> {
    let mut y = Vec::with_capacity(batch * csr.rows());
    for b in 0..batch {
        for r in 0..csr.rows() {
            let s: f64 = csr.row(r).map(|(c, w)| w as f64 * x[b * cols + c] as f64).sum();
            y.push(if relu { s.max(0.0) } else { s } as f32);
        }
    }
    y
}

fn state(p: &[f32]) -> SkelState {
    SkelState {
        t: [p[0] as f64, p[1] as f64, p[2] as f64],
        q: [p[3] as f64, p[4] as f64, p[5] as f64, p[6] as f64],
        s: p[7] as f64,
    }
}

/// Local states, global states, skinning transforms (each `[B, J, 8]`) and corrective features
/// `[B, 6·(J − 2)]` from joint parameters `[B, 7·J]` and the packed skeleton.
pub fn skeleton(skel: &[f32], parents: &[u32], jp: &[f32], batch: usize, ablation: Ablation) -> [Vec<f32>; 4] {
    let j = parents.len();
    let (mut local, mut global, mut skin, mut feats) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for b in 0..batch {
        let mut g: Vec<SkelState> = Vec::with_capacity(j);
        for i in 0..j {
            let p = &jp[(b * j + i) * 7..(b * j + i + 1) * 7];
            let k = &skel[i * SKEL_STRIDE..(i + 1) * SKEL_STRIDE];
            let r = [p[3] as f64, p[4] as f64, p[5] as f64];
            let qe = euler_xyz_to_quat_xyzw(r);
            let pre = [k[4] as f64, k[5] as f64, k[6] as f64, k[7] as f64];
            let l = SkelState {
                t: [k[0] as f64 + p[0] as f64, k[1] as f64 + p[1] as f64, k[2] as f64 + p[2] as f64],
                q: if ablation.no_prerotations { qe } else { quat_mul_xyzw(pre, qe) },
                s: (p[6] as f64).exp2(),
            };
            let gi = if parents[i] == NO_PARENT {
                SkelState { q: quat_normalize_xyzw(l.q), ..l }
            } else {
                let mut par = g[parents[i] as usize];
                if ablation.no_scale_propagation {
                    par.s = 1.0;
                }
                par.compose(&l)
            };
            let m = gi.compose(&state(&k[8..16]));
            local.extend(l.packed().map(|x| x as f32));
            global.extend(gi.packed().map(|x| x as f32));
            skin.extend(SkelState { q: quat_normalize_xyzw(m.q), ..m }.packed().map(|x| x as f32));
            if i >= CORRECTIVE_SKIPPED_JOINTS {
                feats.extend(corrective_feature(r).map(|x| x as f32));
            }
            g.push(gi);
        }
    }
    [local, global, skin, feats]
}

/// Linear blend skinning: `[B, Vs, 3]` vertices and the corrected rest `[B, Vs·3]`; `rest`
/// rows are `rest_stride` apart (0 shares one row), `corr` is `[Vs·3, B]`.
pub fn skin(
    csr: &Csr,
    xf: &[f32],
    rest: &[f32],
    rest_stride: usize,
    corr: Option<&[f32]>,
    joints: usize,
    batch: usize,
) -> (Vec<f32>, Vec<f32>) {
    let nv = csr.rows();
    let (mut out, mut restc) = (Vec::with_capacity(batch * nv * 3), Vec::with_capacity(batch * nv * 3));
    for b in 0..batch {
        for v in 0..nv {
            let mut x = [0.0f64; 3];
            for d in 0..3 {
                x[d] =
                    rest[b * rest_stride + 3 * v + d] as f64 + corr.map_or(0.0, |c| c[(3 * v + d) * batch + b] as f64);
            }
            restc.extend(x.map(|e| e as f32));
            let mut acc = [0.0f64; 3];
            for (jj, w) in csr.row(v) {
                let p = state(&xf[(b * joints + jj) * 8..(b * joints + jj + 1) * 8]).apply(x);
                for d in 0..3 {
                    acc[d] += w as f64 * p[d];
                }
            }
            out.extend(acc.map(|e| e as f32));
        }
    }
    (out, restc)
}

/// Keypoints `[B, R, 3]` over `[vertices (nv); joint translations]`.
pub fn keypoints(csr: &Csr, verts: &[f32], global: &[f32], nv: usize, joints: usize, batch: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(batch * csr.rows() * 3);
    for b in 0..batch {
        for r in 0..csr.rows() {
            let mut acc = [0.0f64; 3];
            for (c, w) in csr.row(r) {
                let base = if c < nv { &verts[(b * nv + c) * 3..] } else { &global[(b * joints + c - nv) * 8..] };
                for d in 0..3 {
                    acc[d] += w as f64 * base[d] as f64;
                }
            }
            out.extend(acc.map(|e| e as f32));
        }
    }
    out
}

/// Camera metres `[points, 3]` from every `stride` floats of `src`.
pub fn camera(src: &[f32], stride: usize, points: usize) -> Vec<f32> {
    (0..points)
        .flat_map(|i| [src[i * stride] / 100.0, -src[i * stride + 1] / 100.0, -src[i * stride + 2] / 100.0])
        .collect()
}
