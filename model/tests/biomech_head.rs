//! The biomechanical head: the 6D → quaternion conversion against NumPy/SciPy (CPU and GPU), the
//! whole forward against a PyTorch `nn.Sequential` head (CPU and GPU), the GPU forward against the
//! CPU reference at batch 1, 7, 33 (small widths) and at the released widths, the weights format
//! (round trip, 16-bit dtypes, seeded initialisation) and every refusal naming what is wrong.
//! Fixtures: `tools/fixtures/biomech_head.py`.

use std::path::PathBuf;

use b3d_engine::testing::{assert_close, gpu, Fixture, Rng};
use b3d_engine::{Batch, Tensor};
use b3d_model::biomech_head::{
    self as bh, forward_cpu, gpu::record_rot6d, mhr_pose, net_to_qpos, qpos_to_net, quat_to_sixd, sixd_to_quat,
    BlockKind, GpuHead, HeadConfig, HeadError, HeadOutput, HeadWeights, NetBlock, NetLayout, MHR_POSE, NET, NQ,
};
use b3d_model::weights::WeightsWriter;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/biomech_head").join(name)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-biomech-head-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// `got` against an f64 reference quaternion: w ≥ 0, unit, and equal within `tol` (up to sign
/// where the reference's w is so close to 0 that rounding may pick either sign).
#[track_caller]
fn check_quat(what: &str, got: &[f32], want: &[f64], tol: f64) {
    let g: Vec<f64> = got.iter().map(|&v| v as f64).collect();
    let norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(g.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-6 && g[0] >= 0.0, "{what}: {g:?}");
    let d = |s: f64| g.iter().zip(want).map(|(a, b)| (a - s * b).abs()).fold(0.0, f64::max);
    let e = if want[0].abs() < 1e-4 { d(1.0).min(d(-1.0)) } else { d(1.0) };
    assert!(e <= tol, "{what}: {g:?} vs {want:?} (off by {e:e})");
}

#[test]
fn sixd_to_quat_matches_numpy_fixture_including_degenerate_blocks() {
    let fx = Fixture::load(fixture("rot6d.safetensors"));
    let m = fx.shape("sixd")[0];
    assert_eq!((fx.shape("sixd")[1], fx.shape("quat")), (6, &[m, 4][..]));
    for i in 0..m {
        let s: [f32; 6] = std::array::from_fn(|k| fx.row("sixd", i)[k] as f32);
        check_quat(&format!("block {i} {s:?}"), &sixd_to_quat(&s), fx.row("quat", i), 2e-6);
    }
}

#[test]
fn rot6d_kernel_matches_numpy_fixture() {
    let fx = Fixture::load(fixture("rot6d.safetensors"));
    let m = fx.shape("sixd")[0];
    // One ball block per row: every fixture block is one "person".
    let layout = NetLayout {
        blocks: vec![NetBlock { joint: "ball".into(), kind: BlockKind::Ball, net: 0, qpos: 0 }],
        net: 6,
        nq: 4,
    };
    let (_g, gpu) = gpu();
    let net = Tensor::from_f32(&gpu, &[m, 6], &fx.f32("sixd")).unwrap();
    let table = bh::gpu::table(&gpu, &layout).unwrap();
    let mut b = Batch::new(&gpu);
    let q = record_rot6d(&mut b, &net, &table, &layout).unwrap();
    b.submit();
    let q = q.read_f32().unwrap();
    for i in 0..m {
        check_quat(&format!("GPU block {i} {:?}", fx.row("sixd", i)), &q[4 * i..4 * i + 4], fx.row("quat", i), 2e-6);
    }
}

#[test]
fn quat_to_sixd_matches_scipy_columns() {
    let fx = Fixture::load(fixture("rot6d.safetensors"));
    for i in 0..fx.shape("quat_in")[0] {
        let q: [f64; 4] = std::array::from_fn(|k| fx.row("quat_in", i)[k]);
        let want: Vec<f32> = fx.row("sixd_of_quat", i).iter().map(|&v| v as f32).collect();
        assert_close(&format!("quaternion {i}"), &quat_to_sixd(&q), &want, 1e-6, 0.0);
    }
    assert_eq!(quat_to_sixd(&[0.0; 4]), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0], "a zero quaternion is the identity");
}

