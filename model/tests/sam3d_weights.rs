//! SAM-3D-Body checkpoint loader: architecture inference on the decoder fixture and the errors
//! for missing, mis-shaped, truncated and foreign-architecture files.

use std::path::PathBuf;

use b3d_model::sam3d::{LoadOptions, Sam3dError, Sam3dWeights};
use b3d_model::weights::WeightsError;
use safetensors::tensor::TensorView;
use safetensors::Dtype;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sam3d/decoder_small.weights.safetensors")
}

fn opts() -> LoadOptions {
    LoadOptions { heads: Some(2) }
}

/// The fixture's tensors as owned (name, dtype, shape, bytes).
fn tensors() -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    let bytes = std::fs::read(fixture()).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<_> =
        st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn serialize(ts: &[(String, Dtype, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let views: Vec<(String, TensorView)> =
        ts.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    safetensors::serialize(views, None).unwrap()
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn infers_the_small_config() {
    let w = Sam3dWeights::open(fixture(), &opts()).unwrap();
    let c = w.config();
    assert_eq!((c.dim, c.context_dim, c.layers, c.heads, c.head_dim, c.mlp_dim), (64, 48, 3, 2, 16, 96));
    assert_eq!((c.keypoints, c.hand_tokens, c.point_labels), (70, 2, 70));
    assert_eq!((c.pose_hidden, c.cam_hidden, c.kp_hidden), (64, 64, 64));
    assert_eq!((c.joints, c.scales, c.scale_comps), (127, 68, 28));
    assert_eq!((c.keypoint_rows, c.mapping_vertices), (308, 500));
    assert_eq!(c.tokens(1), 145);
    assert_eq!(c.model_params(), 204);
    assert_eq!(w.layout(), b3d_model::sam3d::weights::Layout::DecoderOnly);
    assert_eq!(w.prefix(), "");
    assert!(w.rig().unwrap().is_none());
    let v = w.tensor("init_camera.weight", &[1, 3]).unwrap();
    assert_eq!(v.len(), 3);
}

#[test]
fn getter_names_tensor_and_expected_shape() {
    let w = Sam3dWeights::open(fixture(), &opts()).unwrap();
    let e = w.tensor("prompt_to_token.weight", &[64, 49]).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, Sam3dError::Weights(WeightsError::Shape { .. })), "{s}");
    assert!(s.contains("`prompt_to_token.weight`") && s.contains("[64, 48]") && s.contains("[64, 49]"), "{s}");
    let e = w.tensor("no_such.weight", &[3]).unwrap_err().to_string();
    assert!(e.contains("missing tensor `no_such.weight`") && e.contains("[3]"), "{e}");
}

#[test]
fn default_heads_refuse_a_width_that_is_not_64_wide() {
    let e = Sam3dWeights::open(fixture(), &LoadOptions::default()).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, Sam3dError::Architecture { .. }), "{s}");
    assert!(s.contains("attention width 32") && s.contains("LoadOptions::heads"), "{s}");
}

#[test]
fn missing_tensor_is_named() {
    let mut ts = tensors();
    ts.retain(|t| t.0 != "decoder.layers.1.ln3.bias");
    let e = Sam3dWeights::from_bytes(serialize(&ts), "cut.safetensors", &opts()).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, Sam3dError::Weights(WeightsError::MissingTensor { .. })), "{s}");
    assert!(s.contains("cut.safetensors") && s.contains("`decoder.layers.1.ln3.bias`") && s.contains("[64]"), "{s}");
}

#[test]
fn wrong_shape_is_named() {
    let mut ts = tensors();
    for t in ts.iter_mut().filter(|t| t.0 == "keypoint_feat_linear.weight") {
        t.2 = vec![64, 47];
        t.3 = f32_bytes(&vec![0.5; 64 * 47]);
    }
    let e = Sam3dWeights::from_bytes(serialize(&ts), "bad.safetensors", &opts()).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, Sam3dError::Weights(WeightsError::Shape { .. })), "{s}");
    assert!(s.contains("`keypoint_feat_linear.weight`") && s.contains("[64, 47]") && s.contains("[64, 48]"), "{s}");
}

#[test]
fn truncated_file_is_named() {
    let bytes = std::fs::read(fixture()).unwrap();
    let cut = bytes[..bytes.len() - 100].to_vec();
    let e = Sam3dWeights::from_bytes(cut, "trunc.safetensors", &opts()).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, Sam3dError::Weights(WeightsError::Format { .. })), "{s}");
    assert!(s.contains("trunc.safetensors") && s.contains("truncated"), "{s}");
}

