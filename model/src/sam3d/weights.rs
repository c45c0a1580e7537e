//! SAM-3D-Body checkpoint loader for everything after the backbone: the body decoder, prompt
//! encoder, token embeddings, keypoint-update MLPs, pose/camera heads and the MHR-head buffers.
//!
//! Reads safetensors (f32, f64, f16 or bf16 tensors, all converted to f32) through the crate's
//! shared reader (the one the MHR loader uses), infers the architecture from tensor shapes into
//! a [`Sam3dConfig`] and refuses anything this port does not implement, saying what differs.
//!
//! # Tensor names in the two checkpoint layouts
//!
//! | part | Meta `model.ckpt` → safetensors (`tools/convert_sam3d.py`) | Comfy-Org `sam_3d_body_dinov3_bf16.safetensors` |
//! |---|---|---|
//! | backbone | `backbone.encoder.{cls_token, storage_tokens, patch_embed.proj.*, rope_embed.periods, blocks.N.*, norm.*}` (Meta DINOv3 names, bf16) | `backbone.{embeddings.*, layer.N.*, norm.*}` (transformers DINOv3 names, q/k/v split, no RoPE periods, bf16) |
//! | decoder layer N | `decoder.layers.N.{ln_pe_1, ln_pe_2, ln1, self_attn.{q,k,v}_proj, self_attn.proj, ln2_1, ln2_2, cross_attn.*, ln3, ffn.layers.{0.0,1}}` | same |
//! | decoder output norm | `decoder.norm_final` | same |
//! | tokens | `init_pose.weight [1,519]`, `init_camera.weight [1,3]`, `init_to_token_mhr`, `prev_to_token_mhr`, `prompt_to_token`, `hand_box_embedding.weight [2,D]`, `keypoint_embedding.weight [70,D]`, `keypoint3d_embedding.weight [70,D]` | same |
//! | prompt encoder | `prompt_encoder.{pe_layer.positional_encoding_gaussian_matrix [2,Dc/2], point_embeddings.N.weight [1,Dc], not_a_point_embed, invalid_point_embed, no_mask_embed, mask_downscaling.*}` | same |
//! | ray conditioning | `ray_cond_emb.{conv.weight [Dc,Dc+99,1,1], norm.{weight,bias}}` | same |
//! | keypoint updates | `keypoint_posemb_linear.layers.{0.0,1}`, `keypoint3d_posemb_linear.layers.{0.0,1}`, `keypoint_feat_linear` | same |
//! | heads | `head_pose.proj.layers.{0.0,1}`, `head_camera.proj.layers.{0.0,1}`, `bbox_embed.layers.{0,1,2}`, `hand_cls_embed` | same |
//! | MHR-head buffers | `head_pose.{joint_rotation, scale_mean, scale_comps, hand_pose_mean, hand_pose_comps, hand_joint_idxs_left/right (i64), keypoint_mapping, faces (i64), ...}` | same |
//! | MHR rig | not in the checkpoint (TorchScript `assets/mhr_model.pt`) | `mhr.*` (read it with [`Sam3dWeights::rig`]) |
//! | hand branch | `decoder_hand.*`, `head_pose_hand.*`, `*_hand` twins (unused by the "body" path) | same |
//! | extras | — | `face_landmarker.*`, `head_pose.face_region_rgb` (ignored) |
//!
//! So outside the backbone (which [`crate::dinov3`] reads in either naming) and the rig, both
//! files use Meta's module names. A file may put one common prefix before all of them (e.g. a
//! wrapper's `model.`); it is found from `init_pose.weight` and reported in [`Sam3dWeights::prefix`].
//! The decoder-only test fixture (`decoder_small.weights.safetensors`) has no backbone at all.

use std::path::Path;

use safetensors::SafeTensors;

use super::error::Sam3dError;
use crate::mhr::rig::{Dim, Reader};
use crate::mhr::{LoadOptions as RigLoadOptions, MhrRig};

