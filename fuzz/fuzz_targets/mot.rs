//! Fuzz target `mot`: see `b3d_fuzz::root::mot` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::root::mot(data));
