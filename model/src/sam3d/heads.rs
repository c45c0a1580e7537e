//! Pose and camera heads with MHR in the loop (frames and rotation orders: docs/conventions.md):
//! the 519-number pose vector → 204 MHR model parameters (6D global rotation as roma "ZYX",
//! body continuous pose → 133 Euler parameters, hand PCA → 27 angles per hand, scale PCA), the MHR
//! rig forward, 70 keypoints, weak-perspective camera → translation and the 2D projection.

use crate::mhr::cpu::CpuOptions;
use crate::mhr::{KeypointRegressor, MhrRig, SkelState};

use super::error::Sam3dError;
use super::nn::{Linear, Mlp};
use super::weights::{
    Sam3dConfig, Sam3dWeights, BODY_CONT, CAM_DIM, FACE_DIM, HAND_ANGLES, HAND_CONT, KEYPOINTS, POSE_DIM, SHAPE_DIM,
};

/// Offsets of the pose vector's parts.
pub mod split {
    /// 6D global rotation.
    pub const ROT: usize = 0;
    /// Body continuous pose (260).
    pub const BODY: usize = 6;
    /// Identity coefficients (45).
    pub const SHAPE: usize = 266;
    /// Scale PCA coefficients (28).
    pub const SCALE: usize = 311;
    /// Hand PCA coefficients, left then right (2 × 54).
    pub const HAND: usize = 339;
    /// Face expression (72, multiplied by 0).
    pub const FACE: usize = 447;
}

/// Body Euler parameters the body pose converts to (the first 130 drive MHR).
pub const BODY_PARAMS: usize = 133;

/// 3-DoF joints of the body continuous pose: where each (rx, ry, rz) triple goes in the 133.
pub const BODY_TRIPLES: [[usize; 3]; 23] = [
    [0, 2, 4],
    [6, 8, 10],
    [12, 13, 14],
    [15, 16, 17],
    [18, 19, 20],
    [21, 22, 23],
    [24, 25, 26],
    [27, 28, 29],
    [34, 35, 36],
    [37, 38, 39],
    [44, 45, 46],
    [53, 54, 55],
    [64, 65, 66],
    [85, 69, 73],
    [86, 70, 79],
    [87, 71, 82],
    [88, 72, 76],
    [91, 92, 93],
    [112, 96, 100],
    [113, 97, 106],
    [114, 98, 109],
    [115, 99, 103],
    [130, 131, 132],
];

/// 1-DoF joints of the body continuous pose (one (sin, cos) pair each), in order.
pub const BODY_SINGLES: [usize; 58] = [
    1, 3, 5, 7, 9, 11, 30, 31, 32, 33, 40, 41, 42, 43, 47, 48, 49, 50, 51, 52, 56, 57, 58, 59, 60, 61, 62, 63, 67, 68,
    74, 75, 77, 78, 80, 81, 83, 84, 89, 90, 94, 95, 101, 102, 104, 105, 107, 108, 110, 111, 116, 117, 118, 119, 120,
    121, 122, 123,
];

/// Translation slots of the body pose.
pub const BODY_TRANSLATIONS: [usize; 6] = [124, 125, 126, 127, 128, 129];

/// DoFs of the 16 hand joints, in the order their numbers appear in a hand's 54.
pub const HAND_DOFS: [usize; 16] = [3, 1, 1, 3, 1, 1, 3, 1, 1, 3, 1, 1, 2, 3, 1, 1];

type Mat3 = [[f64; 3]; 3];

