//! `manifest.json` (what consumers read) and the journal (what a rerun resumes from).
//!
//! The manifest is written once, atomically, when every tile is complete. It holds no
//! timestamps and no absolute paths, so the same inputs give the same manifest bytes. The
//! journal, `DIR/.work/journal.json`, is rewritten atomically at every checkpoint; it holds
//! the resolved parameters, each input's size and mtime (to detect a changed input), and
//! how far binning got.

use super::grid::{Key, Mode};
use crate::error::Result;
use crate::io::read_json;
use crate::points::window::Window;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The manifest's format version.
pub const MANIFEST_VERSION: u32 = 1;
/// The journal's format version.
pub const JOURNAL_VERSION: u32 = 2;

/// The `--normalize unit` transform: `tile = (input − offset) · scale`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Normalize {
    /// `2 / longest extent`, so the longest axis spans [−1, 1] (paper §II.A).
    pub scale: f64,
    /// The input bounding box's centre.
    pub offset: [f64; 3],
}

impl Normalize {
    /// Applies the transform.
    #[inline]
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        [
            (p[0] - self.offset[0]) * self.scale,
            (p[1] - self.offset[1]) * self.scale,
            (p[2] - self.offset[2]) * self.scale,
        ]
    }

    /// Undoes [`Normalize::apply`]: input coordinates from tile ones.
    #[inline]
    pub fn invert(&self, p: [f64; 3]) -> [f64; 3] {
        [
            p[0] / self.scale + self.offset[0],
            p[1] / self.scale + self.offset[1],
            p[2] / self.scale + self.offset[2],
        ]
    }
}

/// One input as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputEntry {
    /// Relative to the output folder when possible, else as given.
    pub path: String,
    /// `las`, `laz` or `ply`.
    pub format: String,
    /// File size in bytes.
    pub bytes: u64,
    /// Points the header claims; with `dropped` (and `outside`) removed, the points tiled.
    pub points: u64,
    /// Points dropped for a NaN or infinite coordinate.
    pub dropped: u64,
    /// With `--bounds`: the points outside the window, left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outside: Option<u64>,
    /// The global index of this input's first point: a tile record's `source` minus
    /// `first` is the point's position in this file.
    pub first: u64,
    /// Every point of the input is in the tiles.
    pub done: bool,
}

/// One tile as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TileEntry {
    /// 2 entries in xy mode, 3 in xyz.
    pub key: Vec<i64>,
    /// The core box's lower corner (tiled axes only).
    pub min: Vec<f64>,
    /// The core box's upper corner (tiled axes only); the core is `min ≤ p < max`.
    pub max: Vec<f64>,
    /// Core points.
    pub core: u64,
    /// Halo points (copies of other tiles' core points within `halo` of this core box).
    pub halo: u64,
    /// The tile file, relative to the manifest.
    pub file: String,
    /// The tile file's size.
    pub bytes: u64,
    /// The XXH64 checksum stored in the tile header, as 16 hex digits.
    pub checksum: String,
}

/// `DIR/manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// `xy` or `xyz`.
    pub mode: Mode,
    /// The core edge length.
    pub tile_size: f64,
    /// The halo width.
    pub halo: f64,
    /// The corner of tile 0.
    pub origin: [f64; 3],
    /// The normalisation applied to every coordinate, or `null`.
    pub normalize: Option<Normalize>,
    /// The inputs' common CRS, or `null`.
    pub crs: Option<String>,
    /// Tile records carry normals.
    pub normals: bool,
    /// The window tiled (`--bounds`, in input coordinates), absent when every point was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds_window: Option<Window>,
    /// Points tiled (the sum of the core counts).
    pub points: u64,
    /// Halo copies (the sum of the halo counts).
    pub halo_points: u64,
    /// Points dropped for NaN or infinite coordinates.
    pub dropped: u64,
    /// The mean of all tiled points (the patch stage orients normals outward from it).
    pub centroid: [f64; 3],
    /// The bounding box of all tiled points.
    pub bounds: BoundsEntry,
    /// The inputs, in the order their points were numbered.
    pub inputs: Vec<InputEntry>,
    /// The tiles, sorted by key.
    pub tiles: Vec<TileEntry>,
}

/// An actual bounding box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoundsEntry {
    /// Smallest coordinates.
    pub min: [f64; 3],
    /// Largest coordinates.
    pub max: [f64; 3],
}

impl Manifest {
    /// Reads and parses a manifest.
    pub fn read(path: &Path) -> Result<Manifest> {
        read_json(path)
    }
}

/// An input's identity for change detection.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// As recorded in the manifest.
    pub path: String,
    /// File size.
    pub bytes: u64,
    /// Modification time, nanoseconds since the epoch.
    pub mtime_ns: i128,
}

/// The resolved parameters a tiling was started with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// Grid mode.
    pub mode: Mode,
    /// Tile size (given or chosen).
    pub tile_size: f64,
    /// Whether the tile size was chosen automatically.
    pub tile_size_auto: bool,
    /// Halo width.
    pub halo: f64,
    /// Grid origin: pass 1's minimum corner.
    pub origin: [f64; 3],
    /// Pass 1's maximum corner.
    pub max: [f64; 3],
    /// The normalisation, if any.
    pub normalize: Option<Normalize>,
    /// The common CRS.
    pub crs: Option<String>,
    /// Records carry normals.
    pub normals: bool,
    /// Inputs in order.
    pub inputs: Vec<Fingerprint>,
    /// The inputs' header point counts, in order.
    pub counts: Vec<u64>,
    /// The inputs' formats, in order.
    pub formats: Vec<String>,
    /// The window tiled (`--bounds`), or absent for every point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<Window>,
}

