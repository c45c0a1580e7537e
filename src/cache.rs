//! `b3d-wgpu cache` (docs/train_data.md): the frozen SAM-3D-Body pass run once per crop and
//! jitter variant, its pose token, MHR pose and Π_M marker targets written as training shards
//! ([`b3d_model::shards`]), so `train` and `em` never re-run the backbone.
//!
//! The augmentation is the paper's colour and box jitter: variant 0 of a crop is the crop as
//! given, variants 1..=K draw brightness, contrast and saturation factors and a box scale and
//! shift from [`JitterRanges`] with an RNG seeded by (seed, crop, variant), so a cache is the
//! same whatever order or batch the crops are processed in.

use std::path::{Path, PathBuf};

use b3d_engine::rng::Rng;
use b3d_model::biomech_head;
use b3d_model::marker_map::MarkerMap;
use b3d_model::sam3d::crop::RgbImage;
use b3d_model::shards::{write_shard, Shard, ShardError, MARKERS};

use crate::body::{BodyEstimator, ImageRequest, PersonEstimate};

/// Half-widths of the jitter draws (uniform in `1 ± x` for the factors, `± x` for the shift).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JitterRanges {
    /// Brightness factor: pixel × (1 ± brightness).
    pub brightness: f32,
    /// Contrast factor about the image's mean grey.
    pub contrast: f32,
    /// Saturation factor about each pixel's grey.
    pub saturation: f32,
    /// Box side factor (about its centre).
    pub box_scale: f32,
    /// Box centre shift, as a fraction of the box side, per axis.
    pub box_shift: f32,
}

impl Default for JitterRanges {
    fn default() -> Self {
        JitterRanges { brightness: 0.2, contrast: 0.2, saturation: 0.2, box_scale: 0.1, box_shift: 0.05 }
    }
}

/// One variant's draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JitterDraw {
    /// Brightness factor.
    pub brightness: f32,
    /// Contrast factor.
    pub contrast: f32,
    /// Saturation factor.
    pub saturation: f32,
    /// Box side factor.
    pub box_scale: f32,
    /// Box centre shift (fractions of the box side, x and y).
    pub box_shift: [f32; 2],
}

impl JitterDraw {
    /// No change (variant 0).
    pub const IDENTITY: JitterDraw =
        JitterDraw { brightness: 1.0, contrast: 1.0, saturation: 1.0, box_scale: 1.0, box_shift: [0.0; 2] };

    /// The draw of `variant` of crop `crop` (variant 0 is [`JitterDraw::IDENTITY`]).
    pub fn new(r: &JitterRanges, seed: u64, crop: usize, variant: usize) -> JitterDraw {
        if variant == 0 {
            return Self::IDENTITY;
        }
        // SplitMix-style mixing of the three numbers, so nearby crops draw unrelated values.
        let key = seed
            ^ (crop as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (variant as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        let mut rng = Rng::new(key);
        let mut f = |x: f32| 1.0 + rng.uniform(-x, x);
        let (brightness, contrast, saturation, box_scale) =
            (f(r.brightness), f(r.contrast), f(r.saturation), f(r.box_scale));
        let box_shift = [rng.uniform(-r.box_shift, r.box_shift), rng.uniform(-r.box_shift, r.box_shift)];
        JitterDraw { brightness, contrast, saturation, box_scale, box_shift }
    }

    /// The colour jitter of an RGB8 buffer (HWC): saturation about each pixel's grey, contrast
    /// about the image's mean grey, then brightness; rounded and clamped to 0..=255.
    pub fn colour(&self, rgb: &[u8]) -> Vec<u8> {
        if *self == Self::IDENTITY {
            return rgb.to_vec();
        }
        let grey = |p: &[u8]| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32;
        let n = (rgb.len() / 3).max(1);
        let mean = rgb.chunks_exact(3).map(grey).sum::<f32>() / n as f32;
        let mut out = Vec::with_capacity(rgb.len());
        for p in rgb.chunks_exact(3) {
            let g = grey(p);
            for &c in p {
                let s = g + self.saturation * (c as f32 - g);
                let v = (mean + self.contrast * (s - mean)) * self.brightness;
                out.push(v.round().clamp(0.0, 255.0) as u8);
            }
        }
        out
    }

    /// The box jitter of an xyxy box (scaled about its centre, then shifted).
    pub fn bbox(&self, b: [f32; 4]) -> [f32; 4] {
        let (cx, cy) = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]));
        let (w, h) = ((b[2] - b[0]) * self.box_scale, (b[3] - b[1]) * self.box_scale);
        let (cx, cy) = (cx + self.box_shift[0] * w, cy + self.box_shift[1] * h);
        [cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h]
    }
}

