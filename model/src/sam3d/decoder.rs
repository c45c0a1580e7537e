//! The promptable body decoder of SAM-3D-Body ("body" inference type, docs/architecture.md#data-flow):
//! token construction, the transformer layers, the heads with MHR after every layer,
//! the keypoint-token updates between layers and the hand-box head — on the CPU (this file, the
//! plain-Rust reference) and on the GPU ([`super::decoder_gpu`]).
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use b3d_model::sam3d::{decoder::{Decoder, PersonInputs}, heads::CropCamera, LoadOptions, Sam3dWeights};
//! let w = Sam3dWeights::open("sam_3d_body_dinov3_bf16.safetensors", &LoadOptions::default())?;
//! let rig = w.rig()?.ok_or("no mhr.* rig in the file")?;
//! let dec = Decoder::load(&w, rig)?;
//! # let (context, dense_pe) = (vec![0.0; 1280 * 1024], vec![0.0; 1280 * 1024]);
//! # let camera = CropCamera { bbox_center: [0.0; 2], bbox_scale: 1.0, affine: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], cam_int: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], img_size: [512.0; 2] };
//! let out = dec.run(&PersonInputs::body(&context, &dense_pe, [32, 32], [0.0; 3], camera))?;
//! println!("{:?}", out.cam_t);
//! # Ok(()) }
//! ```

use b3d_engine::ops::attention::cpu::attention;
use b3d_engine::ops::grid_sample::cpu::grid_sample;
use b3d_engine::ops::HeadView;

use crate::mhr::MhrRig;

use super::error::Sam3dError;
use super::heads::{CropCamera, HandBoxHead, HandBoxes, HeadOutput, MhrHead};
use super::nn::{add, Linear, Mlp, Norm};
use super::weights::{Sam3dConfig, Sam3dWeights, CAM_DIM, COND_DIM, POSE_DIM};

/// Point-prompt label of the default dummy prompt ("invalid point").
pub const LABEL_INVALID: i32 = -2;
/// Point-prompt label "not a point" (coordinates ignored).
pub const LABEL_NOT_A_POINT: i32 = -1;
/// The single default prompt of the body pass: `(0, 0, invalid)`.
pub const DEFAULT_PROMPT: [f32; 3] = [0.0, 0.0, LABEL_INVALID as f32];

/// Depth below which a projected keypoint counts as behind the camera.
const MIN_DEPTH: f64 = 1e-5;

/// Self- or cross-attention with separate q/k/v projections and an output projection.
#[derive(Clone, Debug)]
pub(crate) struct Attn {
    pub q: Linear,
    pub k: Linear,
    pub v: Linear,
    pub proj: Linear,
}

/// One decoder layer's weights.
#[derive(Clone, Debug)]
pub(crate) struct Layer {
    pub ln_pe_1: Norm,
    pub ln_pe_2: Norm,
    pub ln1: Norm,
    pub self_attn: Attn,
    pub ln2_1: Norm,
    pub ln2_2: Norm,
    pub cross_attn: Attn,
    pub ln3: Norm,
    pub ffn: Mlp,
}

/// One person's decoder inputs (everything after the backbone and ray conditioning).
#[derive(Clone, Copy, Debug)]
pub struct PersonInputs<'a> {
    /// Ray-conditioned image map z `[Dc, H, W]` (decoder context and keypoint sampling source).
    pub context: &'a [f32],
    /// Dense positional encoding of the context `[Dc, H, W]`.
    pub dense_pe: &'a [f32],
    /// `[H, W]` of the feature grid (32 × 32 for a 512 crop).
    pub grid: [usize; 2],
    /// CLIFF condition `((cx − K02)/f, (cy − K12)/f, S/f)`.
    pub condition: [f32; 3],
    /// Crop geometry and intrinsics.
    pub camera: CropCamera,
    /// Point prompts `(x, y in [0, 1] crop coordinates, label)`; label ≥ 0 keypoint, −1 "not a
    /// point", −2 invalid.
    pub prompts: &'a [[f32; 3]],
    /// Previous estimate `[pose 519, camera 3]`; `None` = `[init_pose, init_camera]` (first pass).
    pub prev_estimate: Option<&'a [f32]>,
}

