//! The stage protocol, done once: every stage that writes an output folder (`tile`,
//! `patches`, `train`, `encode`, `run`) opens it with [`OutputFolder::open`], which
//!
//! 1. creates the folder,
//! 2. takes its exclusive lock (`DIR/.lock`; a second writer gets [`Error::Busy`]),
//! 3. removes the `.NAME.partial-PID` temporaries a killed run left in it and in the
//!    given subfolders (safe only because the lock is held),
//!
//! and then reads its sealed manifest ([`OutputFolder::read`]) and compares the recorded
//! parameters with the wanted ones ([`same_params`]: one diff that names every difference,
//! [`Error::Mismatch`]). What a stage does with a folder that matches (resume, or report
//! that nothing is left) is its own.

use crate::error::{Error, Result};
use crate::io::{read_json, remove_stale_temporaries, write_json};
use crate::params::differences;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::fs::File;
use std::path::{Path, PathBuf};

/// An output folder this process holds the lock of; the lock goes when it is dropped.
#[derive(Debug)]
pub struct OutputFolder {
    path: PathBuf,
    _lock: File,
}

impl OutputFolder {
    /// Creates `path` if needed, locks it and removes stale temporaries in it and in each
    /// of `subfolders` (relative to `path`; missing ones are skipped).
    pub fn open(path: &Path, subfolders: &[&str]) -> Result<Self> {
        std::fs::create_dir_all(path)
            .map_err(|e| Error::io(path, "cannot create output folder", e))?;
        let lock = super::lock(path)?;
        let dirs: Vec<PathBuf> = std::iter::once(path.to_path_buf())
            .chain(subfolders.iter().map(|s| path.join(s)))
            .collect();
        let dirs: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
        remove_stale_temporaries(&dirs)?;
        Ok(OutputFolder {
            path: path.to_path_buf(),
            _lock: lock,
        })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A path inside the folder.
    pub fn join(&self, name: impl AsRef<Path>) -> PathBuf {
        self.path.join(name)
    }

    /// The sealed JSON file `name` in the folder, or `None` when there is none yet. A file
    /// that exists but is torn, edited or of another version is an error naming it.
    pub fn read<T: DeserializeOwned>(&self, name: &str) -> Result<Option<T>> {
        let p = self.join(name);
        if p.exists() {
            read_json(&p).map(Some)
        } else {
            Ok(None)
        }
    }

    /// Writes `value` as the sealed JSON file `name`, atomically.
    pub fn write<T: Serialize>(&self, name: &str, value: &T) -> Result<()> {
        write_json(&self.join(name), value)
    }
}

/// `Ok` when `recorded` (what a folder's manifest says it was made with) equals `wanted`;
/// else [`Error::Mismatch`] naming the folder, what it holds (`"patches"`, `"a tiling"`,
/// `"a model"`) and each parameter that differs, in key order.
pub fn same_params<T: Serialize>(
    folder: &Path,
    what: &'static str,
    recorded: &T,
    wanted: &T,
) -> Result<()> {
    let d = differences(recorded, wanted);
    if d.is_empty() {
        Ok(())
    } else {
        Err(Error::Mismatch {
            path: folder.to_path_buf(),
            what,
            differences: d,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Serialize, serde::Deserialize, PartialEq)]
    struct M {
        radius: f64,
        grid: usize,
    }

    #[test]
    fn open_locks_removes_temporaries_and_reads_what_was_written() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        std::fs::create_dir_all(out.join("sub")).unwrap();
        std::fs::write(out.join(".a.partial-999999"), b"x").unwrap();
        std::fs::write(out.join("sub/.b.partial-999999"), b"x").unwrap();
        std::fs::write(out.join("keep"), b"x").unwrap();
        let f = OutputFolder::open(&out, &["sub", "missing"]).unwrap();
        assert!(!out.join(".a.partial-999999").exists());
        assert!(!out.join("sub/.b.partial-999999").exists());
        assert!(out.join("keep").exists());
        assert!(matches!(
            OutputFolder::open(&out, &[]),
            Err(Error::Busy { .. })
        ));
        assert_eq!(f.read::<M>("m.json").unwrap(), None);
        let m = M {
            radius: 0.5,
            grid: 16,
        };
        f.write("m.json", &m).unwrap();
        assert_eq!(f.read::<M>("m.json").unwrap(), Some(m));
        drop(f);
        OutputFolder::open(&out, &[]).unwrap();
    }

    #[test]
    fn same_params_names_each_difference() {
        let a = M {
            radius: 0.3,
            grid: 16,
        };
        let b = M {
            radius: 0.4,
            grid: 16,
        };
        same_params(Path::new("x"), "patches", &a, &a).unwrap();
        match same_params(Path::new("x"), "patches", &a, &b) {
            Err(Error::Mismatch { differences, .. }) => {
                assert_eq!(differences.len(), 1);
                assert_eq!(differences[0].key, "radius");
            }
            other => panic!("expected a mismatch, got {other:?}"),
        }
    }
}
