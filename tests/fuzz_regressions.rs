//! Replays the committed fuzz inputs of the root crate's readers (`fuzz/regressions/<target>/`
//! for `.mot`/JSON recordings, safetensors weights and images) through the same entry points
//! the fuzz targets call, on stable: each must return (an `Err` from the reader is fine), not
//! panic. The entry points are `fuzz/src/root.rs` itself, compiled in here with `#[path]`, so
//! the fuzzer and this test cannot drift apart; the `b3d-ik` targets are replayed by
//! `ik/tests/fuzz_regressions.rs`. How to add an input: docs/fuzzing.md.
#![cfg(feature = "model")]

#[path = "../fuzz/src/root.rs"]
mod entries;
// The fuzz targets' allocator, so an input that reserves absurd amounts of memory fails here too.
#[path = "../fuzz/src/alloc_cap.rs"]
mod alloc_cap;
#[global_allocator]
static ALLOC: alloc_cap::Capped = alloc_cap::Capped;
// Only for its target list: a folder under fuzz/regressions must belong to one of the two.
#[allow(dead_code)]
#[path = "../fuzz/src/ik.rs"]
mod ik_entries;

use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

#[test]
fn fuzz_regressions_of_the_root_readers_do_not_panic() {
    let mut failed = Vec::new();
    for &t in entries::TARGETS {
        let Ok(dir) = std::fs::read_dir(fuzz_dir().join("regressions").join(t)) else { continue };
        let mut files: Vec<PathBuf> = dir.map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect();
        files.sort();
        for p in files {
            let data = std::fs::read(&p).unwrap();
            // Straight to stderr, past the test harness's capture: an input that aborts the
            // process (stack overflow, refused allocation) is then still named.
            let _ = writeln!(std::io::stderr(), "replaying {t}: {}", p.display());
            if catch_unwind(AssertUnwindSafe(|| assert!(entries::run(t, &data)))).is_err() {
                failed.push(format!("{t}: {}", p.display()));
            }
        }
    }
    assert!(failed.is_empty(), "fuzz regressions panicked (the panic messages are above):\n{}", failed.join("\n"));
}

#[test]
fn every_regression_folder_names_a_fuzz_target() {
    let Ok(dir) = std::fs::read_dir(fuzz_dir().join("regressions")) else { return };
    for e in dir {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            entries::TARGETS.contains(&name.as_str()) || ik_entries::TARGETS.contains(&name.as_str()),
            "fuzz/regressions/{name} is not a fuzz target (targets: {:?} {:?})",
            entries::TARGETS,
            ik_entries::TARGETS
        );
    }
}

#[test]
fn fuzz_entry_points_take_every_seed() {
    let mut n = 0;
    for &t in entries::TARGETS {
        for e in std::fs::read_dir(fuzz_dir().join("seeds").join(t)).unwrap() {
            let data = std::fs::read(e.unwrap().path()).unwrap();
            assert!(entries::run(t, &data));
            n += 1;
        }
    }
    assert!(n > 0);
}

#[test]
fn png_whose_palette_is_not_whole_entries_is_a_decode_error_naming_the_file() {
    // Found by the `image` target: a 1×1 indexed PNG with a 4-byte PLTE chunk (valid CRCs)
    // made png 0.18.1 index past the palette and panic inside the decoder.
    let bytes = std::fs::read(fuzz_dir().join("regressions/image/png_plte_length_4")).unwrap();
    let limits = b3d_wgpu::image_input::ImageLimits::default();
    match b3d_wgpu::image_input::decode_rgb8(&bytes, "photo.png", &limits) {
        Err(e @ b3d_wgpu::image_input::ImageInputError::Decode { .. }) => {
            assert!(e.to_string().starts_with("photo.png: cannot decode"), "{e}")
        }
        other => panic!("expected a decode error, got {other:?}"),
    }
}