#[test]
fn network_layout_is_derived_from_b3d99_and_matches_the_fixture() {
    let l = NetLayout::b3d99();
    assert_eq!((l.net, l.nq), (NET, NQ));
    let model = &b3d_ik::b3d99::B3d99::get().model;
    assert_eq!(l.blocks.len(), model.joints.len());
    let fx = Fixture::load(fixture("head_io.safetensors"));
    assert_eq!(fx.shape("layout"), &[l.blocks.len(), 3]);
    for (i, b) in l.blocks.iter().enumerate() {
        let kind = match b.kind {
            BlockKind::Free => 0.0,
            BlockKind::Ball => 1.0,
            BlockKind::Pass => 2.0,
        };
        assert_eq!(fx.row("layout", i), &[kind, b.net as f64, b.qpos as f64], "block {i} ({})", b.joint);
    }
    // The inverse is exact on B3D-99's neutral pose (root quaternion and ball identities).
    let neutral = b3d_ik::b3d99::B3d99::get().neutral();
    let back = net_to_qpos(&qpos_to_net(&neutral));
    let want: Vec<f32> = neutral.iter().map(|&v| v as f32).collect();
    assert_close("neutral → net → qpos", &back, &want, 1e-6, 0.0);
}

fn compare(what: &str, got: &HeadOutput, want: &HeadOutput) {
    assert_eq!(got.n, want.n, "{what}: persons");
    for (name, g, w) in [
        ("net", &got.net, &want.net),
        ("scale_delta", &got.scale_delta, &want.scale_delta),
        ("offsets", &got.offsets, &want.offsets),
        ("qpos", &got.qpos, &want.qpos),
    ] {
        let scale = w.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert_close(&format!("{what}: {name}"), g, w, 1e-5 * scale.max(1.0), 1e-5);
    }
}

#[test]
fn head_matches_pytorch_on_cpu_and_gpu() {
    let w = HeadWeights::load(&fixture("head.safetensors")).unwrap();
    let fx = Fixture::load(fixture("head_io.safetensors"));
    let n = fx.shape("pose_token")[0];
    assert_eq!(w.config(), HeadConfig { token: fx.shape("pose_token")[1], hidden: w.qpos.l0.out });
    let want = HeadOutput {
        n,
        net: fx.f32("net"),
        qpos: fx.f32("qpos"),
        scale_delta: fx.f32("scale_delta"),
        offsets: fx.f32("offsets"),
    };
    let (tok, mp) = (fx.f32("pose_token"), fx.f32("mhr_pose"));
    compare("CPU vs PyTorch", &forward_cpu(&w, &tok, &mp, n).unwrap(), &want);
    let (_g, gpu) = gpu();
    let head = GpuHead::upload(&gpu, &w).unwrap();
    compare("GPU vs PyTorch", &head.forward(&tok, &mp, n).unwrap(), &want);
}

fn inputs(cfg: HeadConfig, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::new(seed);
    (rng.normal(n * cfg.token), rng.vec(n * MHR_POSE, -1.5, 1.5))
}

#[test]
fn gpu_forward_matches_cpu_reference_at_batch_1_7_33() {
    let cfg = HeadConfig { token: 24, hidden: 40 };
    let w = HeadWeights::random(cfg, 11);
    let (_g, gpu) = gpu();
    let head = GpuHead::upload(&gpu, &w).unwrap();
    for n in [1, 7, 33] {
        let (tok, mp) = inputs(cfg, n, n as u64);
        let cpu = forward_cpu(&w, &tok, &mp, n).unwrap();
        assert_eq!(
            (cpu.net.len(), cpu.qpos.len(), cpu.scale_delta.len(), cpu.offsets.len()),
            (n * 109, n * 99, n * 14, n * 306)
        );
        compare(&format!("batch {n}"), &head.forward(&tok, &mp, n).unwrap(), &cpu);
    }
    let empty = head.forward(&[], &[], 0).unwrap();
    assert_eq!((empty.n, empty.qpos.len()), (0, 0));
}

#[test]
fn gpu_forward_matches_cpu_reference_at_released_widths() {
    let cfg = HeadConfig::RELEASED;
    let w = HeadWeights::random(cfg, 5);
    let (tok, mp) = inputs(cfg, 2, 9);
    let cpu = forward_cpu(&w, &tok, &mp, 2).unwrap();
    let (_g, gpu) = gpu();
    compare("D=1024 H=2048", &GpuHead::upload(&gpu, &w).unwrap().forward(&tok, &mp, 2).unwrap(), &cpu);
}

