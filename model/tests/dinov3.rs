//! DINOv3 backbone against transformers' `DINOv3ViTModel` (fixtures from tools/fixtures/dinov3.py),
//! the three checkpoint layouts, and the loader's errors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use b3d_engine::rng::Rng;
use b3d_engine::testing::{gpu, Fixture};
use b3d_model::dinov3::{Dinov3, Dinov3Error, Ffn, ForwardOptions, Layout, LoadOptions, Precision};
use b3d_model::weights::{WeightsError, WeightsWriter};
use safetensors::tensor::TensorView;
use safetensors::Dtype;

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/dinov3");

/// Name → (shape, values) of a safetensors file, editable so that tests can write variants of it.
type Map = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// `path` through the engine's fixture reader, narrowed to f32 (the fixtures are f32).
fn read(path: &Path) -> Map {
    let fx = Fixture::load(path);
    fx.names().into_iter().map(|n| (n.to_string(), (fx.shape(n).to_vec(), fx.f32(n)))).collect()
}

fn encode(vals: &[f32], dtype: Dtype) -> Vec<u8> {
    match dtype {
        Dtype::F32 => vals.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Dtype::F16 => vals.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect(),
        Dtype::BF16 => vals.iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect(),
        Dtype::I32 => vals.iter().flat_map(|v| (*v as i32).to_le_bytes()).collect(),
        other => panic!("test cannot encode {other:?}"),
    }
}

/// Write `m` with every tensor in `dtype` except those listed in `overrides`.
fn write(path: &Path, m: &Map, dtype: Dtype, overrides: &[(&str, Dtype)]) {
    let encoded: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = m
        .iter()
        .map(|(k, (s, v))| {
            let dt = overrides.iter().find(|(n, _)| n == k).map(|(_, d)| *d).unwrap_or(dtype);
            (k.clone(), dt, s.clone(), encode(v, dt))
        })
        .collect();
    let views: Vec<(String, TensorView)> =
        encoded.iter().map(|(k, dt, s, b)| (k.clone(), TensorView::new(*dt, s.clone(), b).unwrap())).collect();
    let bytes = safetensors::serialize(views, None).unwrap();
    std::fs::write(path, bytes).unwrap();
}

/// A file in this process's temp directory, removed when dropped.
struct TmpFile(PathBuf);

