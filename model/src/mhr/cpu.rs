//! CPU reference forward of the MHR rig in f64, stage by stage in the reference order:
//! blendshapes → parameter transform → skeleton FK → pose correctives → skinning → keypoints.

use super::rig::{MhrError, MhrRig, CORRECTIVE_SKIPPED_JOINTS, PARAMS_PER_JOINT};

/// Upstream's ln 2 as an f32 constant, so `2^sc` matches its `exp(ln2·sc)` to the last bits.
const LN2_F32: f64 = 0.6931471824645996;

/// A similarity transform: `x ↦ t + R(q)·(s·x)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkelState {
    /// Translation, cm.
    pub t: [f64; 3],
    /// Rotation, quaternion xyzw.
    pub q: QuatXyzw,
    /// Uniform scale.
    pub s: f64,
}

impl SkelState {
    /// The identity transform.
    pub const IDENTITY: Self = Self { t: [0.0; 3], q: [0.0, 0.0, 0.0, 1.0], s: 1.0 };

    /// From the packed `[t(3), q xyzw(4), s]` layout.
    pub fn from_packed(p: &[f64; 8]) -> Self {
        Self { t: [p[0], p[1], p[2]], q: [p[3], p[4], p[5], p[6]], s: p[7] }
    }

    /// To the packed `[t(3), q xyzw(4), s]` layout.
    pub fn packed(&self) -> [f64; 8] {
        [self.t[0], self.t[1], self.t[2], self.q[0], self.q[1], self.q[2], self.q[3], self.s]
    }

    /// `self ∘ child`, renormalising both quaternions first as upstream does.
    pub fn compose(&self, child: &Self) -> Self {
        let q1 = quat_normalize_xyzw(self.q);
        let q2 = quat_normalize_xyzw(child.q);
        let r = quat_rotate_xyzw(q1, child.t);
        Self {
            t: [self.t[0] + self.s * r[0], self.t[1] + self.s * r[1], self.t[2] + self.s * r[2]],
            q: quat_mul_xyzw(q1, q2),
            s: self.s * child.s,
        }
    }

    /// Applies the transform to a point (quaternion assumed unit).
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = quat_rotate_xyzw(self.q, [self.s * p[0], self.s * p[1], self.s * p[2]]);
        [self.t[0] + r[0], self.t[1] + r[1], self.t[2] + r[2]]
    }
}

/// A quaternion in MHR's (and pymomentum's, roma's) order: (x, y, z, w). B3D-99 and MuJoCo use
/// (w, x, y, z) (`b3d_ik::mjcf::orient::QuatWxyz`); the two meet only through
/// `b3d_ik::mjcf::orient::{wxyz_from_xyzw, xyzw_from_wxyz}` (docs/conventions.md).
pub type QuatXyzw = [f64; 4];

/// Hamilton product `a·b` of xyzw quaternions.
pub fn quat_mul_xyzw(a: QuatXyzw, b: QuatXyzw) -> QuatXyzw {
    let [x1, y1, z1, w1] = a;
    let [x2, y2, z2, w2] = b;
    [
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ]
}

