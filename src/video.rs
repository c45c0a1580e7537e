//! MP4 (H.264) video frames for `infer` (docs/infer.md#video): the `mp4` crate demuxes the
//! first video track, Cisco's OpenH264 decodes it, frames come out one at a time in
//! presentation order as RGB8 with their time stamps. Other codecs are refused by name, with the
//! ffmpeg command that converts them.

use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use openh264::decoder::Decoder;
use openh264::formats::YUVSource;

use crate::image_input::{quiet_catch, ImageLimits, MAX_SIDE};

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

/// Boxes that hold other boxes (the ones on the path to the sample tables).
const CONTAINERS: [&[u8; 4]; 10] =
    [b"moov", b"trak", b"mdia", b"minf", b"stbl", b"dinf", b"edts", b"mvex", b"moof", b"traf"];

/// Walks the box tree before the demuxer sees it, reading only box headers (the frames'
/// `mdat` is skipped, not read): every size must cover its header and stay inside its parent,
/// every type must be a printable four-character code, nesting at most 16 deep, and every
/// sample table must have the tables a frame needs. The demuxer loops forever on some damaged
/// trees (found by fuzzing), so those never reach it. Returns the sample-entry type of the
/// first track description (`avc1`, `hvc1`, …), to name a codec the demuxer does not know.
fn check_boxes(f: &mut (impl Read + Seek), size: u64) -> Result<Option<String>, String> {
    fn at(f: &mut (impl Read + Seek), off: u64, buf: &mut [u8]) -> Result<(), String> {
        f.seek(SeekFrom::Start(off)).and_then(|_| f.read_exact(buf)).map_err(|e| format!("offset {off}: {e}"))
    }
    #[allow(clippy::too_many_arguments)]
    fn walk(
        f: &mut (impl Read + Seek),
        start: u64,
        end: u64,
        depth: usize,
        path: &str,
        entry: &mut Option<String>,
    ) -> Result<(), String> {
        if depth > 16 {
            return Err(format!("boxes nested deeper than 16 at {path}"));
        }
        let mut off = start;
        let mut seen: Vec<[u8; 4]> = Vec::new();
        while off < end {
            if end - off < 8 {
                return Err(format!("{} stray bytes at offset {off} in {path}", end - off));
            }
            let mut h = [0u8; 8];
            at(f, off, &mut h)?;
            let mut size = u32::from_be_bytes([h[0], h[1], h[2], h[3]]) as u64;
            let typ = [h[4], h[5], h[6], h[7]];
            let mut header = 8u64;
            if size == 1 {
                let mut big = [0u8; 8];
                at(f, off + 8, &mut big)?;
                size = u64::from_be_bytes(big);
                header = 16;
            } else if size == 0 && depth == 0 {
                size = end - off;
            }
            let name = String::from_utf8_lossy(&typ).into_owned();
            if !typ.iter().all(|c| c.is_ascii_graphic() || *c == b' ') {
                return Err(format!("a box with the type bytes {typ:02x?} at offset {off} in {path}"));
            }
            if size < header || size > end - off {
                return Err(format!("box `{name}` at offset {off} in {path} claims {size} bytes ({} left)", end - off));
            }
            if CONTAINERS.contains(&&typ) {
                walk(f, off + header, off + size, depth + 1, &format!("{path}/{name}"), entry)?;
            }
            if &typ == b"stsd" && entry.is_none() && size >= header + 16 {
                // version/flags (4), entry count (4), the first entry's size (4) and type (4).
                let mut e = [0u8; 4];
                at(f, off + header + 12, &mut e)?;
                if e.iter().all(|c| c.is_ascii_graphic()) {
                    *entry = Some(String::from_utf8_lossy(&e).into_owned());
                }
            }
            seen.push(typ);
            off += size;
        }
        if path.ends_with("/stbl") {
            for need in [b"stsd", b"stts", b"stsc", b"stsz"] {
                if !seen.contains(need) {
                    return Err(format!("{path} has no `{}` table", String::from_utf8_lossy(need)));
                }
            }
            if !seen.contains(b"stco") && !seen.contains(b"co64") {
                return Err(format!("{path} has no chunk offsets (`stco`/`co64`)"));
            }
        }
        Ok(())
    }
    let mut entry = None;
    walk(f, 0, size, 0, "", &mut entry)?;
    Ok(entry)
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
        let mut f = std::fs::File::open(path).map_err(|e| read(e.to_string()))?;
        let size = f.metadata().map_err(|e| read(e.to_string()))?.len();
        let entry = check_boxes(&mut f, size)
            .map_err(|m| unsupported(format!("damaged MP4: {m}; convert it with `{CONVERT}`")))?;
        f.seek(SeekFrom::Start(0)).map_err(|e| read(e.to_string()))?;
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
                let codec = match other {
                    Ok(t) => t.to_string(),
                    Err(_) => entry.clone().unwrap_or_else(|| "an unknown codec".into()),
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

            order: Vec::new(),
            decoded: Default::default(),
            next_sample: 1,
            next_frame: 0,
            decoder,
            headers,
            width,
            height,
        };
        // Every sample holds at least one byte: a table listing more samples than the file has
        // bytes is damaged (and would take hours to walk).
        if count as u64 > size {
            return Err(unsupported(format!(
                "the video track lists {count} frames but the file has {size} bytes; convert it with `{CONVERT}`"
            )));
        }
        me.order = presentation_order(&track_tables(&me.mp4, track_id), count, timescale)
            .map_err(|m| unsupported(format!("{m}; convert it with `{CONVERT}`")))?;
        Ok(me)
    }

    fn sample(&mut self, id: u32) -> Result<mp4::Mp4Sample, VideoError> {
        let track = self.track;
        let read = |message: String| VideoError::Read { file: self.file.clone(), message };
        match quiet_catch(|| self.mp4.read_sample(track, id)) {
            Ok(Ok(Some(s))) => Ok(s),
            Ok(Ok(None)) => Err(read(format!("sample {id} is missing"))),
            Ok(Err(e)) => Err(read(format!("sample {id}: {e}"))),
            Err(_) => Err(read(format!("sample {id}: malformed sample table"))),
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
            let decoder = &mut self.decoder;
            let pictures: Result<Vec<image::RgbImage>, String> = quiet_catch(|| {
                if flush {
                    decoder.flush_remaining().map(|v| v.iter().map(to_rgb).collect()).map_err(|e| e.to_string())
                } else {
                    match decoder.decode(&packet) {
                        Ok(Some(y)) => Ok(vec![to_rgb(&y)]),
                        Ok(None) => Ok(Vec::new()),
                        Err(e) => Err(e.to_string()),
                    }
                }
            })
            .unwrap_or_else(|_| Err("the decoder failed on malformed data".into()));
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

/// The decode-time deltas (`stts`) and composition offsets (`ctts`) of a track, run-length
/// encoded as (count, value).
type Tables = (Vec<(u32, u32)>, Vec<(u32, i32)>);

fn track_tables(mp4: &mp4::Mp4Reader<BufReader<std::fs::File>>, track: u32) -> Tables {
    let Some(t) = mp4.tracks().get(&track) else { return (Vec::new(), Vec::new()) };
    let stbl = &t.trak.mdia.minf.stbl;
    let stts = stbl.stts.entries.iter().map(|e| (e.sample_count, e.sample_delta)).collect();
    let ctts = stbl.ctts.as_ref().map(|c| c.entries.iter().map(|e| (e.sample_count, e.sample_offset)).collect());
    (stts, ctts.unwrap_or_default())
}

/// Sample ids (1-based) in presentation order with their times (s), from the timing tables
/// alone (no sample is read). The runs must cover exactly `count` samples.
fn presentation_order(tables: &Tables, count: u32, timescale: f64) -> Result<Vec<(u32, f64)>, String> {
    let (stts, ctts) = tables;
    let covered = |runs: &mut dyn Iterator<Item = u32>| runs.map(u64::from).sum::<u64>();
    if covered(&mut stts.iter().map(|r| r.0)) != count as u64 {
        return Err(format!("the decode-time table does not cover the track's {count} frames"));
    }
    if !ctts.is_empty() && covered(&mut ctts.iter().map(|r| r.0)) != count as u64 {
        return Err(format!("the composition-offset table does not cover the track's {count} frames"));
    }
    let mut offsets = ctts.iter().flat_map(|&(n, o)| std::iter::repeat_n(o, n as usize));
    let mut dts = 0u64;
    let mut out = Vec::with_capacity(count as usize);
    let mut id = 1u32;
    for &(n, delta) in stts {
        for _ in 0..n {
            let pts = dts as f64 + offsets.next().unwrap_or(0) as f64;
            out.push((id, pts / timescale));
            id += 1;
            dts += delta as u64;
        }
    }
    out.sort_by(|a, b| a.1.total_cmp(&b.1));
    Ok(out)
}

/// A decoded picture as RGB8.
fn to_rgb(yuv: &openh264::decoder::DecodedYUV<'_>) -> image::RgbImage {
    let (w, h) = yuv.dimensions();
    let mut rgb = vec![0u8; w * h * 3];
    yuv.write_rgb8(&mut rgb);
    image::RgbImage::from_raw(w as u32, h as u32, rgb).unwrap_or_default()
}