/// Pose-head output width the MHR conversion code is written for (6D + 260 + 45 + 28 + 108 + 72).
pub const POSE_DIM: usize = 519;
/// Camera-head output (s, tx, ty).
pub const CAM_DIM: usize = 3;
/// CLIFF condition (cx, cy, S relative to the focal length).
pub const COND_DIM: usize = 3;
/// Fourier channels of the ray map: p (3) + sin (48) + cos (48).
pub const RAY_FOURIER: usize = 99;
/// Continuous body-pose numbers in the pose vector.
pub const BODY_CONT: usize = 260;
/// Identity (shape) coefficients.
pub const SHAPE_DIM: usize = 45;
/// Face-expression coefficients (always multiplied by 0).
pub const FACE_DIM: usize = 72;
/// Continuous numbers per hand.
pub const HAND_CONT: usize = 54;
/// Euler angles per hand written into the pose vector.
pub const HAND_ANGLES: usize = 27;
/// Keypoints the decoder has tokens for (MHR70).
pub const KEYPOINTS: usize = 70;

/// Which backbone naming the file carries (only reported; the backbone loads via [`crate::dinov3`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Meta's names (`backbone.encoder.*`), as converted from `model.ckpt`.
    Meta,
    /// Comfy-Org's (`backbone.embeddings.*`, transformers names), usually with the `mhr.*` rig.
    Comfy,
    /// No backbone tensors (decoder-only files such as the test fixture).
    DecoderOnly,
}

/// Options for [`Sam3dWeights::open`].
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Attention heads of the decoder. Shapes only give the attention width; `None` assumes
    /// head width 64 as in the release (8 × 64 = 512) and refuses a width that is not a multiple.
    pub heads: Option<usize>,
}

/// Sizes of the body path, inferred from the checkpoint's tensor shapes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Sam3dConfig {
    /// Token width D (1024 in the release).
    pub dim: usize,
    /// Context (backbone feature) width Dc (1280 in the release).
    pub context_dim: usize,
    /// Decoder layers (6).
    pub layers: usize,
    /// Attention heads (8).
    pub heads: usize,
    /// Width per head (64).
    pub head_dim: usize,
    /// Decoder FFN hidden width (1024).
    pub mlp_dim: usize,
    /// Keypoint tokens of each kind (2D and 3D; 70).
    pub keypoints: usize,
    /// Hand-box tokens (2: left, right).
    pub hand_tokens: usize,
    /// Learned point-prompt embeddings (one per keypoint label).
    pub point_labels: usize,
    /// Hidden width of the pose head MLP.
    pub pose_hidden: usize,
    /// Hidden width of the camera head MLP.
    pub cam_hidden: usize,
    /// Hidden width of the keypoint positional MLPs.
    pub kp_hidden: usize,
    /// MHR joints (from `head_pose.joint_rotation`).
    pub joints: usize,
    /// MHR scale parameters (68, from `head_pose.scale_mean`).
    pub scales: usize,
    /// Scale PCA components predicted by the head (28).
    pub scale_comps: usize,
    /// Rows of `head_pose.keypoint_mapping` (308).
    pub keypoint_rows: usize,
    /// Vertices the keypoint mapping expects before the joint columns.
    pub mapping_vertices: usize,
}

impl Sam3dConfig {
    /// Decoder tokens for `prompts` point prompts: pose, previous estimate, prompts, hand boxes,
    /// 2D and 3D keypoints (145 with the default single prompt).
    pub fn tokens(&self, prompts: usize) -> usize {
        2 + prompts + self.hand_tokens + 2 * self.keypoints
    }

    /// MHR model parameters: 3 translation + 3 rotation + 130 body + the scales (204).
    pub fn model_params(&self) -> usize {
        136 + self.scales
    }

    /// Attention width (heads × head width).
    pub fn attn_dim(&self) -> usize {
        self.heads * self.head_dim
    }
}