/// How rows get their subject id (the EM step's shared-subject grouping).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SubjectFrom {
    /// One subject per parent directory of the image (ids by sorted directory).
    Dir,
    /// One subject per image file.
    File,
    /// No grouping: every row is subject −1 (`em` skips such rows).
    None,
}

/// One crop to cache: an image and the person box in it (`None`: the whole image).
#[derive(Debug, Clone, PartialEq)]
pub struct CropSpec {
    /// The image file.
    pub path: PathBuf,
    /// Person box xyxy in image pixels.
    pub bbox: Option<[f32; 4]>,
}

/// Subject ids of `crops` under `mode`: 0, 1, … in sorted order of directory or file.
pub fn subject_ids(crops: &[CropSpec], mode: SubjectFrom) -> Vec<i64> {
    let key = |c: &CropSpec| match mode {
        SubjectFrom::Dir => c.path.parent().map(Path::to_path_buf).unwrap_or_default(),
        SubjectFrom::File | SubjectFrom::None => c.path.clone(),
    };
    let mut keys: Vec<PathBuf> = crops.iter().map(key).collect();
    keys.sort();
    keys.dedup();
    crops
        .iter()
        .map(|c| match mode {
            SubjectFrom::None => -1,
            _ => keys.binary_search(&key(c)).map_or(-1, |i| i as i64),
        })
        .collect()
}

/// Reads a list file: one image per line, optionally followed by a box `x0,y0,x1,y1`; blank
/// lines and `#` comments are skipped; relative paths are relative to the list file.
pub fn read_list(path: &Path) -> Result<Vec<CropSpec>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (file, rest) = match line.rsplit_once(char::is_whitespace) {
            Some((f, b)) if b.split(',').count() == 4 => (f.trim(), Some(b)),
            _ => (line, None),
        };
        let bbox = match rest {
            Some(b) => {
                let v: Result<Vec<f32>, _> = b.split(',').map(|x| x.trim().parse::<f32>()).collect();
                match v {
                    Ok(v) if v.iter().all(|x| x.is_finite()) && v[2] > v[0] && v[3] > v[1] => {
                        Some([v[0], v[1], v[2], v[3]])
                    }
                    _ => {
                        return Err(format!(
                            "{}:{}: box `{b}` is not x0,y0,x1,y1 with x1>x0, y1>y0",
                            path.display(),
                            i + 1
                        ))
                    }
                }
            }
            None => None,
        };
        let p = Path::new(file);
        out.push(CropSpec { path: if p.is_absolute() { p.to_path_buf() } else { base.join(p) }, bbox });
    }
    Ok(out)
}

/// Shards filled row by row and written (`shard-00000.safetensors`, …) every `size` rows.
pub struct ShardSink {
    dir: PathBuf,
    size: usize,
    current: Shard,
    written: Vec<PathBuf>,
    rows: usize,
}

impl ShardSink {
    /// A sink writing into `dir` (which must exist), `size` rows per shard (≥ 1).
    pub fn new(dir: &Path, size: usize, token_width: usize) -> ShardSink {
        ShardSink {
            dir: dir.to_path_buf(),
            size: size.max(1),
            current: Shard::new(token_width),
            written: Vec::new(),
            rows: 0,
        }
    }

