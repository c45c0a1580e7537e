//! The body decoder on the GPU, built from engine ops: every transformer layer (LayerNorms,
//! q/k/v projections, self- and cross-attention over strided head views, the GELU FFN with fused
//! bias/activation/residual epilogues), `norm_final`, both head MLPs, the MHR rig forward
//! ([`GpuRig`]: the keypoint-support vertex subset for intermediate layers, all vertices for the
//! last) and the keypoint-token updates (2D/3D PE MLPs, bilinear grid sampling of the context,
//! `keypoint_feat_linear`, token splicing by slice/concat). Persons run as one batch.
//!
//! The host does the small sequential pieces between kernels, shared with the CPU path: token
//! construction (a few 525/522→D products), the 519-number → 204-parameter conversion (atan2 and
//! Gram–Schmidt on ~100 numbers), the camera projection of 70 keypoints and the hand-box head.
//! Each layer therefore reads back 522 numbers and 70 keypoints per person.

use b3d_engine::ops::attention::attention;
use b3d_engine::ops::matmul::{linear, Act, Epilogue};
use b3d_engine::ops::{add, concat, grid_sample, layer_norm, mul, permute, slice, HeadView};
use b3d_engine::{Batch, Gpu, Tensor};

use crate::mhr::{ForwardOptions, GpuRig, MhrInputs, UploadOptions, VertexSet};

use super::decoder::{BodyOutput, Decoder, DecoderTrace, LayerTrace, PersonInputs, UpdateTrace};
use super::error::Sam3dError;
use super::heads::{quat_xyzw_to_rotmat, HeadOutput};
use super::nn::{Linear, Mlp, Norm, LN_EPS};

struct GLinear {
    w: Tensor,
    b: Tensor,
}

impl GLinear {
    fn new(gpu: &Gpu, l: &Linear) -> Result<Self, Sam3dError> {
        Ok(Self { w: Tensor::from_f32(gpu, &[l.out, l.inp], &l.w)?, b: Tensor::from_f32(gpu, &[l.out], &l.b)? })
    }

    fn run(&self, batch: &mut Batch, x: &Tensor, act: Act, residual: Option<&Tensor>) -> Result<Tensor, Sam3dError> {
        Ok(linear(batch, x, &self.w, Epilogue { bias: Some(&self.b), act, scale: None, residual })?)
    }
}

struct GNorm {
    w: Tensor,
    b: Tensor,
}

impl GNorm {
    fn new(gpu: &Gpu, n: &Norm) -> Result<Self, Sam3dError> {
        Ok(Self { w: Tensor::from_f32(gpu, &[n.w.len()], &n.w)?, b: Tensor::from_f32(gpu, &[n.b.len()], &n.b)? })
    }

    fn run(&self, batch: &mut Batch, x: &Tensor) -> Result<Tensor, Sam3dError> {
        Ok(layer_norm(batch, x, &self.w, &self.b, LN_EPS)?)
    }
}

struct GMlp {
    l1: GLinear,
    l2: GLinear,
    act: Act,
}

impl GMlp {
    fn new(gpu: &Gpu, m: &Mlp) -> Result<Self, Sam3dError> {
        Ok(Self {
            l1: GLinear::new(gpu, &m.l1)?,
            l2: GLinear::new(gpu, &m.l2)?,
            act: if m.gelu { Act::Gelu } else { Act::Relu },
        })
    }

    fn run(&self, batch: &mut Batch, x: &Tensor, residual: Option<&Tensor>) -> Result<Tensor, Sam3dError> {
        let h = self.l1.run(batch, x, self.act, None)?;
        self.l2.run(batch, &h, Act::None, residual)
    }
}

struct GAttn {
    q: GLinear,
    k: GLinear,
    v: GLinear,
    proj: GLinear,
}

struct GLayer {
    ln_pe_1: GNorm,
    ln_pe_2: GNorm,
    ln1: GNorm,
    self_attn: GAttn,
    ln2_1: GNorm,
    ln2_2: GNorm,
    cross_attn: GAttn,
    ln3: GNorm,
    ffn: GMlp,
}

