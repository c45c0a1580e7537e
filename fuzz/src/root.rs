//! Fuzz entry points for the readers of the root crate and of the files it opens: `.mot`/`.sto`
//! and JSON recordings (`b3d_wgpu::metrics::io`), safetensors weights (`b3d_model::weights`),
//! images (`b3d_wgpu::image_input`), marker maps (`b3d_model::marker_map`) and biomechanical
//! head weights (`b3d_model::biomech_head`). Shared by `fuzz/fuzz_targets/` and
//! `tests/fuzz_regressions.rs` (compiled into both with `#[path]`): keep it free of anything
//! but `b3d_wgpu`, `b3d_model` and `std`.
//!
//! Every function takes the raw input and must return without panicking, whatever it is; an
//! `Err` from the reader is a success.

use std::path::Path;

use b3d_model::weights::WeightsFile;
use b3d_wgpu::metrics::io as recording;

/// The target names this module serves, as the folders under `fuzz/regressions/` spell them.
pub const TARGETS: &[&str] = &["mot", "safetensors", "image", "marker_map", "head", "video"];

/// Runs the entry point of `target` (one of [`TARGETS`]) on `data`; `false` for an unknown name.
pub fn run(target: &str, data: &[u8]) -> bool {
    match target {
        "mot" => mot(data),
        "safetensors" => safetensors(data),
        "image" => image(data),
        "marker_map" => marker_map(data),
        "head" => head(data),
        "video" => video(data),
        _ => return false,
    }
    true
}

/// A `.mot`/`.sto` or JSON recording: the same text through both readers `read_recording`
/// chooses between, then the lookups `eval` makes.
pub fn mot(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    for (file, parse) in
        [("fuzz.mot", recording::parse_mot as fn(&str, &Path) -> _), ("fuzz.json", recording::parse_json)]
    {
        if let Ok(rec) = parse(text, Path::new(file)) {
            for (name, _) in &rec.angles {
                let _ = rec.angle(name);
            }
            for (name, _) in &rec.centres {
                let _ = rec.centre(name);
            }
        }
    }
}

/// A safetensors file: the header, then every tensor's name, shape and values as the loaders
/// read them (`to::<f32>()`, `to::<i64>()`; the one that does not fit the dtype is an `Err`).
pub fn safetensors(data: &[u8]) {
    let Ok(file) = WeightsFile::from_slice(data, "fuzz.safetensors") else { return };
    let _ = file.metadata();
    for name in file.names() {
        let _ = file.shape(name);
        if let Some(t) = file.get(name) {
            let _ = (t.name(), t.dtype(), t.shape(), t.data().len());
            let _ = t.to::<f32>();
            let _ = t.to::<i64>();
        }
    }
}

/// An image file through the image commands' reader (`b3d_wgpu::image_input::decode_rgb8`),
/// with a 16-Mpx limit instead of the default 50 so that decoding stays fast (the checks are the
/// same at any limit).
pub fn image(data: &[u8]) {
    let limits = b3d_wgpu::image_input::ImageLimits { max_pixels: 1 << 24 };
    let _ = b3d_wgpu::image_input::decode_rgb8(data, "fuzz.png", &limits);
}

/// A marker map (`infer --mapping`): the reader, its checks against the released rig's sizes and
/// B3D-99's markers, the writer (whose output must read back), and the gather from a small
/// estimate (indices beyond it are an `Err`, never a panic).
pub fn marker_map(data: &[u8]) {
    use b3d_model::marker_map::MarkerMap;
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(map) = MarkerMap::from_json(text, "fuzz.json") else { return };
    let _ = map.check_rig(18_439, 127, 70);
    let _ = map.check_markers(&b3d_ik::b3d99::B3d99::get().marker_names);
    let again = MarkerMap::from_json(&map.to_json(), "again.json");
    assert!(again.as_ref().is_ok_and(|m| *m == map), "a map that read does not read back: {again:?}");
    let _ = map.targets(&small_body());
}

/// A SAM-3D-Body estimate with 8 vertices, 8 joints and 8 keypoints.
fn small_body() -> b3d_model::sam3d::decoder::BodyOutput {
    let pts = |n: usize| (0..3 * n).map(|i| i as f64 * 0.01).collect::<Vec<f64>>();
    b3d_model::sam3d::decoder::BodyOutput {
        keypoints_3d: pts(8),
        vertices: pts(8),
        joint_coords: pts(8),
        cam_t: [0.0, 0.0, 3.0],
        ..b3d_model::sam3d::decoder::BodyOutput::zeros(8, 8, 8, 0)
    }
}

/// Biomechanical head weights (`infer --head`, `head --weights`): the reader with its metadata
/// and shape checks, then, for a head small enough to run quickly, one CPU forward.
pub fn head(data: &[u8]) {
    use b3d_model::biomech_head::{forward_cpu, HeadWeights, MHR_POSE};
    let Ok(w) = HeadWeights::from_bytes(data, "fuzz.safetensors") else { return };
    let c = w.config();
    if c.token.saturating_mul(c.hidden) <= 1 << 16 {
        let _ = forward_cpu(&w, &vec![0.5; c.token], &[0.1; MHR_POSE], 1);
    }
}

/// A video (`infer clip.mp4`): the demuxer's header, the codec check, then up to three frames
/// through the H.264 decoder, at a 1-Mpx frame limit. The reader opens files, so the input is
/// written to a temporary file of this process first.
pub fn video(data: &[u8]) {
    let path = std::env::temp_dir().join(format!("b3d-fuzz-video-{}.mp4", std::process::id()));
    if std::fs::write(&path, data).is_err() {
        return;
    }
    let limits = b3d_wgpu::image_input::ImageLimits { max_pixels: 1 << 20 };
    if let Ok(mut v) = b3d_wgpu::video::VideoReader::open(&path, &limits) {
        for _ in 0..3 {
            if !matches!(v.next_frame(), Ok(Some(_))) {
                break;
            }
        }
    }
}
