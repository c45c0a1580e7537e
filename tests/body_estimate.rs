//! `BodyEstimator` glues crop, backbone, conditioning and decoder: its results equal the same
//! chain run stage by stage on the host.

mod common;

use b3d_wgpu::body::{mesh_obj, BodyEstimator, BodyOptions};
use b3d_wgpu::engine::testing::{assert_close, gpu, Fixture};
use b3d_wgpu::model::dinov3::{Dinov3, ForwardOptions, LoadOptions as BackboneOptions};
use b3d_wgpu::model::sam3d::condition::{self, cpu, Branch, ConditionWeights, RayCamera};
use b3d_wgpu::model::sam3d::crop::{self, Intrinsics, RgbImage, BODY_PADDING, CROP_SIZE};
use b3d_wgpu::model::sam3d::decoder::{Decoder, PersonInputs};
use b3d_wgpu::model::sam3d::heads::CropCamera;
use b3d_wgpu::model::sam3d::{LoadOptions, Sam3dWeights};
use common::tiny_sam3d::{checkpoint, FIX};

fn fixture_f32(file: &str, name: &str) -> Vec<f32> {
    Fixture::load(format!("{FIX}{file}")).f32(name)
}

#[test]
fn estimate_glues_crop_backbone_conditioning_and_decoder() {
    let (_g, gpu) = gpu();
    let dir = std::env::temp_dir().join(format!("b3d-body-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = checkpoint(&dir);
    let est = BodyEstimator::load(&gpu, &ckpt, &BodyOptions { decoder_heads: Some(2), ..Default::default() }).unwrap();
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
        let ctx = cpu::context(&cw, &cpu::add_no_mask(&cw, &feats, 1024), &condition::ray_fourier(&cam, 32, 32), 1024);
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