/// Where a tiling is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Streaming inputs into spill files.
    Binning,
    /// Turning spill files into tile files.
    Assembling,
    /// `manifest.json` is written.
    Complete,
}

/// Running statistics, with compensated sums so the centroid does not drift over billions
/// of points. Kept in the journal so a resumed run continues the exact same sums.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Points binned.
    pub points: u64,
    /// Halo copies written.
    pub halo_points: u64,
    /// Points dropped.
    pub dropped: u64,
    /// Neumaier sums of the coordinates minus the origin.
    pub sum: [f64; 3],
    /// Their compensation terms.
    pub comp: [f64; 3],
    /// Smallest coordinates seen (f64::MAX before any point).
    pub min: [f64; 3],
    /// Largest coordinates seen (f64::MIN before any point).
    pub max: [f64; 3],
}

impl Default for Stats {
    fn default() -> Self {
        Stats {
            points: 0,
            halo_points: 0,
            dropped: 0,
            sum: [0.0; 3],
            comp: [0.0; 3],
            // Finite, because JSON has no infinity (serde_json would write null).
            min: [f64::MAX; 3],
            max: [f64::MIN; 3],
        }
    }
}

impl Stats {
    /// One Neumaier step: `v` into axis `a`'s sum, its rounding error into the compensation.
    #[inline]
    fn add_to_sum(&mut self, a: usize, v: f64) {
        let s = self.sum[a];
        let t = s + v;
        self.comp[a] += if s.abs() >= v.abs() {
            (s - t) + v
        } else {
            (v - t) + s
        };
        self.sum[a] = t;
    }

    /// Adds one point, `d` = point minus origin, `p` = point.
    #[inline]
    pub fn add(&mut self, p: [f64; 3], d: [f64; 3]) {
        self.points += 1;
        for a in 0..3 {
            self.add_to_sum(a, d[a]);
            self.min[a] = self.min[a].min(p[a]);
            self.max[a] = self.max[a].max(p[a]);
        }
    }

    /// Adds a later input's statistics to these (a tiling's totals are its inputs', added
    /// in input order). Each input's compensated sum enters rounded, through one more
    /// compensated sum: so the totals depend only on each input's points, whoever binned
    /// them, and a single input's centroid is its own exactly.
    pub fn merge(&mut self, other: &Stats) {
        self.points += other.points;
        self.halo_points += other.halo_points;
        self.dropped += other.dropped;
        for a in 0..3 {
            self.add_to_sum(a, other.sum[a] + other.comp[a]);
            self.min[a] = self.min[a].min(other.min[a]);
            self.max[a] = self.max[a].max(other.max[a]);
        }
    }

    /// The mean point.
    pub fn centroid(&self, origin: [f64; 3]) -> [f64; 3] {
        if self.points == 0 {
            return origin;
        }
        let n = self.points as f64;
        let c = [0, 1, 2].map(|a| origin[a] + (self.sum[a] + self.comp[a]) / n);
        // Sums overflow only for coordinates near f64::MAX; JSON cannot hold infinity.
        if c.iter().all(|v| v.is_finite()) {
            c
        } else {
            [0, 1, 2].map(|a| 0.5 * self.min[a] + 0.5 * self.max[a])
        }
    }
}

/// One spill pair's record counts at the last checkpoint.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SpillEntry {
    /// The tile.
    pub key: Key,
    /// Core records in `KEY.core`.
    pub core: u64,
    /// Halo records in `KEY.halo`.
    pub halo: u64,
}

/// Per-input results, filled in as inputs finish.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InputDone {
    /// Points dropped.
    pub dropped: u64,
    /// Points outside the window (`--bounds`).
    #[serde(default)]
    pub outside: u64,
    /// The input's own statistics (its `dropped` included).
    pub stats: Stats,
}

/// `DIR/.work/journal.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Journal {
    /// [`JOURNAL_VERSION`].
    pub version: u32,
    /// What the tiling was started with.
    pub params: Params,
    /// Where it is.
    pub phase: Phase,
    /// The input being binned (`inputs.len()` when binning is over).
    pub next_input: usize,
    /// Records of that input already binned (dropped ones included).
    pub next_record: u64,
    /// Finished inputs.
    pub done: Vec<InputDone>,
    /// The running statistics of the input being binned; each finished input's are in
    /// `done` ([`Journal::totals`] adds them up).
    pub stats: Stats,
    /// Spill files and their lengths, in records, at the checkpoint.
    pub spills: Vec<SpillEntry>,
}

impl Journal {
    /// The statistics of every finished input, added in input order.
    pub fn totals(&self) -> Stats {
        let mut t = Stats::default();
        for d in &self.done {
            t.merge(&d.stats);
        }
        t
    }

    /// The journal of a tiling that starts binning with `params`: nothing read yet.
    pub(super) fn start(params: Params) -> Journal {
        Journal {
            version: JOURNAL_VERSION,
            params,
            phase: Phase::Binning,
            next_input: 0,
            next_record: 0,
            done: Vec::new(),
            stats: Stats::default(),
            spills: Vec::new(),
        }
    }
}

/// A journal at the start of binning, with the given grid and no inputs, for unit tests.
#[cfg(test)]
pub(super) fn test_journal(
    mode: Mode,
    tile_size: f64,
    halo: f64,
    max: [f64; 3],
    normals: bool,
) -> Journal {
    Journal::start(Params {
        mode,
        tile_size,
        tile_size_auto: false,
        halo,
        origin: [0.0; 3],
        max,
        normalize: None,
        crs: None,
        normals,
        inputs: Vec::new(),
        counts: Vec::new(),
        formats: Vec::new(),
        bounds: None,
    })
}
