//! Pass 3: turn each tile's spill files into its tile file, in parallel over tiles. The
//! core spill file already is the tile file minus its header (binning reserved the room),
//! so only the halo records are copied: it is checksummed, the halo appended, the header
//! written and the file renamed into `tiles/`. A tile file present under its final name
//! is complete by construction and is kept, so a rerun after a kill redoes only the tiles
//! that were not finished.

use super::bin::{spill_path, tile_name};
use super::format::{Checksum, TileHeader, CHECKSUM_AT};
use super::grid::{Grid, Key};
use super::manifest::{SpillEntry, TileEntry};
use crate::error::{Error, Location, Result};
use crate::progress::{Observer, Phase};
use rayon::prelude::*;
use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::Path;

/// Bytes each assembling thread copies at a time.
pub(super) const COPY_BYTES: usize = 1 << 20;

/// Assembles every tile of `spills` into `tiles_dir`, returning the manifest entries in key
/// order; each tile done is reported as [`Phase::TileAssemble`].
pub(super) fn run(
    grid: &Grid,
    normals: bool,
    spills: &[SpillEntry],
    spill_dir: &Path,
    tiles_dir: &Path,
    pool: &rayon::ThreadPool,
    observer: &dyn Observer,
) -> Result<Vec<TileEntry>> {
    let dims = grid.mode.dims();
    pool.install(|| {
        spills
            .par_iter()
            // One copy buffer per rayon job, not per tile: zeroing 1 MiB for each of 100k
            // small tiles cost more than copying them.
            .map_init(Vec::new, |buf, s| {
                let e = one(grid, normals, s, spill_dir, tiles_dir, buf)?;
                observer.advance(Phase::TileAssemble, 1);
                Ok(e)
            })
            .collect::<Result<Vec<_>>>()
    })
    .map(|mut v| {
        v.sort_by(|a, b| a.key.cmp(&b.key));
        debug_assert!(v.iter().all(|e| e.key.len() == dims));
        v
    })
}

fn one(
    grid: &Grid,
    normals: bool,
    s: &SpillEntry,
    spill_dir: &Path,
    tiles_dir: &Path,
    buf: &mut Vec<u8>,
) -> Result<TileEntry> {
    if buf.len() < COPY_BYTES {
        buf.resize(COPY_BYTES, 0);
    }
    let header = header(grid, normals, s.key, s.core, s.halo);
    let dest = tiles_dir.join(file_name(&header));
    let checksum = match existing(&dest, &header, buf)? {
        Some(sum) => sum,
        None => {
            let sum = finish(&dest, &header, s, spill_dir, buf)?;
            fail_point();
            sum
        }
    };
    Ok(entry(&header, checksum))
}

/// The header of the tile `key` of `grid` with `core` and `halo` records.
pub(super) fn header(grid: &Grid, normals: bool, key: Key, core: u64, halo: u64) -> TileHeader {
    let (min, max) = grid.core_box(key);
    TileHeader {
        dims: grid.mode.dims() as u32,
        normals,
        key,
        core,
        halo,
        min,
        max,
    }
}

/// A tile's file name in `tiles/`.
pub(super) fn file_name(h: &TileHeader) -> String {
    format!("{}.pdt", tile_name(h.key, h.dims as usize))
}

/// The manifest entry of the finished tile `h` with its checksum.
pub(super) fn entry(h: &TileHeader, checksum: u64) -> TileEntry {
    let dims = h.dims as usize;
    TileEntry {
        key: h.key[..dims].to_vec(),
        min: h.min[..dims].to_vec(),
        max: h.max[..dims].to_vec(),
        core: h.core,
        halo: h.halo,
        file: format!("tiles/{}", file_name(h)),
        bytes: h.file_bytes(),
        checksum: format!("{checksum:016x}"),
    }
}

/// A test hook: with `PATCHDICT_TEST_ABORT_AFTER_TILES=N` in the environment the process
/// aborts (as abruptly as `kill -9`) once N tiles have been renamed into place, so the
/// tests can land a crash inside assembly deterministically.
fn fail_point() {
    use std::sync::atomic::{AtomicU64, Ordering};
    static DONE: AtomicU64 = AtomicU64::new(0);
    static LIMIT: std::sync::OnceLock<Option<u64>> = std::sync::OnceLock::new();
    let limit = LIMIT.get_or_init(|| {
        std::env::var("PATCHDICT_TEST_ABORT_AFTER_TILES")
            .ok()
            .and_then(|v| v.parse().ok())
    });
    if let Some(n) = *limit {
        if DONE.fetch_add(1, Ordering::SeqCst) + 1 >= n {
            std::process::abort();
        }
    }
}

