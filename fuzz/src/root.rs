//! Fuzz entry points for the readers of the root crate and of the files it opens: `.mot`/`.sto`
//! and JSON recordings (`b3d_wgpu::metrics::io`), safetensors weights (`b3d_model::weights`)
//! and images. Shared by `fuzz/fuzz_targets/` and `tests/fuzz_regressions.rs` (compiled into
//! both with `#[path]`): keep it free of anything but `b3d_wgpu`, `b3d_model`, `image` and `std`.
//!
//! Every function takes the raw input and must return without panicking, whatever it is; an
//! `Err` from the reader is a success.

use std::io::Cursor;
use std::path::Path;

use b3d_model::weights::WeightsFile;
use b3d_wgpu::metrics::io as recording;

/// The target names this module serves, as the folders under `fuzz/regressions/` spell them.
pub const TARGETS: &[&str] = &["mot", "safetensors", "image"];

/// Runs the entry point of `target` (one of [`TARGETS`]) on `data`; `false` for an unknown name.
pub fn run(target: &str, data: &[u8]) -> bool {
    match target {
        "mot" => mot(data),
        "safetensors" => safetensors(data),
        "image" => image(data),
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

/// The most pixels a fuzzed image may decode to (16 Mpx, 48 MiB as RGB8).
const MAX_PIXELS: u64 = 1 << 24;

/// An image file, decoded with size limits the way the image pipeline should, then converted
/// to the 8-bit RGB the networks take.
pub fn image(data: &[u8]) {
    let Ok(reader) = image::ImageReader::new(Cursor::new(data)).with_guessed_format() else { return };
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(3 * MAX_PIXELS);
    limits.max_image_width = Some(1 << 14);
    limits.max_image_height = Some(1 << 14);
    let mut reader = reader;
    reader.limits(limits);
    if let Ok(img) = reader.decode() {
        if u64::from(img.width()) * u64::from(img.height()) <= MAX_PIXELS {
            let _ = img.to_rgb8();
        }
    }
}
