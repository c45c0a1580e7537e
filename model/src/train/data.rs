//! What training reads: cached rows of the frozen model's outputs (docs/train.md#data), and a
//! synthetic distillation set with a known answer for tests and benches.

use b3d_engine::rng::Rng;
use b3d_ik::lm::cpu::IkModel;
use b3d_ik::lm::State;
use b3d_ik::mjcf::JointType;

use super::TrainError;
use crate::biomech_head::{NetLayout, MHR_POSE};

/// Rows of distillation data in memory: the shard layout (docs/train_data.md), inputs of the
/// head and the MHR marker targets.
pub type DistillSet = crate::shards::Shard;

impl DistillSet {
    /// Markers per row.
    pub fn markers(&self) -> usize {
        self.target_weight.len() / self.n.max(1)
    }

    /// Checks the sizes against each other and `nm` markers; a missing target (NaN) must carry
    /// weight 0 (the loader sets that), every other value must be finite.
    pub fn check(&self, nm: usize) -> Result<(), TrainError> {
        let n = self.n;
        let bad = |what: &str, detail: String| Err(TrainError::Data(format!("{what}: {detail}")));
        for (what, len, width) in [
            ("pose_token", self.pose_token.len(), self.token_width),
            ("mhr_pose", self.mhr_pose.len(), MHR_POSE),
            ("targets", self.targets.len(), 3 * nm),
            ("target_weight", self.target_weight.len(), nm),
            ("subject", self.subject.len(), 1),
        ] {
            if len != n * width {
                return bad(what, format!("{len} values, expected [{n}, {width}]"));
            }
        }
        if n == 0 || self.token_width == 0 {
            return bad("data", "no rows (or a zero token width)".into());
        }
        for (what, x, w) in [("pose_token", &self.pose_token, self.token_width), ("mhr_pose", &self.mhr_pose, MHR_POSE)]
        {
            if let Some(i) = x.iter().position(|v| !v.is_finite()) {
                return bad(what, format!("row {}, element {} is {}", i / w, i % w, x[i]));
            }
        }
        for (i, &w) in self.target_weight.iter().enumerate() {
            let t = &self.targets[3 * i..3 * i + 3];
            if !(w.is_finite() && w >= 0.0) {
                return bad("target_weight", format!("row {}, marker {} is {w}", i / nm, i % nm));
            }
            if w > 0.0 && t.iter().any(|v| !v.is_finite()) {
                return bad("targets", format!("row {}, marker {} is {t:?} with weight {w}", i / nm, i % nm));
            }
        }
        Ok(())
    }

    /// The rows `rows` as a new set (held-out splits).
    pub fn subset(&self, rows: &[usize]) -> DistillSet {
        let take = |x: &[f32], w: usize| rows.iter().flat_map(|&r| x[r * w..(r + 1) * w].iter().copied()).collect();
        let nm = self.markers();
        DistillSet {
            token_width: self.token_width,
            n: rows.len(),
            pose_token: take(&self.pose_token, self.token_width),
            mhr_pose: take(&self.mhr_pose, MHR_POSE),
            targets: take(&self.targets, 3 * nm),
            target_weight: take(&self.target_weight, nm),
            subject: rows.iter().map(|&r| self.subject[r]).collect(),
        }
    }
}

/// A synthetic set and the states that made it.
pub struct Synthetic {
    /// The data.
    pub set: DistillSet,
    /// The true B3D-99 state of each row.
    pub truth: Vec<State>,
}

