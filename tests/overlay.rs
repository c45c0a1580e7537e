//! The `infer` overlay: marks land where the pinhole puts them, in their colours; what cannot be
//! projected is left out without panicking; the rest of the photo is untouched.

use b3d_wgpu::overlay::{draw, project, Layers, Sizes, BONE, KEYPOINT, SITE, TARGET};
use image::{Rgb, RgbImage};

const BG: Rgb<u8> = Rgb([10, 20, 30]);

fn photo(w: u32, h: u32) -> RgbImage {
    RgbImage::from_pixel(w, h, BG)
}

fn changed(a: &RgbImage, b: &RgbImage) -> usize {
    a.pixels().zip(b.pixels()).filter(|(x, y)| x != y).count()
}

#[test]
fn site_at_the_principal_point_lights_the_centre_pixel() {
    let img = photo(64, 48);
    let k = [50.0, 50.0, 32.5, 24.5];
    let layers = Layers { sites: vec![[0.0, 0.0, 2.0]], ..Default::default() };
    let out = draw(&img, k, &layers);
    assert_eq!(out.dimensions(), img.dimensions());
    assert_eq!(*out.get_pixel(32, 24), SITE);
    // The dot is small: far corners keep the photo.
    for (x, y) in [(0, 0), (63, 0), (0, 47), (63, 47), (10, 24), (32, 5)] {
        assert_eq!(*out.get_pixel(x, y), BG, "({x}, {y})");
    }
}

#[test]
fn an_off_centre_site_lands_where_the_pinhole_puts_it() {
    let img = photo(200, 100);
    let k = [80.0, 60.0, 100.0, 50.0];
    // u = 80·0.5/2 + 100 = 120, v = 60·(−0.25)/2 + 50 = 42.5.
    let p = [0.5, -0.25, 2.0];
    assert_eq!(project(k, p), Some([120.0, 42.5]));
    let out = draw(&img, k, &Layers { sites: vec![p], ..Default::default() });
    assert_eq!(*out.get_pixel(120, 42), SITE);
    assert_eq!(*out.get_pixel(100, 50), BG);
}

#[test]
fn a_bone_colours_the_pixels_on_its_line() {
    let img = photo(100, 100);
    let k = [100.0, 100.0, 50.0, 50.0];
    // (−0.3, 0, 1) → (20, 50); (0.3, 0.3, 1) → (80, 80).
    let layers = Layers { bones: vec![([-0.3, 0.0, 1.0], [0.3, 0.3, 1.0])], ..Default::default() };
    let out = draw(&img, k, &layers);
    // Points where the ideal line passes through a pixel exactly.
    for j in 0..4 {
        let (x, y) = (20 + 20 * j, 50 + 10 * j);
        assert_eq!(*out.get_pixel(x, y), BONE, "({x}, {y})");
    }
    // Off the line: above its start and below its end.
    assert_eq!(*out.get_pixel(20, 40), BG);
    assert_eq!(*out.get_pixel(80, 90), BG);
    assert_eq!(*out.get_pixel(5, 5), BG);
}

#[test]
fn a_bone_crossing_behind_the_camera_is_cut_not_mirrored() {
    let img = photo(100, 100);
    let k = [100.0, 100.0, 50.0, 50.0];
    // From the principal point at z = 1 to a point behind the camera on the left: the visible
    // part starts at the centre and heads left (x < 0 in front of the camera).
    let layers = Layers { bones: vec![([0.0, 0.0, 1.0], [-1.0, 0.0, -1.0])], ..Default::default() };
    let out = draw(&img, k, &layers);
    assert_eq!(*out.get_pixel(50, 50), BONE);
    assert_eq!(*out.get_pixel(10, 50), BONE);
    // A mirrored projection of the behind-camera end would land on the right half.
    for x in 55..100 {
        assert_eq!(*out.get_pixel(x, 50), BG, "x = {x}");
    }
}