    /// Adds one row; writes the shard when it is full.
    pub fn push(
        &mut self,
        token: &[f32],
        pose: &[f32],
        targets: &[f32],
        weight: &[f32],
        subject: i64,
    ) -> Result<(), ShardError> {
        self.current.push(token, pose, targets, weight, subject)?;
        self.rows += 1;
        if self.current.n >= self.size {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the rows not yet written (nothing if none).
    pub fn flush(&mut self) -> Result<(), ShardError> {
        if self.current.n == 0 {
            return Ok(());
        }
        let p = self.dir.join(format!("shard-{:05}.safetensors", self.written.len()));
        write_shard(&p, &self.current)?;
        self.written.push(p);
        self.current = Shard::new(self.current.token_width);
        Ok(())
    }

    /// The shards written so far.
    pub fn written(&self) -> &[PathBuf] {
        &self.written
    }

    /// Rows pushed so far.
    pub fn rows(&self) -> usize {
        self.rows
    }
}

/// One cached row: what a shard stores for a person estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Decoder pose token.
    pub token: Vec<f32>,
    /// MHR pose (136).
    pub pose: Vec<f32>,
    /// Π_M targets, `[102 × 3]` metres in the target frame.
    pub targets: Vec<f32>,
    /// Per-marker weight: 1 (the map's w_k are applied by `train` and `em`, not stored).
    pub weight: Vec<f32>,
}

/// The row of one estimate; `Err` says why it cannot be cached (non-finite output, map error).
pub fn row_of(map: &MarkerMap, e: &PersonEstimate) -> Result<Row, String> {
    let b = &e.body;
    if let Some(i) = b.pose_token.iter().position(|v| !v.is_finite()) {
        return Err(format!("pose token element {i} is {}", b.pose_token[i]));
    }
    let pose = biomech_head::mhr_pose(&b.mhr_model_params).map_err(|e| e.to_string())?;
    if let Some(i) = pose.iter().position(|v| !v.is_finite()) {
        return Err(format!("MHR pose element {i} is {}", pose[i]));
    }
    let t = map.targets(b).map_err(|e| e.to_string())?;
    let targets: Vec<f32> = t.iter().flat_map(|p| p.map(|v| v as f32)).collect();
    if let Some(i) = targets.iter().position(|v| !v.is_finite()) {
        return Err(format!("target {} does not fit in f32", i / 3));
    }
    Ok(Row { token: b.pose_token.clone(), pose: pose.to_vec(), targets, weight: vec![1.0; MARKERS] })
}

/// Runs SAM-3D-Body on the `variants` jittered copies of one decoded image (RGB8, HWC) and
/// returns one row (or the reason it failed) per variant.
pub fn cache_image(
    est: &BodyEstimator,
    map: &MarkerMap,
    rgb: &[u8],
    size: (usize, usize),
    bbox: Option<[f32; 4]>,
    draws: &[JitterDraw],
) -> Result<Vec<Result<Row, String>>, String> {
    let (w, h) = size;
    let whole = [0.0, 0.0, w as f32, h as f32];
    let pixels: Vec<Vec<u8>> = draws.iter().map(|d| d.colour(rgb)).collect();
    let boxes: Vec<[[f32; 4]; 1]> = draws.iter().map(|d| [d.bbox(bbox.unwrap_or(whole))]).collect();
    let mut requests = Vec::with_capacity(draws.len());
    for (px, b) in pixels.iter().zip(&boxes) {
        let image = RgbImage::new(w, h, px).map_err(|e| e.to_string())?;
        requests.push(ImageRequest { image, boxes: b, intrinsics: None });
    }
    let out = est.estimate_many(&requests).map_err(|e| e.to_string())?;
    Ok(out
        .into_iter()
        .map(|mut persons| match persons.pop() {
            Some(Ok(e)) => row_of(map, &e),
            Some(Err(e)) => Err(e.to_string()),
            None => Err("no person estimated".into()),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_deterministic_within_range_and_variant_zero_is_identity() {
        let r = JitterRanges::default();
        assert_eq!(JitterDraw::new(&r, 42, 3, 0), JitterDraw::IDENTITY);
        let a = JitterDraw::new(&r, 42, 3, 1);
        assert_eq!(a, JitterDraw::new(&r, 42, 3, 1));
        assert_ne!(a, JitterDraw::new(&r, 42, 3, 2));
        assert_ne!(a, JitterDraw::new(&r, 43, 3, 1));
        for v in 1..50 {
            let d = JitterDraw::new(&r, 7, v, v);
            assert!((d.brightness - 1.0).abs() <= 0.2 && (d.box_scale - 1.0).abs() <= 0.1, "{d:?}");
            assert!(d.box_shift.iter().all(|s| s.abs() <= 0.05), "{d:?}");
        }
        let px = [10u8, 200, 30, 250, 250, 250];
        assert_eq!(JitterDraw::IDENTITY.colour(&px), px);
        let dark = JitterDraw { brightness: 0.5, ..JitterDraw::IDENTITY }.colour(&px);
        assert_eq!(dark, [5, 100, 15, 125, 125, 125]);
        let b =
            JitterDraw { box_scale: 2.0, box_shift: [0.25, 0.0], ..JitterDraw::IDENTITY }.bbox([0.0, 0.0, 10.0, 20.0]);
        assert_eq!(b, [0.0, -10.0, 20.0, 30.0]);
    }

    #[test]
    fn subjects_follow_directories_or_files() {
        let c = |p: &str| CropSpec { path: PathBuf::from(p), bbox: None };
        let crops = [c("b/1.png"), c("a/2.png"), c("b/3.png")];
        assert_eq!(subject_ids(&crops, SubjectFrom::Dir), [1, 0, 1]);
        assert_eq!(subject_ids(&crops, SubjectFrom::File), [1, 0, 2]);
        assert_eq!(subject_ids(&crops, SubjectFrom::None), [-1, -1, -1]);
    }
}
