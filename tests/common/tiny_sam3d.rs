//! A complete tiny SAM-3D-Body checkpoint for the end-to-end tests: the decoder fixture's
//! weights and rig (upstream code, small random widths) plus a random one-block DINOv3.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use b3d_wgpu::engine::testing::Rng;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

/// The fixtures of the SAM-3D-Body stages.
pub const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/model/tests/fixtures/sam3d/");

/// A complete small checkpoint: the decoder fixture's weights and rig plus a random
/// one-block DINOv3 (Meta names) of the fixture's context width 48.
pub fn checkpoint(dir: &Path) -> PathBuf {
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

/// Pose-token width of the decoder fixture (the head's `token`).
pub fn token_dim() -> usize {
    let wb = std::fs::read(format!("{FIX}decoder_small.weights.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&wb).unwrap();
    st.tensor("decoder.norm_final.weight").unwrap().shape()[0]
}
