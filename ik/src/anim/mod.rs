//! Animation exports of a fitted trajectory (docs/fit.md#animation): the B3D-99 skeleton as an
//! animated glTF binary ([`glb`]) with the markers as child nodes, and as BVH ([`bvh`]).
//!
//! Both start from [`Skeleton::from_states`]: forward kinematics of every solved frame with its
//! own scales and marker offsets, kept as each body's transform relative to its parent body and
//! each marker's position in its body, plus the rotation that turns the lab's vertical into +Y
//! (glTF is Y-up, and BVH tools assume it). The lab's vertical is read from the fit itself — the
//! lab axis nearest to the pelvis's up direction (the world's +Z at B3D-99's neutral pose) over
//! the frames — since a lab file may be Y-up (OpenSim) or Z-up (most C3D), and the fit keeps the
//! file's frame (docs/fit.md).

pub mod bvh;
pub mod glb;

use crate::fk::{self, Params};
use crate::lm::{IkModel, State};
use crate::mjcf::orient::quat_mul_wxyz;

/// Why an animation could not be written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnimError {
    /// No frame has finite coordinates.
    #[error("no solved frame to animate ({0} frames, none with finite coordinates)")]
    NoFrames(usize),
    /// Inputs disagree in length or layout.
    #[error("{0}")]
    Layout(String),
    /// Forward kinematics refused a frame.
    #[error("frame {frame}: {msg}")]
    Fk {
        /// The frame.
        frame: usize,
        /// What FK said.
        msg: String,
    },
    /// The format cannot hold this trajectory (e.g. BVH with scales that change over frames).
    #[error("{format}: {msg}")]
    Unsupported {
        /// The format.
        format: &'static str,
        /// Why.
        msg: String,
    },
}

/// One solved frame: per body (model order, body 0 = world) its translation and rotation
/// (w, x, y, z) relative to its parent body, and per marker its position in its body's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePose {
    /// Time (s).
    pub time: f64,
    /// Index of the frame in the fit.
    pub frame: usize,
    /// Translation of each body in its parent's frame (metres).
    pub local_pos: Vec<[f64; 3]>,
    /// Rotation of each body relative to its parent (unit quaternion, w first).
    pub local_quat: Vec<[f64; 4]>,
    /// Each marker's position in its body's frame (metres).
    pub marker_pos: Vec<[f64; 3]>,
    /// World (lab) positions of the bodies, for checks.
    pub xpos: Vec<[f64; 3]>,
    /// World (lab) orientations of the bodies (w, x, y, z).
    pub xquat: Vec<[f64; 4]>,
    /// World (lab) positions of the markers, for checks.
    pub marker_xpos: Vec<[f64; 3]>,
}

/// The skeleton of a fit, frame by frame, ready to be written.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    /// Body names (model order; unnamed bodies get `body<i>`).
    pub bodies: Vec<String>,
    /// Parent of each body (body 0, the world, is its own parent).
    pub parent: Vec<usize>,
    /// Marker names.
    pub markers: Vec<String>,
    /// Body each marker rides on.
    pub marker_body: Vec<usize>,
    /// The solved frames (frames with non-finite coordinates are left out).
    pub frames: Vec<FramePose>,
    /// Frames of the fit in all, solved or not.
    pub total_frames: usize,
    /// Rotation (w, x, y, z) from the lab frame to the Y-up export frame.
    pub up: [f64; 4],
    /// The lab axis found to be vertical, e.g. `+Y`.
    pub up_axis: &'static str,
}

