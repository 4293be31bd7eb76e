//! `_manifest.json` of a patch folder: the recorded parameters, the closed shards and the
//! totals, and the checks that `train` and `encode` run on a folder before reading it.

use super::params::ValidPatchParams;
use super::shards;
use crate::error::{Error, Location, Result};
use crate::io::read_json;
use crate::tiles::format::TileFile;
use crate::tiles::manifest::{Manifest as TilesManifest, TileEntry};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The manifest's name in a patch folder; written last, and rewritten as each shard closes.
pub const MANIFEST: &str = "_manifest.json";

/// The parameters a patch folder records: the checked patch parameters and the tiling
/// they were applied to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunParams {
    /// The checked patch parameters.
    #[serde(flatten)]
    pub patch: ValidPatchParams,
    /// The tiles manifest's tile count and points, to notice a retiling.
    pub tiles: usize,
    /// Points in the tiling.
    pub points: u64,
    /// XXH64 of the tiles' manifest.json: a retiling, even one with the same tile count,
    /// is noticed.
    pub tiles_manifest: String,
}

/// One closed shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    /// File name in the output folder.
    pub file: String,
    /// Rows.
    pub rows: u64,
    /// Tiles it covers: `[first, end)` in the tiles manifest's order.
    pub tiles: [usize; 2],
    /// File size.
    pub bytes: u64,
    /// XXH64 of the file, hex ([`shards::verify`]).
    pub xxh64: String,
}

impl ShardEntry {
    /// Checks the shard in `dir` against its recorded size and checksum.
    pub fn verify(&self, dir: &Path) -> Result<()> {
        let path = dir.join(&self.file);
        let sum = u64::from_str_radix(&self.xxh64, 16).map_err(|_| {
            Error::malformed(
                &dir.join(MANIFEST),
                Location::File,
                format!("shard {}: xxh64 is not 16 hex digits", self.file),
            )
        })?;
        shards::verify(&path, self.bytes, sum)
    }
}

/// Verifies a patch folder for the stages that read one (`train`, `encode`), if `dir` has a
/// `_manifest.json`: the run must be complete, every shard it lists must match its size and
/// XXH64, and no other `*.parquet` may be there (one a killed run closed but never listed,
/// which `patches` would delete on resume, or a stranger's). Returns whether a manifest was
/// found; a folder without one is plain Parquet, read as it is.
pub fn verify_folder(dir: &Path) -> Result<bool> {
    let path = dir.join(MANIFEST);
    if !path.is_file() {
        return Ok(false);
    }
    let m: PatchManifest = read_json(&path)?;
    if !m.complete {
        return Err(Error::Usage(format!(
            "{} is an unfinished `patchdict patches` output ({} tiles done); rerun patches to finish it first",
            dir.display(),
            m.totals.tiles
        )));
    }
    for s in &m.shards {
        s.verify(dir)?;
    }
    let listed: std::collections::HashSet<&str> =
        m.shards.iter().map(|s| s.file.as_str()).collect();
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, "cannot list", e))? {
        let e = e.map_err(|e| Error::io(dir, "cannot list", e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".parquet") && !name.starts_with('.') && !listed.contains(name.as_str()) {
            return Err(Error::malformed(
                &e.path(),
                Location::File,
                "not listed in the folder's _manifest.json: not a shard of this patch run; move it elsewhere",
            ));
        }
    }
    Ok(true)
}

/// Totals.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Totals {
    /// Tiles done.
    pub tiles: usize,
    /// Patches (seeds in cores).
    pub patches: u64,
    /// Patches not written, by reason: support below `min_points`.
    #[serde(default)]
    pub few_points: u64,
    /// How many patches (written or not) had each support size, sizes above
    /// [`SUPPORT_SIZES_CAP`] counted as the cap: what the median support and the suggested
    /// radius come from.
    #[serde(default)]
    pub support_sizes: std::collections::BTreeMap<u32, u64>,
    /// Rows (written patches × rotations).
    pub rows: u64,
    /// Tile points processed (core and halo).
    pub points: u64,
    /// Core points whose normal neighbourhood reached past the halo.
    pub normals_at_halo_edge: u64,
    /// Points with no seed within R.
    pub unassigned: u64,
}

/// Support sizes above this count as this in [`Totals::support_sizes`].
pub const SUPPORT_SIZES_CAP: u32 = 4096;

