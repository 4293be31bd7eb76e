//! `cargo fuzz run las`: see RELIABILITY.md and `patchdict::fuzz_api::las`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| patchdict::fuzz_api::las(data));
