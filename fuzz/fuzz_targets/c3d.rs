//! Fuzz target `c3d`: see `b3d_fuzz::ik::c3d` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::ik::c3d(data));
