//! The `infer` overlay: the input photo with the fitted B3D-99 skeleton, its marker sites, their
//! MHR targets and the MHR 2-D keypoints drawn on top.
//!
//! 3-D points are in the camera frame (x right, y down, z forward, metres;
//! docs/conventions.md#camera-frame-sam-3d-body-and-mhr) and are projected with the pinhole
//! `u = fx·x/z + cx`, `v = fy·y/z + cy`. Anything non-finite, behind the near plane or outside the
//! image is left out rather than drawn, and every line is clipped to the image before it is
//! rasterised, so the cost is bounded by the image size, never by the coordinates.

use image::{Rgb, RgbImage};

use crate::metrics::plot::{line, put};

/// Colour of the skeleton's bones.
pub const BONE: Rgb<u8> = Rgb([255, 214, 10]);
/// Colour of the fitted marker sites (filled dots).
pub const SITE: Rgb<u8> = Rgb([0, 190, 255]);
/// Colour of the MHR targets (rings), so a dot off its ring shows the residual.
pub const TARGET: Rgb<u8> = Rgb([255, 60, 160]);
/// Colour of the MHR 2-D keypoints (crosses).
pub const KEYPOINT: Rgb<u8> = Rgb([60, 230, 60]);

/// Points closer to the camera plane than this (metres) are not projected: a segment crossing
/// it is cut there, so a bone reaching behind the camera is drawn up to the cut, not mirrored.
pub const NEAR: f64 = 1e-3;

/// What to draw; 3-D points in the camera frame (metres), 2-D points in image pixels.
#[derive(Debug, Clone, Default)]
pub struct Layers {
    /// Skeleton segments (parent joint, child joint).
    pub bones: Vec<([f64; 3], [f64; 3])>,
    /// Fitted marker sites.
    pub sites: Vec<[f64; 3]>,
    /// The MHR targets of the sites.
    pub targets: Vec<[f64; 3]>,
    /// MHR 2-D keypoints in full-image pixels.
    pub keypoints_2d: Vec<[f64; 2]>,
}

/// Mark sizes in pixels for one image, scaled with its diagonal (a 640×480 photo gets 2-px bones).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sizes {
    /// Bone width.
    pub line: i64,
    /// Radius of a site dot.
    pub dot: i64,
    /// Outer radius of a target ring.
    pub ring: i64,
    /// Half the arm length of a keypoint cross.
    pub cross: i64,
}

impl Sizes {
    /// The sizes for a `width × height` image (each at least 1 px).
    pub fn for_image(width: u32, height: u32) -> Self {
        let unit = (width as f64).hypot(height as f64) / 400.0;
        let px = |k: f64| ((k * unit).round() as i64).max(1);
        Self { line: px(1.0), dot: px(1.5), ring: px(2.5).max(2), cross: px(2.5) }
    }
}

/// The image with the layers drawn over it (same size; pixels away from every mark unchanged).
/// `k` is `[fx, fy, cx, cy]` in pixels.
pub fn draw(image: &RgbImage, k: [f64; 4], layers: &Layers) -> RgbImage {
    let mut img = image.clone();
    let s = Sizes::for_image(img.width(), img.height());
    for &(a, b) in &layers.bones {
        if let Some((p, q)) = project_segment(k, a, b) {
            thick_line(&mut img, p, q, s.line, BONE);
        }
    }
    for &t in &layers.targets {
        if let Some(p) = project(k, t).and_then(|p| pixel_in(&img, p)) {
            ring(&mut img, p, s.ring, RING_STROKE.min(s.ring), TARGET);
        }
    }
    for &m in &layers.sites {
        if let Some(p) = project(k, m).and_then(|p| pixel_in(&img, p)) {
            disc(&mut img, p, s.dot, SITE);
        }
    }
    for &kp in &layers.keypoints_2d {
        if let Some((x, y)) = pixel_in(&img, kp) {
            line(&mut img, (x - s.cross, y), (x + s.cross, y), KEYPOINT);
            line(&mut img, (x, y - s.cross), (x, y + s.cross), KEYPOINT);
        }
    }
    img
}