impl<'a> PersonInputs<'a> {
    /// The plain body pass: the single default prompt and no previous estimate.
    pub fn body(
        context: &'a [f32],
        dense_pe: &'a [f32],
        grid: [usize; 2],
        condition: [f32; 3],
        camera: CropCamera,
    ) -> Self {
        Self {
            context,
            dense_pe,
            grid,
            condition,
            camera,
            prompts: std::slice::from_ref(&DEFAULT_PROMPT),
            prev_estimate: None,
        }
    }
}

/// The keypoint-token update between two layers.
#[derive(Clone, Debug, Default)]
pub struct UpdateTrace {
    /// 2D keypoints in crop coordinates `[70·2]` (the 2D PE MLP input).
    pub kp2d_posemb_in: Vec<f32>,
    /// 2D PE MLP output `[70·D]` before the validity mask.
    pub kp2d_posemb_out: Vec<f32>,
    /// Context samples at the keypoints `[70·Dc]`, invalid ones zeroed.
    pub kp_feat_sampled: Vec<f32>,
    /// `keypoint_feat_linear` of the samples `[70·D]` (added to the 2D keypoint tokens).
    pub kp_feat_proj: Vec<f32>,
    /// Hip-centred 3D keypoints `[70·3]`.
    pub kp3d_posemb_in: Vec<f32>,
    /// 3D PE MLP output `[70·D]`.
    pub kp3d_posemb_out: Vec<f32>,
    /// Per keypoint: inside the crop and in front of the camera.
    pub valid: Vec<bool>,
}

/// One decoder layer with the prediction read from it.
#[derive(Clone, Debug, Default)]
pub struct LayerTrace {
    /// Input tokens `[N·D]`.
    pub tokens_in: Vec<f32>,
    /// Input token PE `[N·D]`.
    pub token_augment_in: Vec<f32>,
    /// Output tokens `[N·D]`.
    pub tokens_out: Vec<f32>,
    /// `norm_final(tokens_out)`.
    pub tokens_normed: Vec<f32>,
    /// Heads, MHR and camera on token 0 of `tokens_normed`.
    pub head: HeadOutput,
}

/// Every stage of one decoder pass (what the fixture records).
#[derive(Clone, Debug, Default)]
pub struct DecoderTrace {
    /// Prompt-encoder output `[P·Dc]`.
    pub prompt_embeddings: Vec<f32>,
    /// `prompt_to_token` of it `[P·D]`.
    pub prompt_token: Vec<f32>,
    /// `[condition, init_pose, init_camera]` (525).
    pub init_input: Vec<f32>,
    /// Its token `[D]`.
    pub pose_token_init: Vec<f32>,
    /// The previous estimate (522).
    pub prev_estimate: Vec<f32>,
    /// Its token `[D]`.
    pub prev_token: Vec<f32>,
    /// Initial tokens `[N·D]`.
    pub tokens_init: Vec<f32>,
    /// Initial token PE `[N·D]`.
    pub token_augment_init: Vec<f32>,
    /// Per layer.
    pub layers: Vec<LayerTrace>,
    /// Between layers (one fewer than layers).
    pub updates: Vec<UpdateTrace>,
    /// Hand boxes from the final normalised hand-box tokens.
    pub hands: HandBoxes,
}

/// SAM-3D-Body outputs for one person ("body" inference type, upstream's per-person outputs).
#[derive(Clone, Debug)]
pub struct BodyOutput {
    /// Focal length K[0,0].
    pub focal_length: f64,
    /// 70 keypoints, metres, camera axes, untranslated `[70·3]`.
    pub keypoints_3d: Vec<f64>,
    /// 70 keypoints in full-image pixels `[70·2]`.
    pub keypoints_2d: Vec<f64>,
    /// Vertices, metres, camera axes, untranslated `[V·3]` (world position = v + cam_t).
    pub vertices: Vec<f64>,
    /// Camera translation, metres.
    pub cam_t: [f64; 3],
    /// `[global 6D, body continuous 260]`.
    pub pred_pose_raw: Vec<f32>,
    /// Global rotation (roma ZYX angles in z, y, x order).
    pub global_rot: [f64; 3],
    /// 133 body Euler parameters.
    pub body_pose_params: Vec<f64>,
    /// Hand PCA coefficients (108).
    pub hand_pose_params: Vec<f32>,
    /// Scale PCA coefficients (28).
    pub scale_params: Vec<f32>,
    /// Identity coefficients (45).
    pub shape_params: Vec<f32>,
    /// Expression (72, always 0).
    pub expr_params: Vec<f32>,
    /// Joint positions, metres, camera axes `[J·3]`.
    pub joint_coords: Vec<f64>,
    /// Global joint rotations (3×3 each, not flipped).
    pub joint_global_rots: Vec<[[f64; 3]; 3]>,
    /// The 204 MHR model parameters.
    pub mhr_model_params: Vec<f64>,
    /// Hand boxes, xyxy full-image pixels [left, right].
    pub hand_boxes: [[f64; 4]; 2],
    /// Final normalised pose token `[D]`.
    pub pose_token: Vec<f32>,
}

