//! Fixture access and stage-by-stage comparison shared by the CPU and GPU decoder tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;

use b3d_engine::testing::{max_abs_diff, Fixture};
use b3d_model::mhr::{LoadOptions as RigOptions, MhrRig};
use b3d_model::sam3d::decoder::{Decoder, DecoderTrace, PersonInputs};
use b3d_model::sam3d::heads::CropCamera;
use b3d_model::sam3d::{LoadOptions, Sam3dWeights};

pub const REL: f64 = 1e-4;
pub const PX: f64 = 1e-3;

fn path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sam3d").join(name)
}

/// The io fixture (the engine's reader) with every tensor narrowed to f32 once, because the
/// decoder's inputs borrow f32 slices from it.
pub struct Io {
    fx: Fixture,
    f32: HashMap<String, Vec<f32>>,
}

impl Io {
    pub fn load() -> Self {
        let fx = Fixture::load(path("decoder_small.io.safetensors"));
        let f32 = fx.names().into_iter().map(|n| (n.to_string(), fx.f32(n))).collect();
        Io { fx, f32 }
    }

    pub fn all(&self, n: &str) -> &[f32] {
        // The reader's lookup panics naming the file and the tensors it holds.
        self.fx.shape(n);
        &self.f32[n]
    }

    /// Item `b` of a tensor whose first axis is the person.
    pub fn row(&self, n: &str, b: usize) -> &[f32] {
        let k = self.fx.row(n, b).len();
        &self.all(n)[b * k..(b + 1) * k]
    }
}

pub fn decoder() -> Decoder {
    let w = Sam3dWeights::open(path("decoder_small.weights.safetensors"), &LoadOptions { heads: Some(2) }).unwrap();
    let rig = MhrRig::load(path("decoder_small.rig.safetensors"), &RigOptions { model_params: Some(204) }).unwrap();
    Decoder::load(&w, rig).unwrap()
}

pub fn camera(io: &Io, b: usize) -> CropCamera {
    let m = io.row("affine_trans", b);
    let k = io.all("cam_int");
    CropCamera {
        bbox_center: [io.row("bbox_center", b)[0], io.row("bbox_center", b)[1]],
        bbox_scale: io.row("bbox_scale", b)[0],
        affine: [[m[0], m[1], m[2]], [m[3], m[4], m[5]]],
        cam_int: [[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]],
        img_size: [io.row("img_size", b)[0], io.row("img_size", b)[1]],
    }
}

pub fn prompts(io: &Io, b: usize) -> Vec<[f32; 3]> {
    io.row("prompt_keypoints", b).chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

pub fn inputs<'a>(io: &'a Io, b: usize, prompts: &'a [[f32; 3]]) -> PersonInputs<'a> {
    let c = io.row("condition_info", b);
    PersonInputs {
        context: io.row("context", b),
        dense_pe: io.all("dense_pe"),
        grid: [32, 32],
        condition: [c[0], c[1], c[2]],
        camera: camera(io, b),
        prompts,
        prev_estimate: None,
    }
}

/// Collects stage errors so one run reports every stage.
#[derive(Default)]
pub struct Report {
    pub lines: Vec<String>,
    pub failed: Vec<String>,
}

impl Report {
    /// max |got − want| / max |want| ≤ tol.
    pub fn rel(&mut self, name: &str, got: &[f64], want: &[f32], tol: f64) {
        assert_eq!(got.len(), want.len(), "{name}: length");
        let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs() as f64)).max(1e-30);
        let err = max_abs_diff(got, &f(want));
        let r = err / scale;
        self.lines.push(format!("{name:40} rel {r:.2e} (max abs {err:.2e}, scale {scale:.2e})"));
        if r.is_nan() || r > tol {
            self.failed.push(format!("{name}: rel {r:.3e} > {tol:.0e}"));
        }
    }

    /// max |got − want| ≤ tol.
    pub fn abs(&mut self, name: &str, got: &[f64], want: &[f32], tol: f64) {
        assert_eq!(got.len(), want.len(), "{name}: length");
        let err = max_abs_diff(got, &f(want));
        self.lines.push(format!("{name:40} abs {err:.2e}"));
        if err.is_nan() || err > tol {
            self.failed.push(format!("{name}: abs {err:.3e} > {tol:.0e}"));
        }
    }

    pub fn finish(self) {
        for l in &self.lines {
            println!("{l}");
        }
        assert!(self.failed.is_empty(), "stages off:\n{}", self.failed.join("\n"));
    }
}

