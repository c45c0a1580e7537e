//! Fuzz target `opensim`: see `b3d_fuzz::ik::opensim` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::ik::opensim(data));
