//! Person-crop pre-processing against crops the upstream transforms made with OpenCV 4.13
//! (`tests/fixtures/sam3d/crop.safetensors`, recorded from facebookresearch/sam-3d-body): geometry, the
//! `getAffineTransform` matrix and the fixed-point `warpAffine` pixels.

use b3d_engine::testing::Fixture;
use b3d_model::sam3d::crop::{self, CropGeometry, RgbImage, CROP_SIZE};

fn load() -> Fixture {
    Fixture::load(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/sam3d/crop.safetensors"))
}

fn geometries(fx: &Fixture) -> Vec<CropGeometry> {
    let boxes = fx.f32("boxes_xyxy");
    let pad = fx.f32("padding");
    (0..3)
        .map(|i| CropGeometry::new(i, boxes[i * 4..i * 4 + 4].try_into().unwrap(), pad[i], CROP_SIZE).unwrap())
        .collect()
}

#[test]
fn geometry_matches_the_upstream_transforms_bit_for_bit() {
    let fx = load();
    let center = fx.f64("bbox_center");
    let padded = fx.f64("bbox_scale_padded");
    let scale = fx.f64("bbox_scale");
    let m64 = fx.f64("affine_trans_f64");
    let m32 = fx.f32("affine_trans_f32");
    for (i, g) in geometries(&fx).iter().enumerate() {
        assert_eq!([g.center[0] as f64, g.center[1] as f64], [center[2 * i], center[2 * i + 1]], "centre {i}");
        assert_eq!(
            [g.scale_padded[0] as f64, g.scale_padded[1] as f64],
            [padded[2 * i], padded[2 * i + 1]],
            "padded scale {i}"
        );
        assert_eq!([g.scale as f64; 2], [scale[2 * i], scale[2 * i + 1]], "square side {i}");
        let got: Vec<f64> = g.affine.iter().flatten().copied().collect();
        // Bitwise, including the -0 and ~1e-16 off-diagonal residues of the LU solve.
        assert_eq!(
            got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            m64[i * 6..i * 6 + 6].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "matrix {i}: {got:?} vs {:?}",
            &m64[i * 6..i * 6 + 6]
        );
        let got32: Vec<f32> = g.affine_f32().iter().flatten().copied().collect();
        assert_eq!(got32, m32[i * 6..i * 6 + 6], "f32 matrix {i}");
    }
}

/// Largest per-channel difference and how many channel values differ at all.
fn compare(got: &[u8], want: &[u8]) -> (u8, usize) {
    assert_eq!(got.len(), want.len());
    got.iter().zip(want).fold((0u8, 0usize), |(m, n), (a, b)| (m.max(a.abs_diff(*b)), n + (a != b) as usize))
}

#[test]
fn warp_reproduces_opencv_4x_fixed_point_bilinear() {
    let fx = load();
    let (h, w) = (fx.shape("image")[0], fx.shape("image")[1]);
    let pixels = fx.u8("image");
    let img = RgbImage::new(w, h, &pixels).unwrap();
    let crops = fx.u8("crops");
    let n = CROP_SIZE * CROP_SIZE * 3;
    let m64 = fx.f64("affine_trans_f64");
    for (i, g) in geometries(&fx).iter().enumerate() {
        let want = &crops[i * n..(i + 1) * n];
        // From the fixture's own matrix, then through the whole crop path from the box.
        let m: [[f64; 3]; 2] =
            [m64[i * 6..i * 6 + 3].try_into().unwrap(), m64[i * 6 + 3..i * 6 + 6].try_into().unwrap()];
        let (worst, count) = compare(&crop::warp_affine_bilinear(&img, &m, CROP_SIZE, CROP_SIZE), want);
        assert!(worst <= 1, "crop {i} from the fixture matrix: {count} values differ, worst by {worst} grey levels");
        let pc = crop::crop_person(&img, i, g.bbox_xyxy, fx.f32("padding")[i], CROP_SIZE).unwrap();
        let (worst, count) = compare(&pc.pixels, want);
        eprintln!("crop {i}: S = {}, {count} of {n} channel values differ, worst {worst}", g.scale);
        assert!(worst <= 1, "crop {i}: {count} values differ, worst by {worst} grey levels");
        // The network input is the same pixels normalised, CHW.
        let hw = CROP_SIZE * CROP_SIZE;
        for &(p, c) in &[(0usize, 0usize), (hw / 2 + 77, 1), (hw - 1, 2)] {
            let v = pc.pixels[p * 3 + c] as f32 / 255.0;
            let expect = (v - crop::IMAGENET_MEAN[c]) / crop::IMAGENET_STD[c];
            assert_eq!(pc.input[c * hw + p], expect, "normalised crop {i} pixel {p} channel {c}");
        }
    }
}

#[test]
fn a_float_bilinear_would_not_pass_so_the_test_can_fail() {
    // Guard: plain float bilinear sampling (what OpenCV 5 does) must differ from the fixture,
    // otherwise the warp test would not be testing the fixed-point path at all.
    let fx = load();
    let pixels = fx.u8("image");
    let img = RgbImage::new(640, 480, &pixels).unwrap();
    let g = &geometries(&fx)[1];
    let crops = fx.u8("crops");
    let want = &crops[CROP_SIZE * CROP_SIZE * 3..2 * CROP_SIZE * CROP_SIZE * 3];
    let s = g.affine[0][0];
    let mut float = vec![0u8; want.len()];
    for y in 0..CROP_SIZE {
        for x in 0..CROP_SIZE {
            let sx = (x as f64 - g.affine[0][2]) / s;
            let sy = (y as f64 - g.affine[1][2]) / g.affine[1][1];
            let (x0, y0) = (sx.floor(), sy.floor());
            let (ax, ay) = (sx - x0, sy - y0);
            for c in 0..3 {
                let tap = |xx: f64, yy: f64| {
                    if xx < 0.0 || yy < 0.0 || xx >= 640.0 || yy >= 480.0 {
                        0.0
                    } else {
                        img.data[((yy as usize) * 640 + xx as usize) * 3 + c] as f64
                    }
                };
                let v = (1.0 - ay) * ((1.0 - ax) * tap(x0, y0) + ax * tap(x0 + 1.0, y0))
                    + ay * ((1.0 - ax) * tap(x0, y0 + 1.0) + ax * tap(x0 + 1.0, y0 + 1.0));
                float[(y * CROP_SIZE + x) * 3 + c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    let (worst, count) = compare(&float, want);
    eprintln!("float bilinear: {count} values differ, worst {worst}");
    assert!(worst > 1, "float bilinear is within 1 grey level of the fixture ({count} values differ)");
}