/// Unit quaternion (torch's `F.normalize` with eps 1e-12).
pub fn quat_normalize_xyzw(q: QuatXyzw) -> QuatXyzw {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt().max(1e-12);
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// Rotates `v` by unit quaternion `q`: `v + 2·(w·(a×v) + a×(a×v))`.
pub fn quat_rotate_xyzw(q: QuatXyzw, v: [f64; 3]) -> [f64; 3] {
    let a = [q[0], q[1], q[2]];
    let av = cross(a, v);
    let aav = cross(a, av);
    [v[0] + 2.0 * (av[0] * q[3] + aav[0]), v[1] + 2.0 * (av[1] * q[3] + aav[1]), v[2] + 2.0 * (av[2] * q[3] + aav[2])]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Quaternion of `Rz(rz)·Ry(ry)·Rx(rx)` (x applied first).
pub fn euler_xyz_to_quat_xyzw(r: [f64; 3]) -> QuatXyzw {
    let (sr, cr) = (0.5 * r[0]).sin_cos();
    let (sp, cp) = (0.5 * r[1]).sin_cos();
    let (sy, cy) = (0.5 * r[2]).sin_cos();
    [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy]
}

/// Corrective 6D feature of one joint: first two columns of `Rz·Ry·Rx`, with R00 and R11 minus 1.
pub fn corrective_feature(r: [f64; 3]) -> [f64; 6] {
    let (sx, cx) = r[0].sin_cos();
    let (sy, cy) = r[1].sin_cos();
    let (sz, cz) = r[2].sin_cos();
    [cy * cz - 1.0, cy * sz, -sy, -cx * sz + sx * sy * cz, cx * cz + sx * sy * sz - 1.0, sx * cy]
}

/// Converts rig points `[N·3]` (cm, model axes, Y up) to SAM-3D-Body's camera frame: metres with
/// y and z negated (docs/conventions.md#camera-frame-sam-3d-body-and-mhr); rotations are not flipped upstream.
pub fn to_camera_metres(points_cm: &[f64]) -> Vec<f64> {
    points_cm.chunks_exact(3).flat_map(|p| [p[0] / 100.0, -p[1] / 100.0, -p[2] / 100.0]).collect()
}

/// Pieces of the computation that tests can remove, to prove the fixture depends on each.
///
/// Never set these outside tests: every `true` makes the forward wrong on purpose.
#[derive(Clone, Copy, Debug, Default)]
pub struct Ablation {
    /// Drop scale propagation: global scale = local scale, child offsets not scaled by the parent.
    pub no_scale_propagation: bool,
    /// Drop joint pre-rotations from the local rotations.
    pub no_prerotations: bool,
}

/// Options of the CPU forward.
#[derive(Clone, Copy, Debug)]
pub struct CpuOptions {
    /// Apply the pose correctives (upstream `apply_correctives`).
    pub correctives: bool,
    /// Test-only removal of pieces; all off by default.
    pub ablation: Ablation,
}

impl Default for CpuOptions {
    fn default() -> Self {
        Self { correctives: true, ablation: Ablation::default() }
    }
}

/// The three stages of the pose-corrective network.
#[derive(Clone, Debug)]
pub struct CorrectiveStages {
    /// 6D features `[6·(J−2)]`.
    pub features: Vec<f64>,
    /// Hidden units after ReLU `[H]`.
    pub hidden: Vec<f64>,
    /// Vertex offsets `[V·3]`.
    pub offsets: Vec<f64>,
}

/// Every intermediate of one forward pass (one batch item), in cm and model axes.
#[derive(Clone, Debug)]
pub struct MhrTrace {
    /// Joint parameters `[7·J]`, per joint `[tx, ty, tz, rx, ry, rz, sc]`.
    pub joint_params: Vec<f64>,
    /// Local joint states.
    pub local_state: Vec<SkelState>,
    /// Global joint states.
    pub global_state: Vec<SkelState>,
    /// Base + identity shapes `[V·3]`.
    pub rest_identity: Vec<f64>,
    /// `rest_identity` + expression shapes `[V·3]`.
    pub rest_blendshaped: Vec<f64>,
    /// Corrective features `[6·(J−2)]` (zeros when correctives are off).
    pub corr_features: Vec<f64>,
    /// Corrective hidden units after ReLU `[H]` (zeros when correctives are off).
    pub corr_hidden: Vec<f64>,
    /// Corrective vertex offsets `[V·3]` (zeros when correctives are off).
    pub corr_offsets: Vec<f64>,
    /// Skinning input `rest_blendshaped + corr_offsets` `[V·3]`.
    pub rest_corrected: Vec<f64>,
    /// Skinning transforms `global ∘ inverse bind pose`, quaternion renormalised.
    pub skin_transforms: Vec<SkelState>,
    /// Posed vertices `[V·3]`.
    pub vertices: Vec<f64>,
    /// Keypoints `[R·3]`, when the rig has a regressor.
    pub keypoints: Option<Vec<f64>>,
}

fn check_len<T>(input: &'static str, v: &[T], expected: usize) -> Result<(), MhrError> {
    if v.len() == expected {
        Ok(())
    } else {
        Err(MhrError::InputLength { input, found: v.len(), expected })
    }
}

impl MhrRig {
    /// `base + Σ identity·I_k + Σ expr·E_k`; returns (identity-only, full) rest shapes `[V·3]`.
    pub fn blendshapes(&self, identity: &[f64], expr: &[f64]) -> Result<(Vec<f64>, Vec<f64>), MhrError> {
        check_len("identity_coeffs", identity, self.identity_count)?;
        check_len("expr_coeffs", expr, self.expr_count)?;
        let n = self.vertices * 3;
        let mut rest: Vec<f64> = self.base_shape.iter().map(|&x| x as f64).collect();
        for (c, basis) in identity.iter().zip(self.identity_basis.chunks_exact(n)) {
            for (r, b) in rest.iter_mut().zip(basis) {
                *r += c * *b as f64;
            }
        }
        let rest_identity = rest.clone();
        for (c, basis) in expr.iter().zip(self.expr_basis.chunks_exact(n)) {
            for (r, b) in rest.iter_mut().zip(basis) {
                *r += c * *b as f64;
            }
        }
        Ok((rest_identity, rest))
    }

    /// Joint parameters `PT · model_params` `[7·J]`.
    pub fn joint_params(&self, model_params: &[f64]) -> Result<Vec<f64>, MhrError> {
        check_len("model_parameters", model_params, self.model_params)?;
        Ok(self
            .param_transform
            .chunks_exact(self.model_params.max(1))
            .take(self.joints() * PARAMS_PER_JOINT)
            .map(|row| row.iter().zip(model_params).map(|(w, p)| *w as f64 * p).sum())
            .collect())
    }

    /// Local joint states from joint parameters: `t = offset + txyz`, `q = pre · q_xyz`, `s = 2^sc`.
    pub fn local_states(&self, joint_params: &[f64], ablation: Ablation) -> Result<Vec<SkelState>, MhrError> {
        check_len("joint_params", joint_params, self.joints() * PARAMS_PER_JOINT)?;
        let sk = &self.skeleton;
        Ok((0..sk.len())
            .map(|j| {
                let p = &joint_params[j * PARAMS_PER_JOINT..(j + 1) * PARAMS_PER_JOINT];
                let o = sk.offsets[j];
                let qe = euler_xyz_to_quat_xyzw([p[3], p[4], p[5]]);
                let q =
                    if ablation.no_prerotations { qe } else { quat_mul_xyzw(sk.prerotations[j].map(|x| x as f64), qe) };
                SkelState {
                    t: [o[0] as f64 + p[0], o[1] as f64 + p[1], o[2] as f64 + p[2]],
                    q,
                    s: (p[6] * LN2_F32).exp(),
                }
            })
            .collect())
    }

    /// Global joint states by serial FK over parents (which precede children).
    pub fn global_states(&self, local: &[SkelState], ablation: Ablation) -> Result<Vec<SkelState>, MhrError> {
        check_len("local_state", local, self.joints())?;
        let mut global: Vec<SkelState> = Vec::with_capacity(local.len());
        for (j, l) in local.iter().enumerate() {
            let g = match self.skeleton.parents[j] {
                None => SkelState { q: quat_normalize_xyzw(l.q), ..*l },
                Some(p) if ablation.no_scale_propagation => {
                    let parent = SkelState { s: 1.0, ..global[p] };
                    parent.compose(l)
                }
                Some(p) => global[p].compose(l),
            };
            global.push(g);
        }
        Ok(global)
    }

    /// Global joint states by the rig's prefix-multiplication levels (the GPU's order).
    ///
    /// Equals [`MhrRig::global_states`] up to rounding; each level reads the previous one.
    pub fn global_states_levels(&self, local: &[SkelState]) -> Result<Vec<SkelState>, MhrError> {
        check_len("local_state", local, self.joints())?;
        let mut g = local.to_vec();
        for level in &self.skeleton.pmi_levels {
            let prev = g.clone();
            for &(joint, ancestor) in level {
                g[joint] = prev[ancestor].compose(&prev[joint]);
            }
        }
        Ok(g)
    }

    /// Global joint states at all-zero joint parameters (the bind pose).
    pub fn rest_states(&self) -> Vec<SkelState> {
        let zeros = vec![0.0; self.joints() * PARAMS_PER_JOINT];
        let local = self.local_states(&zeros, Ablation::default()).expect("invariant: zeros are sized 7·J");
        self.global_states(&local, Ablation::default()).expect("invariant: local_states returns J states")
    }

    /// Pose correctives from joint parameters: features, ReLU hidden units and vertex offsets.
    pub fn correctives(&self, joint_params: &[f64]) -> Result<CorrectiveStages, MhrError> {
        check_len("joint_params", joint_params, self.joints() * PARAMS_PER_JOINT)?;
        let c = &self.correctives;
        let features: Vec<f64> = (CORRECTIVE_SKIPPED_JOINTS..self.joints())
            .flat_map(|j| {
                let p = &joint_params[j * PARAMS_PER_JOINT + 3..j * PARAMS_PER_JOINT + 6];
                corrective_feature([p[0], p[1], p[2]])
            })
            .collect();
        let mut hidden = vec![0.0; c.hidden];
        for &(h, f, w) in &c.sparse {
            hidden[h] += w as f64 * features[f];
        }
        for h in &mut hidden {
            *h = h.max(0.0);
        }
        let offsets = c
            .dense
            .chunks_exact(c.hidden)
            .map(|row| row.iter().zip(&hidden).filter(|(_, h)| **h != 0.0).map(|(w, h)| *w as f64 * h).sum())
            .collect();
        Ok(CorrectiveStages { features, hidden, offsets })
    }

    /// Skinning transforms `global ∘ inverse bind pose`, quaternion renormalised.
    pub fn skin_transforms(&self, global: &[SkelState]) -> Result<Vec<SkelState>, MhrError> {
        check_len("skel_state", global, self.joints())?;
        Ok(global
            .iter()
            .zip(&self.skinning.inverse_bind_pose)
            .map(|(g, ibp)| {
                let m = g.compose(&SkelState::from_packed(&ibp.map(|x| x as f64)));
                SkelState { q: quat_normalize_xyzw(m.q), ..m }
            })
            .collect())
    }

    /// Linear blend skinning of rest vertices `[V·3]` with the skinning transforms.
    pub fn skin(&self, transforms: &[SkelState], rest: &[f64]) -> Result<Vec<f64>, MhrError> {
        check_len("skin_transforms", transforms, self.joints())?;
        check_len("rest vertices", rest, self.vertices * 3)?;
        let mut out = vec![0.0; rest.len()];
        for inf in &self.skinning.influences {
            let v = inf.vertex;
            let p = transforms[inf.joint].apply([rest[3 * v], rest[3 * v + 1], rest[3 * v + 2]]);
            for d in 0..3 {
                out[3 * v + d] += inf.weight as f64 * p[d];
            }
        }
        Ok(out)
    }

    /// Keypoints `[R·3]` from vertices `[V·3]` and global joint states; `None` without a regressor.
    pub fn keypoints(&self, vertices: &[f64], global: &[SkelState]) -> Result<Option<Vec<f64>>, MhrError> {
        let Some(reg) = self.keypoints.as_ref() else {
            return Ok(None);
        };
        check_len("vertices", vertices, self.vertices * 3)?;
        check_len("skel_state", global, self.joints())?;
        let v = self.vertices;
        Ok(Some(
            reg.rows
                .iter()
                .flat_map(|row| {
                    let mut k = [0.0; 3];
                    for &(c, w) in row {
                        let p = if c < v {
                            [vertices[3 * c], vertices[3 * c + 1], vertices[3 * c + 2]]
                        } else {
                            global[c - v].t
                        };
                        for d in 0..3 {
                            k[d] += w as f64 * p[d];
                        }
                    }
                    k
                })
                .collect(),
        ))
    }

    /// The whole forward for one batch item, keeping every intermediate.
    pub fn forward_cpu(
        &self,
        identity: &[f64],
        model_params: &[f64],
        expr: &[f64],
        options: &CpuOptions,
    ) -> Result<MhrTrace, MhrError> {
        let (rest_identity, rest_blendshaped) = self.blendshapes(identity, expr)?;
        let joint_params = self.joint_params(model_params)?;
        let local_state = self.local_states(&joint_params, options.ablation)?;
        let global_state = self.global_states(&local_state, options.ablation)?;
        let corr = if options.correctives {
            self.correctives(&joint_params)?
        } else {
            CorrectiveStages {
                features: vec![0.0; self.correctives.features],
                hidden: vec![0.0; self.correctives.hidden],
                offsets: vec![0.0; self.vertices * 3],
            }
        };
        let CorrectiveStages { features: corr_features, hidden: corr_hidden, offsets: corr_offsets } = corr;
        let rest_corrected: Vec<f64> = rest_blendshaped.iter().zip(&corr_offsets).map(|(a, b)| a + b).collect();
        let skin_transforms = self.skin_transforms(&global_state)?;
        let vertices = self.skin(&skin_transforms, &rest_corrected)?;
        let keypoints = self.keypoints(&vertices, &global_state)?;
        Ok(MhrTrace {
            joint_params,
            local_state,
            global_state,
            rest_identity,
            rest_blendshaped,
            corr_features,
            corr_hidden,
            corr_offsets,
            rest_corrected,
            skin_transforms,
            vertices,
            keypoints,
        })
    }
}