#[test]
fn random_heads_are_seeded_pytorch_default_and_round_trip() {
    let cfg = HeadConfig { token: 6, hidden: 10 };
    let (a, b) = (HeadWeights::random(cfg, 1), HeadWeights::random(cfg, 1));
    assert_eq!(a, b);
    assert_ne!(a, HeadWeights::random(cfg, 2));
    for (l, fan_in) in [(&a.mhr_proj, MHR_POSE), (&a.qpos.l0, 12), (&a.offset.l2, 10)] {
        let bound = 1.0 / (fan_in as f32).sqrt();
        let max = l.weight.iter().chain(&l.bias).fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(max <= bound && max > 0.8 * bound, "bound {bound}, largest {max}");
    }
    let path = tmp("round_trip.safetensors");
    a.save(&path).unwrap();
    assert_eq!(HeadWeights::load(&path).unwrap(), a);
    assert_eq!(HeadWeights::from_bytes(&a.to_bytes().unwrap(), "mem").unwrap(), a);
}

/// A head file written tensor by tensor, with `edit` applied to the list first.
fn head_file(
    w: &HeadWeights,
    meta: &[(&str, &str)],
    edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f32>)>),
) -> Vec<u8> {
    let mut t = Vec::new();
    let mut put = |name: &str, l: &bh::Linear| {
        t.push((format!("{name}.weight"), vec![l.out, l.inp], l.weight.clone()));
        t.push((format!("{name}.bias"), vec![l.out], l.bias.clone()));
    };
    put("mhr_proj", &w.mhr_proj);
    for (name, m) in w.mlps() {
        put(&format!("{name}.0"), &m.l0);
        put(&format!("{name}.2"), &m.l2);
    }
    edit(&mut t);
    let mut wr = WeightsWriter::new();
    for (k, v) in meta {
        wr.metadata(*k, *v);
    }
    for (n, s, v) in &t {
        wr.f32(n, s, v).unwrap();
    }
    wr.to_bytes().unwrap()
}

const META: [(&str, &str); 5] =
    [("format", "b3d-head"), ("version", "1"), ("body", "b3d-99"), ("nq", "99"), ("net", "109")];

#[test]
fn sixteen_bit_heads_are_widened() {
    let w = HeadWeights::random(HeadConfig { token: 4, hidden: 6 }, 3);
    let mut wr = WeightsWriter::new();
    for (k, v) in META {
        wr.metadata(k, v);
    }
    let bytes = w.to_bytes().unwrap();
    let f = b3d_model::weights::WeightsFile::from_slice(&bytes, "f32").unwrap();
    for name in f.names() {
        let (s, v) = f.read::<f32>(name, b3d_model::weights::Shape::any()).unwrap();
        wr.f16(name, &s, &v).unwrap();
    }
    let h = HeadWeights::from_bytes(&wr.to_bytes().unwrap(), "f16").unwrap();
    assert_close("f16 weights", &h.qpos.l2.weight, &w.qpos.l2.weight, 1e-3, 1e-3);
}

#[track_caller]
fn refused(bytes: &[u8], needles: &[&str]) -> HeadError {
    let e = HeadWeights::from_bytes(bytes, "bad_head.safetensors").unwrap_err();
    let msg = e.to_string();
    for n in needles {
        assert!(msg.contains(n), "`{msg}` should name {n}");
    }
    e
}

