//! Fuzz target `marker_map`: see `b3d_fuzz::root::marker_map` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::root::marker_map(data));
