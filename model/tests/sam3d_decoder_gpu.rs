//! SAM-3D-Body body decoder on the GPU (engine ops + the MHR GPU rig), both persons of the
//! fixture in one batch, against every stage recorded in
//! `tests/fixtures/sam3d/decoder_small.io.safetensors`: ≤ 1e-4 relative, ≤ 1e-3 px.

mod sam3d_decoder_common;

use b3d_engine::testing::{gpu, Rng};
use b3d_engine::{Gpu, GpuOptions, LimitsRequest};
use b3d_model::sam3d::decoder_gpu::GpuDecoder;
use sam3d_decoder_common::{compare, decoder, f, inputs, prompts, Io, Report, PX, REL};

fn check_on(gpu: &Gpu) {
    let io = Io::load();
    let dec = GpuDecoder::upload(gpu, decoder()).unwrap();
    let pr: Vec<Vec<[f32; 3]>> = (0..2).map(|b| prompts(&io, b)).collect();
    let persons: Vec<_> = (0..2).map(|b| inputs(&io, b, &pr[b])).collect();
    let traces = dec.trace(&persons).unwrap();
    let mut rep = Report::default();
    let mut invalid = 0;
    for (b, t) in traces.iter().enumerate() {
        compare(&io, b, t, &mut rep, false);
        invalid += t.updates[1].valid.iter().filter(|v| !**v).count();
    }
    assert_eq!(invalid, 8);
    // The untraced run returns the same final outputs.
    let outs = dec.run(&persons).unwrap();
    for (b, o) in outs.iter().enumerate() {
        rep.abs(&format!("[{b}] run: pred_keypoints_2d"), &o.keypoints_2d, io.row("layer2.pred_keypoints_2d", b), PX);
        rep.rel(&format!("[{b}] run: pred_vertices"), &o.vertices, io.row("layer2.pred_vertices", b), REL);
        rep.rel(&format!("[{b}] run: pose_token"), &f(&o.pose_token), &io.row("tokens_final_normed", b)[..64], REL);
    }
    rep.finish();
}

#[test]
fn gpu_decoder_matches_every_recorded_stage() {
    let (_g, gpu) = gpu();
    check_on(&gpu);
}

#[test]
fn gpu_decoder_runs_within_webgpu_default_limits() {
    let (_g, _) = gpu();
    let web =
        Gpu::new(GpuOptions { limits: LimitsRequest::WebGpuDefaults, ..GpuOptions::default().with_env() }).unwrap();
    assert!(web.limits().max_storage_buffers_per_shader_stage <= 8);
    check_on(&web);
}

/// A checkpoint at the release's widths (token 1024, context 1280, 8 × 64 heads, MLP 1024) with
/// two layers: random width-dependent tensors, the fixture's MHR-head buffers and init vectors.
fn full_width_checkpoint() -> Vec<u8> {
    use b3d_model::sam3d::Sam3dConfig;
    use safetensors::tensor::TensorView;
    use safetensors::Dtype;
    let cfg = Sam3dConfig {
        dim: 1024,
        context_dim: 1280,
        layers: 2,
        heads: 8,
        head_dim: 64,
        mlp_dim: 1024,
        keypoints: 70,
        hand_tokens: 2,
        point_labels: 70,
        pose_hidden: 1024,
        cam_hidden: 1024,
        kp_hidden: 1024,
        joints: 127,
        scales: 68,
        scale_comps: 28,
        keypoint_rows: 308,
        mapping_vertices: 500,
    };
    let small = std::fs::read(
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/sam3d/decoder_small.weights.safetensors"),
    )
    .unwrap();
    let st = safetensors::SafeTensors::deserialize(&small).unwrap();
    let mut rng = Rng::new(7);
    let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, shape) in b3d_model::sam3d::Sam3dWeights::expected(&cfg) {
        if let Ok(v) = st.tensor(&name) {
            if v.shape() == shape.as_slice() {
                owned.push((name, v.dtype(), shape, v.data().to_vec()));
                continue;
            }
        }
        let n: usize = shape.iter().product();
        let data = if name.ends_with("bias") {
            rng.vec(n, -0.02, 0.02)
        } else if shape.len() == 1 {
            rng.vec(n, 0.9, 1.1)
        } else if name.contains("embed") || name.contains("gaussian") {
            rng.vec(n, -1.0, 1.0)
        } else {
            let a = (3.0 / shape[1..].iter().product::<usize>() as f32).sqrt();
            rng.vec(n, -a, a)
        };
        owned.push((name, Dtype::F32, shape, data.iter().flat_map(|x| x.to_le_bytes()).collect()));
    }
    for side in ["left", "right"] {
        let n = format!("head_pose.hand_joint_idxs_{side}");
        let v = st.tensor(&n).unwrap();
        owned.push((n, v.dtype(), v.shape().to_vec(), v.data().to_vec()));
    }
    let views: Vec<(String, TensorView)> =
        owned.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    safetensors::serialize(views, None).unwrap()
}

#[test]
fn full_width_gpu_pass_matches_the_cpu_reference() {
    use b3d_model::mhr::{LoadOptions as RigOptions, MhrRig};
    use b3d_model::sam3d::{Decoder, LoadOptions, Sam3dWeights};
    let (_g, gpu) = gpu();
    let w = Sam3dWeights::from_bytes(full_width_checkpoint(), "full_width", &LoadOptions::default()).unwrap();
    assert_eq!((w.config().heads, w.config().head_dim, w.config().tokens(1)), (8, 64, 145));
    let rig = MhrRig::load(
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sam3d/decoder_small.rig.safetensors"),
        &RigOptions { model_params: Some(204) },
    )
    .unwrap();
    let cpu = Decoder::load(&w, rig).unwrap();
    let io = Io::load();
    let mut rng = Rng::new(11);
    let context = rng.vec(1280 * 1024, -1.5, 1.5);
    let dense_pe = rng.vec(1280 * 1024, -1.0, 1.0);
    let pr = prompts(&io, 0);
    let mut p = inputs(&io, 0, &pr);
    p.context = &context;
    p.dense_pe = &dense_pe;
    let want = cpu.trace(&p).unwrap();
    let dec = GpuDecoder::upload(&gpu, cpu).unwrap();
    let got = dec.trace(&[p]).unwrap().remove(0);
    let mut rep = Report::default();
    for (l, (g, c)) in got.layers.iter().zip(&want.layers).enumerate() {
        let r = |v: &[f32]| v.iter().map(|x| *x as f64).collect::<Vec<_>>();
        rep.rel(&format!("layer{l}.tokens_out"), &r(&g.tokens_out), &c.tokens_out, REL);
        rep.rel(&format!("layer{l}.tokens_normed"), &r(&g.tokens_normed), &c.tokens_normed, REL);
        let k: Vec<f32> = c.head.keypoints_2d.iter().map(|v| *v as f32).collect();
        rep.abs(&format!("layer{l}.pred_keypoints_2d"), &g.head.keypoints_2d, &k, PX);
    }
    let u = (&got.updates[0], &want.updates[0]);
    rep.rel("update0.kp_feat_proj", &f(&u.0.kp_feat_proj), &u.1.kp_feat_proj, REL);
    assert!(want.layers[1].head.keypoints_2d_depth.iter().all(|z| *z > 0.0));
    rep.finish();
}
