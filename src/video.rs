//! MP4 (H.264) video frames for `infer` (docs/infer.md#video): the `mp4` crate demuxes the
//! first video track, Cisco's OpenH264 decodes it, frames come out one at a time in
//! presentation order as RGB8 with their time stamps. Other codecs are refused by name, with the
//! ffmpeg command that converts them.

use std::io::BufReader;
use std::path::Path;

use openh264::decoder::Decoder;
use openh264::formats::YUVSource;

use crate::image_input::{ImageLimits, MAX_SIDE};

/// Why a video could not be read.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// The file could not be opened or read.
    #[error("{file}: {message}")]
    Read {
        /// The video.
        file: String,
        /// What failed.
        message: String,
    },
    /// Not an MP4 with an H.264 video track.
    #[error("{file}: {message}")]
    Unsupported {
        /// The video.
        file: String,
        /// What the file holds and what to do.
        message: String,
    },
    /// A sample does not decode.
    #[error("{file}: frame {frame} (sample {sample}) does not decode: {message}")]
    Decode {
        /// The video.
        file: String,
        /// 0-based frame in presentation order.
        frame: usize,
        /// 1-based MP4 sample.
        sample: u32,
        /// The decoder's message.
        message: String,
    },
    /// The frames are larger than the limits.
    #[error("{file}: {width}x{height} frames ({pixels} pixels) exceed the limit of {limit} pixels")]
    TooLarge {
        /// The video.
        file: String,
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Pixels per frame.
        pixels: u64,
        /// The limit.
        limit: u64,
    },
}

/// The conversion that makes any video readable here.
const CONVERT: &str = "ffmpeg -i INPUT -c:v libx264 -profile:v high -pix_fmt yuv420p -an OUTPUT.mp4";

/// Whether `path` names a video `infer` reads (`.mp4`, `.m4v`, `.mov`).
pub fn is_video(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "mp4" | "m4v" | "mov"))
}

/// The sample-entry type of the first track description in the file (`avc1`, `hvc1`, `vp09`, …),
/// to name a codec the demuxer does not know.
fn first_sample_entry(bytes: &[u8]) -> Option<String> {
    let at = bytes.windows(4).position(|w| w == b"stsd")?;
    // stsd: version/flags (4), entry count (4), then the first entry's size (4) and type (4).
    let t = bytes.get(at + 16..at + 20)?;
    t.iter().all(|c| c.is_ascii_graphic()).then(|| String::from_utf8_lossy(t).into_owned())
}

/// An open H.264 MP4: frames in presentation order.
pub struct VideoReader {
    file: String,
    mp4: mp4::Mp4Reader<BufReader<std::fs::File>>,
    track: u32,
    /// MP4 sample ids (1-based) in presentation order, with their presentation times (s).
    order: Vec<(u32, f64)>,
    /// Decoded frames waiting to be handed out, keyed by presentation index.
    decoded: std::collections::BTreeMap<usize, image::RgbImage>,
    /// Next sample (decode order, 1-based) to feed the decoder.
    next_sample: u32,
    /// Next frame (presentation order) to hand out.
    next_frame: usize,
    decoder: Decoder,
    headers: Vec<u8>,
    width: u32,
    height: u32,
}

/// Annex-B start code the decoder splits NAL units on.
const START: [u8; 4] = [0, 0, 0, 1];

/// MP4 (AVCC) sample → Annex B: each NAL unit's 4-byte big-endian length becomes a start code.
fn annex_b(sample: &[u8], out: &mut Vec<u8>) -> Result<(), String> {
    let mut rest = sample;
    while !rest.is_empty() {
        let Some((len, tail)) = rest.split_first_chunk::<4>() else {
            return Err(format!("{} trailing bytes are not a NAL length", rest.len()));
        };
        let n = u32::from_be_bytes(*len) as usize;
        if n > tail.len() {
            return Err(format!("a NAL unit of {n} bytes in a sample with {} left", tail.len()));
        }
        out.extend_from_slice(&START);
        out.extend_from_slice(&tail[..n]);
        rest = &tail[n..];
    }
    Ok(())
}

