//! Image-side conditioning against the upstream "body" run with small widths
//! (`tests/fixtures/sam3d/decoder_small.{weights,io}.safetensors`, recorded from
//! facebookresearch/sam-3d-body): crop metadata and CLIFF condition, ray map, antialiased downsample,
//! Fourier channels, features + `no_mask_embed`, context (CPU reference and device) and dense PE.

use std::path::PathBuf;

use b3d_engine::testing::{assert_close, gpu, Fixture, Rng};
use b3d_engine::{Batch, Tensor};
use b3d_model::sam3d::condition::{self, cpu, Branch, ConditionWeights, Conditioner, RayCamera};
use b3d_model::sam3d::crop::{self, CropGeometry, Intrinsics, CROP_SIZE};
use b3d_model::sam3d::{LoadOptions, Sam3dWeights};

/// Relative tolerance of the acceptance criterion.
const REL: f32 = 1e-4;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sam3d").join(name)
}

fn load_io() -> Fixture {
    Fixture::load(fixture("decoder_small.io.safetensors"))
}

/// Crop `b`'s ray camera exactly as the network saw it.
fn camera(io: &Fixture, b: usize) -> RayCamera {
    let m = &io.f32("affine_trans")[b * 6..b * 6 + 6];
    let k = io.f32("cam_int");
    RayCamera {
        affine: [[m[0], m[1], m[2]], [m[3], m[4], m[5]]],
        k: [[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]],
    }
}

fn weights() -> ConditionWeights {
    let w = Sam3dWeights::open(fixture("decoder_small.weights.safetensors"), &LoadOptions { heads: Some(2) }).unwrap();
    ConditionWeights::load(&w, Branch::Body).unwrap()
}

/// Acceptance check: every element within `REL` of the largest reference magnitude (so values
/// near zero are judged on the tensor's scale) and within `REL` relative where they are large.
#[track_caller]
fn assert_rel(what: &str, got: &[f32], want: &[f32]) {
    let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    assert_close(what, got, want, REL * scale, REL);
    let worst = got.iter().zip(want).map(|(g, w)| (g - w).abs()).fold(0.0f32, f32::max);
    eprintln!("{what}: max |diff| {worst:.3e} = {:.3e} of max |ref| {scale:.3e}", worst / scale);
}

/// `[B, C, n]` channel-first → `[B, n, C]` token-major.
fn to_tokens(x: &[f32], b: usize, c: usize, n: usize) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    for bi in 0..b {
        for ch in 0..c {
            for t in 0..n {
                out[(bi * n + t) * c + ch] = x[(bi * c + ch) * n + t];
            }
        }
    }
    out
}

#[test]
fn crop_metadata_and_cliff_condition_match() {
    let io = load_io();
    let boxes = io.f32("bbox_xyxy");
    let k = io.f32("cam_int");
    let k = Intrinsics::from_matrix([[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]]).unwrap();
    for b in 0..2 {
        let g =
            CropGeometry::new(b, boxes[b * 4..b * 4 + 4].try_into().unwrap(), crop::BODY_PADDING, CROP_SIZE).unwrap();
        assert_eq!(g.center.to_vec(), io.f32("bbox_center")[b * 2..b * 2 + 2], "centre {b}");
        assert_eq!(vec![g.scale; 2], io.f32("bbox_scale")[b * 2..b * 2 + 2], "scale {b}");
        let m: Vec<f32> = g.affine_f32().iter().flatten().copied().collect();
        assert_eq!(m, io.f32("affine_trans")[b * 6..b * 6 + 6], "affine {b}");
        assert_rel(
            &format!("CLIFF condition {b}"),
            &crop::cliff_condition(&g, &k),
            &io.f32("condition_info")[b * 3..b * 3 + 3],
        );
    }
}

