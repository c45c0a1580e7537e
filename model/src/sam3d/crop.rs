//! Person-crop pre-processing as SAM-3D-Body's data pipeline does it (docs/architecture.md#data-flow):
//! box → centre and square side S, the affine matrix `cv2.getAffineTransform` returns for
//! the three reference points, OpenCV 4.x `warpAffine(INTER_LINEAR)` with its fixed-point
//! arithmetic, ImageNet normalisation, default intrinsics and the CLIFF condition vector.
//!
//! The warp is integer arithmetic on purpose: OpenCV 4.x quantises the source coordinate to
//! 1/32 pixel (10-bit fixed-point matrix products, 5-bit fractions) and the bilinear weights to
//! 15 bits, and the network was trained on crops made that way. A float bilinear differs by up to
//! 4 grey levels on many pixels (what OpenCV 5 does).

use thiserror::Error;

/// Side of the square network input.
pub const CROP_SIZE: usize = 512;
/// Box padding of body crops (`GetBBoxCenterScale(padding=1.25)`).
pub const BODY_PADDING: f32 = 1.25;
/// Box padding of hand crops.
pub const HAND_PADDING: f32 = 0.9;
/// Width/height ratio the box is first widened or heightened to (`TopdownAffine`).
pub const ASPECT_RATIO: f32 = 0.75;
/// ImageNet mean and std (RGB) the crop is normalised with, shared with the backbone.
pub use crate::dinov3::{IMAGENET_MEAN, IMAGENET_STD};

/// Fraction bits of the source coordinate (OpenCV `INTER_BITS`).
const INTER_BITS: u32 = 5;
/// Fixed-point bits of the matrix products (OpenCV `AB_BITS = max(10, INTER_BITS)`).
const AB_BITS: u32 = 10;
/// Fixed-point bits of the bilinear weights (OpenCV `INTER_REMAP_COEF_BITS`).
const COEF_BITS: u32 = 15;
const TAB: i64 = 1 << INTER_BITS;

/// Why a crop could not be made.
#[derive(Debug, Error, PartialEq)]
pub enum CropError {
    /// The pixel buffer does not hold `width × height × 3` bytes.
    #[error("image buffer has {got} bytes, expected {width}x{height}x3 = {expected}")]
    ImageSize {
        /// Declared width.
        width: usize,
        /// Declared height.
        height: usize,
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        expected: usize,
    },
    /// The image has no pixels.
    #[error("image is empty ({width}x{height})")]
    EmptyImage {
        /// Declared width.
        width: usize,
        /// Declared height.
        height: usize,
    },
    /// A box coordinate is not finite, or the box has no area.
    #[error("person box {index} {xyxy:?} is invalid: {why}")]
    BadBox {
        /// Which box.
        index: usize,
        /// The box as given (x0, y0, x1, y1).
        xyxy: [f32; 4],
        /// What is wrong.
        why: &'static str,
    },
    /// The padding factor is not a positive finite number.
    #[error("crop padding {0} must be a positive finite number")]
    BadPadding(f32),
    /// The intrinsics are unusable.
    #[error("camera intrinsics {k:?} are invalid: {why}")]
    BadIntrinsics {
        /// The 3x3 matrix as given.
        k: [[f32; 3]; 3],
        /// What is wrong.
        why: &'static str,
    },
    /// The three reference points are collinear (cannot happen for a box with area).
    #[error("affine transform is singular for points {src:?} -> {dst:?}")]
    Singular {
        /// Source points.
        src: [[f32; 2]; 3],
        /// Destination points.
        dst: [[f32; 2]; 3],
    },
}

/// An 8-bit RGB image, rows top to bottom, channels interleaved (HWC).
#[derive(Clone, Copy, Debug)]
pub struct RgbImage<'a> {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height × width × 3` bytes.
    pub data: &'a [u8],
}

impl<'a> RgbImage<'a> {
    /// Wrap a pixel buffer, checking its length.
    pub fn new(width: usize, height: usize, data: &'a [u8]) -> Result<Self, CropError> {
        if width == 0 || height == 0 {
            return Err(CropError::EmptyImage { width, height });
        }
        let expected = width * height * 3;
        if data.len() != expected {
            return Err(CropError::ImageSize { width, height, got: data.len(), expected });
        }
        Ok(RgbImage { width, height, data })
    }
}

