//! Shared on-disk infrastructure for every stage (tile, patches, train, encode, run).
//!
//! - [`OutputFolder`] and [`same_params`]: the stage protocol, once (create, lock, remove
//!   stale temporaries, read the sealed manifest, compare parameters).
//! - [`AtomicFile`]: a file that appears under its name only when complete.
//! - `lock`: the exclusive `flock` a stage holds on its output folder while it works
//!   there, so that two runs never write the same folder.
//! - Sealed JSON ([`seal`], [`unseal`], [`write_json`], [`read_json`], [`parse_json`]):
//!   every JSON file patchdict writes ends with an XXH64 checksum of its own text, so a
//!   flipped byte is refused instead of read as a different, valid file.

mod atomic;
mod folder;
mod lock;
mod sealed;

pub use atomic::{
    remove_dead_temporaries, remove_file_if_present, remove_stale_temporaries, start_writeback,
    AtomicFile, WRITEBACK_BYTES,
};
pub use folder::{same_params, OutputFolder};
pub(crate) use lock::lock;
pub use sealed::{parse_json, read_json, seal, unseal, write_json, SEAL_KEY};

/// A fault-test hook: with `PATCHDICT_TEST_KILL_ONCE=POINT:MARKER` in the environment, the
/// first process to reach the fail point `POINT` creates the file `MARKER` and SIGKILLs
/// itself, in the middle of its unit of work; the task's rerun finds the marker and goes
/// on. How the distributed runner's tests kill a worker at a chosen place (`tests/python/
/// dask_check.py`). Points: `bin` (after a batch of an input is binned, before the input's
/// end), `assemble` (a tile half written), `encode` (a shard half written).
pub fn kill_once(point: &str) {
    let Ok(v) = std::env::var("PATCHDICT_TEST_KILL_ONCE") else {
        return;
    };
    let Some((p, marker)) = v.split_once(':') else {
        return;
    };
    if p != point {
        return;
    }
    // `create_new`: of several processes racing here, exactly one is killed.
    if std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(marker)
        .is_ok()
    {
        // SAFETY: kill(2) with this process's own id and a valid signal number has no
        // memory effects; SIGKILL ends the process at once, as `kill -9` from outside.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGKILL);
        }
    }
}
