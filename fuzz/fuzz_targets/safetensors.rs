//! Fuzz target `safetensors`: see `b3d_fuzz::root::safetensors` and docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| b3d_fuzz::root::safetensors(data));
