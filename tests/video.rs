//! MP4/H.264 input (docs/infer.md#video): frames decoded in order with their times, and the
//! errors for files that are not H.264 MP4s.

mod common;

use b3d_wgpu::image_input::ImageLimits;
use b3d_wgpu::video::{VideoError, VideoReader};

const IMAGE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/infer/figure.png");

/// The shipped figure shifted right by `dx` pixels.
fn shifted(dx: u32) -> image::RgbImage {
    let img = image::open(IMAGE).unwrap().to_rgb8();
    image::RgbImage::from_fn(img.width(), img.height(), |x, y| *img.get_pixel(x.saturating_sub(dx), y))
}

fn psnr(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    let se: f64 = a.as_raw().iter().zip(b.as_raw()).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum();
    10.0 * (255.0f64.powi(2) / (se / a.as_raw().len() as f64)).log10()
}

#[test]
fn an_h264_mp4_decodes_frame_by_frame_with_its_times() {
    let dir = std::env::temp_dir().join(format!("b3d-video-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let frames: Vec<image::RgbImage> = (0..6).map(|k| shifted(4 * k)).collect();
    let path = dir.join("walk.mp4");
    common::mp4::write(&path, &frames, 25);
    let mut v = VideoReader::open(&path, &ImageLimits::default()).unwrap();
    assert_eq!((v.len(), v.size()), (6, (320, 400)));
    let times = v.times();
    for (k, t) in times.iter().enumerate() {
        assert!((t - k as f64 / 25.0).abs() < 1e-9, "{times:?}");
    }
    for (k, want) in frames.iter().enumerate() {
        let got = v.next_frame().unwrap().unwrap_or_else(|| panic!("frame {k} missing"));
        assert_eq!(got.dimensions(), want.dimensions());
        // Lossy (the encoder's default bitrate), but this frame and not its neighbour.
        let p = psnr(&got, want);
        assert!(p > 20.0, "frame {k}: PSNR {p:.1} dB");
        if k > 0 {
            assert!(psnr(&got, &frames[k - 1]) < p, "frame {k} looks like frame {}", k - 1);
        }
    }
    assert!(v.next_frame().unwrap().is_none());
    // Too large for the limit: refused before decoding.
    let e = VideoReader::open(&path, &ImageLimits { max_pixels: 1000 }).err().unwrap();
    assert!(matches!(e, VideoError::TooLarge { width: 320, height: 400, .. }), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn files_that_are_not_h264_mp4s_say_what_to_do() {
    let dir = std::env::temp_dir().join(format!("b3d-video-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let junk = dir.join("clip.mp4");
    std::fs::write(&junk, b"\0\0\0\x18ftypisomnot really a movie").unwrap();
    let e = VideoReader::open(&junk, &ImageLimits::default()).err().unwrap().to_string();
    assert!(e.contains("clip.mp4") && e.contains("ffmpeg -i INPUT -c:v libx264"), "{e}");
    let e = VideoReader::open(&dir.join("absent.mp4"), &ImageLimits::default()).err().unwrap().to_string();
    assert!(e.contains("absent.mp4"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_damaged_box_tree_is_refused_before_the_demuxer_sees_it() {
    // Found by the `video` fuzz target: a box inside `stbl` with the type bytes 00 00 00 00 made
    // mp4 0.14's header reader loop forever.
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/regressions/video/stbl_box_type_zero_hangs_the_demuxer");
    let e = VideoReader::open(std::path::Path::new(path), &ImageLimits::default()).err().unwrap().to_string();
    assert!(e.contains("damaged MP4") && e.contains("/moov/trak/mdia/minf/stbl") && e.contains("offset 1280"), "{e}");
}

#[test]
fn a_sample_count_beyond_the_file_is_refused_without_allocating_for_it() {
    // Found by the `video` fuzz target: the frame table was reserved for the track's declared
    // sample count (31 GB here) before the count was checked against the file's size.
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/regressions/video/sample_count_beyond_the_file_preallocated");
    let e = VideoReader::open(std::path::Path::new(path), &ImageLimits::default()).err().unwrap().to_string();
    assert!(e.contains("sample_count_beyond_the_file_preallocated"), "{e}");
}
