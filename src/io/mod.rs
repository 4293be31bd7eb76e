//! Shared on-disk infrastructure for every stage (tile, patches, train, encode, run).
//!
//! - [`OutputFolder`] and [`same_params`]: the stage protocol, once (create, lock, remove
//!   stale temporaries, read the sealed manifest, compare parameters).
//! - [`AtomicFile`]: a file that appears under its name only when complete.
//! - [`lock`]: the exclusive `flock` a stage holds on its output folder while it works
//!   there, so that two runs never write the same folder.
//! - Sealed JSON ([`seal`], [`unseal`], [`write_json`], [`read_json`], [`parse_json`]):
//!   every JSON file patchdict writes ends with an XXH64 checksum of its own text, so a
//!   flipped byte is refused instead of read as a different, valid file.

mod atomic;
mod folder;
mod lock;
mod sealed;

pub use atomic::{remove_dead_temporaries, remove_stale_temporaries, AtomicFile};
pub use folder::{same_params, OutputFolder};
pub(crate) use lock::lock;
pub use sealed::{parse_json, read_json, seal, unseal, write_json, SEAL_KEY};