#[test]
fn ray_map_downsample_and_fourier_match() {
    let io = load_io();
    let rows: Vec<usize> = io.f32("ray_cond_full_row_index").iter().map(|&v| v as usize).collect();
    let full = io.f32("ray_cond_full_rows");
    let n = 32 * 32;
    for b in 0..2 {
        let cam = camera(&io, b);
        let map = condition::ray_map(&cam, CROP_SIZE, CROP_SIZE);
        let mut got = Vec::new();
        for ch in 0..2 {
            for &r in &rows {
                got.extend_from_slice(&map[(ch * CROP_SIZE + r) * CROP_SIZE..][..CROP_SIZE]);
            }
        }
        assert_rel(
            &format!("full-resolution rays {b}"),
            &got,
            &full[b * 2 * rows.len() * CROP_SIZE..][..2 * rows.len() * CROP_SIZE],
        );
        let ds = condition::downsample_aa(&map, 2, CROP_SIZE, CROP_SIZE, 32, 32);
        let want_ds = &io.f32("ray_cond_ds")[b * 2 * n..(b + 1) * 2 * n];
        assert_rel(&format!("antialiased 1/16 rays {b}"), &ds, want_ds);
        let want_f = &io.f32("ray_fourier")[b * 99 * n..(b + 1) * 99 * n];
        // Fourier of the recorded downsample isolates the encoding; the full chain must hold too.
        assert_rel(&format!("Fourier of recorded rays {b}"), &condition::fourier_features(want_ds, n), want_f);
        assert_rel(&format!("Fourier chain {b}"), &condition::ray_fourier(&cam, 32, 32), want_f);
    }
}

#[test]
fn plain_bilinear_downsample_would_fail_at_the_border() {
    // Guard that the downsample test can fail: sampling r at 16i + 7.5 (no antialias border
    // bias) is off at the first and last rows/columns by more than the tolerance.
    let io = load_io();
    let cam = camera(&io, 0);
    let (rx, _) = condition::ray_axes(&cam, CROP_SIZE, CROP_SIZE);
    let want = &io.f32("ray_cond_ds")[..32];
    let naive: Vec<f32> = (0..32).map(|i| (rx[16 * i + 7] + rx[16 * i + 8]) / 2.0).collect();
    let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let worst = naive.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst > 10.0 * REL * scale, "naive downsample within tolerance: {worst}");
}

#[test]
fn context_cpu_reference_and_dense_pe_match() {
    let io = load_io();
    let w = weights();
    let n = 32 * 32;
    let d = w.dim;
    assert_eq!(io.shape("context"), &[2, d, 32, 32]);
    let feats = io.f32("backbone_features");
    for b in 0..2 {
        let f = cpu::add_no_mask(&w, &feats[b * d * n..(b + 1) * d * n], n);
        assert_rel(
            &format!("features + no_mask_embed {b}"),
            &f,
            &io.f32("features_plus_mask_embed")[b * d * n..(b + 1) * d * n],
        );
        let four = condition::ray_fourier(&camera(&io, b), 32, 32);
        let ctx = cpu::context(&w, &f, &four, n);
        assert_rel(&format!("context (CPU) {b}"), &ctx, &io.f32("context")[b * d * n..(b + 1) * d * n]);
    }
    let pe = w.dense_pe(32, 32);
    assert_rel("dense PE", &pe, &to_tokens(&io.f32("dense_pe"), 1, d, n));
    assert_rel("dense PE planes", &w.dense_pe_planes(32, 32), &io.f32("dense_pe"));
}

#[test]
fn context_on_the_device_matches_the_fixture() {
    let io = load_io();
    let w = weights();
    let d = w.dim;
    let n = 32 * 32;
    let (_g, gpu) = gpu();
    let cond = Conditioner::new(&gpu, w).unwrap();
    let feats = Tensor::from_f32(&gpu, &[2, d, 32, 32], &io.f32("backbone_features")).unwrap();
    let mut batch = Batch::new(&gpu);
    let out = cond.record(&mut batch, &feats, &[camera(&io, 0), camera(&io, 1)]).unwrap();
    batch.submit();
    assert_eq!(out.context.shape(), &[2, n, d]);
    assert_rel(
        "features + no_mask_embed (device)",
        &out.features.read_f32().unwrap(),
        &to_tokens(&io.f32("features_plus_mask_embed"), 2, d, n),
    );
    assert_rel("Fourier (uploaded)", &out.fourier.read_f32().unwrap(), &to_tokens(&io.f32("ray_fourier"), 2, 99, n));
    assert_rel("context tokens (device)", &out.context.read_f32().unwrap(), &to_tokens(&io.f32("context"), 2, d, n));
    assert_rel("context map (device)", &out.context_map.read_f32().unwrap(), &io.f32("context"));
    assert_rel(
        "dense PE (device)",
        &cond.dense_pe(32, 32).unwrap().read_f32().unwrap(),
        &to_tokens(&io.f32("dense_pe"), 1, d, n),
    );
}