/// The checksum of a finished tile file, if `dest` exists. Tile files are renamed into
/// place without an fsync (see ARCHITECTURE.md, "Durability"), so one found on a rerun is
/// checked in full; a damaged one cannot be rebuilt, because its core spill became it.
pub(super) fn existing(dest: &Path, header: &TileHeader, buf: &mut [u8]) -> Result<Option<u64>> {
    if !dest.exists() {
        return Ok(None);
    }
    let damaged = |what: String| {
        Error::malformed(
            dest,
            Location::File,
            format!("{what}; the output folder was modified, or the machine crashed before the tile reached the disk: rerun with --force"),
        )
    };
    // Streamed through a buffer, not mapped: mapped pages would count against the memory
    // budget, one whole tile per thread.
    let mut f = File::open(dest).map_err(|e| Error::io(dest, "cannot open", e))?;
    let len = f
        .metadata()
        .map_err(|e| Error::io(dest, "cannot stat", e))?
        .len();
    let mut head = vec![0u8; header.header_bytes()];
    f.read_exact(&mut head)
        .map_err(|e| Error::io(dest, "cannot read", e))?;
    let found = TileHeader::decode(dest, &head, len)?;
    if &found != header {
        return Err(damaged("tile does not match the journal".into()));
    }
    let mut stored = [0u8; 8];
    stored.copy_from_slice(&head[CHECKSUM_AT..CHECKSUM_AT + 8]);
    let stored = u64::from_le_bytes(stored);
    head[CHECKSUM_AT..CHECKSUM_AT + 8].fill(0);
    let mut sum = Checksum::default();
    sum.update(&head);
    loop {
        let n = f.read(buf).map_err(|e| Error::io(dest, "cannot read", e))?;
        if n == 0 {
            break;
        }
        sum.update(&buf[..n]);
    }
    if sum.finish() != stored {
        return Err(damaged(format!(
            "tile checksum mismatch: stored {stored:016x}, computed {:016x}",
            sum.finish()
        )));
    }
    Ok(Some(stored))
}

/// Turns the core spill file into the tile file: drops whatever a killed run appended,
/// checksums the core records, appends the halo records, writes the header, renames it
/// into `tiles/`.
fn finish(
    dest: &Path,
    header: &TileHeader,
    s: &SpillEntry,
    spill_dir: &Path,
    buf: &mut [u8],
) -> Result<u64> {
    let dims = header.dims as usize;
    let core_path = spill_path(spill_dir, s.key, dims, 0);
    let rb = header.record_bytes() as u64;
    let hb = header.header_bytes() as u64;
    let core_end = hb + s.core * rb;
    let f = OpenOptions::new()
        .read(true)
        .write(true)
        .open(&core_path)
        .map_err(|e| Error::io(&core_path, "cannot open spill file", e))?;
    let len = f
        .metadata()
        .map_err(|e| Error::io(&core_path, "cannot stat", e))?
        .len();
    if len < core_end {
        return Err(Error::malformed(
            &core_path,
            Location::File,
            format!("spill file has {len} bytes, the journal expects {core_end}: the work folder was modified; rerun with --force"),
        ));
    }
    if len > core_end {
        f.set_len(core_end)
            .map_err(|e| Error::io(&core_path, "cannot truncate spill file", e))?;
    }
    let mut head = header.encode();
    let mut sum = Checksum::default();
    sum.update(&head);
    sum.read_spill(&f, &core_path, hb..core_end, buf, |_| Ok(()))?;
    let mut at = core_end;
    let halo_path = spill_path(spill_dir, s.key, dims, 1);
    if s.halo > 0 {
        let h = File::open(&halo_path)
            .map_err(|e| Error::io(&halo_path, "cannot open spill file", e))?;
        let want = s.halo * rb;
        let hlen = h
            .metadata()
            .map_err(|e| Error::io(&halo_path, "cannot stat", e))?
            .len();
        if hlen != want {
            return Err(Error::malformed(
                &halo_path,
                Location::File,
                format!("spill file has {hlen} bytes, the journal expects {want}: the work folder was modified; rerun with --force"),
            ));
        }
        sum.read_spill(&h, &halo_path, 0..want, buf, |piece| {
            f.write_all_at(piece, at)
                .map_err(|e| Error::io(&core_path, "cannot write spill file", e))?;
            at += piece.len() as u64;
            Ok(())
        })?;
    }
    let checksum = sum.finish();
    head[CHECKSUM_AT..CHECKSUM_AT + 8].copy_from_slice(&checksum.to_le_bytes());
    f.write_all_at(&head, 0)
        .map_err(|e| Error::io(&core_path, "cannot write spill file", e))?;
    drop(f);
    // The rename is the commit: `tiles/` never holds a partial tile.
    std::fs::rename(&core_path, dest)
        .map_err(|e| Error::io(dest, "cannot move the finished tile to", e))?;
    // The halo spill is spent: removed here, in parallel over tiles, rather than with the
    // spill folder after the manifest, one thread unlinking a thousand files and dropping
    // their cached pages. A kill before this line leaves it for that final removal.
    if s.halo > 0 {
        super::remove_any(&halo_path)?;
    }
    Ok(checksum)
}