#[test]
fn foreign_architecture_says_what_differs() {
    let mut ts = tensors();
    for t in ts.iter_mut().filter(|t| t.0 == "init_pose.weight") {
        t.2 = vec![1, 520];
        t.3 = f32_bytes(&vec![0.0; 520]);
    }
    let e = Sam3dWeights::from_bytes(serialize(&ts), "arch.safetensors", &opts()).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, Sam3dError::Architecture { .. }), "{s}");
    assert!(s.contains("[1, 520]") && s.contains("519"), "{s}");

    let mut ts = tensors();
    for t in ts.iter_mut().filter(|t| t.0 == "head_pose.scale_comps") {
        t.2 = vec![27, 68];
        t.3 = f32_bytes(&vec![0.0; 27 * 68]);
    }
    let e = Sam3dWeights::from_bytes(serialize(&ts), "arch.safetensors", &opts()).unwrap_err().to_string();
    assert!(e.contains("27 components") && e.contains("exactly 28"), "{e}");

    let e = Sam3dWeights::from_bytes(serialize(&tensors()[..3]), "none.safetensors", &opts()).unwrap_err().to_string();
    assert!(e.contains("init_pose.weight"), "{e}");
}

#[test]
fn prefixed_bf16_file_loads_and_converts() {
    let ts: Vec<_> = tensors()
        .into_iter()
        .map(|(n, d, s, b)| {
            if d == Dtype::F32 {
                let bf: Vec<u8> = b
                    .chunks_exact(4)
                    .flat_map(|c| half::bf16::from_f32(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes())
                    .collect();
                (format!("model.{n}"), Dtype::BF16, s, bf)
            } else {
                (format!("model.{n}"), d, s, b)
            }
        })
        .collect();
    let w = Sam3dWeights::from_bytes(serialize(&ts), "bf16.safetensors", &opts()).unwrap();
    assert_eq!(w.prefix(), "model.");
    let reference = Sam3dWeights::open(fixture(), &opts()).unwrap();
    assert_eq!(w.config(), reference.config());
    let a = w.tensor("init_pose.weight", &[1, 519]).unwrap();
    let b = reference.tensor("init_pose.weight", &[1, 519]).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(*x, half::bf16::from_f32(*y).to_f32());
    }
    let e = w.tensor("init_pose.weight", &[519]).unwrap_err().to_string();
    assert!(e.contains("`model.init_pose.weight`"), "{e}");
}

#[test]
fn index_tensor_bounds_are_checked() {
    let w = Sam3dWeights::open(fixture(), &opts()).unwrap();
    let idx = w.indices("head_pose.hand_joint_idxs_left", &[27], 136).unwrap();
    assert_eq!(idx.len(), 27);
    let e = w.indices("head_pose.hand_joint_idxs_left", &[27], 10).unwrap_err().to_string();
    assert!(e.contains("`head_pose.hand_joint_idxs_left`") && e.contains("0..10"), "{e}");
}

fn rig_tensors() -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    let p = fixture().with_file_name("decoder_small.rig.safetensors");
    let bytes = std::fs::read(p).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect()
}

#[test]
fn comfy_style_file_carries_its_rig_and_backbone_naming() {
    // A Comfy-Org style file: the decoder tensors, the `mhr.*` rig and a (token-only) HF-named backbone.
    let mut ts = tensors();
    ts.extend(rig_tensors());
    ts.push(("backbone.embeddings.cls_token".into(), Dtype::F32, vec![1, 1, 4], f32_bytes(&[0.0; 4])));
    let w = Sam3dWeights::from_bytes(serialize(&ts), "comfy.safetensors", &opts()).unwrap();
    assert_eq!(w.layout(), b3d_model::sam3d::weights::Layout::Comfy);
    let rig = w.rig().unwrap().expect("the file has mhr.* tensors");
    assert_eq!((rig.joints(), rig.vertices, rig.model_params), (127, 500, 204));
    b3d_model::sam3d::decoder::Decoder::load(&w, rig).unwrap();

    let mut ts = tensors();
    ts.push(("backbone.encoder.storage_tokens".into(), Dtype::F32, vec![1, 4, 4], f32_bytes(&[0.0; 16])));
    let w = Sam3dWeights::from_bytes(serialize(&ts), "meta.safetensors", &opts()).unwrap();
    assert_eq!(w.layout(), b3d_model::sam3d::weights::Layout::Meta);
    assert!(w.rig().unwrap().is_none());
}

#[test]
fn rig_of_another_size_is_refused() {
    let w = Sam3dWeights::open(fixture(), &opts()).unwrap();
    let small = b3d_model::mhr::MhrRig::load(
        fixture().parent().unwrap().parent().unwrap().join("mhr/rig_small.safetensors"),
        &b3d_model::mhr::LoadOptions::default(),
    )
    .unwrap();
    let e = b3d_model::sam3d::decoder::Decoder::load(&w, small).unwrap_err().to_string();
    assert!(e.contains("20 joints") && e.contains("127 joints"), "{e}");
}
