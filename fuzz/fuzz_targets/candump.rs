//! libFuzzer entry of `fuzz_targets::candump`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::candump(data));
