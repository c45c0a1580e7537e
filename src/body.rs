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
    /// A person box does not overlap its image.
    #[error("person box {index} {xyxy:?} lies outside the {width}x{height} image")]
    Outside {
        /// Which box.
        index: usize,
        /// The box as given (x0, y0, x1, y1).
        xyxy: [f32; 4],
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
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
    /// Crops per backbone pass (0 = the default, 4).
    pub backbone_batch: usize,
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
    backbone_batch: usize,
    sizes: RigSizes,
    token_dim: usize,
}

/// What a person's MHR output holds: mesh vertices, skeleton joints, keypoints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RigSizes {
    /// Mesh vertices.
    pub vertices: usize,
    /// Skeleton joints.
    pub joints: usize,
    /// Keypoints (70 released).
    pub keypoints: usize,
}

/// Crops per backbone pass when [`BodyOptions::backbone_batch`] is 0.
pub const DEFAULT_BACKBONE_BATCH: usize = 4;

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
        let sizes = RigSizes { vertices, joints: rig.skeleton.parents.len(), keypoints: w.config().keypoints };
        let token_dim = w.config().dim;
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
        let backbone_batch = if opts.backbone_batch == 0 { DEFAULT_BACKBONE_BATCH } else { opts.backbone_batch };
        Ok(BodyEstimator {
            file,
            backbone,
            conditioner,
            decoder,
            dense_pe,
            grid,
            faces,
            backbone_batch,
            sizes,
            token_dim,
        })
    }

    /// The checkpoint this was loaded from.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// Sizes of the MHR outputs (vertices, joints, keypoints) every person carries.
    pub fn rig_sizes(&self) -> RigSizes {
        self.sizes
    }

    /// Width of the decoder's pose token (1024 released).
    pub fn token_dim(&self) -> usize {
        self.token_dim
    }

    /// The device the networks run on.
    pub fn gpu(&self) -> &Gpu {
        self.backbone.gpu()
    }

    /// Mesh triangles (`head_pose.faces`, 0-based into the vertices); empty if the file has none.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// Estimate every person: `boxes` xyxy in full-image pixels (empty = the whole image, as
    /// upstream without a detector), `intrinsics` `None` = the default K (docs/conventions.md, camera frame).
    /// The first person that cannot be estimated fails the call ([`BodyEstimator::estimate_many`]
    /// reports persons one by one).
    pub fn estimate(
        &self,
        image: &RgbImage,
        boxes: &[[f32; 4]],
        intrinsics: Option<Intrinsics>,
    ) -> Result<Vec<PersonEstimate>, BodyError> {
        let mut all = self.estimate_many(&[ImageRequest { image: *image, boxes, intrinsics }])?;
        all.pop().unwrap_or_default().into_iter().collect()
    }

    /// Estimate the persons of several images in one call: every crop goes through the backbone
    /// in batches of [`BodyOptions::backbone_batch`], and all persons through the decoder at
    /// once. Per image, one result per person (in box order): a person whose box is invalid or
    /// lies outside its image is an error in its slot, and the others are still estimated. The
    /// outer error is a failure of the whole call (the device, a kernel).
    pub fn estimate_many(&self, requests: &[ImageRequest]) -> Result<Vec<Vec<PersonResult>>, BodyError> {
        struct Job {
            image: usize,
            slot: usize,
            bbox: [f32; 4],
            k: Intrinsics,
            crop: crop::PersonCrop,
        }
        let mut out: Vec<Vec<Option<PersonResult>>> = Vec::with_capacity(requests.len());
        let mut jobs: Vec<Job> = Vec::new();
        for (i, r) in requests.iter().enumerate() {
            let img = &r.image;
            let whole = [[0.0, 0.0, img.width as f32, img.height as f32]];
            let boxes = if r.boxes.is_empty() { &whole[..] } else { r.boxes };
            let k = r.intrinsics.unwrap_or_else(|| Intrinsics::default_for(img.width, img.height));
            let mut slots = Vec::with_capacity(boxes.len());
            for (slot, b) in boxes.iter().enumerate() {
                match check_box_inside(slot, *b, img)
                    .and_then(|_| Ok(crop::crop_person(img, slot, *b, BODY_PADDING, CROP_SIZE)?))
                {
                    Ok(crop) => {
                        jobs.push(Job { image: i, slot, bbox: *b, k, crop });
                        slots.push(None);
                    }
                    Err(e) => slots.push(Some(Err(e))),
                }
            }
            out.push(slots);
        }
        if !jobs.is_empty() {
            let gpu = self.backbone.gpu();
            let (gh, gw) = self.grid;
            let d = self.conditioner.weights().dim;
            let n = gh * gw;
            let px = 3 * CROP_SIZE * CROP_SIZE;
            let mut contexts: Vec<Vec<f32>> = Vec::with_capacity(jobs.len());
            // A few crops per backbone pass: one pass per crop leaves the device idle between
            // small dispatches, a pass over every crop of a folder would hold all their ViT
            // activations at once.
            for chunk in jobs.chunks(self.backbone_batch.max(1)) {
                let b = chunk.len();
                let mut pixels = Vec::with_capacity(b * px);
                for j in chunk {
                    pixels.extend_from_slice(&j.crop.input);
                }
                let feats =
                    self.backbone.forward_host(&pixels, [b, 3, CROP_SIZE, CROP_SIZE], &ForwardOptions::default())?;
                let cams: Vec<RayCamera> =
                    chunk.iter().map(|j| RayCamera { affine: j.crop.geometry.affine_f32(), k: j.k.k }).collect();
                let mut batch = Batch::new(gpu);
                let cond = self.conditioner.record(&mut batch, &feats.patch_grid, &cams)?;
                batch.submit();
                let ctx = cond.context_map.read_f32()?;
                debug_assert_eq!(ctx.len(), b * d * n);
                contexts.extend(ctx.chunks_exact(d * n).map(<[f32]>::to_vec));
            }
            let conditions: Vec<[f32; 3]> =
                jobs.iter().map(|j| crop::cliff_condition(&j.crop.geometry, &j.k)).collect();
            let persons: Vec<PersonInputs> = jobs
                .iter()
                .zip(&contexts)
                .zip(&conditions)
                .map(|((j, ctx), cond)| {
                    let g = &j.crop.geometry;
                    let camera = CropCamera {
                        bbox_center: g.center,
                        bbox_scale: g.scale,
                        affine: g.affine_f32(),
                        cam_int: j.k.k,
                        img_size: [CROP_SIZE as f32; 2],
                    };
                    PersonInputs::body(ctx, &self.dense_pe, [gh, gw], *cond, camera)
                })
                .collect();
            let bodies = self.decoder.run(&persons)?;
            for ((j, condition), body) in jobs.into_iter().zip(conditions).zip(bodies) {
                let est = PersonEstimate { bbox: j.bbox, crop: j.crop.geometry, condition, body };
                out[j.image][j.slot] = Some(Ok(est));
            }
        }
        Ok(out.into_iter().map(|slots| slots.into_iter().flatten().collect()).collect())
    }
}

/// One image of an [`BodyEstimator::estimate_many`] call.
#[derive(Clone, Copy, Debug)]
pub struct ImageRequest<'a> {
    /// The pixels.
    pub image: RgbImage<'a>,
    /// Person boxes, xyxy full-image pixels (empty: the whole image is one person).
    pub boxes: &'a [[f32; 4]],
    /// Camera intrinsics (`None`: the default K).
    pub intrinsics: Option<Intrinsics>,
}

/// One person's outcome in [`BodyEstimator::estimate_many`].
pub type PersonResult = Result<PersonEstimate, BodyError>;

/// A box must overlap its image: a crop of pure padding would be estimated as a person.
fn check_box_inside(index: usize, b: [f32; 4], img: &RgbImage) -> Result<(), BodyError> {
    let (w, h) = (img.width as f32, img.height as f32);
    let finite = b.iter().all(|v| v.is_finite());
    if finite && (b[2] <= 0.0 || b[3] <= 0.0 || b[0] >= w || b[1] >= h) && b[2] > b[0] && b[3] > b[1] {
        return Err(BodyError::Outside { index, xyxy: b, width: img.width, height: img.height });
    }
    Ok(())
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
