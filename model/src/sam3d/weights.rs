//! SAM-3D-Body checkpoint loader for everything after the backbone: the body decoder, prompt
//! encoder, token embeddings, keypoint-update MLPs, pose/camera heads and the MHR-head buffers.
//!
//! Reads safetensors (f32, f64, f16 or bf16 tensors, all converted to f32) through the crate's
//! weights reader ([`crate::weights`], the one every loader uses), infers the architecture from tensor shapes into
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

use super::error::Sam3dError;
use crate::mhr::{LoadOptions as RigLoadOptions, MhrRig};
use crate::weights::{Shape, WeightsError, WeightsFile};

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

/// An opened checkpoint: its tensors (under the common prefix), naming and inferred configuration.
pub struct Sam3dWeights {
    weights: WeightsFile<'static>,
    layout: Layout,
    config: Sam3dConfig,
}

impl std::fmt::Debug for Sam3dWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sam3dWeights")
            .field("file", &self.file())
            .field("prefix", &self.prefix())
            .field("layout", &self.layout)
            .field("config", &self.config)
            .finish()
    }
}

impl Sam3dWeights {
    /// Opens (memory-mapped) and checks a checkpoint file (not available on wasm32; use
    /// [`Self::from_bytes`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn open(path: impl AsRef<std::path::Path>, options: &LoadOptions) -> Result<Self, Sam3dError> {
        Self::from_weights(WeightsFile::open(path)?, options)
    }

    /// Parses checkpoint bytes; `file` names the source in errors.
    pub fn from_bytes(bytes: Vec<u8>, file: &str, options: &LoadOptions) -> Result<Self, Sam3dError> {
        Self::from_weights(WeightsFile::from_vec(bytes, file)?, options)
    }

    /// Checks an opened checkpoint: finds the common prefix from `init_pose.weight`, the backbone
    /// naming and the configuration.
    pub fn from_weights(weights: WeightsFile<'static>, options: &LoadOptions) -> Result<Self, Sam3dError> {
        let file = weights.file().to_string();
        let names = weights.names();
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
                    file,
                    detail: "no SAM-3D-Body decoder found: expected a tensor named `[prefix]init_pose.weight`".into(),
                })
            }
            _ => {
                return Err(Sam3dError::Architecture {
                    file,
                    detail: format!(
                        "more than one SAM-3D-Body model in the file (prefixes {})",
                        prefixes.iter().map(|p| format!("`{p}`")).collect::<Vec<_>>().join(", ")
                    ),
                })
            }
        };
        let weights = weights.with_prefix(prefix);
        let layout = if weights.contains("backbone.encoder.storage_tokens") {
            Layout::Meta
        } else if weights.contains("backbone.embeddings.cls_token") {
            Layout::Comfy
        } else {
            Layout::DecoderOnly
        };
        let config = infer(&weights, options)?;
        Ok(Self { weights, layout, config })
    }

    /// File name used in errors.
    pub fn file(&self) -> &str {
        self.weights.file()
    }

    /// The common prefix before every non-backbone tensor name (`""` for both known layouts).
    pub fn prefix(&self) -> &str {
        self.weights.prefix()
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
        self.weights.bytes()
    }

    /// The opened file, names relative to [`Self::prefix`] (e.g. for
    /// [`crate::dinov3::Dinov3::from_weights`] after [`WeightsFile::reprefixed`]).
    pub fn weights(&self) -> &WeightsFile<'static> {
        &self.weights
    }

    /// Shape of tensor `name` (relative to the prefix), `None` if absent.
    pub fn shape(&self, name: &str) -> Result<Option<Vec<usize>>, Sam3dError> {
        Ok(self.weights.shape(name).map(<[usize]>::to_vec))
    }

    /// Whether tensor `name` exists.
    pub fn contains(&self, name: &str) -> Result<bool, Sam3dError> {
        Ok(self.weights.contains(name))
    }

    /// Tensor `name` (relative to the prefix) as f32, which must have exactly `expected` shape;
    /// the error names the tensor and the expected shape.
    pub fn tensor(&self, name: &str, expected: &[usize]) -> Result<Vec<f32>, Sam3dError> {
        Ok(self.weights.values::<f32>(name, expected)?)
    }

    /// Integer tensor `name` of shape `expected`, each entry checked to lie in `0..bound`.
    pub fn indices(&self, name: &str, expected: &[usize], bound: usize) -> Result<Vec<usize>, Sam3dError> {
        let v = self.weights.values::<i64>(name, expected)?;
        Ok(self.weights.indices(name, &v, bound, "valid")?)
    }

    /// The MHR rig stored in the same file (`mhr.*`, Comfy-Org layout), `None` if it has none.
    pub fn rig(&self) -> Result<Option<MhrRig>, Sam3dError> {
        // The rig loader reads un-prefixed `mhr.*` names, as Comfy-Org stores them.
        let bare = self.weights.reprefixed("");
        if !bare.contains("mhr.base_shape") {
            return Ok(None);
        }
        let opts = RigLoadOptions { model_params: Some(self.config.model_params()) };
        Ok(Some(MhrRig::from_weights(&bare, &opts)?))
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
}