/// Pinhole intrinsics `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` in full-image pixels (f32, as
/// the network receives them).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// The 3x3 matrix, row-major.
    pub k: [[f32; 3]; 3],
}

impl Intrinsics {
    /// The reference's default when no K is given: focal = image diagonal (fx = fy), principal
    /// point at the image centre (`prepare_batch`).
    pub fn default_for(width: usize, height: usize) -> Intrinsics {
        let (w, h) = (width as f64, height as f64);
        let f = (w * w + h * h).sqrt() as f32;
        Intrinsics { k: [[f, 0.0, (w / 2.0) as f32], [0.0, f, (h / 2.0) as f32], [0.0, 0.0, 1.0]] }
    }

    /// A user-given K, checked: finite, positive focal lengths.
    pub fn from_matrix(k: [[f32; 3]; 3]) -> Result<Intrinsics, CropError> {
        if k.iter().flatten().any(|v| !v.is_finite()) {
            return Err(CropError::BadIntrinsics { k, why: "an entry is not finite" });
        }
        if k[0][0] <= 0.0 || k[1][1] <= 0.0 {
            return Err(CropError::BadIntrinsics { k, why: "fx and fy must be positive" });
        }
        Ok(Intrinsics { k })
    }

    /// Focal length the network uses (`K[0,0]`).
    pub fn focal(&self) -> f32 {
        self.k[0][0]
    }
}

/// Where one crop sits in the full image: what the network receives as crop metadata.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropGeometry {
    /// The person box as given, (x0, y0, x1, y1).
    pub bbox_xyxy: [f32; 4],
    /// Box centre (f32, as upstream computes it).
    pub center: [f32; 2],
    /// Box (w, h) times the padding, before the aspect-ratio fixes.
    pub scale_padded: [f32; 2],
    /// Side S of the square crop window in full-image pixels.
    pub scale: f32,
    /// Output side in pixels (512 for the network).
    pub size: usize,
    /// The 2x3 full-image → crop matrix exactly as handed to the warp (f64).
    pub affine: [[f64; 3]; 2],
}

impl CropGeometry {
    /// `GetBBoxCenterScale(padding)` + `TopdownAffine(size, aspect 0.75)` for one box.
    pub fn new(index: usize, bbox_xyxy: [f32; 4], padding: f32, size: usize) -> Result<CropGeometry, CropError> {
        if !(padding.is_finite() && padding > 0.0) {
            return Err(CropError::BadPadding(padding));
        }
        let bad = |why| CropError::BadBox { index, xyxy: bbox_xyxy, why };
        if bbox_xyxy.iter().any(|v| !v.is_finite()) {
            return Err(bad("a coordinate is not finite"));
        }
        let [x0, y0, x1, y1] = bbox_xyxy;
        if x1 <= x0 || y1 <= y0 {
            return Err(bad("x1 must exceed x0 and y1 must exceed y0"));
        }
        let center = [(x0 + x1) * 0.5, (y0 + y1) * 0.5];
        let scale_padded = [(x1 - x0) * padding, (y1 - y0) * padding];
        // Second fix: to the output's own ratio, 1 for the square crop.
        let fixed = fix_aspect_ratio(fix_aspect_ratio(scale_padded, ASPECT_RATIO), 1.0);
        let scale = fixed[0];
        if !(scale.is_finite() && scale > 0.0) {
            return Err(bad("the padded square side is not a positive finite number"));
        }
        let affine = warp_matrix(center, scale, size)?;
        Ok(CropGeometry { bbox_xyxy, center, scale_padded, scale, size, affine })
    }

    /// The matrix rounded to f32 (the network's `affine_trans`).
    pub fn affine_f32(&self) -> [[f32; 3]; 2] {
        self.affine.map(|row| row.map(|v| v as f32))
    }

    /// Map a crop-pixel position back to full-image pixels (inverse of the isotropic part, as
    /// upstream's `_get_hand_box` and the ray map do).
    pub fn crop_to_image(&self, p: [f32; 2]) -> [f32; 2] {
        let m = self.affine_f32();
        [(p[0] - m[0][2]) / m[0][0], (p[1] - m[1][2]) / m[1][1]]
    }
}

/// Widen or heighten `(w, h)` to the ratio w/h = `aspect` (mmpose's `fix_aspect_ratio`, f32).
pub fn fix_aspect_ratio(scale: [f32; 2], aspect: f32) -> [f32; 2] {
    let [w, h] = scale;
    if w > h * aspect {
        [w, w / aspect]
    } else {
        [h * aspect, h]
    }
}

