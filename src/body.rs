//! Photo + person boxes → SAM-3D-Body "body" outputs per person (docs/architecture.md#data-flow): crop
//! and normalise each person ([`crop`]), DINOv3 backbone, ray conditioning ([`condition`]), the
//! promptable decoder with the pose/camera heads and MHR after every layer ([`GpuDecoder`]).
//!
//! One checkpoint file holds the backbone and the decoder (a `tools/convert_sam3d.py` conversion of
//! Meta's `model.ckpt`, or Comfy-Org's `sam_3d_body_dinov3_bf16.safetensors`). The MHR rig comes
//! from the same file (`mhr.*`, Comfy-Org) or from a separate rig file.

use std::path::{Path, PathBuf};

use crate::engine::{Batch, EngineError, Gpu};
use crate::model::dinov3::{Dinov3, Dinov3Error, ForwardOptions, LoadOptions as BackboneOptions, Precision};
use crate::model::mhr::{LoadOptions as RigOptions, MhrError, MhrRig};
use crate::model::sam3d::condition::{Branch, ConditionWeights, Conditioner, RayCamera};
use crate::model::sam3d::crop::{self, CropError, CropGeometry, Intrinsics, RgbImage, BODY_PADDING, CROP_SIZE};
use crate::model::sam3d::decoder::{BodyOutput, Decoder, PersonInputs};
use crate::model::sam3d::decoder_gpu::GpuDecoder;
use crate::model::sam3d::heads::CropCamera;
use crate::model::sam3d::{LoadOptions, Sam3dError, Sam3dWeights};

