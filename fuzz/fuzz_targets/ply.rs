//! `cargo fuzz run ply`: see RELIABILITY.md and `patchdict::fuzz_api::ply`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| patchdict::fuzz_api::ply(data));
