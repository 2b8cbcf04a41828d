//! libFuzzer entry of `fuzz_targets::can_frame`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::can_frame(data));
