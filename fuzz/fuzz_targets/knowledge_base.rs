//! libFuzzer entry of `fuzz_targets::knowledge_base`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz_targets::knowledge_base(data));
