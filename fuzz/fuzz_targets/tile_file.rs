//! `cargo fuzz run tile_file`: see RELIABILITY.md and `patchdict::fuzz_api::tile_file`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| patchdict::fuzz_api::tile_file(data));
