//! How a run can fail, each way with its exit code.

use std::fmt;
use std::io;
use std::path::PathBuf;

/// A failed run, naming the file it concerns: the output, or the input `copc` reads.
#[derive(Debug)]
pub enum Error {
    /// The arguments cannot produce a valid file (exit code 2, like clap's own errors).
    Usage { file: PathBuf, what: String },
    /// Creating or writing the file failed (exit code 1).
    Io { file: PathBuf, source: io::Error },
    /// The las crate refused to write (exit code 1).
    Las { file: PathBuf, source: las::Error },
    /// `copc`'s input cannot be read as LAS/LAZ (exit code 1).
    Input { file: PathBuf, source: las::Error },
}

impl Error {
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Usage { .. } => 2,
            Error::Io { .. } | Error::Las { .. } | Error::Input { .. } => 1,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Usage { file, what } => write!(f, "{}: {what}", file.display()),
            Error::Io { file, source } => write!(f, "{}: {source}", file.display()),
            Error::Las { file, source } => write!(f, "{}: {source}", file.display()),
            Error::Input { file, source } => {
                write!(f, "{}: cannot read it as LAS/LAZ: {source}", file.display())
            }
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Usage { .. } => None,
            Error::Io { source, .. } => Some(source),
            Error::Las { source, .. } | Error::Input { source, .. } => Some(source),
        }
    }
}