/// Ring stroke width in pixels (thin, so the site dot inside stays visible).
const RING_STROKE: i64 = 1;

/// Pinhole projection of a camera-frame point; `None` behind the near plane or non-finite.
pub fn project(k: [f64; 4], p: [f64; 3]) -> Option<[f64; 2]> {
    if !p.iter().all(|v| v.is_finite()) || p[2] < NEAR {
        return None;
    }
    let uv = [k[0] * p[0] / p[2] + k[2], k[1] * p[1] / p[2] + k[3]];
    uv.iter().all(|v| v.is_finite()).then_some(uv)
}

/// The integer pixel of an image point, if it lies inside the image.
fn pixel_in(img: &RgbImage, p: [f64; 2]) -> Option<(i64, i64)> {
    let (x, y) = (p[0].floor(), p[1].floor());
    (x >= 0.0 && y >= 0.0 && x < img.width() as f64 && y < img.height() as f64).then_some((x as i64, y as i64))
}

/// A 3-D segment cut at the near plane and projected.
fn project_segment(k: [f64; 4], a: [f64; 3], b: [f64; 3]) -> Option<([f64; 2], [f64; 2])> {
    if !a.iter().chain(&b).all(|v| v.is_finite()) {
        return None;
    }
    let cut = |inside: [f64; 3], outside: [f64; 3]| {
        let t = (NEAR - inside[2]) / (outside[2] - inside[2]);
        let mut p = [0.0; 3];
        for c in 0..3 {
            p[c] = inside[c] + t * (outside[c] - inside[c]);
        }
        // Exactly on the plane, whatever the rounding of t.
        p[2] = NEAR;
        p
    };
    let (a, b) = match (a[2] >= NEAR, b[2] >= NEAR) {
        (true, true) => (a, b),
        (true, false) => (a, cut(a, b)),
        (false, true) => (cut(b, a), b),
        (false, false) => return None,
    };
    Some((project(k, a)?, project(k, b)?))
}

