//! The crate's non-cryptographic hashing helpers, in one place.

/// The XXH64 (seed 0) of `bytes` as 16 lowercase hex digits, as manifests record it.
pub fn xxh64_hex(bytes: &[u8]) -> String {
    format!("{:016x}", twox_hash::XxHash64::oneshot(0, bytes))
}