pub fn f(v: &[f32]) -> Vec<f64> {
    v.iter().map(|x| *x as f64).collect()
}

/// Compares every recorded stage of person `b` against a trace.
/// `mesh_every_layer`: whether intermediate layers carry the whole mesh (the GPU path evaluates
/// only the keypoints' vertices there).
pub fn compare(io: &Io, b: usize, t: &DecoderTrace, rep: &mut Report, mesh_every_layer: bool) {
    let p = |n: &str| format!("[{b}] {n}");
    rep.rel(&p("prompt_embeddings"), &f(&t.prompt_embeddings), io.row("prompt_embeddings", b), REL);
    rep.rel(&p("prompt_token"), &f(&t.prompt_token), io.row("prompt_token", b), REL);
    rep.rel(&p("init_input"), &f(&t.init_input), io.row("init_input", b), REL);
    rep.rel(&p("pose_token_init"), &f(&t.pose_token_init), io.row("pose_token_init", b), REL);
    rep.rel(&p("prev_estimate"), &f(&t.prev_estimate), io.row("prev_estimate", b), REL);
    rep.rel(&p("prev_token"), &f(&t.prev_token), io.row("prev_token", b), REL);
    rep.rel(&p("tokens_init"), &f(&t.tokens_init), io.row("tokens_init", b), REL);
    rep.rel(&p("token_augment_init"), &f(&t.token_augment_init), io.row("token_augment_init", b), REL);
    assert_eq!(t.layers.len(), 3);
    for (l, lt) in t.layers.iter().enumerate() {
        let n = |s: &str| format!("layer{l}.{s}");
        let h = &lt.head;
        rep.rel(&p(&n("tokens_in")), &f(&lt.tokens_in), io.row(&n("tokens_in"), b), REL);
        rep.rel(&p(&n("token_augment_in")), &f(&lt.token_augment_in), io.row(&n("token_augment_in"), b), REL);
        rep.rel(&p(&n("tokens_out")), &f(&lt.tokens_out), io.row(&n("tokens_out"), b), REL);
        rep.rel(&p(&n("tokens_normed")), &f(&lt.tokens_normed), io.row(&n("tokens_normed"), b), REL);
        rep.rel(&p(&n("pose_proj")), &f(&h.pose_proj), io.row(&n("pose_proj"), b), REL);
        rep.rel(&p(&n("cam_proj")), &f(&h.cam_proj), io.row(&n("cam_proj"), b), REL);
        rep.rel(&p(&n("pred_pose_raw")), &f(&h.pred_pose_raw), io.row(&n("pred_pose_raw"), b), REL);
        rep.rel(&p(&n("global_rot")), &h.global_rot, io.row(&n("global_rot"), b), REL);
        rep.rel(&p(&n("body_pose")), &h.body_pose, io.row(&n("body_pose"), b), REL);
        rep.rel(&p(&n("shape")), &f(&h.shape), io.row(&n("shape"), b), REL);
        rep.rel(&p(&n("scale")), &f(&h.scale), io.row(&n("scale"), b), REL);
        rep.rel(&p(&n("hand")), &f(&h.hand), io.row(&n("hand"), b), REL);
        rep.abs(&p(&n("face")), &f(&h.face), io.row(&n("face"), b), 0.0);
        rep.rel(&p(&n("mhr_model_params")), &h.model_params, io.row(&n("mhr_model_params"), b), REL);
        rep.rel(&p(&n("pred_keypoints_3d")), &h.keypoints_3d, io.row(&n("pred_keypoints_3d"), b), REL);
        rep.rel(&p(&n("pred_cam")), &f(&h.pred_cam), io.row(&n("pred_cam"), b), REL);
        rep.rel(&p(&n("pred_cam_t")), &h.cam_t, io.row(&n("pred_cam_t"), b), REL);
        rep.rel(&p(&n("focal_length")), &[h.focal_length], io.row(&n("focal_length"), b), REL);
        rep.abs(&p(&n("pred_keypoints_2d")), &h.keypoints_2d, io.row(&n("pred_keypoints_2d"), b), PX);
        rep.rel(
            &p(&n("pred_keypoints_2d_depth")),
            &h.keypoints_2d_depth,
            io.row(&n("pred_keypoints_2d_depth"), b),
            REL,
        );
        rep.rel(
            &p(&n("pred_keypoints_2d_cropped")),
            &h.keypoints_2d_cropped,
            io.row(&n("pred_keypoints_2d_cropped"), b),
            REL,
        );
        if !mesh_every_layer && l + 1 < t.layers.len() {
            continue;
        }
        rep.rel(&p(&n("mhr_verts_cm")), &h.verts_cm, io.row(&n("mhr_verts_cm"), b), REL);
        let skel = io.row(&n("mhr_skel_state"), b);
        let ts: Vec<f64> = h.skel_state.iter().flat_map(|s| [s.t[0], s.t[1], s.t[2], s.s]).collect();
        let ws: Vec<f32> = skel.chunks_exact(8).flat_map(|s| [s[0], s[1], s[2], s[7]]).collect();
        rep.rel(&p(&n("mhr_skel_state t,s")), &ts, &ws, REL);
        let qerr = h
            .skel_state
            .iter()
            .zip(skel.chunks_exact(8))
            .map(|(s, w)| 1.0 - (0..4).map(|i| s.q[i] * w[3 + i] as f64).sum::<f64>().abs())
            .fold(0.0f64, f64::max);
        rep.lines.push(format!("{:40} 1-|q.q'| {qerr:.2e}", p(&n("mhr_skel_state q"))));
        if qerr.is_nan() || qerr > 1e-6 {
            rep.failed.push(format!("{}: quaternion 1-|q.q'| {qerr:.3e}", p(&n("mhr_skel_state q"))));
        }
        rep.rel(&p(&n("pred_vertices")), &h.vertices, io.row(&n("pred_vertices"), b), REL);
        rep.rel(&p(&n("pred_joint_coords")), &h.joint_coords, io.row(&n("pred_joint_coords"), b), REL);
        let rots: Vec<f64> = h.joint_global_rots.iter().flat_map(|m| m.iter().flatten().copied()).collect();
        rep.rel(&p(&n("joint_global_rots")), &rots, io.row(&n("joint_global_rots"), b), REL);
        rep.abs(&p(&n("pred_keypoints_2d_verts")), &h.vertices_2d, io.row(&n("pred_keypoints_2d_verts"), b), PX);
    }
    assert_eq!(t.updates.len(), 2);
    for (l, u) in t.updates.iter().enumerate() {
        let n = |s: &str| format!("update{l}.{s}");
        rep.rel(&p(&n("kp2d_posemb_in")), &f(&u.kp2d_posemb_in), io.row(&n("kp2d_posemb_in"), b), REL);
        rep.rel(&p(&n("kp2d_posemb_out")), &f(&u.kp2d_posemb_out), io.row(&n("kp2d_posemb_out"), b), REL);
        rep.rel(&p(&n("kp_feat_sampled")), &f(&u.kp_feat_sampled), io.row(&n("kp_feat_sampled"), b), REL);
        rep.rel(&p(&n("kp_feat_proj")), &f(&u.kp_feat_proj), io.row(&n("kp_feat_proj"), b), REL);
        rep.rel(&p(&n("kp3d_posemb_in")), &f(&u.kp3d_posemb_in), io.row(&n("kp3d_posemb_in"), b), REL);
        rep.rel(&p(&n("kp3d_posemb_out")), &f(&u.kp3d_posemb_out), io.row(&n("kp3d_posemb_out"), b), REL);
    }
    let last = t.layers.last().unwrap();
    rep.rel(&p("tokens_final_normed"), &f(&last.tokens_normed), io.row("tokens_final_normed", b), REL);
    let hb: Vec<f64> = t.hands.boxes.iter().flatten().copied().collect();
    rep.rel(&p("hand_box"), &hb, io.row("hand_box", b), REL);
    let hl: Vec<f64> = t.hands.logits.iter().flatten().map(|v| *v as f64).collect();
    rep.rel(&p("hand_logits"), &hl, io.row("hand_logits", b), REL);
    rep.abs(&p("hand_box_left_xyxy"), &t.hands.xyxy[0], io.row("hand_box_left_xyxy", b), PX);
    rep.abs(&p("hand_box_right_xyxy"), &t.hands.xyxy[1], io.row("hand_box_right_xyxy", b), PX);
}
