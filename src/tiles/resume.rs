//! Resuming an interrupted tiling: the journal's parameters and input fingerprints must
//! match the command line, and the spill files are brought back to the journal's last
//! checkpoint.

use super::grid::Mode;
use super::inputs::Input;
use super::manifest::{Journal, Params};
use super::{bin, format, Normalization, ValidTileParams};
use crate::error::{Error, Location, Result};
use std::collections::HashSet;
use std::path::Path;

/// Refuses to resume a tiling started with other inputs or parameters, naming each
/// difference in command-line words (`--halo 1 then, 2 now`) and the remedy, `--force`.
///
/// Not [`crate::io::same_params`]: the journal records the parameters resolved (the tile
/// size chosen, the transform computed), so only what was asked can be compared, and the
/// message names flags and files where `Error::Mismatch` names keys.
pub(super) fn check_same(
    params: &ValidTileParams,
    mode: Mode,
    inputs: &[Input],
    p: &Params,
    out: &Path,
) -> Result<()> {
    let mut diffs = Vec::new();
    let rels: Vec<&str> = inputs.iter().map(|i| i.rel.as_str()).collect();
    let had: Vec<&str> = p.inputs.iter().map(|f| f.path.as_str()).collect();
    if rels != had {
        diffs.push(format!("inputs {had:?} then, {rels:?} now"));
    } else {
        for (i, f) in inputs.iter().zip(&p.inputs) {
            if i.bytes != f.bytes || i.mtime_ns != f.mtime_ns {
                diffs.push(format!(
                    "input {} changed since the tiling started (size {} → {} bytes{})",
                    i.path.display(),
                    f.bytes,
                    i.bytes,
                    if i.mtime_ns != f.mtime_ns {
                        ", modification time differs"
                    } else {
                        ""
                    }
                ));
            }
        }
    }
    if mode != p.mode {
        diffs.push(format!("--mode {} then, {mode} now", p.mode));
    }
    if params.halo != p.halo {
        diffs.push(format!("--halo {} then, {} now", p.halo, params.halo));
    }
    let normalized = if p.normalize.is_some() {
        Normalization::Unit
    } else {
        Normalization::None
    };
    if params.normalize != normalized {
        diffs.push(format!(
            "--normalize {normalized} then, {} now",
            params.normalize
        ));
    }
    if params.bounds != p.bounds {
        let show = |b: &Option<crate::points::window::Window>| {
            b.map_or("none".to_string(), |w| w.to_string())
        };
        diffs.push(format!(
            "--bounds {} then, {} now",
            show(&p.bounds),
            show(&params.bounds)
        ));
    }
    match params.tile_size {
        Some(s) if s != p.tile_size => {
            diffs.push(format!("--tile-size {} then, {s} now", p.tile_size))
        }
        None if !p.tile_size_auto => {
            diffs.push(format!("--tile-size {} then, automatic now", p.tile_size))
        }
        _ => {}
    }
    if diffs.is_empty() {
        return Ok(());
    }
    Err(Error::Usage(format!(
        "{} holds a tiling made differently: {}. Rerun with --force to discard it and start over",
        out.display(),
        diffs.join("; ")
    )))
}

/// Brings the spill files to exactly the journal's checkpoint: longer ones are truncated
/// (records written after the checkpoint are binned again), unknown ones removed. A spill
/// shorter than the journal records means data was lost (a machine crash before the page
/// cache reached disk); that cannot be repaired, only restarted.
pub(super) fn restore_spills(journal: &Journal, dir: &Path, dims: usize) -> Result<()> {
    let rb = format::record_bytes(journal.params.normals) as u64;
    let header = format::header_bytes(journal.params.normals) as u64;
    let mut keep = HashSet::new();
    for e in &journal.spills {
        for (kind, n) in [(0, e.core), (1, e.halo)] {
            if n == 0 {
                continue;
            }
            let path = bin::spill_path(dir, e.key, dims, kind);
            // Core spill files start with room for the tile header.
            let want = n * rb + if kind == 0 { header } else { 0 };
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(&path)
                .map_err(|e| Error::io(&path, "cannot reopen spill file", e))?;
            let len = f
                .metadata()
                .map_err(|e| Error::io(&path, "cannot stat", e))?
                .len();
            if len < want {
                return Err(Error::malformed(
                    &path,
                    Location::File,
                    format!("spill file has {len} bytes but the journal's checkpoint records {want}: data was lost; rerun with --force to start over"),
                ));
            }
            if len > want {
                f.set_len(want)
                    .map_err(|e| Error::io(&path, "cannot truncate spill file", e))?;
            }
            keep.insert(path);
        }
    }
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, "cannot list", e))? {
        let p = entry.map_err(|e| Error::io(dir, "cannot list", e))?.path();
        if !keep.contains(&p) {
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, "cannot remove stale spill", e))?;
        }
    }
    Ok(())
}