impl BodyOutput {
    /// An estimate with every output zero (identity joint rotations): `vertices`, `joints` and
    /// `keypoints` points, a `token`-wide pose token, 204 model parameters. For MHR outputs made
    /// elsewhere (fill the fields that matter) and for tests.
    pub fn zeros(vertices: usize, joints: usize, keypoints: usize, token: usize) -> Self {
        Self {
            focal_length: 0.0,
            keypoints_3d: vec![0.0; 3 * keypoints],
            keypoints_2d: vec![0.0; 2 * keypoints],
            vertices: vec![0.0; 3 * vertices],
            cam_t: [0.0; 3],
            pred_pose_raw: vec![0.0; 266],
            global_rot: [0.0; 3],
            body_pose_params: vec![0.0; 133],
            hand_pose_params: vec![0.0; 108],
            scale_params: vec![0.0; 28],
            shape_params: vec![0.0; 45],
            expr_params: vec![0.0; 72],
            joint_coords: vec![0.0; 3 * joints],
            joint_global_rots: vec![[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]; joints],
            mhr_model_params: vec![0.0; 204],
            hand_boxes: [[0.0; 4]; 2],
            pose_token: vec![0.0; token],
        }
    }

    /// Collects the outputs from a finished trace.
    pub fn from_trace(t: &DecoderTrace, dim: usize) -> Result<Self, Sam3dError> {
        let last = t.layers.last().ok_or_else(|| Sam3dError::input("decoder", "the decoder has no layers"))?;
        let h = &last.head;
        Ok(Self {
            focal_length: h.focal_length,
            keypoints_3d: h.keypoints_3d.clone(),
            keypoints_2d: h.keypoints_2d.clone(),
            vertices: h.vertices.clone(),
            cam_t: h.cam_t,
            pred_pose_raw: h.pred_pose_raw.clone(),
            global_rot: h.global_rot,
            body_pose_params: h.body_pose.clone(),
            hand_pose_params: h.hand.clone(),
            scale_params: h.scale.clone(),
            shape_params: h.shape.clone(),
            expr_params: h.face.clone(),
            joint_coords: h.joint_coords.clone(),
            joint_global_rots: h.joint_global_rots.clone(),
            mhr_model_params: h.model_params.clone(),
            hand_boxes: t.hands.xyxy,
            pose_token: last.tokens_normed[..dim].to_vec(),
        })
    }
}

/// The body decoder with its heads and rig (host weights; the GPU path uploads from these).
#[derive(Clone, Debug)]
pub struct Decoder {
    pub(crate) cfg: Sam3dConfig,
    pub(crate) layers: Vec<Layer>,
    pub(crate) norm_final: Norm,
    pub(crate) init_to_token: Linear,
    pub(crate) prev_to_token: Linear,
    pub(crate) prompt_to_token: Linear,
    pub(crate) hand_box_embedding: Vec<f32>,
    pub(crate) keypoint_embedding: Vec<f32>,
    pub(crate) keypoint3d_embedding: Vec<f32>,
    pub(crate) pe_gaussian: Vec<f32>,
    pub(crate) point_embeddings: Vec<Vec<f32>>,
    pub(crate) not_a_point: Vec<f32>,
    pub(crate) invalid_point: Vec<f32>,
    pub(crate) kp_posemb: Mlp,
    pub(crate) kp3d_posemb: Mlp,
    pub(crate) kp_feat: Linear,
    pub(crate) head: MhrHead,
    pub(crate) hand_head: HandBoxHead,
}

