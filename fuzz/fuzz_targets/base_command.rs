//! libFuzzer entry of `fuzz_targets::base_command`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::base_command(data));
