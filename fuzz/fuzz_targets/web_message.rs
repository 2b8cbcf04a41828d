//! libFuzzer entry of `fuzz_targets::web_message`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::web_message(data));