/// A [`Decoder`] with its layers, head MLPs, update MLPs and rig on the device.
pub struct GpuDecoder {
    gpu: Gpu,
    host: Decoder,
    layers: Vec<GLayer>,
    norm_final: GNorm,
    pose_proj: GMlp,
    cam_proj: GMlp,
    kp_posemb: GMlp,
    kp3d_posemb: GMlp,
    kp_feat: GLinear,
    /// Only the vertices the 70 keypoints read (intermediate layers).
    rig_keypoints: GpuRig,
    /// Every vertex (the last layer).
    rig_full: GpuRig,
}

/// Grid coordinate that puts a masked keypoint's bilinear taps outside the map (samples 0).
const OUTSIDE: f32 = -8.0;

impl GpuDecoder {
    /// Uploads everything the GPU pass needs; the host decoder is kept for the host pieces.
    pub fn upload(gpu: &Gpu, host: Decoder) -> Result<Self, Sam3dError> {
        let attn = |a: &super::decoder::Attn| -> Result<GAttn, Sam3dError> {
            Ok(GAttn {
                q: GLinear::new(gpu, &a.q)?,
                k: GLinear::new(gpu, &a.k)?,
                v: GLinear::new(gpu, &a.v)?,
                proj: GLinear::new(gpu, &a.proj)?,
            })
        };
        let layers = host
            .layers
            .iter()
            .map(|l| {
                Ok(GLayer {
                    ln_pe_1: GNorm::new(gpu, &l.ln_pe_1)?,
                    ln_pe_2: GNorm::new(gpu, &l.ln_pe_2)?,
                    ln1: GNorm::new(gpu, &l.ln1)?,
                    self_attn: attn(&l.self_attn)?,
                    ln2_1: GNorm::new(gpu, &l.ln2_1)?,
                    ln2_2: GNorm::new(gpu, &l.ln2_2)?,
                    cross_attn: attn(&l.cross_attn)?,
                    ln3: GNorm::new(gpu, &l.ln3)?,
                    ffn: GMlp::new(gpu, &l.ffn)?,
                })
            })
            .collect::<Result<Vec<_>, Sam3dError>>()?;
        let rig = host.head.rig();
        let kp = Some(host.cfg.keypoints);
        Ok(Self {
            gpu: gpu.clone(),
            layers,
            norm_final: GNorm::new(gpu, &host.norm_final)?,
            pose_proj: GMlp::new(gpu, host.head.pose_mlp())?,
            cam_proj: GMlp::new(gpu, host.head.cam_mlp())?,
            kp_posemb: GMlp::new(gpu, &host.kp_posemb)?,
            kp3d_posemb: GMlp::new(gpu, &host.kp3d_posemb)?,
            kp_feat: GLinear::new(gpu, &host.kp_feat)?,
            rig_keypoints: GpuRig::upload(
                gpu,
                rig,
                &UploadOptions { vertices: VertexSet::KeypointSupport, keypoint_rows: kp },
            )?,
            rig_full: GpuRig::upload(gpu, rig, &UploadOptions { vertices: VertexSet::All, keypoint_rows: kp })?,
            host,
        })
    }

    /// The host decoder this was uploaded from.
    pub fn host(&self) -> &Decoder {
        &self.host
    }

    /// The whole pass for a batch of persons, returning the final outputs.
    pub fn run(&self, persons: &[PersonInputs]) -> Result<Vec<BodyOutput>, Sam3dError> {
        self.pass(persons, false)?.iter().map(|t| BodyOutput::from_trace(t, self.host.cfg.dim)).collect()
    }

    /// The whole pass keeping every stage (reads back all intermediate tensors).
    pub fn trace(&self, persons: &[PersonInputs]) -> Result<Vec<DecoderTrace>, Sam3dError> {
        self.pass(persons, true)
    }

