//! Fuzz target `json`: see `b3d_fuzz::ik::json` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::ik::json(data));
