//! The f32 CPU reference of the head's forward (matmuls accumulated in f64 by the engine's
//! reference, as the GPU tests expect).

use b3d_engine::ops::matmul::cpu::{matmul, Epilogue};
use b3d_engine::ops::matmul::{Act, Layout};

use super::{check_inputs, finish, HeadError, HeadOutput, HeadWeights, Linear, NetLayout, MHR_POSE, NET};

fn linear(x: &[f32], rows: usize, l: &Linear, act: Act) -> Vec<f32> {
    matmul(
        x,
        &l.weight,
        1,
        false,
        rows,
        l.inp,
        l.out,
        Layout::Bt,
        Epilogue { bias: Some(&l.bias), act, ..Default::default() },
    )
}

/// The head's forward for `n` persons: `pose_token [n, D]`, `mhr_pose [n, 136]` (row-major).
pub fn forward_cpu(w: &HeadWeights, pose_token: &[f32], mhr_pose: &[f32], n: usize) -> Result<HeadOutput, HeadError> {
    w.check()?;
    let cfg = w.config();
    check_inputs(cfg, pose_token, mhr_pose, n)?;
    let d = cfg.token;
    let proj = linear(mhr_pose, n, &w.mhr_proj, Act::None);
    let mut z = Vec::with_capacity(n * 2 * d);
    for p in 0..n {
        z.extend_from_slice(&pose_token[p * d..(p + 1) * d]);
        z.extend_from_slice(&proj[p * d..(p + 1) * d]);
    }
    debug_assert_eq!(mhr_pose.len(), n * MHR_POSE);
    let [net, scale, offsets] = w.mlps().map(|(_, m)| linear(&linear(&z, n, &m.l0, Act::Relu), n, &m.l2, Act::None));
    let layout = NetLayout::b3d99();
    let qpos = net.chunks_exact(NET).flat_map(|row| layout.to_qpos(row)).collect();
    finish(n, net, qpos, scale, offsets)
}