fn norm3(a: [f64; 3]) -> [f64; 3] {
    // torch F.normalize: divide by max(|a|, 1e-12).
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt().max(1e-12);
    [a[0] / n, a[1] / n, a[2] / n]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn columns(c0: [f64; 3], c1: [f64; 3], c2: [f64; 3]) -> Mat3 {
    [[c0[0], c1[0], c2[0]], [c0[1], c1[1], c2[1]], [c0[2], c1[2], c2[2]]]
}

/// Global-rotation 6D → matrix (Gram–Schmidt): columns b1 = n(a1), b2 = n(a2 − (b1·a2) b1), b1×b2.
pub fn rot6d_to_rotmat(p: &[f64]) -> Mat3 {
    let a1 = [p[0], p[1], p[2]];
    let a2 = [p[3], p[4], p[5]];
    let b1 = norm3(a1);
    let d = dot(b1, a2);
    let b2 = norm3([a2[0] - d * b1[0], a2[1] - d * b1[1], a2[2] - d * b1[2]]);
    columns(b1, b2, cross(b1, b2))
}

/// roma `rotmat_to_euler("ZYX", R)`: intrinsic Z-Y-X angles with R = Rz·Ry·Rx, returned as
/// (θz, θy, θx) — the order the network's MHR params 3..5 were trained with.
pub fn rotmat_to_euler_zyx(r: &Mat3) -> [f64; 3] {
    let sy = -r[2][0];
    let y = sy.clamp(-1.0, 1.0).asin();
    if (r[0][0].hypot(r[1][0])) < 1e-6 {
        // Gimbal lock: fold the x rotation into z.
        return [(-r[0][1]).atan2(r[1][1]), y, 0.0];
    }
    [r[1][0].atan2(r[0][0]), y, r[2][1].atan2(r[2][2])]
}

/// Body/hand 6D → matrix: x = n(a), z = n(x×b), y = z×x, R = [x y z].
pub fn cont6d_to_rotmat(a: [f64; 3], b: [f64; 3]) -> Mat3 {
    let x = norm3(a);
    let z = norm3(cross(x, b));
    let y = cross(z, x);
    columns(x, y, z)
}

/// Euler XYZ (R = Rz·Ry·Rx) as MHR joints use: (rx, ry, rz).
pub fn rotmat_to_euler_xyz(r: &Mat3) -> [f64; 3] {
    let c = (r[0][0] * r[0][0] + r[1][0] * r[1][0]).sqrt();
    if c < 1e-6 {
        return [(-r[1][2]).atan2(r[1][1]), (-r[2][0]).atan2(c), 0.0];
    }
    [r[2][1].atan2(r[2][2]), (-r[2][0]).atan2(c), r[1][0].atan2(r[0][0])]
}

fn six(p: &[f64]) -> [f64; 3] {
    rotmat_to_euler_xyz(&cont6d_to_rotmat([p[0], p[1], p[2]], [p[3], p[4], p[5]]))
}

/// Body continuous pose (260) → the 133 body Euler parameters, hands (62..115) and jaw
/// (130..132) zeroed as upstream does before the hands are inserted.
pub fn body_cont_to_params(cont: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; BODY_PARAMS];
    for (j, idx) in BODY_TRIPLES.iter().enumerate() {
        let e = six(&cont[6 * j..6 * j + 6]);
        for k in 0..3 {
            out[idx[k]] = e[k];
        }
    }
    let base = 6 * BODY_TRIPLES.len();
    for (j, &i) in BODY_SINGLES.iter().enumerate() {
        out[i] = cont[base + 2 * j].atan2(cont[base + 2 * j + 1]);
    }
    let base = base + 2 * BODY_SINGLES.len();
    for (j, &i) in BODY_TRANSLATIONS.iter().enumerate() {
        out[i] = cont[base + j];
    }
    out[62..116].iter_mut().for_each(|v| *v = 0.0);
    out[130..133].iter_mut().for_each(|v| *v = 0.0);
    out
}

/// One hand's 54 continuous numbers (after the PCA) → its 27 Euler angles, joint by joint.
pub fn hand_cont_to_angles(h: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(HAND_ANGLES);
    let mut at = 0;
    for &dof in &HAND_DOFS {
        match dof {
            3 => {
                out.extend(six(&h[at..at + 6]));
                at += 6;
            }
            n => {
                for _ in 0..n {
                    out.push(h[at].atan2(h[at + 1]));
                    at += 2;
                }
            }
        }
    }
    out
}

