//! The crate's one error type.
//!
//! Every input error names the file and, where it has one, the byte offset or record index,
//! and says what was expected (see `STYLE.md`: errors carry the values that explain them).
//! [`Error::is_input_error`] splits them into bad input (exit code 2) and internal or I/O
//! failures (exit code 1) for the binary.

use crate::params::{Difference, ParamError};
use std::fmt;
use std::path::{Path, PathBuf};

/// Result alias used across the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Where in a file an error was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// Nowhere more precise than the file itself.
    File,
    /// A byte offset from the start of the file.
    Byte(u64),
    /// A 1-based line number (ASCII formats).
    Line(u64),
    /// A 0-based record index (point, vertex or face number) within a named element.
    Record {
        /// What is being counted: "point", "vertex", "face", ...
        what: &'static str,
        /// The 0-based index.
        index: u64,
    },
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::File => Ok(()),
            Location::Byte(b) => write!(f, " at byte {b}"),
            Location::Line(l) => write!(f, " at line {l}"),
            Location::Record { what, index } => write!(f, " at {what} {index}"),
        }
    }
}

/// Everything that can go wrong in patchdict.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The file could not be opened, read or written.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The file involved.
        path: PathBuf,
        /// What was being done ("cannot open", "cannot read", ...).
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },

    /// The input is not what its format requires.
    #[error("{}{at}: {what}", path.display())]
    Malformed {
        /// The file involved.
        path: PathBuf,
        /// Where the problem was found.
        at: Location,
        /// What is wrong, and what was expected.
        what: String,
    },

    /// The data ended before the header's point count was reached.
    #[error(
        "{}: truncated: read {read} of the {expected} {} the header promises{}",
        path.display(),
        plural(what),
        detail.as_deref().map(|d| format!(" ({d})")).unwrap_or_default()
    )]
    Truncated {
        /// The file involved.
        path: PathBuf,
        /// What is counted ("point", "vertex", "face").
        what: &'static str,
        /// How many were read before the data ended.
        read: u64,
        /// How many the header claims.
        expected: u64,
        /// Any more precise cause, e.g. the decoder's message.
        detail: Option<String>,
    },

    /// The `las` crate rejected the file (header, VLRs or LAZ stream).
    #[error("{}: invalid LAS/LAZ data: {source}", path.display())]
    Las {
        /// The file involved.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: las::Error,
    },

    /// Writing a Parquet or Arrow output failed.
    #[error("{}: writing Parquet: {source}", path.display())]
    Parquet {
        /// The output file.
        path: PathBuf,
        /// The writer's error (an `ArrowError`, a `ParquetError`, or a message).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },

    /// Another running patchdict holds the output folder's lock.
    #[error("{} is in use by another running patchdict (it holds {}); wait for it or use another --out", path.display(), lock.display())]
    Busy {
        /// The output folder.
        path: PathBuf,
        /// Its lock file.
        lock: PathBuf,
    },

    /// A stage parameter has a value it cannot take (named as a config names it; the
    /// command line renders it as a flag, see [`ParamError::for_cli`]).
    #[error(transparent)]
    Param(#[from] ParamError),

    /// An output folder holds a stage's work made with other parameters or inputs.
    #[error(
        "{} holds {what} made with other parameters or inputs ({}); use another output folder or delete it",
        path.display(),
        differences.iter().map(|d| d.to_string()).collect::<Vec<_>>().join("; ")
    )]
    Mismatch {
        /// The output folder.
        path: PathBuf,
        /// What it holds: "patches", "a tiling", "a model".
        what: &'static str,
        /// Each parameter that differs.
        differences: Vec<Difference>,
    },

    /// A stage of `patchdict run` failed: which run and stage, and why.
    #[error("in run \"{run}\", stage {stage}: {source}")]
    Stage {
        /// The run's name.
        run: String,
        /// `data`, `tile`, `patches`, `train` or `report`.
        stage: &'static str,
        /// The stage's own error.
        #[source]
        source: Box<Error>,
    },

    /// A command-line argument or parameter is invalid.
    #[error("{0}")]
    Usage(String),

    /// A bug or an environment failure that is not the input's fault (a worker thread
    /// that panicked or failed).
    #[error("internal error: {0}")]
    Internal(String),
}

fn plural(what: &str) -> String {
    match what {
        "vertex" => "vertices".into(),
        w => format!("{w}s"),
    }
}

impl Error {
    /// True when the error is the user's input (exit code 2), false for internal or I/O
    /// failures (exit code 1).
    pub fn is_input_error(&self) -> bool {
        match self {
            Error::Io { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::NotFound
                    | std::io::ErrorKind::IsADirectory
                    | std::io::ErrorKind::PermissionDenied
                    | std::io::ErrorKind::UnexpectedEof
                    | std::io::ErrorKind::InvalidData
            ),
            Error::Malformed { .. } | Error::Truncated { .. } | Error::Las { .. } => true,
            Error::Usage(_) | Error::Param(_) | Error::Mismatch { .. } | Error::Busy { .. } => true,
            Error::Stage { source, .. } => source.is_input_error(),
            Error::Parquet { .. } | Error::Internal(_) => false,
        }
    }

    /// Shorthand for a Parquet or Arrow writing error on `path`.
    pub fn parquet(
        path: &Path,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        Error::Parquet {
            path: path.to_path_buf(),
            source: source.into(),
        }
    }

    /// Shorthand for an I/O error on `path`.
    pub fn io(path: &Path, what: &'static str, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            what,
            source,
        }
    }

    /// Shorthand for a malformed-input error on `path`.
    pub fn malformed(path: &Path, at: Location, what: impl Into<String>) -> Self {
        Error::Malformed {
            path: path.to_path_buf(),
            at,
            what: what.into(),
        }
    }
}

/// Whether a panic at `loc` happened in the source of one of the dependency `crates`
/// (`"laz"`, `"parquet"`): a crate's files lie under a folder named `NAME-VERSION`. Those
/// crates panic on some corrupt input, and patchdict catches the panics where it calls
/// them and reports the input instead; the CLI's panic hook keeps quiet for them, and the
/// fuzz targets let them unwind to that guard.
pub fn panicked_in(loc: Option<&std::panic::Location<'_>>, crates: &[&str]) -> bool {
    loc.is_some_and(|l| file_in(l.file(), crates))
}

/// Whether source file `file` has a folder `NAME-VERSION` for a name in `crates`.
fn file_in(file: &str, crates: &[&str]) -> bool {
    file.split(['/', '\\']).any(|dir| {
        crates
            .iter()
            .any(|c| dir.strip_prefix(c).is_some_and(|v| v.starts_with('-')))
    })
}

#[cfg(test)]
mod panic_location_tests {
    use super::{file_in, panicked_in};

    #[test]
    fn a_crate_is_a_folder_named_for_it_and_its_version() {
        assert!(!panicked_in(
            Some(std::panic::Location::caller()),
            &["laz", "parquet"]
        ));
        assert!(!panicked_in(None, &["parquet"]));
        // The registry's layout, on Unix and on Windows; `parquet_derive-…` is another crate.
        for (file, want) in [
            (
                "/root/.cargo/registry/src/index/parquet-60.2.0/src/util/bit_util.rs",
                true,
            ),
            (
                r"C:\cargo\registry\src\index\laz-0.9.2\src\las\point10.rs",
                true,
            ),
            (
                "/root/.cargo/registry/src/index/parquet_derive-60.2.0/src/lib.rs",
                false,
            ),
            ("src/dict/signals.rs", false),
        ] {
            assert_eq!(file_in(file, &["laz", "parquet"]), want, "{file}");
        }
    }
}
