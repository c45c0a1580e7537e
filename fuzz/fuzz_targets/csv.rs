//! Fuzz target `csv`: see `b3d_fuzz::ik::csv` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::ik::csv(data));