impl Totals {
    /// Adds the totals of the tiles after these (a later shard's), so that the groups'
    /// totals added in order give the run's.
    pub fn add(&mut self, o: &Totals) {
        self.tiles += o.tiles;
        self.patches += o.patches;
        self.few_points += o.few_points;
        for (&size, &count) in &o.support_sizes {
            *self.support_sizes.entry(size).or_insert(0) += count;
        }
        self.rows += o.rows;
        self.points += o.points;
        self.normals_at_halo_edge += o.normals_at_halo_edge;
        self.unassigned += o.unassigned;
    }

    /// The totals of one tile's result.
    pub fn of_tile(r: &super::extract::TileResult) -> Totals {
        Totals {
            tiles: 1,
            patches: r.patches,
            few_points: r.few_points,
            support_sizes: r.support_sizes.clone(),
            rows: r.rows,
            points: r.points,
            normals_at_halo_edge: r.normals_at_halo_edge,
            unassigned: r.unassigned,
        }
    }

    /// The median support size over every patch (the lower median), if any.
    pub fn median_support(&self) -> Option<u32> {
        let n: u64 = self.support_sizes.values().sum();
        let mut seen = 0;
        for (&size, &count) in &self.support_sizes {
            seen += count;
            if 2 * seen >= n {
                return Some(size);
            }
        }
        None
    }
}

/// `DIR/_manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatchManifest {
    /// 1.
    pub version: u32,
    /// Parameters.
    pub params: RunParams,
    /// Closed shards in order.
    pub shards: Vec<ShardEntry>,
    /// Totals over the closed shards.
    pub totals: Totals,
    /// Every tile is in a closed shard.
    pub complete: bool,
    /// The tiles folder where the last run found it, relative to this folder when they
    /// share a parent (else resolved): where the report finds a sample patch's support
    /// points (`patches.png`). Informational, so not a parameter: a moved tiles folder with
    /// the same manifest resumes.
    #[serde(default)]
    pub tiles_dir: String,
}

/// `part-NNNNN.parquet`.
pub(super) fn is_shard_name(name: &str) -> bool {
    name.strip_prefix("part-")
        .and_then(|n| n.strip_suffix(".parquet"))
        .is_some_and(|d| d.len() == 5 && d.bytes().all(|b| b.is_ascii_digit()))
}

/// Tiles-manifest entries whose shape would break the stage (a hostile or hand-edited
/// manifest): key, min and max must have one entry per tiled axis. Public for the fuzz
/// target.
#[doc(hidden)]
pub fn check_entries(path: &Path, tm: &TilesManifest) -> Result<()> {
    let dims = tm.mode.dims();
    for (i, t) in tm.tiles.iter().enumerate() {
        if t.key.len() != dims || t.min.len() != dims || t.max.len() != dims {
            return Err(Error::malformed(
                path,
                Location::Record {
                    what: "tile",
                    index: i as u64,
                },
                format!(
                    "key, min and max need {dims} entries each for a {} tiling",
                    tm.mode.name()
                ),
            ));
        }
        if t.key.iter().any(|k| i32::try_from(*k).is_err()) {
            return Err(Error::malformed(
                path,
                Location::Record {
                    what: "tile",
                    index: i as u64,
                },
                format!("key {:?} does not fit the shards' i32 tile columns", t.key),
            ));
        }
    }
    Ok(())
}

/// Opens the tile of manifest entry `t` at `path` and checks its checksum, and that its
/// header agrees with the entry.
pub(super) fn open_tile(path: &Path, t: &TileEntry) -> Result<TileFile> {
    let tile = TileFile::open(path)?;
    tile.verify()?;
    let h = tile.header();
    if h.core != t.core || h.halo != t.halo || h.key[..t.key.len()] != t.key[..] {
        return Err(Error::malformed(
            path,
            Location::File,
            format!(
                "the tile holds key {:?} with {} core and {} halo points, the tiles manifest says {:?}, {} and {}",
                h.key, h.core, h.halo, t.key, t.core, t.halo
            ),
        ));
    }
    Ok(tile)
}

pub(super) fn empty(params: RunParams, tiles_dir: String) -> PatchManifest {
    PatchManifest {
        version: 1,
        params,
        shards: Vec::new(),
        totals: Totals::default(),
        complete: false,
        tiles_dir,
    }
}
