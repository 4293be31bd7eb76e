//! `cargo fuzz run checkpoint`: see RELIABILITY.md and `patchdict::fuzz_api::checkpoint`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| patchdict::fuzz_api::checkpoint(data));