fn attn_load(w: &Sam3dWeights, p: &str, d: usize, kv: usize, a: usize) -> Result<Attn, Sam3dError> {
    Ok(Attn {
        q: Linear::load(w, &format!("{p}.q_proj"), a, d)?,
        k: Linear::load(w, &format!("{p}.k_proj"), a, kv)?,
        v: Linear::load(w, &format!("{p}.v_proj"), a, kv)?,
        proj: Linear::load(w, &format!("{p}.proj"), d, a)?,
    })
}

/// `[C, H·W]` planes → `[H·W, C]` tokens.
pub(crate) fn to_tokens(planes: &[f32], c: usize, hw: usize) -> Vec<f32> {
    let mut out = vec![0.0; c * hw];
    for ci in 0..c {
        for p in 0..hw {
            out[p * c + ci] = planes[ci * hw + p];
        }
    }
    out
}

impl Decoder {
    /// Loads the body decoder, prompt encoder, embeddings, update MLPs and heads; `rig` is the MHR
    /// body model ([`Sam3dWeights::rig`] for Comfy-Org files, else loaded separately).
    pub fn load(w: &Sam3dWeights, rig: MhrRig) -> Result<Self, Sam3dError> {
        let cfg = w.config().clone();
        let (d, c, a) = (cfg.dim, cfg.context_dim, cfg.attn_dim());
        let mut layers = Vec::with_capacity(cfg.layers);
        for l in 0..cfg.layers {
            let p = format!("decoder.layers.{l}");
            layers.push(Layer {
                ln_pe_1: Norm::load(w, &format!("{p}.ln_pe_1"), d)?,
                ln_pe_2: Norm::load(w, &format!("{p}.ln_pe_2"), c)?,
                ln1: Norm::load(w, &format!("{p}.ln1"), d)?,
                self_attn: attn_load(w, &format!("{p}.self_attn"), d, d, a)?,
                ln2_1: Norm::load(w, &format!("{p}.ln2_1"), d)?,
                ln2_2: Norm::load(w, &format!("{p}.ln2_2"), c)?,
                cross_attn: attn_load(w, &format!("{p}.cross_attn"), d, c, a)?,
                ln3: Norm::load(w, &format!("{p}.ln3"), d)?,
                ffn: Mlp {
                    l1: Linear::load(w, &format!("{p}.ffn.layers.0.0"), cfg.mlp_dim, d)?,
                    l2: Linear::load(w, &format!("{p}.ffn.layers.1"), d, cfg.mlp_dim)?,
                    gelu: true,
                },
            });
        }
        let point_embeddings = (0..cfg.point_labels)
            .map(|i| w.tensor(&format!("prompt_encoder.point_embeddings.{i}.weight"), &[1, c]))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            layers,
            norm_final: Norm::load(w, "decoder.norm_final", d)?,
            init_to_token: Linear::load(w, "init_to_token_mhr", d, COND_DIM + POSE_DIM + CAM_DIM)?,
            prev_to_token: Linear::load(w, "prev_to_token_mhr", d, POSE_DIM + CAM_DIM)?,
            prompt_to_token: Linear::load(w, "prompt_to_token", d, c)?,
            hand_box_embedding: w.tensor("hand_box_embedding.weight", &[cfg.hand_tokens, d])?,
            keypoint_embedding: w.tensor("keypoint_embedding.weight", &[cfg.keypoints, d])?,
            keypoint3d_embedding: w.tensor("keypoint3d_embedding.weight", &[cfg.keypoints, d])?,
            pe_gaussian: w.tensor("prompt_encoder.pe_layer.positional_encoding_gaussian_matrix", &[2, c / 2])?,
            point_embeddings,
            not_a_point: w.tensor("prompt_encoder.not_a_point_embed.weight", &[1, c])?,
            invalid_point: w.tensor("prompt_encoder.invalid_point_embed.weight", &[1, c])?,
            kp_posemb: Mlp::load_relu(w, "keypoint_posemb_linear", 2, cfg.kp_hidden, d)?,
            kp3d_posemb: Mlp::load_relu(w, "keypoint3d_posemb_linear", 3, cfg.kp_hidden, d)?,
            kp_feat: Linear::load(w, "keypoint_feat_linear", d, c)?,
            head: MhrHead::load(w, rig)?,
            hand_head: HandBoxHead::load(w)?,
            cfg,
        })
    }

    /// The configuration the decoder was loaded with.
    pub fn config(&self) -> &Sam3dConfig {
        &self.cfg
    }

    /// The pose/camera head (with the rig).
    pub fn head(&self) -> &MhrHead {
        &self.head
    }

    /// Random-Fourier PE of a point in [0, 1]² (the prompt encoder's `pe_layer`).
    pub fn point_pe(&self, x: f32, y: f32) -> Vec<f32> {
        let half = self.cfg.context_dim / 2;
        let (cx, cy) = (2.0 * x as f64 - 1.0, 2.0 * y as f64 - 1.0);
        let a: Vec<f64> = (0..half)
            .map(|j| {
                2.0 * std::f64::consts::PI * (cx * self.pe_gaussian[j] as f64 + cy * self.pe_gaussian[half + j] as f64)
            })
            .collect();
        a.iter().map(|v| v.sin() as f32).chain(a.iter().map(|v| v.cos() as f32)).collect()
    }

    /// Prompt-encoder embedding of each point prompt `[P·Dc]`.
    pub fn encode_prompts(&self, prompts: &[[f32; 3]]) -> Result<Vec<f32>, Sam3dError> {
        let mut out = Vec::with_capacity(prompts.len() * self.cfg.context_dim);
        for p in prompts {
            let label = p[2];
            if label.fract() != 0.0 || !label.is_finite() {
                return Err(Sam3dError::input("prompts", format!("label {label} is not an integer")));
            }
            match label as i64 {
                -2 => out.extend_from_slice(&self.invalid_point),
                -1 => out.extend_from_slice(&self.not_a_point),
                l if l >= 0 && (l as usize) < self.point_embeddings.len() => {
                    let pe = self.point_pe(p[0], p[1]);
                    out.extend(add(&pe, &self.point_embeddings[l as usize]));
                }
                l => {
                    return Err(Sam3dError::input(
                        "prompts",
                        format!(
                            "label {l} is neither -2, -1 nor a keypoint label in 0..{}",
                            self.point_embeddings.len()
                        ),
                    ))
                }
            }
        }
        Ok(out)
    }

    pub(crate) fn check_inputs(&self, p: &PersonInputs) -> Result<(), Sam3dError> {
        let [h, w] = p.grid;
        let n = self.cfg.context_dim * h * w;
        if h == 0 || w == 0 {
            return Err(Sam3dError::input("grid", format!("{h}×{w} is empty")));
        }
        if p.context.len() != n {
            return Err(Sam3dError::input("context", format!("has {} values, expected Dc·H·W = {n}", p.context.len())));
        }
        if p.dense_pe.len() != n {
            return Err(Sam3dError::input(
                "dense_pe",
                format!("has {} values, expected Dc·H·W = {n}", p.dense_pe.len()),
            ));
        }
        if p.prompts.is_empty() {
            return Err(Sam3dError::input("prompts", "at least one prompt is needed (the default is (0, 0, -2))"));
        }
        if let Some(prev) = p.prev_estimate {
            if prev.len() != POSE_DIM + CAM_DIM {
                return Err(Sam3dError::input(
                    "prev_estimate",
                    format!("has {} values, expected {}", prev.len(), POSE_DIM + CAM_DIM),
                ));
            }
        }
        let c = &p.camera;
        if !(c.bbox_scale.is_finite() && c.bbox_scale > 0.0)
            || c.affine[0][0] == 0.0
            || c.affine[1][1] == 0.0
            || c.cam_int[0][0] == 0.0
        {
            return Err(Sam3dError::input(
                "camera",
                "bbox_scale must be positive and affine M00, M11 and K00 non-zero",
            ));
        }
        Ok(())
    }

    /// Initial tokens and token PE, filling the token-construction stages of `t`.
    pub(crate) fn initial_tokens(
        &self,
        p: &PersonInputs,
        t: &mut DecoderTrace,
    ) -> Result<(Vec<f32>, Vec<f32>), Sam3dError> {
        let d = self.cfg.dim;
        let (init_pose, init_cam) = self.head.init_estimate();
        t.init_input = p.condition.iter().chain(init_pose).chain(init_cam).copied().collect();
        t.pose_token_init = self.init_to_token.forward(&t.init_input);
        t.prev_estimate = match p.prev_estimate {
            Some(v) => v.to_vec(),
            None => init_pose.iter().chain(init_cam).copied().collect(),
        };
        t.prev_token = self.prev_to_token.forward(&t.prev_estimate);
        t.prompt_embeddings = self.encode_prompts(p.prompts)?;
        t.prompt_token = self.prompt_to_token.forward(&t.prompt_embeddings);
        let n = self.cfg.tokens(p.prompts.len());
        let mut x = Vec::with_capacity(n * d);
        let mut aug = Vec::with_capacity(n * d);
        x.extend_from_slice(&t.pose_token_init);
        aug.extend(std::iter::repeat_n(0.0, d));
        x.extend_from_slice(&t.prev_token);
        aug.extend_from_slice(&t.prev_token);
        x.extend_from_slice(&t.prompt_token);
        aug.extend_from_slice(&t.prompt_token);
        x.extend_from_slice(&self.hand_box_embedding);
        x.extend_from_slice(&self.keypoint_embedding);
        x.extend_from_slice(&self.keypoint3d_embedding);
        aug.resize(n * d, 0.0);
        t.tokens_init = x.clone();
        t.token_augment_init = aug.clone();
        Ok((x, aug))
    }

    /// First token of the 2D keypoint block for `prompts` prompts.
    pub(crate) fn kp2d_start(&self, prompts: usize) -> usize {
        2 + prompts + self.cfg.hand_tokens
    }

    /// One transformer layer on the host.
    fn layer_cpu(&self, l: usize, x: &mut [f32], aug: &[f32], ctx: &[f32], ctx_pe: &[f32]) {
        let ly = &self.layers[l];
        let cfg = &self.cfg;
        let (n, m) = (x.len() / cfg.dim, ctx.len() / cfg.context_dim);
        let scale = 1.0 / (cfg.head_dim as f32).sqrt();
        let xp = ly.ln_pe_1.forward(aug);
        let cp = ly.ln_pe_2.forward(ctx_pe);
        let attend = |a: &Attn, q_in: &[f32], k_in: &[f32], v_in: &[f32], nq: usize, nk: usize| -> Vec<f32> {
            let (q, k, v) = (a.q.forward(q_in), a.k.forward(k_in), a.v.forward(v_in));
            let vq = HeadView::contiguous(1, nq, cfg.heads, cfg.head_dim);
            let vk = HeadView::contiguous(1, nk, cfg.heads, cfg.head_dim);
            a.proj.forward(&attention((&q, &vq), (&k, &vk), (&v, &vk), scale))
        };
        let h = ly.ln1.forward(x);
        let qk = if l == 0 { h.clone() } else { add(&h, &xp) };
        let o = attend(&ly.self_attn, &qk, &qk, &h, n, n);
        x.iter_mut().zip(&o).for_each(|(a, b)| *a += b);
        let q = add(&ly.ln2_1.forward(x), &xp);
        let kc = ly.ln2_2.forward(ctx);
        let k = add(&kc, &cp);
        let o = attend(&ly.cross_attn, &q, &k, &kc, n, m);
        x.iter_mut().zip(&o).for_each(|(a, b)| *a += b);
        let o = ly.ffn.forward(&ly.ln3.forward(x));
        x.iter_mut().zip(&o).for_each(|(a, b)| *a += b);
    }

    /// The keypoint-token update after a layer's prediction: new 2D/3D keypoint PEs, and context
    /// features sampled at the 2D keypoints added to the 2D keypoint tokens.
    pub(crate) fn update_inputs(&self, head: &HeadOutput) -> (Vec<f32>, Vec<bool>, Vec<f32>) {
        let k = self.cfg.keypoints;
        let k2: Vec<f32> = head.keypoints_2d_cropped.iter().map(|v| *v as f32).collect();
        let valid: Vec<bool> = (0..k)
            .map(|i| {
                let (x, y) = (k2[2 * i] as f64 + 0.5, k2[2 * i + 1] as f64 + 0.5);
                (0.0..=1.0).contains(&x) && (0.0..=1.0).contains(&y) && head.keypoints_2d_depth[i] >= MIN_DEPTH
            })
            .collect();
        let k3 = &head.keypoints_3d;
        let mid: Vec<f64> = (0..3).map(|d| (k3[9 * 3 + d] + k3[10 * 3 + d]) / 2.0).collect();
        let k3c: Vec<f32> = k3.chunks_exact(3).flat_map(|p| [0, 1, 2].map(|d| (p[d] - mid[d]) as f32)).collect();
        (k2, valid, k3c)
    }

    fn update_cpu(&self, head: &HeadOutput, p: &PersonInputs, x: &mut [f32], aug: &mut [f32]) -> UpdateTrace {
        let (d, c, k) = (self.cfg.dim, self.cfg.context_dim, self.cfg.keypoints);
        let [h, w] = p.grid;
        let (k2, valid, k3c) = self.update_inputs(head);
        let posemb = self.kp_posemb.forward(&k2);
        let grid: Vec<f32> = k2.iter().map(|v| 2.0 * v).collect();
        let s = grid_sample(p.context, &grid, 1, c, h, w, 1, k);
        let mut sampled = to_tokens(&s, c, k);
        for (i, ok) in valid.iter().enumerate() {
            if !ok {
                sampled[i * c..(i + 1) * c].iter_mut().for_each(|v| *v = 0.0);
            }
        }
        // Upstream masks the samples, not the projection: an invalid keypoint still gets the bias.
        let proj = self.kp_feat.forward(&sampled);
        let pos3 = self.kp3d_posemb.forward(&k3c);
        let s2 = self.kp2d_start(p.prompts.len()) * d;
        let s3 = s2 + k * d;
        for i in 0..k {
            let m = if valid[i] { 1.0 } else { 0.0 };
            for j in 0..d {
                aug[s2 + i * d + j] = posemb[i * d + j] * m;
                x[s2 + i * d + j] += proj[i * d + j];
                aug[s3 + i * d + j] = pos3[i * d + j];
            }
        }
        UpdateTrace {
            kp2d_posemb_in: k2,
            kp2d_posemb_out: posemb,
            kp_feat_sampled: sampled,
            kp_feat_proj: proj,
            kp3d_posemb_in: k3c,
            kp3d_posemb_out: pos3,
            valid,
        }
    }

    /// The whole pass on the host, keeping every stage.
    pub fn trace(&self, p: &PersonInputs) -> Result<DecoderTrace, Sam3dError> {
        self.check_inputs(p)?;
        let (d, c) = (self.cfg.dim, self.cfg.context_dim);
        let hw = p.grid[0] * p.grid[1];
        let ctx = to_tokens(p.context, c, hw);
        let ctx_pe = to_tokens(p.dense_pe, c, hw);
        let mut t = DecoderTrace::default();
        let (mut x, mut aug) = self.initial_tokens(p, &mut t)?;
        for l in 0..self.layers.len() {
            let tokens_in = x.clone();
            let token_augment_in = aug.clone();
            self.layer_cpu(l, &mut x, &aug, &ctx, &ctx_pe);
            let tokens_out = x.clone();
            let tokens_normed = self.norm_final.forward(&x);
            let head = self.head.run(&tokens_normed[..d], &p.camera)?;
            if l + 1 < self.layers.len() {
                t.updates.push(self.update_cpu(&head, p, &mut x, &mut aug));
            }
            t.layers.push(LayerTrace { tokens_in, token_augment_in, tokens_out, tokens_normed, head });
        }
        let last = t.layers.last().ok_or_else(|| Sam3dError::input("decoder", "the decoder has no layers"))?;
        let hs = self.kp2d_start(p.prompts.len()) - self.cfg.hand_tokens;
        let hand_tokens = last.tokens_normed[hs * d..(hs + self.cfg.hand_tokens) * d].to_vec();
        t.hands = self.hand_head.run(&hand_tokens, &p.camera);
        Ok(t)
    }

    /// The whole pass on the host; the final layer's prediction.
    pub fn run(&self, p: &PersonInputs) -> Result<BodyOutput, Sam3dError> {
        BodyOutput::from_trace(&self.trace(p)?, self.cfg.dim)
    }
}
