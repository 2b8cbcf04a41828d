//! libFuzzer entry of `fuzz_targets::mission_frame`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::mission_frame(data));