/// Why the estimator could not be built or run.
#[derive(Debug, thiserror::Error)]
pub enum BodyError {
    /// A box, the image or K was refused.
    #[error(transparent)]
    Crop(#[from] CropError),
    /// The decoder checkpoint or a decoder input was refused.
    #[error(transparent)]
    Sam3d(#[from] Sam3dError),
    /// The backbone checkpoint or its input was refused.
    #[error(transparent)]
    Backbone(#[from] Dinov3Error),
    /// The MHR rig could not be loaded.
    #[error(transparent)]
    Rig(#[from] MhrError),
    /// A kernel or the device failed.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// Neither the checkpoint nor the options provide the MHR body model.
    #[error("{file}: holds no MHR rig (`mhr.*` tensors); give one with the rig option (tools/convert_mhr.py output or a Comfy-Org file)")]
    NoRig {
        /// The checkpoint.
        file: String,
    },
    /// Backbone and decoder disagree on the feature width.
    #[error("{file}: the backbone outputs {backbone} channels but the decoder's context width is {context}")]
    Width {
        /// The checkpoint.
        file: String,
        /// Backbone hidden size.
        backbone: usize,
        /// `ray_cond_emb` context width.
        context: usize,
    },
}

/// Options of [`BodyEstimator::load`].
#[derive(Clone, Debug, Default)]
pub struct BodyOptions {
    /// MHR rig file when the checkpoint has none.
    pub rig: Option<PathBuf>,
    /// Decoder attention heads (`None`: head width 64, as released).
    pub decoder_heads: Option<usize>,
    /// Storage of the backbone's weight matrices on the device.
    pub backbone_precision: Precision,
}

/// One person's result.
#[derive(Clone, Debug)]
pub struct PersonEstimate {
    /// The person box as given (xyxy, full-image pixels).
    pub bbox: [f32; 4],
    /// Where the 512×512 crop sits in the image.
    pub crop: CropGeometry,
    /// The CLIFF condition the decoder received.
    pub condition: [f32; 3],
    /// The per-person outputs upstream's "body" inference returns.
    pub body: BodyOutput,
}

/// Backbone, conditioning and decoder on one device.
pub struct BodyEstimator {
    file: String,
    backbone: Dinov3,
    conditioner: Conditioner,
    decoder: GpuDecoder,
    dense_pe: Vec<f32>,
    grid: (usize, usize),
    faces: Vec<[u32; 3]>,
}

impl BodyEstimator {
    /// Load everything from one checkpoint (plus an optional rig file).
    pub fn load(gpu: &Gpu, weights: &Path, opts: &BodyOptions) -> Result<BodyEstimator, BodyError> {
        let w = Sam3dWeights::open(weights, &LoadOptions { heads: opts.decoder_heads })?;
        let file = w.file().to_string();
        let rig = match w.rig()? {
            Some(r) => r,
            None => {
                let path = opts.rig.as_ref().ok_or_else(|| BodyError::NoRig { file: file.clone() })?;
                MhrRig::load(path, &RigOptions { model_params: Some(w.config().model_params()) })?
            }
        };
        let vertices = rig.vertices;
        let backbone = Dinov3::from_bytes(
            gpu,
            w.bytes(),
            &file,
            &BackboneOptions { precision: opts.backbone_precision, ..Default::default() },
        )?;
        let context = w.config().context_dim;
        if backbone.config().hidden != context {
            return Err(BodyError::Width { file, backbone: backbone.config().hidden, context });
        }
        let patch = backbone.config().patch;
        let grid = (CROP_SIZE / patch, CROP_SIZE / patch);
        let cw = ConditionWeights::load(&w, Branch::Body)?;
        let dense_pe = cw.dense_pe_planes(grid.0, grid.1);
        let conditioner = Conditioner::new(gpu, cw)?;
        let faces = match w.shape("head_pose.faces")? {
            Some(s) if s.len() == 2 && s[1] == 3 => w
                .indices("head_pose.faces", &s, vertices)?
                .chunks_exact(3)
                .map(|f| [f[0] as u32, f[1] as u32, f[2] as u32])
                .collect(),
            _ => Vec::new(),
        };
        let decoder = GpuDecoder::upload(gpu, Decoder::load(&w, rig)?)?;
        Ok(BodyEstimator { file, backbone, conditioner, decoder, dense_pe, grid, faces })
    }

    /// The checkpoint this was loaded from.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// Mesh triangles (`head_pose.faces`, 0-based into the vertices); empty if the file has none.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// Estimate every person: `boxes` xyxy in full-image pixels (empty = the whole image, as
    /// upstream without a detector), `intrinsics` `None` = the default K (docs/conventions.md, camera frame).
    pub fn estimate(
        &self,
        image: &RgbImage,
        boxes: &[[f32; 4]],
        intrinsics: Option<Intrinsics>,
    ) -> Result<Vec<PersonEstimate>, BodyError> {
        let whole = [[0.0, 0.0, image.width as f32, image.height as f32]];
        let boxes = if boxes.is_empty() { &whole[..] } else { boxes };
        let k = intrinsics.unwrap_or_else(|| Intrinsics::default_for(image.width, image.height));
        let gpu = self.backbone.gpu();
        let (gh, gw) = self.grid;
        let d = self.conditioner.weights().dim;
        let n = gh * gw;
        let mut contexts = Vec::with_capacity(boxes.len());
        let mut crops = Vec::with_capacity(boxes.len());
        // One crop at a time: the ViT-H activations of a batch would grow with the person count.
        for (i, b) in boxes.iter().enumerate() {
            let pc = crop::crop_person(image, i, *b, BODY_PADDING, CROP_SIZE)?;
            let out =
                self.backbone.forward_host(&pc.input, [1, 3, CROP_SIZE, CROP_SIZE], &ForwardOptions::default())?;
            let cam = RayCamera { affine: pc.geometry.affine_f32(), k: k.k };
            let mut batch = Batch::new(gpu);
            let cond = self.conditioner.record(&mut batch, &out.patch_grid, &[cam])?;
            batch.submit();
            let ctx = cond.context_map.read_f32()?;
            debug_assert_eq!(ctx.len(), d * n);
            contexts.push(ctx);
            crops.push(pc.geometry);
        }
        let conditions: Vec<[f32; 3]> = crops.iter().map(|g| crop::cliff_condition(g, &k)).collect();
        let persons: Vec<PersonInputs> = crops
            .iter()
            .zip(&contexts)
            .zip(&conditions)
            .map(|((g, ctx), cond)| {
                let camera = CropCamera {
                    bbox_center: g.center,
                    bbox_scale: g.scale,
                    affine: g.affine_f32(),
                    cam_int: k.k,
                    img_size: [CROP_SIZE as f32; 2],
                };
                PersonInputs::body(ctx, &self.dense_pe, [gh, gw], *cond, camera)
            })
            .collect();
        let bodies = self.decoder.run(&persons)?;
        Ok(boxes
            .iter()
            .zip(crops)
            .zip(conditions)
            .zip(bodies)
            .map(|(((bbox, crop), condition), body)| PersonEstimate { bbox: *bbox, crop, condition, body })
            .collect())
    }
}

/// `[n·k]` → `n` rows of `k` numbers.
fn rows(v: &[f64], k: usize) -> serde_json::Value {
    v.chunks(k).map(|r| r.to_vec()).collect::<Vec<_>>().into()
}

impl PersonEstimate {
    /// The per-person outputs as a JSON object with upstream's key names (`mask` is null: no mask
    /// path; the hand boxes come from the body pass's hand-box tokens).
    pub fn to_json(&self) -> serde_json::Value {
        let b = &self.body;
        let rots: Vec<Vec<Vec<f64>>> =
            b.joint_global_rots.iter().map(|m| m.iter().map(|r| r.to_vec()).collect()).collect();
        serde_json::json!({
            "bbox": self.bbox,
            "focal_length": b.focal_length,
            "pred_keypoints_3d": rows(&b.keypoints_3d, 3),
            "pred_keypoints_2d": rows(&b.keypoints_2d, 2),
            "pred_vertices": rows(&b.vertices, 3),
            "pred_cam_t": b.cam_t,
            "pred_pose_raw": b.pred_pose_raw,
            "global_rot": b.global_rot,
            "body_pose_params": b.body_pose_params,
            "hand_pose_params": b.hand_pose_params,
            "scale_params": b.scale_params,
            "shape_params": b.shape_params,
            "expr_params": b.expr_params,
            "pred_joint_coords": rows(&b.joint_coords, 3),
            "pred_global_rots": rots,
            "mhr_model_params": b.mhr_model_params,
            "mask": serde_json::Value::Null,
            "lhand_bbox": b.hand_boxes[0],
            "rhand_bbox": b.hand_boxes[1],
            "pred_pose_token": b.pose_token,
            "crop": {
                "bbox_center": self.crop.center,
                "bbox_scale": self.crop.scale,
                "affine_trans": self.crop.affine,
                "condition_info": self.condition,
            },
        })
    }
}

/// Wavefront OBJ of every person's mesh placed in the camera frame (vertex + `pred_cam_t`;
/// x right, y down, z forward), one `o person_i` object each, faces 1-based.
pub fn mesh_obj(persons: &[PersonEstimate], faces: &[[u32; 3]]) -> String {
    use std::fmt::Write as _;
    let mut s =
        String::from("# SAM-3D-Body body meshes (b3d-wgpu mhr), metres, camera frame: x right, y down, z forward\n");
    let mut base = 1usize;
    for (i, p) in persons.iter().enumerate() {
        let t = p.body.cam_t;
        let _ = writeln!(s, "o person_{i}");
        for v in p.body.vertices.chunks_exact(3) {
            let _ = writeln!(s, "v {:.6} {:.6} {:.6}", v[0] + t[0], v[1] + t[1], v[2] + t[2]);
        }
        for f in faces {
            let _ = writeln!(s, "f {} {} {}", f[0] as usize + base, f[1] as usize + base, f[2] as usize + base);
        }
        base += p.body.vertices.len() / 3;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::testing::{assert_close, gpu, Fixture, Rng};
    use crate::model::sam3d::condition::{self, cpu};
    use safetensors::tensor::TensorView;
    use safetensors::{Dtype, SafeTensors};

    const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/model/tests/fixtures/sam3d/");

    /// A complete small checkpoint: the decoder fixture's weights and rig plus a random
    /// one-block DINOv3 (Meta names) of the fixture's context width 48.
    fn checkpoint(dir: &Path) -> PathBuf {
        let wb = std::fs::read(format!("{FIX}decoder_small.weights.safetensors")).unwrap();
        let rb = std::fs::read(format!("{FIX}decoder_small.rig.safetensors")).unwrap();
        let (ws, rs) = (SafeTensors::deserialize(&wb).unwrap(), SafeTensors::deserialize(&rb).unwrap());
        let mut rng = Rng::new(5);
        let (d, hid) = (48usize, 64usize);
        let p = "backbone.encoder.";
        let mut bb: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
        let mut add = |n: &str, s: Vec<usize>, v: Vec<f32>| bb.push((format!("{p}{n}"), s, v));
        add("cls_token", vec![1, 1, d], rng.normal(d));
        add("storage_tokens", vec![1, 4, d], rng.normal(4 * d));
        add("patch_embed.proj.weight", vec![d, 3, 16, 16], rng.vec(d * 768, -0.05, 0.05));
        add("patch_embed.proj.bias", vec![d], rng.vec(d, -0.1, 0.1));
        // head_dim 24 → 6 periods → 2 heads.
        add("rope_embed.periods", vec![6], (0..6).map(|k| 100f32.powf(k as f32 / 6.0)).collect());
        for n in ["norm1", "norm2"] {
            add(&format!("blocks.0.{n}.weight"), vec![d], rng.vec(d, 0.8, 1.2));
            add(&format!("blocks.0.{n}.bias"), vec![d], rng.vec(d, -0.1, 0.1));
        }
        add("blocks.0.attn.qkv.weight", vec![3 * d, d], rng.vec(3 * d * d, -0.2, 0.2));
        add("blocks.0.attn.proj.weight", vec![d, d], rng.vec(d * d, -0.2, 0.2));
        add("blocks.0.attn.proj.bias", vec![d], rng.vec(d, -0.1, 0.1));
        add("blocks.0.ls1.gamma", vec![d], rng.vec(d, 0.5, 1.0));
        add("blocks.0.ls2.gamma", vec![d], rng.vec(d, 0.5, 1.0));
        for n in ["w1", "w2"] {
            add(&format!("blocks.0.mlp.{n}.weight"), vec![hid, d], rng.vec(hid * d, -0.2, 0.2));
            add(&format!("blocks.0.mlp.{n}.bias"), vec![hid], rng.vec(hid, -0.1, 0.1));
        }
        add("blocks.0.mlp.w3.weight", vec![d, hid], rng.vec(hid * d, -0.2, 0.2));
        add("blocks.0.mlp.w3.bias", vec![d], rng.vec(d, -0.1, 0.1));
        add("norm.weight", vec![d], rng.vec(d, 0.8, 1.2));
        add("norm.bias", vec![d], rng.vec(d, -0.1, 0.1));
        let bytes: Vec<Vec<u8>> = bb.iter().map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
        let mut views: Vec<(String, TensorView)> = bb
            .iter()
            .zip(&bytes)
            .map(|((n, s, _), b)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).unwrap()))
            .collect();
        for st in [&ws, &rs] {
            views.extend(st.tensors());
        }
        let out = dir.join("sam3d_small.safetensors");
        std::fs::write(&out, safetensors::serialize(views, None).unwrap()).unwrap();
        out
    }

    fn fixture_f32(file: &str, name: &str) -> Vec<f32> {
        Fixture::load(format!("{FIX}{file}")).f32(name)
    }

    #[test]
    fn estimate_glues_crop_backbone_conditioning_and_decoder() {
        let (_g, gpu) = gpu();
        let dir = std::env::temp_dir().join(format!("b3d-body-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ckpt = checkpoint(&dir);
        let est =
            BodyEstimator::load(&gpu, &ckpt, &BodyOptions { decoder_heads: Some(2), ..Default::default() }).unwrap();
        assert_eq!(est.faces().len(), 1000);

        let crops = Fixture::load(format!("{FIX}crop.safetensors"));
        let (h, w) = (crops.shape("image")[0], crops.shape("image")[1]);
        let pixels = crops.u8("image");
        let img = RgbImage::new(w, h, &pixels).unwrap();
        // The decoder fixture's boxes and K: the crop metadata and CLIFF condition must be its own.
        let boxes = [[100.0, 60.0, 260.0, 460.0], [380.0, 150.0, 600.0, 430.0]];
        let k = Intrinsics::from_matrix([[700.0, 0.0, 330.0], [0.0, 700.0, 235.0], [0.0, 0.0, 1.0]]).unwrap();
        let got = est.estimate(&img, &boxes, Some(k)).unwrap();
        assert_eq!(got.len(), 2);
        let cond = fixture_f32("decoder_small.io.safetensors", "condition_info");
        let affine = fixture_f32("decoder_small.io.safetensors", "affine_trans");
        for (i, p) in got.iter().enumerate() {
            assert_eq!(p.bbox, boxes[i]);
            assert_close(&format!("condition {i}"), &p.condition, &cond[i * 3..i * 3 + 3], 1e-7, 1e-6);
            let m: Vec<f32> = p.crop.affine_f32().iter().flatten().copied().collect();
            assert_eq!(m, affine[i * 6..i * 6 + 6], "affine {i}");
        }

        // The same chain on the host: separately loaded backbone, CPU conditioning, CPU decoder.
        let w = Sam3dWeights::open(&ckpt, &LoadOptions { heads: Some(2) }).unwrap();
        let backbone = Dinov3::from_bytes(&gpu, w.bytes(), "check", &BackboneOptions::default()).unwrap();
        let cw = ConditionWeights::load(&w, Branch::Body).unwrap();
        let dec = Decoder::load(&w, w.rig().unwrap().unwrap()).unwrap();
        let pe = cw.dense_pe_planes(32, 32);
        for (i, p) in got.iter().enumerate() {
            let pc = crop::crop_person(&img, i, boxes[i], BODY_PADDING, CROP_SIZE).unwrap();
            let feats = backbone
                .forward_host(&pc.input, [1, 3, 512, 512], &ForwardOptions::default())
                .unwrap()
                .patch_grid
                .read_f32()
                .unwrap();
            let cam = RayCamera { affine: pc.geometry.affine_f32(), k: k.k };
            let ctx =
                cpu::context(&cw, &cpu::add_no_mask(&cw, &feats, 1024), &condition::ray_fourier(&cam, 32, 32), 1024);
            let camera = CropCamera {
                bbox_center: pc.geometry.center,
                bbox_scale: pc.geometry.scale,
                affine: cam.affine,
                cam_int: k.k,
                img_size: [512.0; 2],
            };
            let want = dec.run(&PersonInputs::body(&ctx, &pe, [32, 32], p.condition, camera)).unwrap();
            let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
            assert_close(&format!("keypoints 2D {i}"), &f(&p.body.keypoints_2d), &f(&want.keypoints_2d), 1e-3, 0.0);
            assert_close(&format!("cam_t {i}"), &f(&p.body.cam_t), &f(&want.cam_t), 1e-5, 1e-4);
            assert_close(&format!("vertices {i}"), &f(&p.body.vertices), &f(&want.vertices), 1e-5, 1e-4);
            assert_close(
                &format!("model params {i}"),
                &f(&p.body.mhr_model_params),
                &f(&want.mhr_model_params),
                1e-5,
                1e-4,
            );
        }

        // No boxes: the whole image; no K: the default one.
        let whole = est.estimate(&img, &[], None).unwrap();
        assert_eq!(whole.len(), 1);
        assert_eq!(whole[0].bbox, [0.0, 0.0, 640.0, 480.0]);
        assert_eq!(whole[0].body.focal_length, 800.0);

        let j = got[0].to_json();
        assert_eq!(j["pred_keypoints_3d"].as_array().unwrap().len(), 70);
        assert_eq!(j["pred_keypoints_2d"][69].as_array().unwrap().len(), 2);
        assert_eq!(j["pred_vertices"].as_array().unwrap().len(), 500);
        assert_eq!(j["pred_global_rots"].as_array().unwrap().len(), 127);
        assert_eq!(j["mhr_model_params"].as_array().unwrap().len(), 204);
        assert_eq!(j["body_pose_params"].as_array().unwrap().len(), 133);
        let obj = mesh_obj(&got, est.faces());
        assert_eq!(obj.lines().filter(|l| l.starts_with("v ")).count(), 1000);
        assert_eq!(obj.lines().filter(|l| l.starts_with("f ")).count(), 2000);
        // Second person's faces index its own vertices (offset by the first's 500).
        let last_face: Vec<usize> =
            obj.lines().rfind(|l| l.starts_with("f ")).unwrap()[2..].split(' ').map(|v| v.parse().unwrap()).collect();
        assert!(last_face.iter().all(|&v| (501..=1000).contains(&v)), "{last_face:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
