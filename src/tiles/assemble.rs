//! Pass 3: turn each tile's two spill files into one tile file (header, core records, halo
//! records), in parallel over tiles, each written under a temporary name and renamed when
//! complete. A tile file already present under its final name is complete by construction
//! and is kept, so a rerun after a kill redoes only the tiles that were not finished.

use super::bin::{spill_path, tile_name};
use super::format::{Checksum, TileFile, TileHeader, CHECKSUM_AT};
use super::grid::Grid;
use super::manifest::{SpillEntry, TileEntry};
use super::Progress;
use crate::atomic::AtomicFile;
use crate::error::{Error, Location, Result};
use rayon::prelude::*;
use std::fs::File;
use std::io::{Read, Write};
use std::os::unix::fs::FileExt;
use std::path::Path;

/// Bytes each assembling thread copies at a time.
pub(super) const COPY_BYTES: usize = 1 << 20;

/// Assembles every tile of `spills` into `tiles_dir`, returning the manifest entries in key
/// order.
pub(super) fn run(
    grid: &Grid,
    normals: bool,
    spills: &[SpillEntry],
    spill_dir: &Path,
    tiles_dir: &Path,
    pool: &rayon::ThreadPool,
    progress: &Progress,
) -> Result<Vec<TileEntry>> {
    let dims = grid.mode.dims();
    pool.install(|| {
        spills
            .par_iter()
            .map(|s| {
                let e = one(grid, normals, s, spill_dir, tiles_dir)?;
                progress.assembled.inc(s.core + s.halo);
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
) -> Result<TileEntry> {
    let dims = grid.mode.dims();
    let (min, max) = grid.core_box(s.key);
    let header = TileHeader {
        dims: dims as u32,
        normals,
        key: s.key,
        core: s.core,
        halo: s.halo,
        min,
        max,
    };
    let name = format!("{}.pdt", tile_name(s.key, dims));
    let dest = tiles_dir.join(&name);
    let checksum = match existing(&dest, &header)? {
        Some(sum) => sum,
        None => write(&dest, &header, s, spill_dir)?,
    };
    Ok(TileEntry {
        key: s.key[..dims].to_vec(),
        min: min[..dims].to_vec(),
        max: max[..dims].to_vec(),
        core: s.core,
        halo: s.halo,
        file: format!("tiles/{name}"),
        bytes: header.file_bytes(),
        checksum: format!("{checksum:016x}"),
    })
}

/// The checksum of a finished tile file that matches `header`, if there is one. A file
/// that exists but does not match, or whose checksum fails (tile files are renamed into
/// place without an fsync, so a machine crash can leave one whose data never reached the
/// disk), is removed and rebuilt.
fn existing(dest: &Path, header: &TileHeader) -> Result<Option<u64>> {
    if !dest.exists() {
        return Ok(None);
    }
    let ok = TileFile::open(dest)
        .ok()
        .filter(|t| t.header() == header && t.verify().is_ok())
        .is_some();
    if !ok {
        std::fs::remove_file(dest).map_err(|e| Error::io(dest, "cannot remove stale tile", e))?;
        return Ok(None);
    }
    let mut f = File::open(dest).map_err(|e| Error::io(dest, "cannot open", e))?;
    let mut b = [0u8; CHECKSUM_AT + 8];
    f.read_exact(&mut b)
        .map_err(|e| Error::io(dest, "cannot read", e))?;
    let mut c = [0u8; 8];
    c.copy_from_slice(&b[CHECKSUM_AT..]);
    Ok(Some(u64::from_le_bytes(c)))
}

fn write(dest: &Path, header: &TileHeader, s: &SpillEntry, spill_dir: &Path) -> Result<u64> {
    let out = AtomicFile::create(dest)?;
    let mut h = out.handle()?;
    let tmp = out.temp_path().to_path_buf();
    let head = header.encode();
    let mut sum = Checksum::default();
    sum.update(&head);
    h.write_all(&head)
        .map_err(|e| Error::io(&tmp, "cannot write tile", e))?;
    let rb = header.record_bytes() as u64;
    let mut buf = vec![0u8; COPY_BYTES - COPY_BYTES % rb as usize];
    for (kind, records) in [(0, s.core), (1, s.halo)] {
        let path = spill_path(spill_dir, s.key, header.dims as usize, kind);
        let want = records * rb;
        if want == 0 {
            continue;
        }
        let mut f = File::open(&path).map_err(|e| Error::io(&path, "cannot open spill file", e))?;
        let len = f
            .metadata()
            .map_err(|e| Error::io(&path, "cannot stat", e))?
            .len();
        if len != want {
            return Err(Error::malformed(
                &path,
                Location::File,
                format!("spill file has {len} bytes, the journal expects {want}: the work folder was modified; rerun with --force"),
            ));
        }
        let mut left = want;
        while left > 0 {
            let n = (buf.len() as u64).min(left) as usize;
            f.read_exact(&mut buf[..n])
                .map_err(|e| Error::io(&path, "cannot read spill file", e))?;
            sum.update(&buf[..n]);
            h.write_all(&buf[..n])
                .map_err(|e| Error::io(&tmp, "cannot write tile", e))?;
            left -= n as u64;
        }
    }
    let checksum = sum.finish();
    h.write_all_at(&checksum.to_le_bytes(), CHECKSUM_AT as u64)
        .map_err(|e| Error::io(&tmp, "cannot write tile", e))?;
    drop(h);
    out.commit_unsynced()?;
    Ok(checksum)
}
