//! The spill writers: each appends the buffers it is sent to `KEY.core` / `KEY.halo` spill
//! files, through a small LRU of open files, and hands every emptied buffer back to the
//! pool.

use super::{spill_path, CORE};
use crate::error::{Error, Result};
use crate::progress::{Observer, Phase};
use crate::tiles::grid::Key;
use crossbeam::channel::{Receiver, Sender};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

/// Open spill files each writer keeps.
const OPEN_FILES_PER_WRITER: usize = 64;

/// What the binner sends a writer.
pub(super) enum Msg {
    /// Append `buf`, `records` records, to tile `key`'s spill file of `kind`.
    Data {
        /// The tile.
        key: Key,
        /// `CORE` or `HALO`.
        kind: usize,
        /// Records in `buf`.
        records: u64,
        /// The records; returned to the pool once written.
        buf: Vec<u8>,
    },
    /// Reply once everything sent before has been written.
    Barrier(Sender<()>),
}

/// The error the binner reports when a writer has stopped (the writer's own error, if it
/// has one, replaces it at the end of the pass).
pub(super) fn writer_failed() -> Error {
    Error::Internal("a spill writer failed".into())
}

/// A spill writer: appends buffers to spill files, returns them to the pool, and reports
/// each core buffer's records as [`Phase::TileWritten`].
pub(super) fn writer(
    rx: Receiver<Msg>,
    free: Sender<Vec<u8>>,
    dir: &Path,
    dims: usize,
    header_bytes: usize,
    failed: &AtomicBool,
    observer: &dyn Observer,
) -> Result<()> {
    // Whatever ends this thread, a panic included, the binner must stop waiting on it.
    struct SetOnPanic<'a>(&'a AtomicBool);
    impl Drop for SetOnPanic<'_> {
        fn drop(&mut self) {
            if std::thread::panicking() {
                self.0.store(true, Ordering::Relaxed);
            }
        }
    }
    let _guard = SetOnPanic(failed);
    let mut open: Vec<((Key, usize), File, u64)> = Vec::new();
    let mut tick = 0u64;
    let mut err: Option<Error> = None;
    for msg in rx {
        match msg {
            Msg::Data {
                key,
                kind,
                records,
                mut buf,
            } => {
                if err.is_none() {
                    tick += 1;
                    let r = append(&mut open, tick, dir, (key, dims, kind), header_bytes, &buf);
                    if let Err(e) = r {
                        failed.store(true, Ordering::Relaxed);
                        err = Some(e);
                        open.clear();
                    } else if kind == CORE {
                        observer.advance(Phase::TileWritten, records);
                    }
                }
                buf.clear();
                let _ = free.send(buf);
            }
            Msg::Barrier(reply) => {
                let _ = reply.send(());
            }
        }
    }
    err.map_or(Ok(()), Err)
}

/// Appends `buf` to a spill file. A core spill file starts with `header_bytes` of zeros:
/// it becomes the tile file itself at assembly (header filled in, halo appended, renamed),
/// so core records, the bulk of the data, are written once.
fn append(
    open: &mut Vec<((Key, usize), File, u64)>,
    tick: u64,
    dir: &Path,
    (key, dims, kind): (Key, usize, usize),
    header_bytes: usize,
    buf: &[u8],
) -> Result<()> {
    let slot = match open.iter().position(|(id, _, _)| *id == (key, kind)) {
        Some(i) => i,
        None => {
            if open.len() >= OPEN_FILES_PER_WRITER {
                // Evict the least recently used.
                if let Some(lru) = open
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, (_, _, t))| *t)
                    .map(|(i, _)| i)
                {
                    open.swap_remove(lru);
                }
            }
            let path = spill_path(dir, key, dims, kind);
            let mut f = OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(|e| Error::io(&path, "cannot open spill file", e))?;
            if kind == CORE {
                let len = f
                    .metadata()
                    .map_err(|e| Error::io(&path, "cannot stat spill file", e))?
                    .len();
                if len == 0 {
                    f.write_all(&vec![0u8; header_bytes])
                        .map_err(|e| Error::io(&path, "cannot write spill file", e))?;
                }
            }
            open.push(((key, kind), f, tick));
            open.len() - 1
        }
    };
    let entry = &mut open[slot];
    entry.2 = tick;
    entry.1.write_all(buf).map_err(|e| {
        Error::io(
            &spill_path(dir, key, dims, kind),
            "cannot write spill file",
            e,
        )
    })
}
