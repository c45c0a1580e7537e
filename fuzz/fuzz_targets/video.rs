//! Fuzz target `video`: see `b3d_fuzz::root::video` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(
    // Like `image`: the reader catches the demuxer's and decoder's panics on purpose; put the
    // standard hook back so a panic that escapes it still aborts.
    init: {
        let _ = std::panic::take_hook();
    },
    |data: &[u8]| b3d_fuzz::root::video(data)
);