/// An opened checkpoint: its bytes, naming and inferred configuration.
pub struct Sam3dWeights {
    file: String,
    bytes: Vec<u8>,
    prefix: String,
    layout: Layout,
    config: Sam3dConfig,
}

impl std::fmt::Debug for Sam3dWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sam3dWeights")
            .field("file", &self.file)
            .field("prefix", &self.prefix)
            .field("layout", &self.layout)
            .field("config", &self.config)
            .finish()
    }
}

fn dims(expected: &[usize]) -> Vec<Dim> {
    expected.iter().map(|&n| Dim::Is("", n)).collect()
}

impl Sam3dWeights {
    /// Reads and checks a checkpoint file (not available on wasm32; use [`Self::from_bytes`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn open(path: impl AsRef<Path>, options: &LoadOptions) -> Result<Self, Sam3dError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|err| Sam3dError::Io { file: file.clone(), err })?;
        Self::from_bytes(bytes, &file, options)
    }

    /// Parses checkpoint bytes; `file` names the source in errors.
    pub fn from_bytes(bytes: Vec<u8>, file: &str, options: &LoadOptions) -> Result<Self, Sam3dError> {
        let (prefix, layout) = {
            let st = SafeTensors::deserialize(&bytes).map_err(|err| Sam3dError::Format { file: file.into(), err })?;
            let names = st.names();
            let mut prefixes: Vec<String> = names
                .iter()
                .filter_map(|n| n.strip_suffix("init_pose.weight"))
                .filter(|p| p.is_empty() || p.ends_with('.'))
                .map(str::to_string)
                .collect();
            prefixes.sort();
            let prefix = match prefixes.len() {
                1 => prefixes.remove(0),
                0 => {
                    return Err(Sam3dError::Architecture {
                        file: file.into(),
                        detail: "no SAM-3D-Body decoder found: expected a tensor named `[prefix]init_pose.weight`"
                            .into(),
                    })
                }
                _ => {
                    return Err(Sam3dError::Architecture {
                        file: file.into(),
                        detail: format!(
                            "more than one SAM-3D-Body model in the file (prefixes {})",
                            prefixes.iter().map(|p| format!("`{p}`")).collect::<Vec<_>>().join(", ")
                        ),
                    })
                }
            };
            let has = |n: &str| names.iter().any(|m| *m == format!("{prefix}{n}"));
            let layout = if has("backbone.encoder.storage_tokens") {
                Layout::Meta
            } else if has("backbone.embeddings.cls_token") {
                Layout::Comfy
            } else {
                Layout::DecoderOnly
            };
            (prefix, layout)
        };
        let mut w = Self {
            file: file.into(),
            bytes,
            prefix,
            layout,
            config: Sam3dConfig {
                dim: 0,
                context_dim: 0,
                layers: 0,
                heads: 0,
                head_dim: 0,
                mlp_dim: 0,
                keypoints: 0,
                hand_tokens: 0,
                point_labels: 0,
                pose_hidden: 0,
                cam_hidden: 0,
                kp_hidden: 0,
                joints: 0,
                scales: 0,
                scale_comps: 0,
                keypoint_rows: 0,
                mapping_vertices: 0,
            },
        };
        w.config = w.infer(options)?;
        Ok(w)
    }

    /// File name used in errors.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The common prefix before every non-backbone tensor name (`""` for both known layouts).
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The backbone naming found.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// The inferred configuration.
    pub fn config(&self) -> &Sam3dConfig {
        &self.config
    }

    /// The raw file bytes (e.g. for [`crate::dinov3::Dinov3::from_bytes`] on the same file).
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    fn reader(&self) -> Result<Reader<'_>, Sam3dError> {
        let st =
            SafeTensors::deserialize(&self.bytes).map_err(|err| Sam3dError::Format { file: self.file.clone(), err })?;
        Ok(Reader { file: &self.file, st })
    }

    fn full(&self, name: &str) -> String {
        format!("{}{name}", self.prefix)
    }

    /// Shape of tensor `name` (relative to the prefix), `None` if absent.
    pub fn shape(&self, name: &str) -> Result<Option<Vec<usize>>, Sam3dError> {
        let r = self.reader()?;
        match r.st.tensor(&self.full(name)) {
            Ok(v) => Ok(Some(v.shape().to_vec())),
            Err(safetensors::SafeTensorError::TensorNotFound(_)) => Ok(None),
            Err(err) => Err(Sam3dError::Format { file: self.file.clone(), err }),
        }
    }

    /// Whether tensor `name` exists.
    pub fn contains(&self, name: &str) -> Result<bool, Sam3dError> {
        Ok(self.shape(name)?.is_some())
    }

    /// Tensor `name` (relative to the prefix) as f32, which must have exactly `expected` shape;
    /// the error names the tensor and the expected shape.
    pub fn tensor(&self, name: &str, expected: &[usize]) -> Result<Vec<f32>, Sam3dError> {
        let r = self.reader()?;
        r.floats(&self.full(name), &dims(expected)).map(|(_, v)| v).map_err(Sam3dError::from_reader)
    }

    /// Integer tensor `name` of shape `expected`, each entry checked to lie in `0..bound`.
    pub fn indices(&self, name: &str, expected: &[usize], bound: usize) -> Result<Vec<usize>, Sam3dError> {
        let r = self.reader()?;
        let full = self.full(name);
        let (_, v) = r.ints(&full, &dims(expected)).map_err(Sam3dError::from_reader)?;
        r.indices(&full, &v, bound, "valid").map_err(Sam3dError::from_reader)
    }

    /// The MHR rig stored in the same file (`mhr.*`, Comfy-Org layout), `None` if it has none.
    pub fn rig(&self) -> Result<Option<MhrRig>, Sam3dError> {
        // The rig loader reads un-prefixed `mhr.*` names, as Comfy-Org stores them.
        if self.reader()?.st.tensor("mhr.base_shape").is_err() {
            return Ok(None);
        }
        let opts = RigLoadOptions { model_params: Some(self.config.model_params()) };
        Ok(Some(MhrRig::from_bytes(&self.bytes, &self.file, &opts)?))
    }

    fn probe(&self, name: &str, rank: usize) -> Result<Vec<usize>, Sam3dError> {
        let r = self.reader()?;
        let full = self.full(name);
        let any: Vec<Dim> = (0..rank).map(|_| Dim::Any("?")).collect();
        r.required(&full, &any, crate::mhr::rig::FLOAT).map(|v| v.shape().to_vec()).map_err(Sam3dError::from_reader)
    }

    fn arch(&self, detail: String) -> Sam3dError {
        Sam3dError::Architecture { file: self.file.clone(), detail }
    }

    fn count(&self, head: &str, tail: &str) -> Result<usize, Sam3dError> {
        let r = self.reader()?;
        let mut n = 0;
        while r.st.tensor(&format!("{}{head}{n}{tail}", self.prefix)).is_ok() {
            n += 1;
        }
        Ok(n)
    }

    /// Infers the sizes from the shapes, checks the fixed MHR sizes and every tensor the body path
    /// reads, so a later load cannot fail on a shape.
    fn infer(&self, options: &LoadOptions) -> Result<Sam3dConfig, Sam3dError> {
        let pose = self.probe("init_pose.weight", 2)?;
        if pose != [1, POSE_DIM] {
            return Err(self.arch(format!(
                "`{}init_pose.weight` is {pose:?}: the pose head must predict {POSE_DIM} numbers \
                 (6 rot6d + {BODY_CONT} body + {SHAPE_DIM} shape + 28 scale + 108 hand + {FACE_DIM} face)",
                self.prefix
            )));
        }
        let cam = self.probe("init_camera.weight", 2)?;
        if cam != [1, CAM_DIM] {
            return Err(self.arch(format!(
                "`{}init_camera.weight` is {cam:?}, expected [1, {CAM_DIM}] (weak-perspective s, tx, ty)",
                self.prefix
            )));
        }
        let itt = self.probe("init_to_token_mhr.weight", 2)?;
        let dim = itt[0];
        if itt[1] != COND_DIM + POSE_DIM + CAM_DIM {
            return Err(self.arch(format!(
                "`{}init_to_token_mhr.weight` takes {} inputs, expected {} = CLIFF condition {COND_DIM} + pose {POSE_DIM} + camera {CAM_DIM}",
                self.prefix, itt[1], COND_DIM + POSE_DIM + CAM_DIM
            )));
        }
        let ray = self.probe("ray_cond_emb.conv.weight", 4)?;
        let context_dim = ray[0];
        if ray[1] != context_dim + RAY_FOURIER || ray[2] != 1 || ray[3] != 1 {
            return Err(self.arch(format!(
                "`{}ray_cond_emb.conv.weight` is {ray:?}, expected [Dc, Dc + {RAY_FOURIER}, 1, 1] (a 1×1 conv over features and ray Fourier channels)",
                self.prefix
            )));
        }
        let layers = self.count("decoder.layers.", ".ln1.weight")?;
        if layers == 0 {
            return Err(Sam3dError::MissingTensor {
                file: self.file.clone(),
                tensor: self.full("decoder.layers.0.ln1.weight"),
                expected: format!("[{dim}]"),
            });
        }
        let q = self.probe("decoder.layers.0.self_attn.q_proj.weight", 2)?;
        let attn = q[0];
        let heads = match options.heads {
            Some(0) => return Err(self.arch("LoadOptions::heads is 0".into())),
            Some(h) => h,
            None => attn / 64,
        };
        if heads == 0 || attn % heads != 0 {
            return Err(self.arch(format!(
                "decoder attention width {attn} (`decoder.layers.0.self_attn.q_proj.weight`) does not split into {} heads; pass LoadOptions::heads",
                if options.heads.is_some() { heads.to_string() } else { "64-wide".into() }
            )));
        }
        let mlp = self.probe("decoder.layers.0.ffn.layers.0.0.weight", 2)?;
        let kp = self.probe("keypoint_embedding.weight", 2)?;
        if kp[0] != KEYPOINTS {
            return Err(self.arch(format!(
                "`keypoint_embedding.weight` has {} keypoint tokens, expected {KEYPOINTS} (MHR70)",
                kp[0]
            )));
        }
        let hand = self.probe("hand_box_embedding.weight", 2)?;
        let labels = self.count("prompt_encoder.point_embeddings.", ".weight")?;
        let ph = self.probe("head_pose.proj.layers.0.0.weight", 2)?;
        let ch = self.probe("head_camera.proj.layers.0.0.weight", 2)?;
        let kh = self.probe("keypoint_posemb_linear.layers.0.0.weight", 2)?;
        let jr = self.probe("head_pose.joint_rotation", 3)?;
        let sm = self.probe("head_pose.scale_mean", 1)?;
        let sc = self.probe("head_pose.scale_comps", 2)?;
        let km = self.probe("head_pose.keypoint_mapping", 2)?;
        let joints = jr[0];
        if jr[1..] != [3, 3] {
            return Err(self.arch(format!("`head_pose.joint_rotation` is {jr:?}, expected [J, 3, 3]")));
        }
        let cfg = Sam3dConfig {
            dim,
            context_dim,
            layers,
            heads,
            head_dim: attn / heads,
            mlp_dim: mlp[0],
            keypoints: kp[0],
            hand_tokens: hand[0],
            point_labels: labels,
            pose_hidden: ph[0],
            cam_hidden: ch[0],
            kp_hidden: kh[0],
            joints,
            scales: sm[0],
            scale_comps: sc[0],
            keypoint_rows: km[0],
            mapping_vertices: km[1].saturating_sub(joints),
        };
        if cfg.hand_tokens != 2 {
            return Err(self.arch(format!(
                "`hand_box_embedding.weight` has {} tokens, expected 2 (left, right hand boxes)",
                cfg.hand_tokens
            )));
        }
        // 45 shape + scale comps + 108 hand + 72 face fill the rest of the 519 vector.
        if 6 + BODY_CONT + SHAPE_DIM + cfg.scale_comps + 2 * HAND_CONT + FACE_DIM != POSE_DIM {
            return Err(self.arch(format!(
                "`head_pose.scale_comps` has {} components; the {POSE_DIM}-number pose vector leaves room for exactly 28",
                cfg.scale_comps
            )));
        }
        if cfg.scales + 136 != crate::mhr::MHR_MODEL_PARAMS {
            return Err(self.arch(format!(
                "`head_pose.scale_mean` has {} scales, expected 68 (136 pose + 68 scale = {} MHR model parameters)",
                cfg.scales,
                crate::mhr::MHR_MODEL_PARAMS
            )));
        }
        if cfg.keypoint_rows < KEYPOINTS || km[1] <= joints {
            return Err(self.arch(format!(
                "`head_pose.keypoint_mapping` is {km:?}, expected [R >= {KEYPOINTS}, V + J] with J = {joints} joints"
            )));
        }
        self.check_all(&cfg)?;
        Ok(cfg)
    }

    /// Every tensor the body path reads, with its full expected shape.
    pub fn expected(cfg: &Sam3dConfig) -> Vec<(String, Vec<usize>)> {
        let (d, c, a, m) = (cfg.dim, cfg.context_dim, cfg.attn_dim(), cfg.mlp_dim);
        let mut e: Vec<(String, Vec<usize>)> = Vec::new();
        let lin = |e: &mut Vec<(String, Vec<usize>)>, n: &str, out: usize, inp: usize| {
            e.push((format!("{n}.weight"), vec![out, inp]));
            e.push((format!("{n}.bias"), vec![out]));
        };
        let ln = |e: &mut Vec<(String, Vec<usize>)>, n: &str, w: usize| {
            e.push((format!("{n}.weight"), vec![w]));
            e.push((format!("{n}.bias"), vec![w]));
        };
        for l in 0..cfg.layers {
            let p = format!("decoder.layers.{l}");
            ln(&mut e, &format!("{p}.ln_pe_1"), d);
            ln(&mut e, &format!("{p}.ln_pe_2"), c);
            ln(&mut e, &format!("{p}.ln1"), d);
            ln(&mut e, &format!("{p}.ln2_1"), d);
            ln(&mut e, &format!("{p}.ln2_2"), c);
            ln(&mut e, &format!("{p}.ln3"), d);
            for (q, kv) in [("self_attn", d), ("cross_attn", c)] {
                lin(&mut e, &format!("{p}.{q}.q_proj"), a, d);
                lin(&mut e, &format!("{p}.{q}.k_proj"), a, kv);
                lin(&mut e, &format!("{p}.{q}.v_proj"), a, kv);
                lin(&mut e, &format!("{p}.{q}.proj"), d, a);
            }
            lin(&mut e, &format!("{p}.ffn.layers.0.0"), m, d);
            lin(&mut e, &format!("{p}.ffn.layers.1"), d, m);
        }
        ln(&mut e, "decoder.norm_final", d);
        e.push(("init_pose.weight".into(), vec![1, POSE_DIM]));
        e.push(("init_camera.weight".into(), vec![1, CAM_DIM]));
        lin(&mut e, "init_to_token_mhr", d, COND_DIM + POSE_DIM + CAM_DIM);
        lin(&mut e, "prev_to_token_mhr", d, POSE_DIM + CAM_DIM);
        lin(&mut e, "prompt_to_token", d, c);
        e.push(("hand_box_embedding.weight".into(), vec![cfg.hand_tokens, d]));
        e.push(("keypoint_embedding.weight".into(), vec![cfg.keypoints, d]));
        e.push(("keypoint3d_embedding.weight".into(), vec![cfg.keypoints, d]));
        e.push(("prompt_encoder.pe_layer.positional_encoding_gaussian_matrix".into(), vec![2, c / 2]));
        for i in 0..cfg.point_labels {
            e.push((format!("prompt_encoder.point_embeddings.{i}.weight"), vec![1, c]));
        }
        for n in ["not_a_point_embed", "invalid_point_embed", "no_mask_embed"] {
            e.push((format!("prompt_encoder.{n}.weight"), vec![1, c]));
        }
        e.push(("ray_cond_emb.conv.weight".into(), vec![c, c + RAY_FOURIER, 1, 1]));
        ln(&mut e, "ray_cond_emb.norm", c);
        let k = cfg.kp_hidden;
        lin(&mut e, "keypoint_posemb_linear.layers.0.0", k, 2);
        lin(&mut e, "keypoint_posemb_linear.layers.1", d, k);
        lin(&mut e, "keypoint3d_posemb_linear.layers.0.0", k, 3);
        lin(&mut e, "keypoint3d_posemb_linear.layers.1", d, k);
        lin(&mut e, "keypoint_feat_linear", d, c);
        lin(&mut e, "head_pose.proj.layers.0.0", cfg.pose_hidden, d);
        lin(&mut e, "head_pose.proj.layers.1", POSE_DIM, cfg.pose_hidden);
        lin(&mut e, "head_camera.proj.layers.0.0", cfg.cam_hidden, d);
        lin(&mut e, "head_camera.proj.layers.1", CAM_DIM, cfg.cam_hidden);
        lin(&mut e, "bbox_embed.layers.0", d, d);
        lin(&mut e, "bbox_embed.layers.1", d, d);
        lin(&mut e, "bbox_embed.layers.2", 4, d);
        lin(&mut e, "hand_cls_embed", 2, d);
        e.push(("head_pose.joint_rotation".into(), vec![cfg.joints, 3, 3]));
        e.push(("head_pose.scale_mean".into(), vec![cfg.scales]));
        e.push(("head_pose.scale_comps".into(), vec![cfg.scale_comps, cfg.scales]));
        e.push(("head_pose.hand_pose_mean".into(), vec![HAND_CONT]));
        e.push(("head_pose.hand_pose_comps".into(), vec![HAND_CONT, HAND_CONT]));
        e.push(("head_pose.keypoint_mapping".into(), vec![cfg.keypoint_rows, cfg.mapping_vertices + cfg.joints]));
        e
    }

    fn check_all(&self, cfg: &Sam3dConfig) -> Result<(), Sam3dError> {
        let r = self.reader()?;
        for (name, shape) in Self::expected(cfg) {
            r.required(&self.full(&name), &dims(&shape), crate::mhr::rig::FLOAT).map_err(Sam3dError::from_reader)?;
        }
        for side in ["left", "right"] {
            let n = self.full(&format!("head_pose.hand_joint_idxs_{side}"));
            r.required(&n, &dims(&[HAND_ANGLES]), crate::mhr::rig::INT).map_err(Sam3dError::from_reader)?;
        }
        // Extra decoder layers beyond the counted ones would mean a gap in the numbering.
        let next = self.full(&format!("decoder.layers.{}.ln1.weight", cfg.layers + 1));
        if r.st.tensor(&next).is_ok() {
            return Err(self.arch(format!("decoder layer {} is missing but `{next}` exists", cfg.layers)));
        }
        for (n, what) in [
            ("head_pose.proj.layers.2.weight", "pose head"),
            ("head_camera.proj.layers.2.weight", "camera head"),
            ("keypoint_posemb_linear.layers.2.weight", "2D keypoint PE MLP"),
        ] {
            if r.st.tensor(&self.full(n)).is_ok() {
                return Err(self.arch(format!(
                    "`{}` exists: the {what} has more than 2 layers, this port implements 2",
                    self.full(n)
                )));
            }
        }
        Ok(())
    }
}
