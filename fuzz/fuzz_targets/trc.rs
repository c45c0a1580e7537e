//! Fuzz target `trc`: see `b3d_fuzz::ik::trc` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::ik::trc(data));
