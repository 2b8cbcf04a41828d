//! libFuzzer entry of `fuzz_targets::site_config`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::site_config(data));
