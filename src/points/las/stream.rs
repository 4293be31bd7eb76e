//! Uncompressed LAS: the point records read through a sliding memory map, one chunk at a time.

use super::record::RecordLayout;
use crate::error::{Error, Result};
use crate::points::PointChunk;
use std::fs::File;
use std::path::PathBuf;

/// Uncompressed LAS records read through a sliding memory map.
pub(crate) struct LasStream {
    pub(super) path: PathBuf,
    pub(super) file: File,
    pub(super) layout: RecordLayout,
    pub(super) data_offset: u64,
    pub(super) total: u64,
    /// Whole records present in the file (less than `total` for a truncated file).
    pub(super) available: u64,
    pub(super) next: u64,
}

impl LasStream {
    /// Decodes up to `max` records into `out`; returns how many, 0 at the end.
    pub(crate) fn read_chunk(&mut self, max: usize, out: &mut PointChunk) -> Result<usize> {
        if self.next >= self.total {
            return Ok(0);
        }
        if self.next >= self.available {
            return Err(Error::Truncated {
                path: self.path.clone(),
                what: "point",
                read: self.next,
                expected: self.total,
                detail: Some(format!(
                    "the point data holds {} whole records of {} bytes",
                    self.available, self.layout.len
                )),
            });
        }
        let n = (max as u64).min(self.available - self.next);
        let start = self.data_offset + self.next * self.layout.len as u64;
        let aligned = start - start % page_size();
        let skip = (start - aligned) as usize;
        let len = skip + n as usize * self.layout.len;
        // SAFETY: the map is read-only and lives only for this call. It covers bytes that
        // were inside the file when it was opened (`available` was computed from its length).
        // If another process truncates the file while we read, touching the lost pages
        // raises SIGBUS: the documented risk of mapping files (as in ripgrep), accepted
        // because scans are inputs nobody edits while we read them.
        let map = unsafe {
            memmap2::MmapOptions::new()
                .offset(aligned)
                .len(len)
                .map(&self.file)
        }
        .map_err(|e| Error::io(&self.path, "cannot map point data", e))?;
        // Ask for the whole window to be read ahead now. `Sequential` (read ahead on each
        // fault, drop pages behind) cost more in the fault path than it saved: tiling 20M
        // points, 7 alternated runs, was 1.05x (1,024 tiles) and 1.13x (9 tiles) faster
        // with `WillNeed`. The window is unmapped after the chunk, so the resident set is
        // the same either way.
        let _ = map.advise(memmap2::Advice::WillNeed);
        self.layout.decode(&map[skip..], out);
        self.next += n;
        Ok(n as usize)
    }
}

fn page_size() -> u64 {
    // 64 KiB is a multiple of every page size Linux uses on x86-64 and aarch64 (4, 16 and
    // 64 KiB), so an offset aligned to it is always a valid map offset.
    64 * 1024
}
