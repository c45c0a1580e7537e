//! The one image reader of the image commands (`backbone`, `mhr`), also usable on bytes (the
//! browser build later): the header's dimensions are read first and checked against a pixel
//! limit before anything is decoded, so a small file that claims a huge image is refused
//! instead of allocating gigabytes; the decoder then runs under allocation limits too.

use std::io::Cursor;
use std::path::Path;

/// Default largest image, in pixels (width × height): 50 megapixels (≈ 150 MB as RGB8).
pub const DEFAULT_MAX_PIXELS: u64 = 50_000_000;

/// Largest side the decoder is allowed to see, whatever the pixel limit (the PNG/JPEG
/// decoders' own buffers grow with the side).
pub const MAX_SIDE: u32 = 65_535;

/// Limits an image must fit before it is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLimits {
    /// Largest width × height accepted.
    pub max_pixels: u64,
}

impl Default for ImageLimits {
    fn default() -> Self {
        Self { max_pixels: DEFAULT_MAX_PIXELS }
    }
}

/// Why an image could not be read, each naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ImageInputError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The bytes are no image format the build reads.
    #[error("{file}: not a readable image (unknown format; PNG expected)")]
    Format {
        /// The file.
        file: String,
    },
    /// The header's dimensions exceed the limit.
    #[error(
        "{file}: image of {width}×{height} = {pixels} pixels exceeds the limit of {limit} pixels \
         (raise it with --max-image-pixels)"
    )]
    TooLarge {
        /// The file.
        file: String,
        /// Width from the header.
        width: u32,
        /// Height from the header.
        height: u32,
        /// width × height.
        pixels: u64,
        /// The limit in pixels.
        limit: u64,
    },
    /// The header or the pixel data is corrupt or truncated.
    #[error("{file}: cannot decode the image (corrupt or truncated): {message}")]
    Decode {
        /// The file.
        file: String,
        /// The decoder's message.
        message: String,
    },
}

/// Reads the image file `path` as RGB8 within `limits`.
pub fn read_rgb8(path: &Path, limits: &ImageLimits) -> Result<image::RgbImage, ImageInputError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ImageInputError::Read { file: file.clone(), source })?;
    decode_rgb8(&bytes, &file, limits)
}

/// Dimensions (width, height) from the header of encoded `bytes`, without decoding pixels.
pub fn dimensions(bytes: &[u8], file: &str) -> Result<(u32, u32), ImageInputError> {
    let reader = guessed(bytes, file)?;
    reader.into_dimensions().map_err(|e| ImageInputError::Decode { file: file.into(), message: e.to_string() })
}

/// Decodes encoded `bytes` (named `file` in errors) as RGB8 within `limits`.
pub fn decode_rgb8(bytes: &[u8], file: &str, limits: &ImageLimits) -> Result<image::RgbImage, ImageInputError> {
    let (width, height) = dimensions(bytes, file)?;
    let pixels = width as u64 * height as u64;
    if pixels > limits.max_pixels || width > MAX_SIDE || height > MAX_SIDE {
        return Err(ImageInputError::TooLarge {
            file: file.into(),
            width,
            height,
            pixels,
            limit: limits.max_pixels.min(MAX_SIDE as u64 * MAX_SIDE as u64),
        });
    }
    let mut reader = guessed(bytes, file)?;
    let mut l = image::Limits::default();
    l.max_image_width = Some(width);
    l.max_image_height = Some(height);
    // 16-bit RGBA at most, and the RGB8 copy: what a well-formed image of this size needs.
    l.max_alloc = Some(pixels.saturating_mul(8 + 3).max(1 << 20));
    reader.limits(l);
    // The decoders are third-party code that panics on some malformed files (png 0.18.1 indexes
    // past a PLTE chunk whose length is not a multiple of 3); that is the file's fault, so it is
    // reported as this file's decode error instead of taking the program down.
    let decode = |message: String| ImageInputError::Decode { file: file.into(), message };
    let img = match quiet_catch(|| reader.decode()) {
        Ok(decoded) => decoded.map_err(|e| decode(e.to_string()))?,
        Err(_) => return Err(decode("the decoder failed on malformed data".into())),
    };
    Ok(img.into_rgb8())
}

thread_local! {
    /// Set while this thread runs a decoder under [`quiet_catch`].
    static IN_DECODER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// `catch_unwind` that also keeps the panic hook quiet for a panic it catches: the user gets the
/// file's decode error, not a "thread 'main' panicked at png-…" line that reads as a crash.
/// The hook is wrapped once, process-wide, and stays silent only on the thread inside a decoder,
/// so every other panic is reported as before.
pub(crate) fn quiet_catch<T>(f: impl FnOnce() -> T) -> std::thread::Result<T> {
    static WRAP: std::sync::Once = std::sync::Once::new();
    WRAP.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_DECODER.with(|d| d.get()) {
                previous(info);
            }
        }));
    });
    IN_DECODER.with(|d| d.set(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    IN_DECODER.with(|d| d.set(false));
    result
}

fn guessed<'a>(bytes: &'a [u8], file: &str) -> Result<image::ImageReader<Cursor<&'a [u8]>>, ImageInputError> {
    let reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|source| ImageInputError::Read { file: file.into(), source })?;
    if reader.format().is_none() {
        return Err(ImageInputError::Format { file: file.into() });
    }
    Ok(reader)
}
