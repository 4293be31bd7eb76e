//! Crash-safe output files: write under a temporary name, fsync, rename.
//!
//! Nothing half-written may ever look complete (`DESIGN.md`, invariants). An [`AtomicFile`]
//! writes to a hidden sibling `.NAME.partial-PID` that no glob for `*.parquet` matches;
//! [`AtomicFile::commit`] syncs it, renames it over the final name and syncs the directory.
//! Dropping it uncommitted (an error, a panic) removes the temporary.

use crate::error::{Error, Result};
use std::fs::File;
use std::path::{Path, PathBuf};

/// An output file that appears under its final name only once complete.
#[derive(Debug)]
pub struct AtomicFile {
    tmp: PathBuf,
    dest: PathBuf,
    file: Option<File>,
}

/// Removes the file `p` if it is there; a missing file is not an error.
pub fn remove_file_if_present(p: &Path) -> Result<()> {
    match std::fs::remove_file(p) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(p, "cannot remove", e)),
        _ => Ok(()),
    }
}

/// Bytes a writer lets accumulate before it asks the kernel to start writing them back
/// ([`start_writeback`]).
pub const WRITEBACK_BYTES: u64 = 32 << 20;

/// Asks the kernel to start writing `len` bytes of `file` from `offset` to the disk, without
/// waiting (Linux `sync_file_range(SYNC_FILE_RANGE_WRITE)`; nothing elsewhere). A hint: the
/// commit's fsync still gives the durability. Without it a large output's dirty pages stay
/// in memory until that fsync, which then writes them all while nothing else runs: 0.48 s
/// at the end of a 2M-point patch stage (a 283 MB shard). Started as the file grows, the
/// writeback overlaps the work that produces the rest.
pub fn start_writeback(file: &File, offset: u64, len: u64) {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        let (Ok(off), Ok(n)) = (i64::try_from(offset), i64::try_from(len)) else {
            return;
        };
        // SAFETY: sync_file_range only reads its integer arguments; the descriptor is open
        // for as long as `file` is borrowed. An error (an fd that does not support it)
        // leaves the data to the commit's fsync, which reports any real failure.
        unsafe {
            libc::sync_file_range(file.as_raw_fd(), off, n, libc::SYNC_FILE_RANGE_WRITE);
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (file, offset, len);
    }
}

impl AtomicFile {
    /// Creates the temporary beside `dest`.
    pub fn create(dest: &Path) -> Result<Self> {
        let name = dest
            .file_name()
            .ok_or_else(|| Error::Usage(format!("{}: not a file name", dest.display())))?;
        let tmp = dest.with_file_name(format!(
            ".{}.partial-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, "cannot create", e))?;
        Ok(AtomicFile {
            tmp,
            dest: dest.to_path_buf(),
            file: Some(file),
        })
    }

    /// The temporary path being written.
    pub fn temp_path(&self) -> &Path {
        &self.tmp
    }

    /// A handle to write through (a clone of the open file).
    pub fn handle(&self) -> Result<File> {
        self.file
            .as_ref()
            .ok_or_else(|| Error::Usage("atomic file already committed".into()))?
            .try_clone()
            .map_err(|e| Error::io(&self.tmp, "cannot duplicate handle of", e))
    }

    /// Syncs the data, renames the temporary to the final name and syncs the directory.
    pub fn commit(self) -> Result<()> {
        self.finish(true)
    }

    /// Renames the temporary to the final name without waiting for the data to reach the
    /// disk. The file is still never visible half-written to other processes, or after a
    /// `kill -9`; only a machine crash can lose its data. For bulk outputs that carry their
    /// own checksum (tile files), where an fsync each would make the job disk-bound.
    pub fn commit_unsynced(self) -> Result<()> {
        self.finish(false)
    }

    fn finish(mut self, sync: bool) -> Result<()> {
        if let Some(f) = self.file.take() {
            if sync {
                f.sync_all()
                    .map_err(|e| Error::io(&self.tmp, "cannot sync", e))?;
            }
        }
        std::fs::rename(&self.tmp, &self.dest)
            .map_err(|e| Error::io(&self.dest, "cannot rename the finished output to", e))?;
        let dir = match self.dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        // A directory fsync makes the rename durable; some filesystems refuse it, which
        // costs durability only, so it is not an error.
        if !sync {
            self.tmp.clear();
            return Ok(());
        }
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        self.tmp.clear();
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Removes the `.NAME.partial-PID` temporaries that a killed process left in `dirs`
/// (missing folders are skipped). Call it only while holding the folder's lock, so that no
/// live writer's temporary can be among them.
pub fn remove_stale_temporaries(dirs: &[&Path]) -> Result<()> {
    for dir in dirs {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if name.starts_with('.') && name.contains(".partial-") {
                let p = entry.path();
                std::fs::remove_file(&p).map_err(|e| Error::io(&p, "cannot remove", e))?;
            }
        }
    }
    Ok(())
}

/// Removes the `.NAME.partial-PID` temporaries of the given output `names` in `dir` whose
/// writer process is gone: for a folder written without a lock (`report`, which may share a
/// model folder with a running `train`), where another live writer's temporary must stay.
pub fn remove_dead_temporaries(dir: &Path, names: &[&str]) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for entry in entries.flatten() {
        let file = entry.file_name();
        let file = file.to_string_lossy();
        let Some((name, pid)) = file
            .strip_prefix('.')
            .and_then(|f| f.rsplit_once(".partial-"))
        else {
            continue;
        };
        let Ok(pid) = pid.parse::<libc::pid_t>() else {
            continue;
        };
        if !names.contains(&name) || pid <= 0 {
            continue;
        }
        // SAFETY: signal 0 only asks whether the process exists; nothing is sent.
        let gone = unsafe { libc::kill(pid, 0) } != 0
            && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH);
        if gone {
            let p = entry.path();
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, "cannot remove", e))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn only_temporaries_of_dead_writers_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let live = format!(".atoms.png.partial-{}", std::process::id());
        // No process has this id: Linux's pid_max is at most 2^22.
        let dead = ".atoms.png.partial-2147483000";
        let other = ".notes.txt.partial-2147483000";
        for n in [live.as_str(), dead, other] {
            std::fs::write(dir.path().join(n), b"x").unwrap();
        }
        remove_dead_temporaries(dir.path(), &["atoms.png"]).unwrap();
        assert!(dir.path().join(&live).exists());
        assert!(!dir.path().join(dead).exists());
        assert!(dir.path().join(other).exists(), "not one of ours");
    }

    #[test]
    fn commit_renames_and_drop_removes() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("a.parquet");
        let f = AtomicFile::create(&dest).unwrap();
        f.handle().unwrap().write_all(b"abc").unwrap();
        assert!(!dest.exists());
        f.commit().unwrap();
        assert_eq!(std::fs::read(&dest).unwrap(), b"abc");

        let dest2 = dir.path().join("b.parquet");
        let f = AtomicFile::create(&dest2).unwrap();
        let tmp = f.temp_path().to_path_buf();
        assert!(tmp.exists());
        drop(f);
        assert!(!tmp.exists() && !dest2.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
