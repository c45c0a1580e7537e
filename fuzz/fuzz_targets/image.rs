//! Fuzz target `image`: see `b3d_fuzz::root::image` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(
    // libfuzzer-sys aborts on every panic, even one that is caught, but the image reader catches
    // the decoder's panics on purpose (`image_input::decode_rgb8`). Put the standard hook back:
    // a panic that escapes the reader still aborts, through fuzz_target's own catch_unwind.
    init: {
        let _ = std::panic::take_hook();
    },
    |data: &[u8]| b3d_fuzz::root::image(data)
);
