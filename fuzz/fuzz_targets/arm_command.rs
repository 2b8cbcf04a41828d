//! libFuzzer entry of `fuzz_targets::arm_command`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::arm_command(data));
