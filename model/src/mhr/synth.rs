//! Seeded synthetic MHR rigs of any size, for tests and benches (no asset needed).
//!
//! The rigs are structurally valid (parents precede children, prefix-multiplication levels,
//! inverse bind poses that invert the rest pose, vertex-major skinning with normalised weights,
//! a sparse corrective layer and a keypoint regressor) but geometrically meaningless.

use b3d_engine::rng::Rng;

use super::rig::{
    Blendshapes, KeypointRegressor, MhrRig, PoseCorrectives, Skeleton, SkinInfluence, Skinning,
    CORRECTIVE_SKIPPED_JOINTS, PARAMS_PER_JOINT,
};

/// Sizes of a synthetic rig.
#[derive(Clone, Copy, Debug)]
pub struct SynthSpec {
    /// Joints J (at least 3).
    pub joints: usize,
    /// Vertices V.
    pub vertices: usize,
    /// Model parameters N.
    pub model_params: usize,
    /// Identity shapes I.
    pub identity: usize,
    /// Expression shapes E.
    pub expr: usize,
    /// Corrective hidden units H.
    pub hidden: usize,
    /// Non-zeros per hidden unit of the sparse corrective layer.
    pub corr_nnz_per_hidden: usize,
    /// Keypoint regressor rows (0 for none).
    pub keypoint_rows: usize,
    /// Largest number of skin influences per vertex (1..=4 are drawn, 2.78 on average).
    pub max_influences: usize,
    /// Largest distance (in joint indices) from a joint to its parent; 1 makes one long chain.
    pub parent_span: usize,
}

impl SynthSpec {
    /// The released MHR sizes at LOD1: 127 joints, 18,439 vertices, 204 model parameters,
    /// 45 + 72 shapes, 3000 hidden units, 70 keypoint rows, up to 4 influences (~51k triplets).
    pub const FULL: SynthSpec = SynthSpec {
        joints: 127,
        vertices: 18_439,
        model_params: 204,
        identity: 45,
        expr: 72,
        hidden: 3000,
        corr_nnz_per_hidden: 18,
        keypoint_rows: 70,
        max_influences: 4,
        parent_span: 6,
    };

    /// A tiny rig with odd sizes everywhere, for kernel tests.
    pub const TINY: SynthSpec = SynthSpec {
        joints: 7,
        vertices: 13,
        model_params: 5,
        identity: 3,
        expr: 2,
        hidden: 9,
        corr_nnz_per_hidden: 4,
        keypoint_rows: 5,
        max_influences: 4,
        parent_span: 3,
    };
}

/// `n` f32 values uniform in [lo, hi), each drawn at 53 bits and rounded
/// ([`Rng::uniform_f64_as_f32`]): the stream every synthetic rig, test input and bench input of
/// the MHR code is generated from (unlike [`Rng::vec`], which draws 24-bit f32s).
pub fn uniform_vec(rng: &mut Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.uniform_f64_as_f32(lo, hi)).collect()
}

/// The FK prefix-multiplication plan of a skeleton (pymomentum's scheme): at level ℓ every
/// joint whose depth has bit ℓ set is multiplied by its ancestor at depth `((d >> ℓ) << ℓ) − 1`.
pub fn fk_levels(parents: &[Option<usize>]) -> Vec<Vec<(usize, usize)>> {
    let mut depth = vec![0usize; parents.len()];
    for j in 0..parents.len() {
        if let Some(p) = parents[j] {
            depth[j] = depth[p] + 1;
        }
    }
    let max_depth = depth.iter().copied().max().unwrap_or(0);
    let mut levels = Vec::new();
    let mut l = 0;
    while (1usize << l) <= max_depth {
        let mut level = Vec::new();
        for j in 0..parents.len() {
            let d = depth[j];
            if d >> l & 1 == 1 {
                let target = ((d >> l) << l) - 1;
                let mut a = j;
                while depth[a] > target {
                    // Depth > 0 means a parent exists.
                    a = parents[a].unwrap_or(a);
                }
                level.push((j, a));
            }
        }
        levels.push(level);
        l += 1;
    }
    levels
}

