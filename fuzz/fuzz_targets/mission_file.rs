//! libFuzzer entry of `fuzz_targets::mission_file`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::mission_file(data));