    fn pass(&self, persons: &[PersonInputs], keep: bool) -> Result<Vec<DecoderTrace>, Sam3dError> {
        let host = &self.host;
        let cfg = &host.cfg;
        let first = persons.first().ok_or_else(|| Sam3dError::input("persons", "no person to decode"))?;
        let (bsz, d, c, k) = (persons.len(), cfg.dim, cfg.context_dim, cfg.keypoints);
        let prompts = first.prompts.len();
        for p in persons {
            host.check_inputs(p)?;
            if p.grid != first.grid || p.prompts.len() != prompts {
                return Err(Sam3dError::input(
                    "persons",
                    "a batch needs one feature grid size and one prompt count for every person",
                ));
            }
        }
        let [gh, gw] = first.grid;
        let hw = gh * gw;
        let n = cfg.tokens(prompts);
        let s2 = host.kp2d_start(prompts);
        let gpu = &self.gpu;

        let mut traces: Vec<DecoderTrace> = Vec::with_capacity(bsz);
        let (mut x0, mut a0) = (Vec::with_capacity(bsz * n * d), Vec::with_capacity(bsz * n * d));
        let mut ctx_host = Vec::with_capacity(bsz * c * hw);
        for p in persons {
            let mut t = DecoderTrace::default();
            let (x, a) = host.initial_tokens(p, &mut t)?;
            x0.extend(x);
            a0.extend(a);
            ctx_host.extend_from_slice(p.context);
            traces.push(t);
        }
        let mut x = Tensor::from_f32(gpu, &[bsz, n, d], &x0)?;
        let mut aug = Tensor::from_f32(gpu, &[bsz, n, d], &a0)?;
        let context = Tensor::from_f32(gpu, &[bsz, c, gh, gw], &ctx_host)?;
        let pe_planes = Tensor::from_f32(gpu, &[c, hw], first.dense_pe)?;
        let (ctx, pe) = {
            let mut b = Batch::new(gpu);
            let ctx = permute(&mut b, &context.reshape(&[bsz, c, hw])?, &[0, 2, 1])?;
            let pe = permute(&mut b, &pe_planes, &[1, 0])?;
            b.submit();
            (ctx, pe)
        };
        let scale = 1.0 / (cfg.head_dim as f32).sqrt();
        let view = |tokens: usize| HeadView::contiguous(bsz, tokens, cfg.heads, cfg.head_dim);

        for (l, g) in self.layers.iter().enumerate() {
            let last = l + 1 == self.layers.len();
            let mut b = Batch::new(gpu);
            let x_in = x.clone();
            let aug_in = aug.clone();
            let xp = g.ln_pe_1.run(&mut b, &aug)?;
            let cp = g.ln_pe_2.run(&mut b, &pe)?;
            let h = g.ln1.run(&mut b, &x)?;
            let qk = if l == 0 { h.clone() } else { add(&mut b, &h, &xp)? };
            let sa = &g.self_attn;
            let (q, kk, v) = (
                sa.q.run(&mut b, &qk, Act::None, None)?,
                sa.k.run(&mut b, &qk, Act::None, None)?,
                sa.v.run(&mut b, &h, Act::None, None)?,
            );
            let o = attention(&mut b, (&q, view(n)), (&kk, view(n)), (&v, view(n)), scale)?;
            let x1 = sa.proj.run(&mut b, &o, Act::None, Some(&x))?;
            let ca = &g.cross_attn;
            let qn = g.ln2_1.run(&mut b, &x1)?;
            let qi = add(&mut b, &qn, &xp)?;
            let q = ca.q.run(&mut b, &qi, Act::None, None)?;
            let kc = g.ln2_2.run(&mut b, &ctx)?;
            let ki = add(&mut b, &kc, &cp)?;
            let (kk, v) = (ca.k.run(&mut b, &ki, Act::None, None)?, ca.v.run(&mut b, &kc, Act::None, None)?);
            let o = attention(&mut b, (&q, view(n)), (&kk, view(hw)), (&v, view(hw)), scale)?;
            let x2 = ca.proj.run(&mut b, &o, Act::None, Some(&x1))?;
            let f = g.ln3.run(&mut b, &x2)?;
            let x3 = g.ffn.run(&mut b, &f, Some(&x2))?;
            let normed = self.norm_final.run(&mut b, &x3)?;
            let t0 = slice(&mut b, &normed, 1, 0, 1)?;
            let pose = self.pose_proj.run(&mut b, &t0, None)?;
            let cam = self.cam_proj.run(&mut b, &t0, None)?;
            b.submit();
            x = x3;
            let (pose, cam) = (pose.read_f32()?, cam.read_f32()?);
            let normed_host = if keep || last { Some(normed.read_f32()?) } else { None };
            let (xin_h, ain_h, xout_h) = if keep {
                (Some(x_in.read_f32()?), Some(aug_in.read_f32()?), Some(x.read_f32()?))
            } else {
                (None, None, None)
            };

            // Heads and MHR.
            let mut heads: Vec<HeadOutput> = Vec::with_capacity(bsz);
            let mut params = Vec::with_capacity(bsz * cfg.model_params());
            let mut shapes = Vec::with_capacity(bsz * super::weights::SHAPE_DIM);
            for i in 0..bsz {
                let pp = pose[i * super::weights::POSE_DIM..(i + 1) * super::weights::POSE_DIM].to_vec();
                let cc = cam[i * 3..(i + 1) * 3].to_vec();
                let h = host.head.params_only(pp, cc);
                params.extend(h.model_params.iter().map(|v| *v as f32));
                shapes.extend_from_slice(&h.shape);
                heads.push(h);
            }
            self.mhr(&mut heads, &params, &shapes, last)?;
            for (h, p) in heads.iter_mut().zip(persons) {
                let pc = host.head.pred_cam(&h.cam_proj);
                host.head.camera(pc, &p.camera, h);
            }

            // Keypoint-token update.
            let mut updates: Vec<UpdateTrace> = Vec::new();
            if !last {
                let mut k2s = Vec::with_capacity(bsz * k * 2);
                let mut k3s = Vec::with_capacity(bsz * k * 3);
                let mut grid = Vec::with_capacity(bsz * k * 2);
                let mut mask = Vec::with_capacity(bsz * k * d);
                let mut valids = Vec::with_capacity(bsz);
                for h in &heads {
                    let (k2, valid, k3c) = host.update_inputs(h);
                    for (i, ok) in valid.iter().enumerate() {
                        let (gx, gy) = if *ok { (2.0 * k2[2 * i], 2.0 * k2[2 * i + 1]) } else { (OUTSIDE, OUTSIDE) };
                        grid.extend([gx, gy]);
                        mask.extend(std::iter::repeat_n(if *ok { 1.0 } else { 0.0 }, d));
                    }
                    k2s.extend(k2);
                    k3s.extend(k3c);
                    valids.push(valid);
                }
                let k2t = Tensor::from_f32(gpu, &[bsz, k, 2], &k2s)?;
                let k3t = Tensor::from_f32(gpu, &[bsz, k, 3], &k3s)?;
                let gridt = Tensor::from_f32(gpu, &[bsz, 1, k, 2], &grid)?;
                let maskt = Tensor::from_f32(gpu, &[bsz, k, d], &mask)?;
                let mut b = Batch::new(gpu);
                let pos2 = self.kp_posemb.run(&mut b, &k2t, None)?;
                let pos2m = mul(&mut b, &pos2, &maskt)?;
                let samp = grid_sample(&mut b, &context, &gridt)?;
                let samp = permute(&mut b, &samp.reshape(&[bsz, c, k])?, &[0, 2, 1])?;
                let kp_tokens = slice(&mut b, &x, 1, s2, k)?;
                let proj = self.kp_feat.run(&mut b, &samp, Act::None, None)?;
                let kp_new = add(&mut b, &kp_tokens, &proj)?;
                let pos3 = self.kp3d_posemb.run(&mut b, &k3t, None)?;
                let head_x = slice(&mut b, &x, 1, 0, s2)?;
                let tail_x = slice(&mut b, &x, 1, s2 + k, n - s2 - k)?;
                let head_a = slice(&mut b, &aug, 1, 0, s2)?;
                let x_next = concat(&mut b, &[&head_x, &kp_new, &tail_x], 1)?;
                let a_next = concat(&mut b, &[&head_a, &pos2m, &pos3], 1)?;
                b.submit();
                if keep {
                    let (pos2, samp, proj, pos3) =
                        (pos2.read_f32()?, samp.read_f32()?, proj.read_f32()?, pos3.read_f32()?);
                    for (i, valid) in valids.into_iter().enumerate() {
                        updates.push(UpdateTrace {
                            kp2d_posemb_in: k2s[i * k * 2..(i + 1) * k * 2].to_vec(),
                            kp2d_posemb_out: pos2[i * k * d..(i + 1) * k * d].to_vec(),
                            kp_feat_sampled: samp[i * k * c..(i + 1) * k * c].to_vec(),
                            kp_feat_proj: proj[i * k * d..(i + 1) * k * d].to_vec(),
                            kp3d_posemb_in: k3s[i * k * 3..(i + 1) * k * 3].to_vec(),
                            kp3d_posemb_out: pos3[i * k * d..(i + 1) * k * d].to_vec(),
                            valid,
                        });
                    }
                }
                x = x_next;
                aug = a_next;
            }

            let per = n * d;
            for (i, (t, head)) in traces.iter_mut().zip(heads).enumerate() {
                let part =
                    |v: &Option<Vec<f32>>| v.as_ref().map(|v| v[i * per..(i + 1) * per].to_vec()).unwrap_or_default();
                t.layers.push(LayerTrace {
                    tokens_in: part(&xin_h),
                    token_augment_in: part(&ain_h),
                    tokens_out: part(&xout_h),
                    tokens_normed: part(&normed_host),
                    head,
                });
                if let Some(u) = updates.get(i) {
                    t.updates.push(u.clone());
                }
            }
        }
        for (t, p) in traces.iter_mut().zip(persons) {
            let last = t.layers.last().ok_or_else(|| Sam3dError::input("decoder", "the decoder has no layers"))?;
            let hs = s2 - cfg.hand_tokens;
            let hand_tokens = last.tokens_normed[hs * d..s2 * d].to_vec();
            t.hands = host.hand_head.run(&hand_tokens, &p.camera);
        }
        Ok(traces)
    }