/// Quaternion xyzw → rotation matrix (normalised first).
pub fn quat_xyzw_to_rotmat(q: [f64; 4]) -> Mat3 {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt().max(1e-12);
    let (x, y, z, w) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Per-crop camera and geometry the heads need.
#[derive(Clone, Copy, Debug)]
pub struct CropCamera {
    /// Person box centre in full-image pixels.
    pub bbox_center: [f32; 2],
    /// Square crop side S in full-image pixels.
    pub bbox_scale: f32,
    /// Full image → crop affine (2×3).
    pub affine: [[f32; 3]; 2],
    /// Intrinsics K (3×3).
    pub cam_int: [[f32; 3]; 3],
    /// Crop size the network sees (512, 512).
    pub img_size: [f32; 2],
}

/// Everything the heads produce for one person after one decoder layer.
#[derive(Clone, Debug, Default)]
pub struct HeadOutput {
    /// Raw pose MLP output (before `+ init_pose`), 519.
    pub pose_proj: Vec<f32>,
    /// Raw camera MLP output (before `+ init_camera`), 3.
    pub cam_proj: Vec<f32>,
    /// `[global 6D, body continuous 260]`.
    pub pred_pose_raw: Vec<f32>,
    /// roma ZYX Euler of the global rotation, (z, y, x).
    pub global_rot: [f64; 3],
    /// 133 body Euler parameters (hands and jaw zeroed).
    pub body_pose: Vec<f64>,
    /// Identity coefficients (45).
    pub shape: Vec<f32>,
    /// Scale PCA coefficients (28).
    pub scale: Vec<f32>,
    /// Hand PCA coefficients (108).
    pub hand: Vec<f32>,
    /// Face expression (72, all 0).
    pub face: Vec<f32>,
    /// The 204 MHR model parameters.
    pub model_params: Vec<f64>,
    /// Rig vertices, cm, model axes `[V·3]`.
    pub verts_cm: Vec<f64>,
    /// Rig global joint states.
    pub skel_state: Vec<SkelState>,
    /// Vertices, metres, camera axes (y, z negated), untranslated `[V·3]`.
    pub vertices: Vec<f64>,
    /// Joint positions, metres, camera axes `[J·3]`.
    pub joint_coords: Vec<f64>,
    /// Global joint rotations (not negated), row-major 3×3 each.
    pub joint_global_rots: Vec<Mat3>,
    /// 70 keypoints, metres, camera axes, untranslated `[70·3]`.
    pub keypoints_3d: Vec<f64>,
    /// Camera head output `proj + init_camera`.
    pub pred_cam: [f32; 3],
    /// Camera translation, metres.
    pub cam_t: [f64; 3],
    /// Focal length K[0,0].
    pub focal_length: f64,
    /// 70 keypoints in full-image pixels `[70·2]`.
    pub keypoints_2d: Vec<f64>,
    /// Their camera depth.
    pub keypoints_2d_depth: Vec<f64>,
    /// Keypoints in crop coordinates in [-0.5, 0.5] `[70·2]`.
    pub keypoints_2d_cropped: Vec<f64>,
    /// Projected vertices in full-image pixels `[V·2]`.
    pub vertices_2d: Vec<f64>,
}

/// The pose head, camera head, MHR-head buffers and the rig.
#[derive(Clone, Debug)]
pub struct MhrHead {
    pose_proj: Mlp,
    cam_proj: Mlp,
    init_pose: Vec<f32>,
    init_camera: Vec<f32>,
    scale_mean: Vec<f64>,
    scale_comps: Vec<f64>,
    hand_mean: Vec<f64>,
    hand_comps: Vec<f64>,
    hand_idx: [Vec<usize>; 2],
    scales: usize,
    rig: MhrRig,
    /// Camera scale factor k (1 for the body head, 10 for the hand head).
    cam_scale_factor: f64,
}

impl MhrHead {
    /// Loads the body branch's heads (`head_pose.*`, `head_camera.*`, `init_pose`, `init_camera`)
    /// and checks that `rig` matches the head's joint, vertex and parameter counts.
    pub fn load(w: &Sam3dWeights, rig: MhrRig) -> Result<Self, Sam3dError> {
        let c: &Sam3dConfig = w.config();
        let file = w.file().to_string();
        if rig.joints() != c.joints || rig.vertices != c.mapping_vertices || rig.model_params != c.model_params() {
            return Err(Sam3dError::Architecture {
                file,
                detail: format!(
                    "the MHR rig has {} joints, {} vertices and {} model parameters; the head expects {} joints \
                     (`head_pose.joint_rotation`), {} vertices (`head_pose.keypoint_mapping` columns − joints) and {} parameters",
                    rig.joints(), rig.vertices, rig.model_params, c.joints, c.mapping_vertices, c.model_params()
                ),
            });
        }
        if rig.identity_count != SHAPE_DIM || rig.expr_count != FACE_DIM {
            return Err(Sam3dError::Architecture {
                file,
                detail: format!(
                    "the MHR rig has {} identity and {} expression shapes, the pose head predicts {SHAPE_DIM} and {FACE_DIM}",
                    rig.identity_count, rig.expr_count
                ),
            });
        }
        let f64s = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<_>>();
        let cols = c.mapping_vertices + c.joints;
        let mapping = w.tensor("head_pose.keypoint_mapping", &[c.keypoint_rows, cols])?;
        // The rig evaluates the first 70 mapping rows itself (CPU and GPU forwards alike).
        let mut rig = rig;
        rig.keypoints = Some(KeypointRegressor::from_dense(KEYPOINTS, cols, &mapping[..KEYPOINTS * cols])?);
        let pose_params = 136;
        Ok(Self {
            pose_proj: Mlp::load_relu(w, "head_pose.proj", c.dim, c.pose_hidden, POSE_DIM)?,
            cam_proj: Mlp::load_relu(w, "head_camera.proj", c.dim, c.cam_hidden, CAM_DIM)?,
            init_pose: w.tensor("init_pose.weight", &[1, POSE_DIM])?,
            init_camera: w.tensor("init_camera.weight", &[1, CAM_DIM])?,
            scale_mean: f64s(w.tensor("head_pose.scale_mean", &[c.scales])?),
            scale_comps: f64s(w.tensor("head_pose.scale_comps", &[c.scale_comps, c.scales])?),
            hand_mean: f64s(w.tensor("head_pose.hand_pose_mean", &[HAND_CONT])?),
            hand_comps: f64s(w.tensor("head_pose.hand_pose_comps", &[HAND_CONT, HAND_CONT])?),
            hand_idx: [
                w.indices("head_pose.hand_joint_idxs_left", &[HAND_ANGLES], pose_params)?,
                w.indices("head_pose.hand_joint_idxs_right", &[HAND_ANGLES], pose_params)?,
            ],
            scales: c.scales,
            rig,
            cam_scale_factor: 1.0,
        })
    }

    /// The rig the head evaluates.
    pub fn rig(&self) -> &MhrRig {
        &self.rig
    }

    /// `init_pose` (519) and `init_camera` (3): the residual bases and the first previous estimate.
    pub fn init_estimate(&self) -> (&[f32], &[f32]) {
        (&self.init_pose, &self.init_camera)
    }

    /// The two head MLPs on the normalised pose token: `(pose_proj, cam_proj)`.
    pub fn project(&self, token: &[f32]) -> (Vec<f32>, Vec<f32>) {
        (self.pose_proj.forward(token), self.cam_proj.forward(token))
    }

    /// Pose vector (519, incl. `init_pose`) → the 204 MHR parameters plus the named slices.
    pub fn model_params(&self, pred: &[f32], out: &mut HeadOutput) {
        let p: Vec<f64> = pred.iter().map(|v| *v as f64).collect();
        let rot = rot6d_to_rotmat(&p[split::ROT..split::ROT + 6]);
        out.global_rot = rotmat_to_euler_zyx(&rot);
        out.body_pose = body_cont_to_params(&p[split::BODY..split::BODY + BODY_CONT]);
        out.pred_pose_raw = pred[..split::SHAPE].to_vec();
        out.shape = pred[split::SHAPE..split::SCALE].to_vec();
        out.scale = pred[split::SCALE..split::HAND].to_vec();
        out.hand = pred[split::HAND..split::FACE].to_vec();
        out.face = pred[split::FACE..POSE_DIM].iter().map(|v| v * 0.0).collect();
        let mut pose = vec![0.0; 136];
        pose[3..6].copy_from_slice(&out.global_rot);
        pose[6..136].copy_from_slice(&out.body_pose[..130]);
        for (side, idx) in self.hand_idx.iter().enumerate() {
            let x = &p[split::HAND + side * HAND_CONT..split::HAND + (side + 1) * HAND_CONT];
            let h: Vec<f64> = (0..HAND_CONT)
                .map(|j| {
                    self.hand_mean[j] + (0..HAND_CONT).map(|i| x[i] * self.hand_comps[i * HAND_CONT + j]).sum::<f64>()
                })
                .collect();
            for (a, &slot) in hand_cont_to_angles(&h).iter().zip(idx) {
                pose[slot] = *a;
            }
        }
        let nc = self.scale_comps.len() / self.scales;
        let s = &p[split::SCALE..split::SCALE + nc];
        let scales = (0..self.scales)
            .map(|j| self.scale_mean[j] + (0..nc).map(|i| s[i] * self.scale_comps[i * self.scales + j]).sum::<f64>());
        pose.extend(scales);
        out.model_params = pose;
    }

    /// Runs the rig on `out.model_params` and `out.shape`; fills vertices, joints, keypoints.
    pub fn mhr(&self, out: &mut HeadOutput) -> Result<(), Sam3dError> {
        let shape: Vec<f64> = out.shape.iter().map(|v| *v as f64).collect();
        let expr = vec![0.0; self.rig.expr_count];
        let t = self.rig.forward_cpu(
            &shape,
            &out.model_params,
            &expr,
            &CpuOptions { correctives: true, ..Default::default() },
        )?;
        let joints_cm: Vec<f64> = t.global_state.iter().flat_map(|s| s.t).collect();
        let kp_cm =
            t.keypoints.ok_or_else(|| Sam3dError::input("rig", "the MHR head's rig lost its keypoint regressor"))?;
        out.vertices = crate::mhr::to_camera_metres(&t.vertices);
        out.joint_coords = crate::mhr::to_camera_metres(&joints_cm);
        out.keypoints_3d = crate::mhr::to_camera_metres(&kp_cm);
        out.joint_global_rots = t.global_state.iter().map(|s| quat_xyzw_to_rotmat(s.q)).collect();
        out.verts_cm = t.vertices;
        out.skel_state = t.global_state;
        Ok(())
    }

    /// Weak-perspective camera → translation, and the perspective projection of keypoints and
    /// vertices to full-image pixels and crop coordinates.
    pub fn camera(&self, pred_cam: [f32; 3], cam: &CropCamera, out: &mut HeadOutput) {
        let k = cam.cam_int.map(|r| r.map(f64::from));
        let (s, tx, ty) = (-(pred_cam[0] as f64), pred_cam[1] as f64, -(pred_cam[2] as f64));
        let bs = cam.bbox_scale as f64 * s * self.cam_scale_factor + 1e-8;
        let f = k[0][0];
        let tz = 2.0 * f / bs;
        let cx = 2.0 * (cam.bbox_center[0] as f64 - k[0][2]) / bs;
        let cy = 2.0 * (cam.bbox_center[1] as f64 - k[1][2]) / bs;
        out.pred_cam = pred_cam;
        out.cam_t = [tx + cx, ty + cy, tz];
        out.focal_length = f;
        let t = out.cam_t;
        let project = |p: &[f64]| -> ([f64; 2], f64) {
            let x = [p[0] + t[0], p[1] + t[1], p[2] + t[2]];
            let u = (k[0][0] * x[0] + k[0][1] * x[1] + k[0][2] * x[2]) / x[2];
            let v = (k[1][0] * x[0] + k[1][1] * x[1] + k[1][2] * x[2]) / x[2];
            ([u, v], x[2])
        };
        out.keypoints_2d.clear();
        out.keypoints_2d_depth.clear();
        out.keypoints_2d_cropped.clear();
        let m = cam.affine.map(|r| r.map(f64::from));
        for p in out.keypoints_3d.chunks_exact(3) {
            let (uv, z) = project(p);
            out.keypoints_2d.extend(uv);
            out.keypoints_2d_depth.push(z);
            for (d, size) in cam.img_size.iter().enumerate() {
                let c = m[d][0] * uv[0] + m[d][1] * uv[1] + m[d][2];
                out.keypoints_2d_cropped.push(c / *size as f64 - 0.5);
            }
        }
        out.vertices_2d = out.vertices.chunks_exact(3).flat_map(|p| project(p).0).collect();
    }

    /// The pose-head MLP (`head_pose.proj`).
    pub fn pose_mlp(&self) -> &Mlp {
        &self.pose_proj
    }

    /// The camera-head MLP (`head_camera.proj`).
    pub fn cam_mlp(&self) -> &Mlp {
        &self.cam_proj
    }

    /// `cam_proj + init_camera`.
    pub fn pred_cam(&self, cam_proj: &[f32]) -> [f32; 3] {
        [0, 1, 2].map(|i| cam_proj[i] + self.init_camera[i])
    }

    /// Head outputs up to the 204 model parameters (no rig, no camera) from the raw MLP outputs.
    pub fn params_only(&self, pose_proj: Vec<f32>, cam_proj: Vec<f32>) -> HeadOutput {
        let pred: Vec<f32> = pose_proj.iter().zip(&self.init_pose).map(|(a, b)| a + b).collect();
        let mut out = HeadOutput { pose_proj, cam_proj, ..Default::default() };
        self.model_params(&pred, &mut out);
        out
    }

    /// The whole head on one normalised pose token.
    pub fn run(&self, token: &[f32], cam: &CropCamera) -> Result<HeadOutput, Sam3dError> {
        let (pose_proj, cam_proj) = self.project(token);
        self.finish(pose_proj, cam_proj, cam)
    }

    /// The head after its MLPs (shared by the CPU and GPU paths).
    pub fn finish(&self, pose_proj: Vec<f32>, cam_proj: Vec<f32>, cam: &CropCamera) -> Result<HeadOutput, Sam3dError> {
        let pc = self.pred_cam(&cam_proj);
        let mut out = self.params_only(pose_proj, cam_proj);
        self.mhr(&mut out)?;
        self.camera(pc, cam, &mut out);
        Ok(out)
    }
}

/// The hand-box head: `bbox_embed` (3-layer ReLU MLP → 4, sigmoid) and `hand_cls_embed` logits.
#[derive(Clone, Debug)]
pub struct HandBoxHead {
    layers: [Linear; 3],
    cls: Linear,
}

/// Hand boxes of one person.
#[derive(Clone, Debug, Default)]
pub struct HandBoxes {
    /// (cx, cy, w, h) crop fractions for [left, right].
    pub boxes: [[f64; 4]; 2],
    /// `hand_cls_embed` logits (unused upstream), [left, right] × 2.
    pub logits: [[f32; 2]; 2],
    /// Full-image xyxy boxes [left, right].
    pub xyxy: [[f64; 4]; 2],
}

impl HandBoxHead {
    /// Loads `bbox_embed.layers.{0,1,2}` and `hand_cls_embed`.
    pub fn load(w: &Sam3dWeights) -> Result<Self, Sam3dError> {
        let d = w.config().dim;
        Ok(Self {
            layers: [
                Linear::load(w, "bbox_embed.layers.0", d, d)?,
                Linear::load(w, "bbox_embed.layers.1", d, d)?,
                Linear::load(w, "bbox_embed.layers.2", 4, d)?,
            ],
            cls: Linear::load(w, "hand_cls_embed", 2, d)?,
        })
    }

    /// Boxes from the two normalised hand-box tokens `[2·D]`.
    pub fn run(&self, tokens: &[f32], cam: &CropCamera) -> HandBoxes {
        let mut h = tokens.to_vec();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h);
            if i < 2 {
                h.iter_mut().for_each(|v| *v = v.max(0.0));
            }
        }
        let logits = self.cls.forward(tokens);
        let mut out = HandBoxes::default();
        let m = cam.affine.map(|r| r.map(f64::from));
        for s in 0..2 {
            let b = [0, 1, 2, 3].map(|i| 1.0 / (1.0 + (-(h[4 * s + i] as f64)).exp()));
            out.boxes[s] = b;
            out.logits[s] = [logits[2 * s], logits[2 * s + 1]];
            let (w, hh) = (cam.img_size[0] as f64, cam.img_size[1] as f64);
            let (cx, cy) = (b[0] * w, b[1] * hh);
            let side = (b[2] * w).max(b[3] * hh);
            let c = [(cx - m[0][2]) / m[0][0], (cy - m[1][2]) / m[1][1]];
            let half = side / m[0][0] / 2.0;
            out.xyxy[s] = [c[0] - half, c[1] - half, c[0] + half, c[1] + half];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rz_ry_rx(z: f64, y: f64, x: f64) -> Mat3 {
        let (sz, cz) = z.sin_cos();
        let (sy, cy) = y.sin_cos();
        let (sx, cx) = x.sin_cos();
        let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
        let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
        let rx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
        let mul = |a: Mat3, b: Mat3| -> Mat3 {
            std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
        };
        mul(mul(rz, ry), rx)
    }

    #[test]
    fn euler_conventions_round_trip() {
        for &(z, y, x) in &[(0.3, -0.4, 1.1), (-2.9, 1.2, -0.2), (1.0, 0.0, 3.0)] {
            let r = rz_ry_rx(z, y, x);
            let zyx = rotmat_to_euler_zyx(&r);
            let xyz = rotmat_to_euler_xyz(&r);
            for (a, b) in zyx.iter().zip([z, y, x]) {
                assert!((a - b).abs() < 1e-12, "zyx {zyx:?} vs {:?}", [z, y, x]);
            }
            for (a, b) in xyz.iter().zip([x, y, z]) {
                assert!((a - b).abs() < 1e-12, "xyz {xyz:?} vs {:?}", [x, y, z]);
            }
            // The rig's Euler quaternion builds the same matrix.
            let q = quat_xyzw_to_rotmat(crate::mhr::cpu::euler_xyz_to_quat_xyzw([x, y, z]));
            for i in 0..3 {
                for j in 0..3 {
                    assert!((q[i][j] - r[i][j]).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn six_d_of_identity_columns_is_identity_and_orthonormalises() {
        let r = rot6d_to_rotmat(&[2.0, 0.0, 0.0, 0.5, 3.0, 0.0]);
        let c = cont6d_to_rotmat([2.0, 0.0, 0.0], [0.5, 3.0, 0.0]);
        for i in 0..3 {
            for j in 0..3 {
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((r[i][j] - e).abs() < 1e-15 && (c[i][j] - e).abs() < 1e-15, "{r:?} {c:?}");
            }
        }
    }

    #[test]
    fn body_and_hand_tables_fill_every_slot_once() {
        let mut seen = [0usize; BODY_PARAMS];
        BODY_TRIPLES.iter().flatten().chain(&BODY_SINGLES).chain(&BODY_TRANSLATIONS).for_each(|&i| seen[i] += 1);
        assert!(seen.iter().all(|&n| n == 1), "{seen:?}");
        assert_eq!(6 * BODY_TRIPLES.len() + 2 * BODY_SINGLES.len() + BODY_TRANSLATIONS.len(), BODY_CONT);
        let cont: Vec<f64> = (0..BODY_CONT).map(|i| (i as f64 * 0.37).sin() + 0.1).collect();
        let p = body_cont_to_params(&cont);
        assert!(p[62..116].iter().chain(&p[130..]).all(|v| *v == 0.0));
        assert_eq!(p[124], cont[254]);
        assert_eq!(p[1], cont[138].atan2(cont[139]));
        let h: Vec<f64> = (0..HAND_CONT).map(|i| (i as f64 * 0.71).cos() + 0.2).collect();
        let a = hand_cont_to_angles(&h);
        assert_eq!(a.len(), HAND_ANGLES);
        assert_eq!(a[3], h[6].atan2(h[7]));
    }
}
