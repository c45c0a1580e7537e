//! Seeded random SAM-3D-Body body-path checkpoints of any width (the release's by default), for
//! benches and tests that need the decoder's real sizes but not its trained values: every tensor
//! [`Sam3dWeights::expected`] lists, the two hand-index buffers, and a sparse keypoint mapping
//! (each of its rows averages a few vertices or is one joint, as MHR70's rows do), so the GPU rig
//! blends only the few hundred vertices the keypoints read between layers.
//!
//! The values are meaningless but keep activations of order one: matrices uniform in
//! ±√(3 / fan-in), norm gains near 1, small biases, the head output layers scaled down so the
//! pose and camera stay near `init_pose` / `init_camera` (a camera in front of the body).

use b3d_engine::rng::Rng;

use super::error::Sam3dError;
use super::heads::split;
use super::weights::{LoadOptions, Sam3dConfig, Sam3dWeights, HAND_ANGLES, HAND_CONT, KEYPOINTS, POSE_DIM};
use crate::weights::WeightsWriter;

/// The released body path's sizes (docs in `sam3d/NAMES.md`): D 1024, Dc 1280, 6 layers of 8 × 64
/// heads with a 1024-wide FFN, 1024-wide head and keypoint MLPs, 70 point labels, MHR at LOD1
/// (127 joints, 18,439 vertices, 68 scales, 28 scale components) and 308 keypoint-mapping rows.
pub fn release_config() -> Sam3dConfig {
    Sam3dConfig {
        dim: 1024,
        context_dim: 1280,
        layers: 6,
        heads: 8,
        head_dim: 64,
        mlp_dim: 1024,
        keypoints: KEYPOINTS,
        hand_tokens: 2,
        point_labels: KEYPOINTS,
        pose_hidden: 1024,
        cam_hidden: 1024,
        kp_hidden: 1024,
        joints: 127,
        scales: 68,
        scale_comps: 28,
        keypoint_rows: 308,
        mapping_vertices: 18_439,
    }
}

/// Safetensors bytes of a random checkpoint with the sizes of `cfg`; the same seed gives the same
/// bytes. `cfg` must describe a decoder this port loads (519-number pose vector, 68 scales).
pub fn random_checkpoint(cfg: &Sam3dConfig, seed: u64) -> Result<Vec<u8>, Sam3dError> {
    let mut rng = Rng::new(seed);
    let mut w = WeightsWriter::new();
    for (name, shape) in Sam3dWeights::expected(cfg) {
        let n: usize = shape.iter().product();
        let fan_in: usize = shape[1..].iter().product::<usize>().max(1);
        let values = match name.as_str() {
            "init_pose.weight" => init_pose(&mut rng),
            // Weak-perspective scale s = −init_camera[0] > 0 puts the body in front of the camera.
            "init_camera.weight" => vec![-1.0, 0.0, 0.0],
            "head_pose.keypoint_mapping" => keypoint_mapping(cfg, &mut rng),
            "head_pose.joint_rotation" => {
                (0..cfg.joints).flat_map(|_| [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]).collect()
            }
            "head_pose.scale_mean" | "head_pose.hand_pose_mean" => rng.vec(n, -0.1, 0.1),
            "head_pose.scale_comps" | "head_pose.hand_pose_comps" => rng.vec(n, -0.05, 0.05),
            _ if name.ends_with(".bias") => rng.vec(n, -0.02, 0.02),
            _ if shape.len() == 1 => rng.vec(n, 0.9, 1.1),
            _ if name.contains("embed") || name.contains("gaussian") => rng.vec(n, -1.0, 1.0),
            _ => {
                // The heads' output layers: small, so a layer's prediction stays near the init.
                let out_layer = name.ends_with("proj.layers.1.weight");
                let a = (3.0 / fan_in as f32).sqrt() * if out_layer { 0.01 } else { 1.0 };
                rng.vec(n, -a, a)
            }
        };
        w.f32(&name, &shape, &values)?;
    }
    // The 27 Euler slots of each hand in the 136 pose parameters, as in the body parameters'
    // hand block 62..116 (`heads::body_cont_to_params` zeroes it for them).
    let left: Vec<i64> = (62..62 + HAND_ANGLES as i64).collect();
    let right: Vec<i64> = (62 + HAND_ANGLES as i64..62 + 2 * HAND_ANGLES as i64).collect();
    w.i64("head_pose.hand_joint_idxs_left", &[HAND_ANGLES], &left)?;
    w.i64("head_pose.hand_joint_idxs_right", &[HAND_ANGLES], &right)?;
    Ok(w.to_bytes()?)
}

/// A random checkpoint of `cfg`'s sizes, opened (see [`random_checkpoint`]).
pub fn random_weights(cfg: &Sam3dConfig, seed: u64) -> Result<Sam3dWeights, Sam3dError> {
    let file = format!("random SAM-3D-Body checkpoint (seed {seed})");
    Sam3dWeights::from_bytes(random_checkpoint(cfg, seed)?, &file, &LoadOptions { heads: Some(cfg.heads) })
}

/// An initial pose: identity global rotation, every body 6D block the identity (a = x, b = y),
/// every (sin, cos) pair at angle 0, the rest small.
fn init_pose(rng: &mut Rng) -> Vec<f32> {
    let mut p = rng.vec(POSE_DIM, -0.05, 0.05);
    p[split::ROT..split::ROT + 6].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    let triples = super::heads::BODY_TRIPLES.len();
    for j in 0..triples {
        let o = split::BODY + 6 * j;
        p[o..o + 6].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    }
    for j in 0..super::heads::BODY_SINGLES.len() {
        let o = split::BODY + 6 * triples + 2 * j;
        p[o..o + 2].copy_from_slice(&[0.0, 1.0]);
    }
    // The hand PCA coefficients act through the random components; keep them at 0.
    p[split::HAND..split::HAND + 2 * HAND_CONT].iter_mut().for_each(|v| *v = 0.0);
    p
}

/// `[rows, V + J]`, row-major: every third row one joint, the others 1–8 vertices with weights
/// summing to 1.
fn keypoint_mapping(cfg: &Sam3dConfig, rng: &mut Rng) -> Vec<f32> {
    let (v, j) = (cfg.mapping_vertices, cfg.joints);
    let cols = v + j;
    let mut m = vec![0.0f32; cfg.keypoint_rows * cols];
    for r in 0..cfg.keypoint_rows {
        let row = &mut m[r * cols..(r + 1) * cols];
        if r % 3 == 0 || v == 0 {
            row[v + rng.below(j.max(1))] = 1.0;
        } else {
            let k = 1 + rng.below(8);
            let w: Vec<f32> = (0..k).map(|_| rng.uniform(0.1, 1.0)).collect();
            let s: f32 = w.iter().sum();
            for wi in w {
                row[rng.below(v)] += wi / s;
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_random_checkpoint_opens_with_its_sizes_and_is_seeded() {
        let cfg = Sam3dConfig {
            dim: 16,
            context_dim: 24,
            layers: 2,
            heads: 2,
            head_dim: 8,
            mlp_dim: 20,
            pose_hidden: 12,
            cam_hidden: 12,
            kp_hidden: 12,
            joints: 7,
            mapping_vertices: 13,
            ..release_config()
        };
        let w = random_weights(&cfg, 3).unwrap();
        assert_eq!(w.config(), &cfg);
        assert_eq!(random_checkpoint(&cfg, 3).unwrap(), random_checkpoint(&cfg, 3).unwrap());
        assert_ne!(random_checkpoint(&cfg, 3).unwrap(), random_checkpoint(&cfg, 4).unwrap());
    }
}