fn random_unit_quat(rng: &mut Rng) -> [f32; 4] {
    loop {
        let q = [
            rng.uniform_f64(-1.0, 1.0),
            rng.uniform_f64(-1.0, 1.0),
            rng.uniform_f64(-1.0, 1.0),
            rng.uniform_f64(-1.0, 1.0),
        ];
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 0.2 && n <= 1.0 {
            return q.map(|x| (x / n) as f32);
        }
    }
}

/// A random rig of the given sizes; the same seed gives the same rig.
pub fn random_rig(spec: &SynthSpec, seed: u64) -> MhrRig {
    let mut rng = Rng::new(seed);
    let j = spec.joints.max(CORRECTIVE_SKIPPED_JOINTS + 1);
    let v = spec.vertices.max(1);
    let n = spec.model_params.max(1);
    let span = spec.parent_span.max(1);

    let parents: Vec<Option<usize>> = (0..j)
        .map(|i| match i {
            0 => None,
            1 => Some(0),
            _ => Some(i - 1 - rng.below(span.min(i - 1))),
        })
        .collect();
    let offsets: Vec<[f32; 3]> = (0..j)
        .map(|i| {
            if i == 0 {
                [0.0; 3]
            } else {
                [
                    rng.uniform_f64_as_f32(-12.0, 12.0),
                    rng.uniform_f64_as_f32(-12.0, 12.0),
                    rng.uniform_f64_as_f32(-12.0, 12.0),
                ]
            }
        })
        .collect();
    let prerotations: Vec<[f32; 4]> =
        (0..j).map(|i| if i == 0 { [0.0, 0.0, 0.0, 1.0] } else { random_unit_quat(&mut rng) }).collect();

    // Parameter transform: the first six parameters drive joint 1 like MHR's global transform,
    // the rest land sparsely on the other channels (translations in cm, scales small).
    let rows = PARAMS_PER_JOINT * j;
    let mut param_transform = vec![0.0f32; rows * n];
    for c in 0..6.min(n) {
        let row = PARAMS_PER_JOINT + c;
        param_transform[row * n + c] = if c < 3 { 10.0 } else { 1.0 };
    }
    for joint in 2..j {
        for ch in 0..PARAMS_PER_JOINT {
            let row = joint * PARAMS_PER_JOINT + ch;
            let entries = match rng.below(4) {
                0 => 0,
                3 => 2,
                _ => 1,
            };
            for _ in 0..entries {
                let col = rng.below(n);
                let w = match ch {
                    0..=2 => rng.uniform_f64_as_f32(-2.0, 2.0),
                    6 => rng.uniform_f64_as_f32(-0.4, 0.4),
                    _ => rng.uniform_f64_as_f32(-1.0, 1.0),
                };
                param_transform[row * n + col] += w;
            }
        }
    }

    let base_shape = uniform_vec(&mut rng, 3 * v, -60.0, 60.0);
    let identity_basis = uniform_vec(&mut rng, spec.identity * 3 * v, -1.0, 1.0);
    // Expression shapes touch a few vertices each, like the real ones.
    let mut expr_basis = vec![0.0f32; spec.expr * 3 * v];
    for e in 0..spec.expr {
        for vi in 0..v {
            if rng.below(8) == 0 {
                for d in 0..3 {
                    expr_basis[(e * v + vi) * 3 + d] = rng.uniform_f64_as_f32(-0.5, 0.5);
                }
            }
        }
    }

    let mut influences = Vec::new();
    let mut vertex_start = vec![0usize; v + 1];
    let max_inf = spec.max_influences.clamp(1, j);
    for vi in 0..v {
        // LOD1's mix of 1..4 influences (51,337 triplets over 18,439 vertices, 2.78 on average).
        let count = match rng.below(100) {
            0..=14 => 1,
            15..=34 => 2,
            35..=71 => 3,
            _ => 4,
        }
        .min(max_inf);
        let mut joints: Vec<usize> = Vec::with_capacity(count);
        while joints.len() < count {
            let jj = rng.below(j);
            if !joints.contains(&jj) {
                joints.push(jj);
            }
        }
        let mut w: Vec<f32> = (0..count).map(|_| rng.uniform_f64_as_f32(0.05, 1.0)).collect();
        w.sort_by(|a, b| b.total_cmp(a));
        let sum: f32 = w.iter().sum();
        for (jj, wi) in joints.into_iter().zip(w) {
            influences.push(SkinInfluence { vertex: vi, joint: jj, weight: wi / sum });
        }
        vertex_start[vi + 1] = influences.len();
    }

    let features = 6 * (j - CORRECTIVE_SKIPPED_JOINTS);
    let hidden = spec.hidden.max(1);
    let mut sparse = Vec::with_capacity(hidden * spec.corr_nnz_per_hidden);
    for h in 0..hidden {
        for _ in 0..spec.corr_nnz_per_hidden {
            sparse.push((h, rng.below(features), rng.uniform_f64_as_f32(-1.0, 1.0)));
        }
    }
    let dense = uniform_vec(&mut rng, 3 * v * hidden, -0.02, 0.02);

    let keypoints = (spec.keypoint_rows > 0).then(|| {
        let cols = v + j;
        let rows = (0..spec.keypoint_rows)
            .map(|r| {
                if r % 3 == 0 {
                    // Some keypoints are exactly one joint, as in MHR70.
                    vec![(v + rng.below(j), 1.0f32)]
                } else {
                    let k = 1 + rng.below(8);
                    let w: Vec<f32> = (0..k).map(|_| rng.uniform_f64_as_f32(0.1, 1.0)).collect();
                    let s: f32 = w.iter().sum();
                    w.into_iter().map(|wi| (rng.below(cols), wi / s)).collect()
                }
            })
            .collect();
        KeypointRegressor { rows, columns: cols }
    });

    let shapes = Blendshapes {
        vertices: v,
        base: base_shape,
        identity: (identity_basis, spec.identity),
        expression: (expr_basis, spec.expr),
    };
    let skeleton = Skeleton { pmi_levels: fk_levels(&parents), parents, offsets, prerotations };
    // An empty inverse bind pose makes assemble derive it from the rest pose.
    let skinning = Skinning { influences, vertex_start, inverse_bind_pose: Vec::new() };
    let correctives = PoseCorrectives { hidden, features, sparse, dense };
    MhrRig::assemble(skeleton, shapes, n, param_transform, skinning, correctives, keypoints)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_compose_every_chain_and_inverse_bind_pose_inverts_rest() {
        for (spec, seed) in [(SynthSpec::TINY, 1), (SynthSpec { joints: 40, parent_span: 1, ..SynthSpec::TINY }, 2)] {
            let rig = random_rig(&spec, seed);
            super::super::rig::load::check_pmi(&rig.skeleton.parents, &rig.skeleton.pmi_levels).unwrap();
            let levels = rig.global_states_levels(&rig.rest_states()).unwrap();
            let _ = levels;
            let rest = rig.rest_states();
            let m = rig.skin_transforms(&rest).unwrap();
            for s in m {
                assert!(s.t.iter().all(|x| x.abs() < 1e-4), "{s:?}");
                assert!((s.s - 1.0).abs() < 1e-6 && (s.q[3].abs() - 1.0).abs() < 1e-6, "{s:?}");
            }
        }
        // A 40-joint chain has depth 39: six levels.
        let chain = random_rig(&SynthSpec { joints: 40, parent_span: 1, ..SynthSpec::TINY }, 3);
        assert_eq!(chain.skeleton.pmi_levels.len(), 6);
    }

    #[test]
    fn levels_match_the_fixture_plan() {
        let path =
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mhr/rig_small.safetensors");
        let rig = MhrRig::load(path, &Default::default()).unwrap();
        let mut ours = fk_levels(&rig.skeleton.parents);
        let mut theirs = rig.skeleton.pmi_levels.clone();
        for l in ours.iter_mut().chain(theirs.iter_mut()) {
            l.sort();
        }
        assert_eq!(ours, theirs);
    }
}