fn arch(w: &WeightsFile<'_>, detail: String) -> Sam3dError {
    Sam3dError::Architecture { file: w.file().into(), detail }
}

fn count(w: &WeightsFile<'_>, head: &str, tail: &str) -> usize {
    (0..).take_while(|n| w.contains(&format!("{head}{n}{tail}"))).count()
}

/// Shape of a float tensor of rank `rank` needed to infer the configuration.
fn probe(w: &WeightsFile<'_>, name: &str, rank: usize) -> Result<Vec<usize>, WeightsError> {
    Ok(w.require::<f32>(name, Shape::rank(rank))?.shape().to_vec())
}

/// Infers the sizes from the shapes, checks the fixed MHR sizes and every tensor the body path
/// reads, so a later load cannot fail on a shape.
fn infer(w: &WeightsFile<'_>, options: &LoadOptions) -> Result<Sam3dConfig, Sam3dError> {
    let pose = probe(w, "init_pose.weight", 2)?;
    if pose != [1, POSE_DIM] {
        return Err(arch(
            w,
            format!(
                "`{}init_pose.weight` is {pose:?}: the pose head must predict {POSE_DIM} numbers \
             (6 rot6d + {BODY_CONT} body + {SHAPE_DIM} shape + 28 scale + 108 hand + {FACE_DIM} face)",
                w.prefix()
            ),
        ));
    }
    let cam = probe(w, "init_camera.weight", 2)?;
    if cam != [1, CAM_DIM] {
        return Err(arch(
            w,
            format!(
                "`{}init_camera.weight` is {cam:?}, expected [1, {CAM_DIM}] (weak-perspective s, tx, ty)",
                w.prefix()
            ),
        ));
    }
    let itt = probe(w, "init_to_token_mhr.weight", 2)?;
    let dim = itt[0];
    if itt[1] != COND_DIM + POSE_DIM + CAM_DIM {
        return Err(arch(w, format!(
            "`{}init_to_token_mhr.weight` takes {} inputs, expected {} = CLIFF condition {COND_DIM} + pose {POSE_DIM} + camera {CAM_DIM}",
            w.prefix(), itt[1], COND_DIM + POSE_DIM + CAM_DIM
        )));
    }
    let ray = probe(w, "ray_cond_emb.conv.weight", 4)?;
    let context_dim = ray[0];
    if ray[1] != context_dim + RAY_FOURIER || ray[2] != 1 || ray[3] != 1 {
        return Err(arch(w, format!(
            "`{}ray_cond_emb.conv.weight` is {ray:?}, expected [Dc, Dc + {RAY_FOURIER}, 1, 1] (a 1×1 conv over features and ray Fourier channels)",
            w.prefix()
        )));
    }
    let layers = count(w, "decoder.layers.", ".ln1.weight");
    if layers == 0 {
        return Err(WeightsError::MissingTensor {
            file: w.file().into(),
            tensor: w.full_name("decoder.layers.0.ln1.weight"),
            expected: format!("[{dim}]"),
            dtype: <f32 as crate::weights::Element>::ACCEPTS,
        }
        .into());
    }
    let q = probe(w, "decoder.layers.0.self_attn.q_proj.weight", 2)?;
    let attn = q[0];
    let heads = match options.heads {
        Some(0) => return Err(arch(w, "LoadOptions::heads is 0".into())),
        Some(h) => h,
        None => attn / 64,
    };
    if heads == 0 || attn % heads != 0 {
        return Err(arch(w, format!(
            "decoder attention width {attn} (`decoder.layers.0.self_attn.q_proj.weight`) does not split into {} heads; pass LoadOptions::heads",
            if options.heads.is_some() { heads.to_string() } else { "64-wide".into() }
        )));
    }
    let mlp = probe(w, "decoder.layers.0.ffn.layers.0.0.weight", 2)?;
    let kp = probe(w, "keypoint_embedding.weight", 2)?;
    if kp[0] != KEYPOINTS {
        return Err(arch(
            w,
            format!("`keypoint_embedding.weight` has {} keypoint tokens, expected {KEYPOINTS} (MHR70)", kp[0]),
        ));
    }
    let hand = probe(w, "hand_box_embedding.weight", 2)?;
    let labels = count(w, "prompt_encoder.point_embeddings.", ".weight");
    let ph = probe(w, "head_pose.proj.layers.0.0.weight", 2)?;
    let ch = probe(w, "head_camera.proj.layers.0.0.weight", 2)?;
    let kh = probe(w, "keypoint_posemb_linear.layers.0.0.weight", 2)?;
    let jr = probe(w, "head_pose.joint_rotation", 3)?;
    let sm = probe(w, "head_pose.scale_mean", 1)?;
    let sc = probe(w, "head_pose.scale_comps", 2)?;
    let km = probe(w, "head_pose.keypoint_mapping", 2)?;
    let joints = jr[0];
    if jr[1..] != [3, 3] {
        return Err(arch(w, format!("`head_pose.joint_rotation` is {jr:?}, expected [J, 3, 3]")));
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
        return Err(arch(
            w,
            format!("`hand_box_embedding.weight` has {} tokens, expected 2 (left, right hand boxes)", cfg.hand_tokens),
        ));
    }
    // 45 shape + scale comps + 108 hand + 72 face fill the rest of the 519 vector.
    if 6 + BODY_CONT + SHAPE_DIM + cfg.scale_comps + 2 * HAND_CONT + FACE_DIM != POSE_DIM {
        return Err(arch(
            w,
            format!(
            "`head_pose.scale_comps` has {} components; the {POSE_DIM}-number pose vector leaves room for exactly 28",
            cfg.scale_comps
        ),
        ));
    }
    if cfg.scales + 136 != crate::mhr::MHR_MODEL_PARAMS {
        return Err(arch(
            w,
            format!(
                "`head_pose.scale_mean` has {} scales, expected 68 (136 pose + 68 scale = {} MHR model parameters)",
                cfg.scales,
                crate::mhr::MHR_MODEL_PARAMS
            ),
        ));
    }
    if cfg.keypoint_rows < KEYPOINTS || km[1] <= joints {
        return Err(arch(
            w,
            format!(
                "`head_pose.keypoint_mapping` is {km:?}, expected [R >= {KEYPOINTS}, V + J] with J = {joints} joints"
            ),
        ));
    }
    check_all(w, &cfg)?;
    Ok(cfg)
}