/// `n` rows of a synthetic distillation problem with a known answer (docs/train.md#synthetic):
/// B3D-99 in gait poses (random phase, heading within ±`yaw` rad, position within ±0.3 m), one
/// scale set per subject of 8 rows, markers from FK plus `noise` metres of noise as targets, and
/// as "pose token" a fixed random encoding of the pose: `tanh(P·f)` of the network-space pose
/// and scale features `f` (positions ×3, deltas ×20; `P` drawn from `seed`), with `mhr_pose` a
/// second random projection.
pub fn synthetic(
    ik: &IkModel,
    n: usize,
    token_width: usize,
    yaw: f64,
    noise: f64,
    seed: u64,
) -> Result<Synthetic, TrainError> {
    let mut rng = Rng::new(seed);
    let layout = NetLayout::of(&ik.model);
    let ng = ik.scale.ngroups();
    let nf = layout.net + ng;
    // The encodings are fixed by the seed, before any row is drawn.
    let p: Vec<f32> = rng.normal(token_width * nf).into_iter().map(|v| v * 1.5 / (nf as f32).sqrt()).collect();
    let q: Vec<f32> = rng.normal(MHR_POSE * nf).into_iter().map(|v| v / (nf as f32).sqrt()).collect();
    let nm = ik.nmarkers();
    let mut set = DistillSet {
        token_width,
        n,
        pose_token: Vec::with_capacity(n * token_width),
        mhr_pose: Vec::with_capacity(n * MHR_POSE),
        targets: Vec::with_capacity(n * 3 * nm),
        target_weight: Vec::with_capacity(n * nm),
        subject: Vec::with_capacity(n),
    };
    let mut truth = Vec::with_capacity(n);
    let mut delta = vec![0.0; ng];
    for r in 0..n {
        if r % 8 == 0 {
            delta = (0..ng).map(|_| rng.uniform_f64(-0.05, 0.05)).collect();
        }
        let mut qpos = b3d_ik::fit::example::pose(rng.uniform_f64(0.0, 1.0));
        let heading = rng.uniform_f64(-yaw, yaw);
        if let Some(root) = ik.model.joints.iter().find(|j| j.kind == JointType::Free) {
            let a = root.qpos_adr;
            qpos[a] = rng.uniform_f64(-0.3, 0.3);
            qpos[a + 1] = rng.uniform_f64(-0.3, 0.3);
            let (c, s) = ((heading / 2.0).cos(), (heading / 2.0).sin());
            let q0 = [qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]];
            // World z rotation on the left: (c, 0, 0, s) ⊗ q0.
            let rot = [c * q0[0] - s * q0[3], c * q0[1] - s * q0[2], c * q0[2] + s * q0[1], c * q0[3] + s * q0[0]];
            qpos[a + 3..a + 7].copy_from_slice(&rot);
        }
        let state = State { qpos, delta: delta.clone(), offsets: vec![0.0; 3 * ik.model.sites.len()] };
        let t = b3d_ik::lm::Targets::synthetic(ik, &state, noise, &mut rng)
            .map_err(|e| TrainError::Data(format!("synthetic row {r}: {e}")))?;
        // Features of comparable spread: positions (±0.3 m) and deltas (±0.05) are scaled up to
        // the ±1 of the 6D entries and angles, so that no part of the pose is drowned.
        let mut f = layout.to_net(&state.qpos);
        if let Some(root) = layout.blocks.iter().find(|b| b.kind == crate::biomech_head::BlockKind::Free) {
            f[root.net..root.net + 3].iter_mut().for_each(|v| *v *= 3.0);
        }
        f.extend(state.delta.iter().map(|&d| 20.0 * d as f32));
        for row in p.chunks_exact(nf) {
            set.pose_token.push(row.iter().zip(&f).map(|(a, b)| a * b).sum::<f32>().tanh());
        }
        for row in q.chunks_exact(nf) {
            set.mhr_pose.push(row.iter().zip(&f).map(|(a, b)| a * b).sum::<f32>());
        }
        for (pos, w) in t.positions.iter().zip(&t.weights) {
            set.targets.extend(pos.iter().map(|&v| v as f32));
            set.target_weight.push(*w as f32);
        }
        set.subject.push((r / 8) as i64);
        truth.push(state);
    }
    Ok(Synthetic { set, truth })
}
