//! `cargo fuzz run signals`: see RELIABILITY.md and `patchdict::fuzz_api::signals`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| patchdict::fuzz_api::signals(data));