#[test]
fn target_rings_and_keypoint_crosses_have_their_colours() {
    let img = photo(400, 300);
    let k = [300.0, 300.0, 200.0, 150.0];
    let layers = Layers { targets: vec![[0.0, 0.0, 1.0]], keypoints_2d: vec![[50.5, 60.5]], ..Default::default() };
    let out = draw(&img, k, &layers);
    let s = Sizes::for_image(400, 300);
    // The ring passes through its outer radius and leaves its centre free.
    assert_eq!(*out.get_pixel(200 + s.ring as u32, 150), TARGET);
    assert_eq!(*out.get_pixel(200, 150), BG);
    assert_eq!(*out.get_pixel(50, 60), KEYPOINT);
    assert_eq!(*out.get_pixel(50 + s.cross as u32, 60), KEYPOINT);
    assert_eq!(*out.get_pixel(50 + s.cross as u32, 60 + s.cross as u32), BG);
}

#[test]
fn unprojectable_items_are_skipped_without_panicking() {
    let img = photo(50, 40);
    let k = [40.0, 40.0, 25.0, 20.0];
    let (nan, inf) = (f64::NAN, f64::INFINITY);
    let layers = Layers {
        bones: vec![
            ([0.0, 0.0, -1.0], [0.1, 0.1, -2.0]),
            ([nan, 0.0, 1.0], [0.0, 0.0, 1.0]),
            ([0.0, 0.0, 1.0], [inf, 0.0, 1.0]),
            ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
            ([1e300, 1e300, 1.0], [1e301, -1e300, 1.0]),
            ([-1e300, 5.0, 1.0], [-1e299, 5.0, 1.0]),
        ],
        sites: vec![
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 0.0],
            [nan, 0.0, 1.0],
            [0.0, 0.0, inf],
            [1e300, 0.0, 1.0],
            [-5.0, 0.0, 1.0],
        ],
        targets: vec![[0.0, nan, 1.0], [0.0, 0.0, -3.0], [1e308, 1e308, 1e-300]],
        keypoints_2d: vec![[nan, 1.0], [inf, inf], [-1.0, 5.0], [50.0, 5.0], [1e300, -1e300]],
    };
    let out = draw(&img, k, &layers);
    assert_eq!(out.dimensions(), img.dimensions());
    assert_eq!(changed(&img, &out), 0);
}

#[test]
fn a_huge_bone_across_the_image_is_clipped_and_drawn() {
    let img = photo(60, 60);
    let k = [60.0, 60.0, 30.0, 30.0];
    let layers = Layers { bones: vec![([-1e12, 0.0, 1.0], [1e12, 0.0, 1.0])], ..Default::default() };
    let out = draw(&img, k, &layers);
    for x in 0..60 {
        assert_eq!(*out.get_pixel(x, 30), BONE, "x = {x}");
    }
    assert_eq!(*out.get_pixel(30, 10), BG);
}

#[test]
fn tiny_and_huge_images() {
    let one = photo(1, 1);
    let layers = Layers {
        bones: vec![([-1.0, -1.0, 1.0], [1.0, 1.0, 1.0])],
        sites: vec![[0.0, 0.0, 1.0]],
        targets: vec![[0.0, 0.0, 1.0]],
        keypoints_2d: vec![[0.5, 0.5]],
    };
    let out = draw(&one, [1.0, 1.0, 0.5, 0.5], &layers);
    assert_eq!(out.dimensions(), (1, 1));
    assert_ne!(*out.get_pixel(0, 0), BG);

    // 8000×6000: a handful of long bones and marks, each bounded by the image size.
    let big = photo(8000, 6000);
    let k = [9000.0, 9000.0, 4000.0, 3000.0];
    let bones: Vec<_> = (0..20).map(|i| ([-1e6, i as f64 * 0.01, 1.0], [1e6, -(i as f64) * 0.01, 1.0])).collect();
    let sites: Vec<_> = (0..102).map(|i| [(i as f64 - 51.0) * 0.005, 0.1, 1.0]).collect();
    let layers = Layers { bones, targets: sites.clone(), sites, keypoints_2d: vec![[100.0, 100.0]; 70] };
    let out = draw(&big, k, &layers);
    assert_eq!(out.dimensions(), (8000, 6000));
    assert_eq!(*out.get_pixel(0, 3000), BONE);
    assert_eq!(*out.get_pixel(4000, 3900), SITE);
    assert_eq!(*out.get_pixel(7999, 5999), BG);
}