fn check_all(w: &WeightsFile<'_>, cfg: &Sam3dConfig) -> Result<(), Sam3dError> {
    for (name, shape) in Sam3dWeights::expected(cfg) {
        w.require::<f32>(&name, &shape)?;
    }
    for side in ["left", "right"] {
        w.require::<i64>(&format!("head_pose.hand_joint_idxs_{side}"), [HAND_ANGLES])?;
    }
    // Extra decoder layers beyond the counted ones would mean a gap in the numbering.
    let next = w.full_name(&format!("decoder.layers.{}.ln1.weight", cfg.layers + 1));
    if w.contains(&format!("decoder.layers.{}.ln1.weight", cfg.layers + 1)) {
        return Err(arch(w, format!("decoder layer {} is missing but `{next}` exists", cfg.layers)));
    }
    for (n, what) in [
        ("head_pose.proj.layers.2.weight", "pose head"),
        ("head_camera.proj.layers.2.weight", "camera head"),
        ("keypoint_posemb_linear.layers.2.weight", "2D keypoint PE MLP"),
    ] {
        if w.contains(n) {
            return Err(arch(
                w,
                format!("`{}` exists: the {what} has more than 2 layers, this port implements 2", w.full_name(n)),
            ));
        }
    }
    Ok(())
}
