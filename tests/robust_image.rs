//! The image commands' inputs: images are checked by their header's size before decoding,
//! broken files are named, absurd `--size` values and non-finite `pixel_values` are refused
//! before anything large is allocated (and before the weights are even opened).

use std::path::PathBuf;
use std::process::Command;

use b3d_wgpu::image_input::{self, ImageInputError, ImageLimits};
use b3d_wgpu::tensorio::{write_f32, OutTensor};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-robust-image-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend((data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend(data);
    out.extend(&body);
    out.extend(crc32(&body).to_be_bytes());
}

/// A tiny PNG file whose header claims `side`² RGB pixels (its pixel data is a stub): what a
/// decompression bomb looks like to the header reader.
fn huge_png(side: u32) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = side.to_be_bytes().to_vec();
    ihdr.extend(side.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(&mut png, b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    chunk(&mut png, b"IEND", &[]);
    png
}

fn small_png(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 7]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

#[test]
fn a_huge_image_is_refused_from_its_header() {
    let bytes = huge_png(23_000);
    assert!(bytes.len() < 100);
    let p = tmp("huge.png");
    std::fs::write(&p, &bytes).unwrap();
    let e = image_input::read_rgb8(&p, &ImageLimits::default()).unwrap_err();
    assert!(matches!(e, ImageInputError::TooLarge { width: 23_000, height: 23_000, .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("huge.png") && msg.contains("23000×23000") && msg.contains("50000000"), "{msg}");
    assert!(msg.contains("--max-image-pixels"), "{msg}");
}

#[test]
fn the_pixel_limit_can_be_raised_and_broken_files_are_named() {
    let bytes = small_png(40, 30);
    let e = image_input::decode_rgb8(&bytes, "small.png", &ImageLimits { max_pixels: 1000 }).unwrap_err();
    assert!(e.to_string().contains("40×30 = 1200 pixels exceeds the limit of 1000"), "{e}");
    let img = image_input::decode_rgb8(&bytes, "small.png", &ImageLimits { max_pixels: 1200 }).unwrap();
    assert_eq!((img.width(), img.height(), img.get_pixel(3, 2).0), (40, 30, [3, 2, 7]));
    let cut = &bytes[..bytes.len() / 2];
    let e = image_input::decode_rgb8(cut, "cut.png", &ImageLimits::default()).unwrap_err();
    assert!(matches!(e, ImageInputError::Decode { .. }) && e.to_string().contains("cut.png"), "{e}");
    let e = image_input::decode_rgb8(b"hello, not an image", "notes.png", &ImageLimits::default()).unwrap_err();
    assert!(matches!(e, ImageInputError::Format { .. }) && e.to_string().contains("notes.png"), "{e}");
    let e = image_input::read_rgb8(&tmp("absent.png"), &ImageLimits::default()).unwrap_err();
    assert!(e.to_string().contains("absent.png") && e.to_string().contains("cannot read"), "{e}");
}

fn run(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu")).args(args).output().unwrap();
    (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn image_commands_refuse_huge_images_before_loading_anything() {
    let p = tmp("cli-huge.png");
    std::fs::write(&p, huge_png(23_000)).unwrap();
    let p = p.to_str().unwrap();
    let out = tmp("o.safetensors");
    let out = out.to_str().unwrap();
    // The weights do not exist: the image must be refused first, by name and size.
    let (code, err) = run(&["backbone", "--weights", "absent.safetensors", "--input", p, "--out", out]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("cli-huge.png") && err.contains("23000×23000"), "{err}");
    let (code, err) = run(&["mhr", p, "--weights", "absent.safetensors"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("cli-huge.png") && err.contains("23000×23000"), "{err}");
    // The limit is an option (the library test above shows a raised limit admits the image).
    let small = tmp("cli-small.png");
    std::fs::write(&small, small_png(40, 30)).unwrap();
    let small = small.to_str().unwrap();
    let (code, err) = run(&["mhr", small, "--weights", "absent.safetensors", "--max-image-pixels", "1000"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("cli-small.png") && err.contains("limit of 1000 pixels"), "{err}");
}

#[test]
fn an_absurd_backbone_size_and_nan_pixels_are_refused_up_front() {
    let p = tmp("small.png");
    std::fs::write(&p, small_png(32, 32)).unwrap();
    let out = tmp("o2.safetensors");
    let args = |input: &str, size: &str| {
        run(&[
            "backbone",
            "--weights",
            "absent.safetensors",
            "--input",
            input,
            "--out",
            out.to_str().unwrap(),
            "--size",
            size,
        ])
    };
    // Before: a 12 GB resize buffer was allocated and the process aborted.
    let (code, err) = args(p.to_str().unwrap(), "65536");
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--size 65536") && err.contains("at most 8192"), "{err}");
    let px = tmp("pixels.safetensors");
    let mut v = vec![0.25f32; 3 * 16 * 16];
    v[37] = f32::NAN;
    write_f32(&px, &[OutTensor { name: "pixel_values".into(), shape: vec![1, 3, 16, 16], data: v }]).unwrap();
    let (code, err) = args(px.to_str().unwrap(), "224");
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("pixels.safetensors") && err.contains("`pixel_values`") && err.contains("element 37"),
        "{err}"
    );
}