    /// The rig on the device for every person; fills keypoints (and, for the last layer,
    /// vertices, joints and rotations) of each head output.
    fn mhr(&self, heads: &mut [HeadOutput], params: &[f32], shapes: &[f32], last: bool) -> Result<(), Sam3dError> {
        let bsz = heads.len();
        let gpu = &self.gpu;
        let rig = if last { &self.rig_full } else { &self.rig_keypoints };
        let mp = Tensor::from_f32(gpu, &[bsz, params.len() / bsz], params)?;
        let id = Tensor::from_f32(gpu, &[bsz, shapes.len() / bsz], shapes)?;
        let mut b = Batch::new(gpu);
        let out = rig.forward(
            &mut b,
            &MhrInputs { identity: &id, model_params: &mp, expr: None },
            &ForwardOptions { camera: true, ..Default::default() },
        )?;
        b.submit();
        let cam = out.camera.ok_or_else(|| Sam3dError::input("rig", "the GPU rig returned no camera-frame outputs"))?;
        let kp =
            cam.keypoints.ok_or_else(|| Sam3dError::input("rig", "the GPU rig returned no keypoints"))?.read_f32()?;
        let per = kp.len() / bsz;
        let (verts, verts_cm, joints, skel) = if last {
            (
                Some(cam.vertices.read_f32()?),
                Some(out.vertices.read_f32()?),
                Some(cam.joints.read_f32()?),
                Some(out.skel_state.read_f32()?),
            )
        } else {
            (None, None, None, None)
        };
        let f64s = |v: &[f32]| v.iter().map(|x| *x as f64).collect::<Vec<f64>>();
        for (i, h) in heads.iter_mut().enumerate() {
            h.keypoints_3d = f64s(&kp[i * per..(i + 1) * per]);
            if let (Some(v), Some(vc), Some(j), Some(s)) = (&verts, &verts_cm, &joints, &skel) {
                let (nv, nj, ns) = (v.len() / bsz, j.len() / bsz, s.len() / bsz);
                h.vertices = f64s(&v[i * nv..(i + 1) * nv]);
                h.verts_cm = f64s(&vc[i * nv..(i + 1) * nv]);
                h.joint_coords = f64s(&j[i * nj..(i + 1) * nj]);
                h.skel_state = s[i * ns..(i + 1) * ns]
                    .chunks_exact(8)
                    .map(|p| crate::mhr::SkelState {
                        t: [p[0], p[1], p[2]].map(f64::from),
                        q: [p[3], p[4], p[5], p[6]].map(f64::from),
                        s: p[7] as f64,
                    })
                    .collect();
                h.joint_global_rots = h.skel_state.iter().map(|s| quat_xyzw_to_rotmat(s.q)).collect();
            }
        }
        Ok(())
    }
}