impl VideoReader {
    /// Open `path`: its first video track must be H.264 and its frames within `limits`.
    pub fn open(path: &Path, limits: &ImageLimits) -> Result<VideoReader, VideoError> {
        let file = path.display().to_string();
        let read = |m: String| VideoError::Read { file: file.clone(), message: m };
        let unsupported = |m: String| VideoError::Unsupported { file: file.clone(), message: m };
        let f = std::fs::File::open(path).map_err(|e| read(e.to_string()))?;
        let size = f.metadata().map_err(|e| read(e.to_string()))?.len();
        let mp4 = match mp4::Mp4Reader::read_header(BufReader::new(f), size) {
            Ok(m) => m,
            Err(e) => return Err(unsupported(format!("not a readable MP4 ({e}); convert it with `{CONVERT}`"))),
        };
        let mut video: Vec<&mp4::Mp4Track> =
            mp4.tracks().values().filter(|t| matches!(t.track_type(), Ok(mp4::TrackType::Video))).collect();
        video.sort_by_key(|t| t.track_id());
        let Some(track) = video.first() else {
            return Err(unsupported("the file has no video track".into()));
        };
        match track.media_type() {
            Ok(mp4::MediaType::H264) => {}
            other => {
                let head = std::fs::read(path).map_err(|e| read(e.to_string()))?;
                let codec = match other {
                    Ok(t) => t.to_string(),
                    Err(_) => first_sample_entry(&head).unwrap_or_else(|| "an unknown codec".into()),
                };
                return Err(unsupported(format!(
                    "the video is {codec}, not H.264: only H.264 (avc1) is decoded here; convert it with `{CONVERT}`"
                )));
            }
        }
        let (width, height) = (track.width() as u32, track.height() as u32);
        let pixels = width as u64 * height as u64;
        if pixels > limits.max_pixels || width > MAX_SIDE || height > MAX_SIDE {
            return Err(VideoError::TooLarge { file, width, height, pixels, limit: limits.max_pixels });
        }
        let mut headers = Vec::new();
        for ps in [track.sequence_parameter_set(), track.picture_parameter_set()] {
            let ps = ps.map_err(|e| unsupported(format!("the H.264 track has no parameter sets ({e})")))?;
            headers.extend_from_slice(&START);
            headers.extend_from_slice(ps);
        }
        let (track_id, timescale, count) = (track.track_id(), track.timescale().max(1) as f64, track.sample_count());
        let decoder = Decoder::new().map_err(|e| read(format!("the H.264 decoder did not start: {e}")))?;
        let mut me = VideoReader {
            file: file.clone(),
            mp4,
            track: track_id,

            order: Vec::with_capacity(count as usize),
            decoded: Default::default(),
            next_sample: 1,
            next_frame: 0,
            decoder,
            headers,
            width,
            height,
        };
        // Presentation order: decode time plus the composition offset of every sample (B-frames
        // come out of order); the sample table is read once, without the payloads.
        let mut times = Vec::with_capacity(count as usize);
        for id in 1..=count {
            let s = me.sample(id)?;
            times.push((id, (s.start_time as f64 + s.rendering_offset as f64) / timescale));
        }
        times.sort_by(|a, b| a.1.total_cmp(&b.1));
        me.order = times;
        Ok(me)
    }

    fn sample(&mut self, id: u32) -> Result<mp4::Mp4Sample, VideoError> {
        match self.mp4.read_sample(self.track, id) {
            Ok(Some(s)) => Ok(s),
            Ok(None) => Err(VideoError::Read { file: self.file.clone(), message: format!("sample {id} is missing") }),
            Err(e) => Err(VideoError::Read { file: self.file.clone(), message: format!("sample {id}: {e}") }),
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Whether the video has no frames.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Frame size (width, height).
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Presentation time (s) of every frame, in order.
    pub fn times(&self) -> Vec<f64> {
        self.order.iter().map(|&(_, t)| t).collect()
    }

    /// The next frame in presentation order (`None` after the last).
    pub fn next_frame(&mut self) -> Result<Option<image::RgbImage>, VideoError> {
        let want = self.next_frame;
        if want >= self.order.len() {
            return Ok(None);
        }
        // Feed samples in decode order until the wanted frame has come out.
        while !self.decoded.contains_key(&want) {
            let id = self.next_sample;
            let flush = id as usize > self.order.len();
            let mut packet = std::mem::take(&mut self.headers);
            if !flush {
                let s = self.sample(id)?;
                annex_b(&s.bytes, &mut packet).map_err(|m| self.decode_error(want, id, m))?;
                self.next_sample += 1;
            }
            let pictures: Result<Vec<image::RgbImage>, String> = if flush {
                self.decoder.flush_remaining().map(|v| v.iter().map(to_rgb).collect()).map_err(|e| e.to_string())
            } else {
                match self.decoder.decode(&packet) {
                    Ok(Some(y)) => Ok(vec![to_rgb(&y)]),
                    Ok(None) => Ok(Vec::new()),
                    Err(e) => Err(e.to_string()),
                }
            };
            let pictures = pictures.map_err(|m| self.decode_error(want, id, m))?;
            if flush && pictures.is_empty() {
                return Err(self.decode_error(want, id, "the stream ended before this frame".into()));
            }
            // The decoder hands pictures out in presentation order: the k-th picture out is
            // frame k.
            for img in pictures {
                let index = self.next_frame + self.decoded.len();
                self.decoded.insert(index, img);
            }
        }
        self.next_frame += 1;
        Ok(self.decoded.remove(&want))
    }

    fn decode_error(&self, frame: usize, sample: u32, message: String) -> VideoError {
        // The flush step has no sample of its own: name the last one fed.
        let sample = sample.min(self.order.len() as u32);
        VideoError::Decode { file: self.file.clone(), frame, sample, message }
    }
}

/// A decoded picture as RGB8.
fn to_rgb(yuv: &openh264::decoder::DecodedYUV<'_>) -> image::RgbImage {
    let (w, h) = yuv.dimensions();
    let mut rgb = vec![0u8; w * h * 3];
    yuv.write_rgb8(&mut rgb);
    image::RgbImage::from_raw(w as u32, h as u32, rgb).unwrap_or_default()
}