#[test]
fn bad_head_files_are_refused_naming_what_differs() {
    let w = HeadWeights::random(HeadConfig { token: 4, hidden: 6 }, 3);
    let with = |key: &str, value: Option<&str>| -> Vec<(&str, String)> {
        META.iter()
            .filter_map(|&(k, v)| if k == key { value.map(|x| (k, x.to_string())) } else { Some((k, v.to_string())) })
            .collect()
    };
    for (key, value) in
        [("body", Some("smpl")), ("nq", Some("101")), ("net", Some("111")), ("format", None), ("version", Some("2"))]
    {
        let meta = with(key, value);
        let meta: Vec<(&str, &str)> = meta.iter().map(|(k, v)| (*k, v.as_str())).collect();
        let e = refused(&head_file(&w, &meta, |_| {}), &["bad_head.safetensors", key, value.unwrap_or("missing")]);
        assert!(matches!(e, HeadError::Metadata { .. }), "{e}");
    }
    // Wrong shape: a 108-wide qpos output.
    refused(
        &head_file(&w, &META, |t| {
            let i = t.iter().position(|(n, _, _)| n == "qpos.2.weight").unwrap();
            t[i] = ("qpos.2.weight".into(), vec![108, 6], vec![0.0; 108 * 6]);
        }),
        &["bad_head.safetensors", "qpos.2.weight", "[108, 6]", "109"],
    );
    // Hidden widths that disagree between the MLPs.
    refused(
        &head_file(&w, &META, |t| {
            let i = t.iter().position(|(n, _, _)| n == "scale.0.weight").unwrap();
            t[i] = ("scale.0.weight".into(), vec![7, 8], vec![0.0; 56]);
        }),
        &["scale.0.weight", "H=6"],
    );
    refused(
        &head_file(&w, &META, |t| t.retain(|(n, _, _)| n != "scale.2.bias")),
        &["bad_head.safetensors", "scale.2.bias", "missing"],
    );
    refused(
        &head_file(&w, &META, |t| t.push(("qpos.4.weight".into(), vec![1], vec![0.0]))),
        &["bad_head.safetensors", "qpos.4.weight", "unexpected"],
    );
    refused(
        &head_file(&w, &META, |t| {
            let i = t.iter().position(|(n, _, _)| n == "offset.0.bias").unwrap();
            t[i].2[3] = f32::NAN;
        }),
        &["bad_head.safetensors", "offset.0.bias", "element 3"],
    );
    // Integer weights.
    let mut wr = WeightsWriter::new();
    for (k, v) in META {
        wr.metadata(k, v);
    }
    wr.i32("mhr_proj.weight", &[4, 136], &vec![0; 4 * 136]).unwrap();
    refused(&wr.to_bytes().unwrap(), &["mhr_proj.weight", "dtype"]);
    // Truncated file.
    let good = head_file(&w, &META, |_| {});
    refused(&good[..good.len() - 10], &["bad_head.safetensors", "truncated"]);
    assert!(HeadWeights::load(&tmp("does_not_exist.safetensors")).unwrap_err().to_string().contains("does_not_exist"));
}

#[test]
fn inputs_are_checked_by_name() {
    let cfg = HeadConfig { token: 4, hidden: 6 };
    let w = HeadWeights::random(cfg, 3);
    let (tok, mp) = inputs(cfg, 2, 1);
    let e = forward_cpu(&w, &tok[..7], &mp, 2).unwrap_err().to_string();
    assert!(e.contains("pose_token") && e.contains("[n=2, 4]"), "{e}");
    let e = forward_cpu(&w, &tok, &mp[..136], 2).unwrap_err().to_string();
    assert!(e.contains("mhr_pose") && e.contains("136"), "{e}");
    let mut bad = tok.clone();
    bad[5] = f32::INFINITY;
    let e = forward_cpu(&w, &bad, &mp, 2).unwrap_err().to_string();
    assert!(e.contains("pose_token") && e.contains("person 1, element 1"), "{e}");
    let params: Vec<f64> = (0..204).map(|i| i as f64).collect();
    let p = mhr_pose(&params).unwrap();
    assert_eq!((p[0], p[135]), (0.0, 135.0));
    assert!(mhr_pose(&params[..136]).unwrap_err().to_string().contains("204"));
    let mut nan = params.clone();
    nan[7] = f64::NAN;
    assert!(mhr_pose(&nan).unwrap_err().to_string().contains("element 7"));
    assert!(mhr_pose(&params).is_ok_and(|p| p.len() == MHR_POSE));
    let (_g, gpu) = gpu();
    let e = GpuHead::upload(&gpu, &w).unwrap().forward(&tok, &mp[..10], 2).unwrap_err().to_string();
    assert!(e.contains("mhr_pose"), "{e}");
}

#[test]
fn rot6d_kernel_matches_its_rust_struct() {
    if let Err(e) = b3d_engine::contract::check(&bh::gpu::contract()) {
        panic!("{e}");
    }
}
