//! H.264 MP4 fixtures written at test time: frames encoded by Cisco's OpenH264 encoder and muxed
//! by the `mp4` crate's writer (tools independent of the reader under test's own code paths).
#![allow(dead_code)]

use std::path::Path;

use openh264::encoder::Encoder;
use openh264::formats::{RgbSliceU8, YUVBuffer};

/// The payload of an Annex-B NAL unit (start code removed).
fn payload(nal: &[u8]) -> &[u8] {
    let start = nal.iter().position(|&b| b == 1).map_or(0, |i| i + 1);
    &nal[start..]
}

/// Write `frames` (RGB8, all one even size) as an H.264 MP4 at `fps`.
pub fn write(path: &Path, frames: &[image::RgbImage], fps: u32) {
    let (w, h) = frames[0].dimensions();
    let mut enc = Encoder::new().unwrap();
    let (mut sps, mut pps) = (Vec::new(), Vec::new());
    let mut samples: Vec<(Vec<u8>, bool)> = Vec::new();
    for f in frames {
        let yuv = YUVBuffer::from_rgb8_source(RgbSliceU8::new(f.as_raw(), (w as usize, h as usize)));
        let bits = enc.encode(&yuv).unwrap().to_vec();
        let mut sample = Vec::new();
        let mut sync = false;
        for nal in openh264::nal_units(&bits) {
            let p = payload(nal);
            match p.first().map(|b| b & 0x1f) {
                Some(7) => sps = p.to_vec(),
                Some(8) => pps = p.to_vec(),
                Some(t) => {
                    sync |= t == 5;
                    sample.extend_from_slice(&(p.len() as u32).to_be_bytes());
                    sample.extend_from_slice(p);
                }
                None => {}
            }
        }
        samples.push((sample, sync));
    }
    let cfg = mp4::Mp4Config {
        major_brand: "isom".parse().unwrap(),
        minor_version: 512,
        compatible_brands: vec!["isom".parse().unwrap(), "avc1".parse().unwrap()],
        timescale: 1000,
    };
    let mut out = mp4::Mp4Writer::write_start(std::io::Cursor::new(Vec::new()), &cfg).unwrap();
    let track = mp4::TrackConfig {
        track_type: mp4::TrackType::Video,
        timescale: fps * 100,
        language: "und".into(),
        media_conf: mp4::MediaConfig::AvcConfig(mp4::AvcConfig {
            width: w as u16,
            height: h as u16,
            seq_param_set: sps,
            pic_param_set: pps,
        }),
    };
    out.add_track(&track).unwrap();
    for (k, (bytes, is_sync)) in samples.into_iter().enumerate() {
        let s = mp4::Mp4Sample {
            start_time: k as u64 * 100,
            duration: 100,
            rendering_offset: 0,
            is_sync,
            bytes: bytes::Bytes::from(bytes),
        };
        out.write_sample(1, &s).unwrap();
    }
    out.write_end().unwrap();
    std::fs::write(path, out.into_writer().into_inner()).unwrap();
}