/// The crop matrix for centre c and square side S, built the way `get_warp_matrix` does: three
/// f32 reference points (centre, top-middle and a third point perpendicular to them) mapped to
/// their crop positions and solved by [`affine_from_points`]. The result is only nearly
/// `[[s, 0, size/2 − s·cx], [0, s, size/2 − s·cy]]`; the warp sees the solved values.
pub fn warp_matrix(center: [f32; 2], scale: f32, size: usize) -> Result<[[f64; 3]; 2], CropError> {
    let half_side = scale * -0.5;
    let p0 = center;
    // `center + src_dir` is computed in f64 (src_dir is a float64 array) and stored as f32.
    let p1 = [(center[0] as f64 + 0.0) as f32, (center[1] as f64 + half_side as f64) as f32];
    let p2 = third_point(p0, p1);
    let half = size as f32 * 0.5;
    let d0 = [half, half];
    // The top-middle of the output: centre + (0, −size/2).
    let d1 = [half, 0.0];
    let d2 = third_point(d0, d1);
    affine_from_points([p0, p1, p2], [d0, d1, d2])
}

/// `b + rot90(a − b)` in f32 (mmpose's `_get_3rd_point`).
fn third_point(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    let d = [a[0] - b[0], a[1] - b[1]];
    [b[0] - d[1], b[1] + d[0]]
}

/// The affine map taking `src[i]` to `dst[i]`, solved as `cv2.getAffineTransform` does: the 6x6
/// system in f64 by Gaussian elimination with partial pivoting, so the tiny off-diagonal and
/// anisotropy residues (~1e-16, ~1e-8) match the reference bit for bit.
#[allow(clippy::needless_range_loop)] // indices mirror the elimination's row/column algebra
pub fn affine_from_points(src: [[f32; 2]; 3], dst: [[f32; 2]; 3]) -> Result<[[f64; 3]; 2], CropError> {
    let mut a = [[0.0f64; 6]; 6];
    let mut b = [0.0f64; 6];
    for i in 0..3 {
        let (x, y) = (src[i][0] as f64, src[i][1] as f64);
        a[2 * i][..3].copy_from_slice(&[x, y, 1.0]);
        a[2 * i + 1][3..].copy_from_slice(&[x, y, 1.0]);
        b[2 * i] = dst[i][0] as f64;
        b[2 * i + 1] = dst[i][1] as f64;
    }
    for i in 0..6 {
        let mut k = i;
        for j in i + 1..6 {
            if a[j][i].abs() > a[k][i].abs() {
                k = j;
            }
        }
        if a[k][i].abs() < f64::EPSILON * 10.0 {
            return Err(CropError::Singular { src, dst });
        }
        if k != i {
            a.swap(i, k);
            b.swap(i, k);
        }
        let d = -1.0 / a[i][i];
        for j in i + 1..6 {
            let alpha = a[j][i] * d;
            for c in i + 1..6 {
                a[j][c] += alpha * a[i][c];
            }
            b[j] += alpha * b[i];
        }
    }
    for i in (0..6).rev() {
        let mut s = b[i];
        for c in i + 1..6 {
            s -= a[i][c] * b[c];
        }
        b[i] = s / a[i][i];
    }
    Ok([[b[0], b[1], b[2]], [b[3], b[4], b[5]]])
}