#[test]
fn device_context_matches_cpu_at_awkward_sizes() {
    let (_g, gpu) = gpu();
    let mut rng = Rng::new(77);
    let cam = |s: f32, cx: f32| RayCamera {
        affine: [[s, 0.0, 10.0], [0.0, s, -4.0]],
        k: [[300.0, 0.0, cx], [0.0, 300.0, 90.0], [0.0, 0.0, 1.0]],
    };
    // (width, batch, h, w): odd widths, a single cell, non-square grids.
    for &(d, b, h, w) in &[(2usize, 1usize, 1usize, 1usize), (6, 2, 3, 5), (34, 1, 7, 2)] {
        let k = d + 99;
        let wts = ConditionWeights {
            dim: d,
            no_mask_embed: rng.vec(d, -1.0, 1.0),
            conv: rng.vec(d * k, -0.3, 0.3),
            norm_weight: rng.vec(d, 0.5, 1.5),
            norm_bias: rng.vec(d, -0.5, 0.5),
            pe_gaussian: rng.normal(d),
        };
        let n = h * w;
        let feats = rng.vec(b * d * n, -2.0, 2.0);
        let cams: Vec<RayCamera> = (0..b).map(|i| cam(2.0 + i as f32 * 0.37, 120.0 - i as f32 * 9.0)).collect();
        let cond = Conditioner::new(&gpu, wts.clone()).unwrap();
        let tf = Tensor::from_f32(&gpu, &[b, d, h, w], &feats).unwrap();
        let mut batch = Batch::new(&gpu);
        let out = cond.record(&mut batch, &tf, &cams).unwrap();
        batch.submit();
        let mut want = Vec::new();
        for bi in 0..b {
            let f = cpu::add_no_mask(&wts, &feats[bi * d * n..(bi + 1) * d * n], n);
            want.extend(cpu::context(&wts, &f, &condition::ray_fourier(&cams[bi], h, w), n));
        }
        assert_close(&format!("context d{d} b{b} {h}x{w}"), &out.context_map.read_f32().unwrap(), &want, 1e-4, 1e-4);
    }
}

#[test]
fn device_conditioning_refuses_mismatched_inputs() {
    let (_g, gpu) = gpu();
    let wts = ConditionWeights {
        dim: 4,
        no_mask_embed: vec![0.0; 4],
        conv: vec![0.0; 4 * 103],
        norm_weight: vec![1.0; 4],
        norm_bias: vec![0.0; 4],
        pe_gaussian: vec![0.0; 4],
    };
    let cond = Conditioner::new(&gpu, wts).unwrap();
    let ok_cam = RayCamera {
        affine: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        k: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };
    let mut batch = Batch::new(&gpu);
    let wrong_c = Tensor::from_f32(&gpu, &[1, 3, 2, 2], &[0.0; 12]).unwrap();
    let e = cond.record(&mut batch, &wrong_c, &[ok_cam]).err().unwrap().to_string();
    assert!(e.contains("features") && e.contains("3 channels"), "{e}");
    let f = Tensor::from_f32(&gpu, &[1, 4, 2, 2], &[0.0; 16]).unwrap();
    let e = cond.record(&mut batch, &f, &[ok_cam, ok_cam]).err().unwrap().to_string();
    assert!(e.contains("2 ray cameras for a batch of 1"), "{e}");
    let bad = RayCamera { affine: [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]], ..ok_cam };
    let e = cond.record(&mut batch, &f, &[bad]).err().unwrap().to_string();
    assert!(e.contains("crop 0"), "{e}");
    assert!(batch.is_empty());
}
