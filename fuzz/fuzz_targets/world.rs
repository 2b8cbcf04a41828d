//! libFuzzer entry of `fuzz_targets::world`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::world(data));