/// `cv2.warpAffine(img, m, (out_w, out_h), flags=INTER_LINEAR)` with a constant-0 border, as
/// OpenCV 4.x computes it: `m` maps source to destination; each destination pixel (x, y) (integer,
/// no half-pixel shift) reads the source at `m⁻¹(x, y)` quantised to 1/32 pixel, bilinear with
/// 15-bit weights, rounded to u8. Taps outside the image count as 0. Returns HWC RGB bytes.
pub fn warp_affine_bilinear(img: &RgbImage, m: &[[f64; 3]; 2], out_w: usize, out_h: usize) -> Vec<u8> {
    // OpenCV inverts the forward matrix itself, in this order.
    let [[m0, m1, m2], [m3, m4, m5]] = *m;
    let det = m0 * m4 - m1 * m3;
    let det = if det != 0.0 { 1.0 / det } else { 0.0 };
    let (i0, i1, i3, i4) = (m4 * det, m1 * -det, m3 * -det, m0 * det);
    let i2 = -i0 * m2 - i1 * m5;
    let i5 = -i3 * m2 - i4 * m5;

    let ab_scale = (1i64 << AB_BITS) as f64;
    let round_delta = (1i64 << AB_BITS) / TAB / 2;
    let adelta: Vec<i64> = (0..out_w).map(|x| saturate_i32(i0 * x as f64 * ab_scale)).collect();
    let bdelta: Vec<i64> = (0..out_w).map(|x| saturate_i32(i3 * x as f64 * ab_scale)).collect();
    let (sw, sh) = (img.width as i64, img.height as i64);
    let mut out = vec![0u8; out_w * out_h * 3];
    for y in 0..out_h {
        let x0 = saturate_i32((i1 * y as f64 + i2) * ab_scale) + round_delta;
        let y0 = saturate_i32((i4 * y as f64 + i5) * ab_scale) + round_delta;
        for x in 0..out_w {
            let xf = (x0 + adelta[x]) >> (AB_BITS - INTER_BITS);
            let yf = (y0 + bdelta[x]) >> (AB_BITS - INTER_BITS);
            // The remap table stores the integer part as i16.
            let sx = (xf >> INTER_BITS).clamp(i16::MIN as i64, i16::MAX as i64);
            let sy = (yf >> INTER_BITS).clamp(i16::MIN as i64, i16::MAX as i64);
            let (fx, fy) = (xf & (TAB - 1), yf & (TAB - 1));
            let dst = &mut out[(y * out_w + x) * 3..][..3];
            if sx >= sw || sx + 1 < 0 || sy >= sh || sy + 1 < 0 {
                continue;
            }
            // 1/32-step linear weights multiplied out are exact in 15 bits, so OpenCV's table
            // needs no sum correction: w = (32 − f or f) products × 32.
            let scale = (1i64 << COEF_BITS) / (TAB * TAB);
            let w =
                [(TAB - fy) * (TAB - fx) * scale, (TAB - fy) * fx * scale, fy * (TAB - fx) * scale, fy * fx * scale];
            let taps = [(sx, sy), (sx + 1, sy), (sx, sy + 1), (sx + 1, sy + 1)];
            let mut acc = [0i64; 3];
            for (&(tx, ty), &wt) in taps.iter().zip(&w) {
                if tx >= 0 && tx < sw && ty >= 0 && ty < sh {
                    let px = &img.data[((ty * sw + tx) * 3) as usize..][..3];
                    for c in 0..3 {
                        acc[c] += px[c] as i64 * wt;
                    }
                }
            }
            for c in 0..3 {
                dst[c] = ((acc[c] + (1 << (COEF_BITS - 1))) >> COEF_BITS).clamp(0, 255) as u8;
            }
        }
    }
    out
}

/// `saturate_cast<int>(double)`: round half to even, clamp to the i32 range.
fn saturate_i32(v: f64) -> i64 {
    if v.is_nan() {
        return 0;
    }
    v.round_ties_even().clamp(i32::MIN as f64, i32::MAX as f64) as i64
}