impl std::ops::Deref for TmpFile {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TmpFile {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TmpFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn tmp(name: &str) -> TmpFile {
    let dir = std::env::temp_dir().join(format!("b3d-dinov3-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    TmpFile(dir.join(name))
}

fn fixture(name: &str) -> (PathBuf, Map) {
    let w = Path::new(FIXTURES).join(format!("{name}.safetensors"));
    let io = read(&Path::new(FIXTURES).join(format!("{name}_io.safetensors")));
    (w, io)
}

/// Heads of the fixture configurations (transformers checkpoints do not store them).
fn heads(name: &str) -> usize {
    match name {
        "mlp" => 4,
        "swiglu" => 2,
        other => panic!("no fixture {other}"),
    }
}

/// max |got − want| ≤ rel · max |want|, with a message naming the tensor and the worst element.
#[track_caller]
fn assert_rel(what: &str, got: &[f32], want: &[f32], rel: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let (i, diff) = got.iter().zip(want).map(|(g, w)| (g - w).abs()).enumerate().fold((0, 0.0f32), |a, (i, d)| {
        if d > a.1 || d.is_nan() {
            (i, d)
        } else {
            a
        }
    });
    assert!(
        diff <= rel * scale,
        "{what}: max |Δ| {diff:.3e} at {i} (got {}, want {}) exceeds {rel:e} × max|ref| {scale:.3}",
        got[i],
        want[i]
    );
}

fn run(model: &Dinov3, io: &Map) -> b3d_model::dinov3::Output {
    let (s, px) = &io["pixel_values"];
    model.forward_host(px, [s[0], s[1], s[2], s[3]], &ForwardOptions { hidden_states: true }).unwrap()
}

/// Every hidden state, the final tokens and the patch grid against the reference.
fn check_parity(name: &str, precision: Precision, rel: f32) {
    let (_g, gpu) = gpu();
    let (path, io) = fixture(name);
    let model =
        Dinov3::load_with(&gpu, &path, &LoadOptions { heads: Some(heads(name)), precision, ..Default::default() })
            .unwrap();
    assert_eq!(model.info().layout, Layout::Hf);
    assert_eq!(model.info().f16, precision == Precision::F16);
    let cfg = model.config();
    assert_eq!((cfg.layers, cfg.registers, cfg.patch), (3, 4, 16));
    assert_eq!(cfg.ffn, if name == "swiglu" { Ffn::SwiGlu } else { Ffn::Mlp });
    let out = run(&model, &io);
    assert_eq!(out.hidden_states.len(), cfg.layers + 1);
    for (i, h) in out.hidden_states.iter().enumerate() {
        let (s, want) = &io[&format!("hidden_state_{i}")];
        assert_eq!(h.shape(), s.as_slice());
        assert_rel(&format!("{name} hidden_state_{i}"), &h.read_f32().unwrap(), want, rel);
    }
    let (s, last) = &io["last_hidden_state"];
    assert_eq!(out.last_hidden_state.shape(), s.as_slice());
    assert_rel(&format!("{name} last_hidden_state"), &out.last_hidden_state.read_f32().unwrap(), last, rel);
    // The grid is the normed patch tokens, channels first: 64×48 → 4×3 patches.
    let (b, n, d) = (s[0], s[1], s[2]);
    let (hp, wp) = out.grid;
    assert_eq!((hp, wp), (4, 3));
    assert_eq!(out.patch_grid.shape(), &[b, d, hp, wp]);
    let mut want = vec![0.0; b * d * hp * wp];
    for bi in 0..b {
        for c in 0..d {
            for t in 0..hp * wp {
                want[(bi * d + c) * hp * wp + t] = last[(bi * n + 5 + t) * d + c];
            }
        }
    }
    assert_rel(&format!("{name} patch grid"), &out.patch_grid.read_f32().unwrap(), &want, rel);
}

#[test]
fn mlp_variant_matches_transformers_at_every_layer_in_f32() {
    check_parity("mlp", Precision::F32, 1e-4);
}

#[test]
fn swiglu_variant_matches_transformers_at_every_layer_in_f32() {
    check_parity("swiglu", Precision::F32, 1e-4);
}

#[test]
fn f16_weights_stay_within_two_percent() {
    check_parity("mlp", Precision::F16, 2e-2);
    check_parity("swiglu", Precision::F16, 2e-2);
}

#[test]
fn half_precision_files_load_as_f16_and_bf16() {
    let (_g, gpu) = gpu();
    let (path, io) = fixture("swiglu");
    let hf = read(&path);
    let (_, last) = &io["last_hidden_state"];
    for (dtype, file) in [(Dtype::F16, "swiglu_f16.safetensors"), (Dtype::BF16, "swiglu_bf16.safetensors")] {
        let p = tmp(file);
        write(&p, &hf, dtype, &[]);
        // Auto keeps 16-bit matrices 16-bit on the device.
        let model = Dinov3::load_with(&gpu, &p, &LoadOptions { heads: Some(2), ..Default::default() }).unwrap();
        assert!(model.info().f16, "{dtype:?} file");
        let out = run(&model, &io);
        assert_rel(&format!("{dtype:?} file"), &out.last_hidden_state.read_f32().unwrap(), last, 2e-2);
    }
}

/// The HF fixture renamed to Meta's original names under `backbone.encoder.`, with fused qkv,
/// a junk K bias that the loader must mask (with `bias_mask` in block 0, without it in the
/// others), stored RoPE periods, and a tensor outside the backbone.
fn to_meta(hf: &Map, ffn: Ffn, head_dim: usize) -> Map {
    let p = "backbone.encoder.";
    let d = hf["embeddings.cls_token"].0[2];
    let mut m = Map::new();
    let mut put = |k: String, s: Vec<usize>, v: Vec<f32>| {
        m.insert(k, (s, v));
    };
    let get = |k: &str| hf.get(k).unwrap_or_else(|| panic!("fixture lacks {k}")).clone();
    put(format!("{p}cls_token"), get("embeddings.cls_token").0, get("embeddings.cls_token").1);
    put(format!("{p}storage_tokens"), get("embeddings.register_tokens").0, get("embeddings.register_tokens").1);
    put(format!("{p}mask_token"), vec![1, d], get("embeddings.mask_token").1);
    put(
        format!("{p}patch_embed.proj.weight"),
        get("embeddings.patch_embeddings.weight").0,
        get("embeddings.patch_embeddings.weight").1,
    );
    put(format!("{p}patch_embed.proj.bias"), vec![d], get("embeddings.patch_embeddings.bias").1);
    let periods: Vec<f32> = (0..head_dim / 4).map(|f| 100f64.powf(4.0 * f as f64 / head_dim as f64) as f32).collect();
    put(format!("{p}rope_embed.periods"), vec![head_dim / 4], periods);
    let layers = (0..).take_while(|i| hf.contains_key(&format!("layer.{i}.norm1.weight"))).count();
    for i in 0..layers {
        let l = |k: &str| get(&format!("layer.{i}.{k}"));
        let b = format!("{p}blocks.{i}.");
        for n in ["norm1.weight", "norm1.bias", "norm2.weight", "norm2.bias"] {
            put(format!("{b}{n}"), l(n).0, l(n).1);
        }
        let mut w = l("attention.q_proj.weight").1;
        w.extend(l("attention.k_proj.weight").1);
        w.extend(l("attention.v_proj.weight").1);
        put(format!("{b}attn.qkv.weight"), vec![3 * d, d], w);
        let mut bias = l("attention.q_proj.bias").1;
        bias.extend((0..d).map(|j| 3.0 + j as f32));
        bias.extend(l("attention.v_proj.bias").1);
        put(format!("{b}attn.qkv.bias"), vec![3 * d], bias);
        if i == 0 {
            let mask: Vec<f32> = (0..3 * d).map(|j| if (d..2 * d).contains(&j) { 0.0 } else { 1.0 }).collect();
            put(format!("{b}attn.qkv.bias_mask"), vec![3 * d], mask);
        }
        put(format!("{b}attn.proj.weight"), vec![d, d], l("attention.o_proj.weight").1);
        put(format!("{b}attn.proj.bias"), vec![d], l("attention.o_proj.bias").1);
        put(format!("{b}ls1.gamma"), vec![d], l("layer_scale1.lambda1").1);
        put(format!("{b}ls2.gamma"), vec![d], l("layer_scale2.lambda1").1);
        let names: &[(&str, &str)] = match ffn {
            Ffn::Mlp => &[("fc1", "up_proj"), ("fc2", "down_proj")],
            Ffn::SwiGlu => &[("w1", "gate_proj"), ("w2", "up_proj"), ("w3", "down_proj")],
        };
        for (meta, hfn) in names {
            for t in ["weight", "bias"] {
                let v = l(&format!("mlp.{hfn}.{t}"));
                put(format!("{b}mlp.{meta}.{t}"), v.0, v.1);
            }
        }
    }
    put(format!("{p}norm.weight"), vec![d], get("norm.weight").1);
    put(format!("{p}norm.bias"), vec![d], get("norm.bias").1);
    put("decoder.layers.0.ln1.weight".into(), vec![7], vec![1.0; 7]);
    m
}

/// The HF fixture as in Comfy-Org's SAM-3D-Body file: `backbone.` + transformers names, no mask
/// token, next to tensors of other parts of the network.
fn to_comfy(hf: &Map) -> Map {
    let mut m: Map = hf
        .iter()
        .filter(|(k, _)| !k.ends_with("mask_token"))
        .map(|(k, v)| (format!("backbone.{k}"), v.clone()))
        .collect();
    m.insert("mhr.character.joint_parents".into(), (vec![3], vec![0.0, 0.0, 1.0]));
    m
}

#[test]
fn the_three_layouts_load_into_the_same_model() {
    let (_g, gpu) = gpu();
    for name in ["mlp", "swiglu"] {
        let (path, io) = fixture(name);
        let hf = read(&path);
        let reference =
            Dinov3::load_with(&gpu, &path, &LoadOptions { heads: Some(heads(name)), ..Default::default() }).unwrap();
        let want = run(&reference, &io).last_hidden_state.read_f32().unwrap();
        let ffn = reference.config().ffn;
        let dh = reference.config().head_dim();

        let meta = tmp(&format!("{name}_meta.safetensors"));
        write(&meta, &to_meta(&hf, ffn, dh), Dtype::F32, &[]);
        // Meta's stored periods give the head count: no option needed.
        let m = Dinov3::load(&gpu, &meta).unwrap();
        assert_eq!(m.info().layout, Layout::Meta);
        assert_eq!(m.info().prefix, "backbone.encoder.");
        assert!(m.info().stored_periods);
        assert_eq!(m.config(), reference.config(), "{name}: Meta config");
        assert_rel(&format!("{name} Meta layout"), &run(&m, &io).last_hidden_state.read_f32().unwrap(), &want, 1e-6);

        // transformers 5 keeps the blocks under `model.layer.N` in memory.
        let nested: Map = hf
            .iter()
            .map(|(k, v)| (if k.starts_with("layer.") { format!("model.{k}") } else { k.clone() }, v.clone()))
            .collect();
        let np = tmp(&format!("{name}_nested.safetensors"));
        write(&np, &nested, Dtype::F32, &[]);
        let n = Dinov3::load_with(&gpu, &np, &LoadOptions { heads: Some(heads(name)), ..Default::default() }).unwrap();
        assert_eq!((n.info().layout, n.config()), (Layout::Hf, reference.config()));
        assert_rel(
            &format!("{name} model.layer names"),
            &run(&n, &io).last_hidden_state.read_f32().unwrap(),
            &want,
            1e-6,
        );

        let comfy = tmp(&format!("{name}_comfy.safetensors"));
        write(&comfy, &to_comfy(&hf), Dtype::F32, &[]);
        let c =
            Dinov3::load_with(&gpu, &comfy, &LoadOptions { heads: Some(heads(name)), ..Default::default() }).unwrap();
        assert_eq!((c.info().layout, c.info().prefix.as_str()), (Layout::Comfy, "backbone."));
        assert_eq!(c.config(), reference.config(), "{name}: Comfy config");
        assert_rel(&format!("{name} Comfy layout"), &run(&c, &io).last_hidden_state.read_f32().unwrap(), &want, 1e-6);
    }
}

#[test]
fn a_repeated_forward_reuses_every_buffer() {
    let (_g, gpu) = gpu();
    let (path, io) = fixture("mlp");
    let model = Dinov3::load_with(&gpu, &path, &LoadOptions { heads: Some(4), ..Default::default() }).unwrap();
    let first = run(&model, &io).last_hidden_state.read_f32().unwrap();
    let before = gpu.pool().stats();
    let second = run(&model, &io).last_hidden_state.read_f32().unwrap();
    let after = gpu.pool().stats();
    assert_eq!(first, second);
    assert_eq!(after.created, before.created, "the second forward created {} buffers", after.created - before.created);
}

fn load_err(m: &Map, file: &str, overrides: &[(&str, Dtype)]) -> Dinov3Error {
    let (_g, gpu) = gpu();
    let p = tmp(file);
    write(&p, m, Dtype::F32, overrides);
    match Dinov3::load_with(&gpu, &p, &LoadOptions { heads: Some(4), ..Default::default() }) {
        Ok(_) => panic!("{file} loaded"),
        Err(e) => e,
    }
}

#[test]
fn a_truncated_file_is_a_format_error() {
    let (path, _) = fixture("mlp");
    let bytes = std::fs::read(&path).unwrap();
    let p = tmp("truncated.safetensors");
    std::fs::write(&p, &bytes[..bytes.len() - 1000]).unwrap();
    let (_g, gpu) = gpu();
    let e = Dinov3::load(&gpu, &p).err().expect("a truncated file loaded");
    assert!(matches!(e, Dinov3Error::Weights(WeightsError::Format { .. })), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains("truncated.safetensors") && msg.contains("truncated or corrupt"), "{msg}");
}

#[test]
fn a_wrong_dtype_names_the_tensor() {
    let (path, _) = fixture("mlp");
    let e = load_err(&read(&path), "int.safetensors", &[("layer.2.attention.o_proj.weight", Dtype::I32)]);
    assert!(
        matches!(&e, Dinov3Error::Weights(WeightsError::Dtype { tensor, found: Dtype::I32, .. })
            if tensor == "layer.2.attention.o_proj.weight"),
        "{e:?}"
    );
    let msg = e.to_string();
    assert!(msg.contains("int.safetensors") && msg.contains("I32") && msg.contains("F32, F64, F16 or BF16"), "{msg}");
}

#[test]
fn a_missing_tensor_is_named_with_its_shape() {
    let (path, _) = fixture("mlp");
    let mut m = read(&path);
    m.remove("layer.1.norm2.bias");
    let e = load_err(&m, "missing.safetensors", &[]);
    assert!(
        matches!(&e, Dinov3Error::Weights(WeightsError::MissingTensor { tensor, .. }) if tensor == "layer.1.norm2.bias"),
        "{e:?}"
    );
    assert!(e.to_string().contains("missing.safetensors") && e.to_string().contains("[64]"), "{e}");
}

#[test]
fn a_misshaped_tensor_reports_expected_and_found() {
    let (path, _) = fixture("mlp");
    let mut m = read(&path);
    m.insert("layer.0.mlp.up_proj.bias".into(), (vec![127], vec![0.0; 127]));
    let e = load_err(&m, "shape.safetensors", &[]);
    assert!(
        matches!(&e, Dinov3Error::Weights(WeightsError::Shape { tensor, found, .. })
            if tensor == "layer.0.mlp.up_proj.bias" && found == &[127]),
        "{e:?}"
    );
    assert!(e.to_string().contains("shape.safetensors") && e.to_string().contains("[128]"), "{e}");
}

#[test]
fn an_unknown_tensor_and_an_unknown_layout_are_refused() {
    let (path, _) = fixture("mlp");
    let mut m = read(&path);
    m.insert("layer.0.attention.qk_norm.weight".into(), (vec![64], vec![1.0; 64]));
    let e = load_err(&m, "extra.safetensors", &[]);
    assert!(
        matches!(&e, Dinov3Error::ExtraTensor { tensor, .. } if tensor == "layer.0.attention.qk_norm.weight"),
        "{e:?}"
    );
    let mut m = Map::new();
    m.insert("encoder.weight".into(), (vec![2], vec![1.0, 2.0]));
    let e = load_err(&m, "other.safetensors", &[]);
    assert!(matches!(e, Dinov3Error::Layout { .. }), "{e:?}");
}

#[test]
fn bad_images_are_refused_with_their_shape() {
    let (_g, gpu) = gpu();
    let (path, _) = fixture("swiglu");
    let model = Dinov3::load_with(&gpu, &path, &LoadOptions { heads: Some(2), ..Default::default() }).unwrap();
    for shape in [[1, 3, 40, 48], [1, 1, 32, 32], [0, 3, 16, 16]] {
        let n: usize = shape.iter().product();
        let e = model.forward_host(&vec![0.0; n], shape, &ForwardOptions::default()).err().expect("bad image accepted");
        assert!(matches!(e, Dinov3Error::Input(_)), "{e:?}");
        assert!(e.to_string().contains(&format!("{shape:?}")), "{e}");
    }
}

#[test]
fn stored_rope_periods_are_used_instead_of_recomputed_ones() {
    let (_g, gpu) = gpu();
    let (path, io) = fixture("mlp");
    let hf = read(&path);
    let base = to_meta(&hf, Ffn::Mlp, 16);
    let p = tmp("mlp_meta_periods.safetensors");
    write(&p, &base, Dtype::F32, &[]);
    let want = run(&Dinov3::load(&gpu, &p).unwrap(), &io).last_hidden_state.read_f32().unwrap();
    // bf16-rounded periods, as in the SAM-3D-Body checkpoint: a small but visible change.
    let mut m = base.clone();
    let key = "backbone.encoder.rope_embed.periods";
    let rounded: Vec<f32> = m[key].1.iter().map(|v| half::bf16::from_f32(*v * 1.01).to_f32()).collect();
    m.get_mut(key).unwrap().1 = rounded;
    write(&p, &m, Dtype::F32, &[]);
    let got = run(&Dinov3::load(&gpu, &p).unwrap(), &io).last_hidden_state.read_f32().unwrap();
    let diff = got.iter().zip(&want).fold(0.0f32, |a, (g, w)| a.max((g - w).abs()));
    assert!(diff > 1e-4, "changing the stored periods changed the output by only {diff:e}");
}

/// A directory of its own for a test that puts a `config.json` beside its weights (the shared
/// temp directory of the other tests must not get one).
fn own_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("b3d-dinov3-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The mlp fixture's tensors, shapes and names with random values: a transformers checkpoint of
/// D 64, 3 layers, MLP 128 that the fixture's generator did not see.
fn random_checkpoint(seed: u64) -> WeightsWriter {
    let (path, _) = fixture("mlp");
    let mut rng = Rng::new(seed);
    let mut w = WeightsWriter::new();
    for (name, (shape, _)) in read(&path) {
        let n: usize = shape.iter().product();
        let vals = if name.ends_with("norm1.weight") || name.ends_with("norm2.weight") || name == "norm.weight" {
            rng.vec(n, 0.9, 1.1)
        } else if name.contains("layer_scale") {
            // Large layer scales, so that attention (and with it the head split) shapes the output.
            rng.vec(n, 0.5, 1.0)
        } else {
            let fan_in: usize = shape[1..].iter().product::<usize>().max(1);
            // Sharp attention (large q and k) makes the head split matter; near-uniform
            // attention would average the same tokens whatever the heads.
            let gain = if name.contains("q_proj.weight") || name.contains("k_proj.weight") { 4.0 } else { 1.0 };
            let a = gain / (fan_in as f32).sqrt();
            rng.vec(n, -a, a)
        };
        w.f32(&name, &shape, &vals).unwrap();
    }
    w
}

fn config_json(heads: usize, layers: usize) -> String {
    let text = std::fs::read_to_string(Path::new(FIXTURES).join("mlp_config.json")).unwrap();
    text.replace("\"num_attention_heads\": 4", &format!("\"num_attention_heads\": {heads}"))
        .replace("\"num_hidden_layers\": 3", &format!("\"num_hidden_layers\": {layers}"))
}

#[test]
fn config_json_beside_a_transformers_checkpoint_gives_the_heads() {
    let (_g, gpu) = gpu();
    let (path, io) = fixture("mlp");
    let dir = own_dir("config-fixture");
    let weights = dir.join("model.safetensors");
    std::fs::copy(&path, &weights).unwrap();
    std::fs::copy(Path::new(FIXTURES).join("mlp_config.json"), dir.join("config.json")).unwrap();
    // No heads option: 4 heads of 16 channels come from config.json (the guess would be 1 × 64).
    let model = Dinov3::load(&gpu, &weights).unwrap();
    assert_eq!(model.config().heads, 4);
    assert_eq!(model.info().config_file.as_deref(), Some(dir.join("config.json").display().to_string().as_str()));
    assert!(model.info().assumed.is_empty(), "{:?}", model.info().assumed);
    let (_, want) = &io["last_hidden_state"];
    assert_rel("config.json heads", &run(&model, &io).last_hidden_state.read_f32().unwrap(), want, 1e-4);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn heads_of_a_random_head_dim_32_checkpoint_come_from_its_config() {
    let (_g, gpu) = gpu();
    let (_, io) = fixture("mlp");
    let ckpt = random_checkpoint(32);
    let with = own_dir("config-hd32");
    ckpt.write(with.join("model.safetensors")).unwrap();
    std::fs::write(with.join("config.json"), config_json(2, 3)).unwrap();
    let bare = own_dir("config-hd32-bare");
    ckpt.write(bare.join("model.safetensors")).unwrap();

    let from_config = Dinov3::load(&gpu, with.join("model.safetensors")).unwrap();
    assert_eq!((from_config.config().heads, from_config.config().head_dim()), (2, 32));
    assert!(from_config.info().assumed.is_empty(), "{:?}", from_config.info().assumed);
    let got = run(&from_config, &io).last_hidden_state.read_f32().unwrap();
    let explicit =
        Dinov3::load_with(&gpu, bare.join("model.safetensors"), &LoadOptions { heads: Some(2), ..Default::default() })
            .unwrap();
    assert_eq!(got, run(&explicit, &io).last_hidden_state.read_f32().unwrap());

    // Without the config the head count is a guess (one 64-wide head), which changes the output
    // well beyond rounding, and the loader says so.
    let guessed = Dinov3::load(&gpu, bare.join("model.safetensors")).unwrap();
    assert_eq!(guessed.config().heads, 1);
    let assumed = &guessed.info().assumed;
    let heads = assumed.iter().find(|a| a.starts_with("num_attention_heads")).expect("heads not reported");
    assert!(heads.contains("64-wide") && heads.contains("config.json"), "{heads}");
    for key in ["layer_norm_eps", "rope_theta", "hidden_act"] {
        assert!(assumed.iter().any(|a| a.starts_with(key)), "{key} not reported: {assumed:?}");
    }
    let other = run(&guessed, &io).last_hidden_state.read_f32().unwrap();
    let scale = got.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let diff = got.iter().zip(&other).fold(0.0f32, |a, (x, y)| a.max((x - y).abs()));
    eprintln!("one 64-wide head instead of two 32-wide: max |Δ| {diff:e}, max |out| {scale}");
    assert!(diff > 0.05 * scale, "one 64-wide head changed the output by only {diff:e} (max {scale})");
    std::fs::remove_dir_all(&with).unwrap();
    std::fs::remove_dir_all(&bare).unwrap();
}

#[test]
fn a_config_that_disagrees_with_the_tensors_is_named() {
    let (_g, gpu) = gpu();
    let dir = own_dir("config-bad");
    random_checkpoint(5).write(dir.join("model.safetensors")).unwrap();
    let config = dir.join("config.json");
    std::fs::write(&config, config_json(2, 4)).unwrap();
    let e = Dinov3::load(&gpu, dir.join("model.safetensors")).err().expect("a 4-layer config loaded 3 layers");
    assert!(matches!(&e, Dinov3Error::Config { key, .. } if key == "num_hidden_layers"), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains(&config.display().to_string()) && msg.contains("is 4") && msg.contains("have 3"), "{msg}");

    std::fs::write(&config, config_json(3, 3)).unwrap();
    let e = Dinov3::load(&gpu, dir.join("model.safetensors")).err().expect("3 heads of a width 64 loaded");
    assert!(matches!(&e, Dinov3Error::Config { key, .. } if key == "num_attention_heads"), "{e:?}");
    let e =
        Dinov3::load_with(&gpu, dir.join("model.safetensors"), &LoadOptions { heads: Some(4), ..Default::default() })
            .err()
            .expect("the heads option and config.json disagree");
    assert!(e.to_string().contains("num_attention_heads"), "{e}");

    std::fs::write(&config, "{ not json").unwrap();
    let e = Dinov3::load(&gpu, dir.join("model.safetensors")).err().expect("a broken config.json was ignored");
    assert!(matches!(&e, Dinov3Error::Config { key, .. } if key == "config.json"), "{e:?}");
    assert!(e.to_string().contains(&config.display().to_string()), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