fn conj(q: &[f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// `q · v · q*`: `v` rotated by the unit quaternion `q` (w, x, y, z).
pub fn rotate(q: &[f64; 4], v: &[f64; 3]) -> [f64; 3] {
    let p = quat_mul_wxyz(&quat_mul_wxyz(q, &[0.0, v[0], v[1], v[2]]), &conj(q));
    [p[1], p[2], p[3]]
}

/// The rotation taking lab axis `axis` (0 = X, 1 = Y, 2 = Z) with sign `sign` onto +Y.
fn up_rotation(axis: usize, sign: f64) -> ([f64; 4], &'static str) {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    match (axis, sign > 0.0) {
        (1, true) => ([1.0, 0.0, 0.0, 0.0], "+Y"),
        (1, false) => ([0.0, 1.0, 0.0, 0.0], "-Y"),
        (2, true) => ([h, -h, 0.0, 0.0], "+Z"),
        (2, false) => ([h, h, 0.0, 0.0], "-Z"),
        (_, true) => ([h, 0.0, 0.0, h], "+X"),
        (_, false) => ([h, 0.0, 0.0, -h], "-X"),
    }
}

impl Skeleton {
    /// FK of `states` (one per frame at `times`, each with its own scale deltas and offsets)
    /// on `ik`'s model, its markers named `marker_names`; frames with a non-finite coordinate
    /// are left out.
    pub fn from_states(
        ik: &IkModel,
        marker_names: &[String],
        times: &[f64],
        states: &[State],
    ) -> Result<Skeleton, AnimError> {
        let m = &ik.model;
        if times.len() != states.len() {
            return Err(AnimError::Layout(format!("{} frame times for {} states", times.len(), states.len())));
        }
        if marker_names.len() != ik.marker_sites.len() {
            return Err(AnimError::Layout(format!(
                "{} marker names for {} markers of the model",
                marker_names.len(),
                ik.marker_sites.len()
            )));
        }
        let nb = m.bodies.len();
        let mut frames = Vec::new();
        for (f, (s, &time)) in states.iter().zip(times).enumerate() {
            let finite = s.qpos.iter().chain(&s.delta).chain(&s.offsets).all(|v| v.is_finite());
            if !finite {
                continue;
            }
            let scales = ik.scale.body_scales(&s.delta).map_err(|e| AnimError::Fk { frame: f, msg: e.to_string() })?;
            let out = fk::forward(m, &s.qpos, &Params { scales: Some(&scales), offsets: Some(&s.offsets) })
                .map_err(|e| AnimError::Fk { frame: f, msg: e.to_string() })?;
            let mut local_pos = Vec::with_capacity(nb);
            let mut local_quat = Vec::with_capacity(nb);
            for b in 0..nb {
                let (x, q) = (out.xpos[b], out.xquat[b]);
                if b == 0 {
                    local_pos.push(x);
                    local_quat.push(q);
                    continue;
                }
                let p = m.bodies[b].parent;
                let (xp, qp) = (out.xpos[p], out.xquat[p]);
                local_pos.push(rotate(&conj(&qp), &[x[0] - xp[0], x[1] - xp[1], x[2] - xp[2]]));
                local_quat.push(quat_mul_wxyz(&conj(&qp), &q));
            }
            let marker_xpos: Vec<[f64; 3]> = ik.marker_sites.iter().map(|&st| out.site_xpos[st]).collect();
            let marker_pos = ik
                .marker_sites
                .iter()
                .zip(&marker_xpos)
                .map(|(&st, x)| {
                    let b = m.sites[st].body;
                    let (xb, qb) = (out.xpos[b], out.xquat[b]);
                    rotate(&conj(&qb), &[x[0] - xb[0], x[1] - xb[1], x[2] - xb[2]])
                })
                .collect();
            frames.push(FramePose {
                time,
                frame: f,
                local_pos,
                local_quat,
                marker_pos,
                xpos: out.xpos,
                xquat: out.xquat,
                marker_xpos,
            });
        }
        if frames.is_empty() {
            return Err(AnimError::NoFrames(states.len()));
        }
        // The lab's vertical: the axis nearest to the pelvis's up direction, summed over the
        // frames. Up in the pelvis's own frame is what the world's +Z is at the model's neutral
        // pose (B3D-99 is built Z-up; its body frames need not be).
        let pelvis = m.bodies.iter().position(|b| b.name.as_deref() == Some("pelvis")).unwrap_or(1.min(nb - 1));
        let neutral = ik.neutral();
        let scales0 =
            ik.scale.body_scales(&neutral.delta).map_err(|e| AnimError::Fk { frame: 0, msg: e.to_string() })?;
        let rest = fk::forward(m, &neutral.qpos, &Params { scales: Some(&scales0), offsets: None })
            .map_err(|e| AnimError::Fk { frame: 0, msg: format!("neutral pose: {e}") })?;
        let up_local = rotate(&conj(&rest.xquat[pelvis]), &[0.0, 0.0, 1.0]);
        let mut upsum = [0.0; 3];
        for fr in &frames {
            let z = rotate(&fr.xquat[pelvis], &up_local);
            (0..3).for_each(|i| upsum[i] += z[i]);
        }
        let axis = (0..3).max_by(|&a, &b| upsum[a].abs().total_cmp(&upsum[b].abs())).unwrap_or(1);
        let (up, up_axis) = up_rotation(axis, upsum[axis]);
        Ok(Skeleton {
            bodies: m
                .bodies
                .iter()
                .enumerate()
                .map(|(i, b)| b.name.clone().unwrap_or_else(|| format!("body{i}")))
                .collect(),
            parent: m.bodies.iter().map(|b| b.parent).collect(),
            markers: marker_names.to_vec(),
            marker_body: ik.marker_sites.iter().map(|&st| m.sites[st].body).collect(),
            frames,
            total_frames: states.len(),
            up,
            up_axis,
        })
    }

    /// A point of the lab frame in the Y-up export frame.
    pub fn to_export(&self, x: &[f64; 3]) -> [f64; 3] {
        rotate(&self.up, x)
    }
}