/// HWC RGB bytes → CHW f32 `(v/255 − mean)/std` (ToTensor then the model's normalisation).
pub fn normalize_imagenet(pixels: &[u8], width: usize, height: usize) -> Vec<f32> {
    let hw = width * height;
    let mut out = vec![0.0f32; 3 * hw];
    for (i, px) in pixels.chunks_exact(3).take(hw).enumerate() {
        for c in 0..3 {
            out[c * hw + i] = (px[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

/// CLIFF condition `((cx − K02)/f, (cy − K12)/f, S/f)` with f = K00, all in full-image pixels.
pub fn cliff_condition(geometry: &CropGeometry, k: &Intrinsics) -> [f32; 3] {
    let f = k.focal();
    [(geometry.center[0] - k.k[0][2]) / f, (geometry.center[1] - k.k[1][2]) / f, geometry.scale / f]
}

/// One person, ready for the backbone.
#[derive(Clone, Debug)]
pub struct PersonCrop {
    /// Crop placement.
    pub geometry: CropGeometry,
    /// The warped crop, HWC RGB bytes (`size × size × 3`).
    pub pixels: Vec<u8>,
    /// The normalised network input, CHW f32 (`3 × size × size`).
    pub input: Vec<f32>,
}

/// Crop, warp and normalise person box `index` of `img` (body: `padding` = [`BODY_PADDING`]).
pub fn crop_person(
    img: &RgbImage,
    index: usize,
    bbox_xyxy: [f32; 4],
    padding: f32,
    size: usize,
) -> Result<PersonCrop, CropError> {
    let geometry = CropGeometry::new(index, bbox_xyxy, padding, size)?;
    let pixels = warp_affine_bilinear(img, &geometry.affine, size, size);
    let input = normalize_imagenet(&pixels, size, size);
    Ok(PersonCrop { geometry, pixels, input })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_side_follows_the_wider_of_h_and_w_over_three_quarters() {
        // Tall box: S = 1.25·h; wide box: S = 1.25·w/0.75.
        let tall = CropGeometry::new(0, [0.0, 0.0, 30.0, 100.0], 1.25, 512).unwrap();
        assert_eq!(tall.scale, 125.0);
        let wide = CropGeometry::new(0, [0.0, 0.0, 90.0, 60.0], 1.25, 512).unwrap();
        assert!((wide.scale - 150.0).abs() < 1e-4, "{}", wide.scale);
    }

    #[test]
    fn matrix_is_the_isotropic_scale_and_translate() {
        let g = CropGeometry::new(0, [100.0, 60.0, 260.0, 460.0], 1.25, 512).unwrap();
        let s = 512.0 / g.scale as f64;
        let want = [[s, 0.0, 256.0 - s * 180.0], [0.0, s, 256.0 - s * 260.0]];
        for r in 0..2 {
            for c in 0..3 {
                assert!((g.affine[r][c] - want[r][c]).abs() < 1e-5, "{:?} vs {want:?}", g.affine);
            }
        }
    }

    #[test]
    fn identity_warp_copies_and_a_shift_reads_black_outside() {
        let data: Vec<u8> = (0..5 * 4 * 3).map(|v| (v * 7 % 256) as u8).collect();
        let img = RgbImage::new(5, 4, &data).unwrap();
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert_eq!(warp_affine_bilinear(&img, &id, 5, 4), data);
        // Destination x = source x + 2: the first two columns have no source.
        let shifted = warp_affine_bilinear(&img, &[[1.0, 0.0, 2.0], [0.0, 1.0, 0.0]], 5, 4);
        for y in 0..4 {
            assert_eq!(&shifted[(y * 5) * 3..(y * 5 + 2) * 3], &[0u8; 6]);
            assert_eq!(&shifted[(y * 5 + 2) * 3..(y * 5 + 5) * 3], &data[(y * 5) * 3..(y * 5 + 3) * 3]);
        }
    }

    #[test]
    fn half_pixel_shift_averages_neighbours_with_opencv_rounding() {
        // One row 0, 1, 0: a 0.5-pixel shift gives (0+1)/2 = 0.5 → rounds to 1 (round half up).
        let data = [0u8, 0, 0, 1, 1, 1, 0, 0, 0];
        let img = RgbImage::new(3, 1, &data).unwrap();
        let out = warp_affine_bilinear(&img, &[[1.0, 0.0, -0.5], [0.0, 1.0, 0.0]], 3, 1);
        assert_eq!(out, vec![1, 1, 1, 1, 1, 1, 0, 0, 0]);
    }

    #[test]
    fn bad_inputs_are_refused_with_what_is_wrong() {
        assert!(matches!(RgbImage::new(2, 2, &[0; 11]), Err(CropError::ImageSize { expected: 12, .. })));
        assert!(matches!(RgbImage::new(0, 2, &[]), Err(CropError::EmptyImage { .. })));
        let e = CropGeometry::new(3, [10.0, 0.0, 5.0, 20.0], 1.25, 512).unwrap_err();
        assert!(e.to_string().contains("box 3") && e.to_string().contains("x1 must exceed x0"), "{e}");
        let e = CropGeometry::new(0, [f32::NAN, 0.0, 5.0, 20.0], 1.25, 512).unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
        assert_eq!(CropGeometry::new(0, [0.0, 0.0, 5.0, 20.0], 0.0, 512).unwrap_err(), CropError::BadPadding(0.0));
        let e = Intrinsics::from_matrix([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]).unwrap_err();
        assert!(e.to_string().contains("positive"), "{e}");
    }

    #[test]
    fn default_intrinsics_use_the_diagonal_and_the_centre() {
        let k = Intrinsics::default_for(640, 480);
        assert_eq!(k.k, [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]]);
    }
}