/// Liang–Barsky: the part of segment p→q inside `[lo, hi]²` (per axis), or `None`.
fn clip(p: [f64; 2], q: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> Option<([f64; 2], [f64; 2])> {
    let d = [q[0] - p[0], q[1] - p[1]];
    if !d.iter().all(|v| v.is_finite()) {
        return None;
    }
    // Each side is `den·t ≤ num`: den < 0 bounds t from below, den > 0 from above. The side that
    // set a bound is remembered so that coordinate can be set exactly: with ends far outside,
    // p + t·d alone loses the box to rounding (|p| = 1e12 leaves no pixel precision).
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let mut snap0: Option<(usize, f64)> = None;
    let mut snap1: Option<(usize, f64)> = None;
    for c in 0..2 {
        for (num, den, bound) in [(p[c] - lo[c], -d[c], lo[c]), (hi[c] - p[c], d[c], hi[c])] {
            if den == 0.0 {
                if num < 0.0 {
                    return None;
                }
            } else {
                let t = num / den;
                if den < 0.0 && t > t0 {
                    (t0, snap0) = (t, Some((c, bound)));
                } else if den > 0.0 && t < t1 {
                    (t1, snap1) = (t, Some((c, bound)));
                }
            }
        }
    }
    if t0 > t1 {
        return None;
    }
    // Interpolate from the nearer end, then put the clipped coordinate on its side exactly.
    let mut a = [p[0] + t0 * d[0], p[1] + t0 * d[1]];
    let mut b = [q[0] - (1.0 - t1) * d[0], q[1] - (1.0 - t1) * d[1]];
    if let Some((c, v)) = snap0 {
        a[c] = v;
    }
    if let Some((c, v)) = snap1 {
        b[c] = v;
    }
    Some((a, b))
}

/// A `width`-pixel line, clipped to the image (with a margin for its width) before rasterising.
fn thick_line(img: &mut RgbImage, p: [f64; 2], q: [f64; 2], width: i64, c: Rgb<u8>) {
    let m = width as f64;
    let lo = [-m, -m];
    let hi = [img.width() as f64 + m, img.height() as f64 + m];
    let Some((p, q)) = clip(p, q, lo, hi) else { return };
    let (x0, y0, x1, y1) = (p[0].floor() as i64, p[1].floor() as i64, q[0].floor() as i64, q[1].floor() as i64);
    // Copies shifted across the line's minor axis give it its width in O(length · width).
    let steep = (y1 - y0).abs() > (x1 - x0).abs();
    let first = -(width - 1) / 2;
    for o in first..first + width {
        let (dx, dy) = if steep { (o, 0) } else { (0, o) };
        line(img, (x0 + dx, y0 + dy), (x1 + dx, y1 + dy), c);
    }
}

/// A filled disc of radius `r` around `(x, y)`.
fn disc(img: &mut RgbImage, (x, y): (i64, i64), r: i64, c: Rgb<u8>) {
    for dy in -r..=r {
        for dx in -r..=r {
            if dx * dx + dy * dy <= r * r + r / 2 {
                put(img, x + dx, y + dy, c);
            }
        }
    }
}

/// A ring of outer radius `r` and stroke `w` around `(x, y)`.
fn ring(img: &mut RgbImage, (x, y): (i64, i64), r: i64, w: i64, c: Rgb<u8>) {
    let outer = r * r + r / 2;
    let inner = (r - w).max(0);
    let inner = inner * inner + inner / 2;
    for dy in -r..=r {
        for dx in -r..=r {
            let d = dx * dx + dy * dy;
            if d <= outer && d > inner {
                put(img, x + dx, y + dy, c);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_keeps_inside_and_cuts_crossing_segments() {
        let (lo, hi) = ([0.0, 0.0], [10.0, 10.0]);
        assert_eq!(clip([1.0, 1.0], [9.0, 9.0], lo, hi), Some(([1.0, 1.0], [9.0, 9.0])));
        assert_eq!(clip([-10.0, 5.0], [20.0, 5.0], lo, hi), Some(([0.0, 5.0], [10.0, 5.0])));
        assert_eq!(clip([-5.0, -5.0], [-1.0, 20.0], lo, hi), None);
        assert_eq!(clip([5.0, 5.0], [5.0, 5.0], lo, hi), Some(([5.0, 5.0], [5.0, 5.0])));
        let (a, b) = clip([-1e300, 5.0], [1e300, 5.0], lo, hi).unwrap();
        assert_eq!((a, b), ([0.0, 5.0], [10.0, 5.0]));
    }

    #[test]
    fn near_plane_cut_lands_on_the_plane() {
        let k = [100.0, 100.0, 50.0, 50.0];
        let (p, q) = project_segment(k, [0.0, 0.0, 1.0], [1.0, 0.0, -1.0]).unwrap();
        assert_eq!(p, [50.0, 50.0]);
        // Cut at z = NEAR, half-way in x: u = fx·0.4995/NEAR + cx.
        let x = 0.5 * (1.0 - NEAR);
        assert!((q[0] - (100.0 * x / NEAR + 50.0)).abs() < 1e-6, "{q:?}");
        assert!(project_segment(k, [0.0, 0.0, -1.0], [1.0, 0.0, -2.0]).is_none());
    }

    #[test]
    fn sizes_have_a_floor_of_one_pixel() {
        let s = Sizes::for_image(1, 1);
        assert!(s.line >= 1 && s.dot >= 1 && s.ring >= 1 && s.cross >= 1);
        assert_eq!(Sizes::for_image(640, 480).line, 2);
        assert!(Sizes::for_image(8000, 6000).line > 10);
    }
}
