//! libFuzzer entry of `fuzz_targets::request_frame`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::request_frame(data));
