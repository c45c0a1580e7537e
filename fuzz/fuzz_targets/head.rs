//! Fuzz target `head`: see `b3d_fuzz::root::head` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::root::head(data));
