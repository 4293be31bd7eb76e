//! The exclusive lock on an output folder (`DIR/.lock`).

use crate::error::{Error, Result};
use std::fs::File;
use std::path::Path;

/// Holds an exclusive `flock` on `DIR/.lock`. The kernel drops it when the process dies,
/// however it dies, so a `kill -9` never blocks the rerun.
pub(crate) fn lock(out: &Path) -> Result<File> {
    let path = out.join(".lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| Error::io(&path, "cannot create lock file", e))?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(std::fs::TryLockError::WouldBlock) => Err(Error::Busy {
            path: out.to_path_buf(),
            lock: path,
        }),
        Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&path, "cannot lock", e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_on_the_same_folder_is_refused_until_the_first_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let held = lock(dir.path()).unwrap();
        match lock(dir.path()) {
            Err(e @ Error::Busy { .. }) => assert!(e.to_string().contains("in use"), "{e}"),
            other => panic!("expected a busy error, got {other:?}"),
        }
        drop(held);
        lock(dir.path()).unwrap();
    }
}
