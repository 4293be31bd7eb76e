//! `cargo fuzz run manifest`: see RELIABILITY.md and `patchdict::fuzz_api::manifest`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| patchdict::fuzz_api::manifest(data));
