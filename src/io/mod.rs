//! Shared on-disk infrastructure for every stage (tile, patches, train, encode, run).
//!
//! - [`lock`]: the exclusive `flock` a stage holds on its output folder while it works
//!   there, so that two runs never write the same folder.
//! - Sealed JSON ([`seal`], [`unseal`], [`write_json`], [`read_json`], [`parse_json`]):
//!   every JSON file patchdict writes ends with an XXH64 checksum of its own text, so a
//!   flipped byte is refused instead of read as a different, valid file.
//!
//! Atomic file replacement itself lives in [`crate::atomic`].

mod lock;
mod sealed;

pub(crate) use lock::lock;
pub use sealed::{parse_json, read_json, seal, unseal, write_json, SEAL_KEY};
