//! The tile stage's parameters, declared once: the command line (`patchdict tile`), the
//! `[[dataset]]` tables of `patchdict run` and the library all use [`TileParams`], and
//! [`TileParams::check`] turns it into the [`ValidTileParams`] that [`super::tile`] runs on.
//!
//! `halo`, `tile_size`, `mode`, `normalize` and `bounds` decide the tiling; the journal records them
//! resolved (`manifest::Params`) and a rerun must ask for the same. `memory_budget`,
//! `threads` and `checkpoint_points` are resources: they never change an output, so they
//! are neither recorded nor compared.

use super::grid::Mode;
use crate::params::{at_least, non_negative, positive, within, ByteSize, ParamError};
use crate::points::window::Window;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The tiler's memory budget unless one is given.
pub const DEFAULT_BUDGET: ByteSize = ByteSize::mib(1024);
/// The smallest `memory_budget` accepted.
pub const MIN_BUDGET: ByteSize = ByteSize::mib(64);
/// Points between checkpoints, by default: a few seconds of work at full speed.
pub const DEFAULT_CHECKPOINT_POINTS: u64 = 32 << 20;
/// The most threads accepted.
pub const MAX_THREADS: usize = 256;

/// Whether coordinates are transformed before tiling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(into = "String", try_from = "String")]
pub enum Normalization {
    /// Keep input coordinates.
    #[default]
    None,
    /// Scale and centre so the bounding box fits [-1, 1] on its longest axis (paper §II.A).
    Unit,
}

impl Normalization {
    /// True for [`Normalization::Unit`].
    pub fn is_unit(self) -> bool {
        self == Normalization::Unit
    }
}

impl FromStr for Normalization {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Normalization::None),
            "unit" => Ok(Normalization::Unit),
            _ => Err(format!("{s:?}: expected none or unit")),
        }
    }
}

impl fmt::Display for Normalization {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Normalization::None => "none",
            Normalization::Unit => "unit",
        })
    }
}

impl From<Normalization> for String {
    fn from(v: Normalization) -> String {
        v.to_string()
    }
}

impl TryFrom<String> for Normalization {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

/// What `patchdict tile` is asked to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default)]
pub struct TileParams {
    /// Halo width: each tile also gets every point within this distance of its core box.
    /// The patch stage needs at least 2R plus the seed rule's reach plus the normal
    /// neighbourhood. In normalised units under --normalize unit.
    #[arg(long)]
    pub halo: f64,
    /// Tile edge length. Default: chosen from the point density so a tile plus its halo
    /// holds about 4 million points.
    #[arg(long)]
    pub tile_size: Option<f64>,
    /// xy: columns (aerial scans). xyz: cubes (objects). Default: xy for LAS/LAZ, xyz when
    /// any input is PLY.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// none: input units. unit: scale and centre everything into [-1, 1] first.
    #[arg(long, value_enum, default_value_t = Normalization::None)]
    pub normalize: Normalization,
    /// Memory the tiler may use, e.g. 512MiB, 4GiB (peak RSS stays within it plus ~64 MiB).
    #[arg(long, default_value_t = DEFAULT_BUDGET)]
    pub memory_budget: ByteSize,
    /// Threads for decoding and writing tiles. Default: all cores. The output is the same
    /// for every value.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Points between checkpoints (resume granularity).
    #[arg(long, hide = true, default_value_t = DEFAULT_CHECKPOINT_POINTS)]
    pub checkpoint_points: u64,
    /// Tile only the points in this box, bounds included: xmin,ymin,xmax,ymax or
    /// xmin,ymin,xmax,ymax,zmin,zmax, in the inputs' coordinates (before --normalize). On
    /// COPC inputs only the octree nodes meeting the box are decoded.
    #[arg(long, value_name = "XMIN,YMIN,XMAX,YMAX[,ZMIN,ZMAX]")]
    pub bounds: Option<Window>,
}

impl Default for TileParams {
    /// The defaults, with no halo (a halo of 0 is valid; the command line asks for one).
    fn default() -> Self {
        TileParams {
            halo: 0.0,
            tile_size: None,
            mode: None,
            normalize: Normalization::None,
            memory_budget: DEFAULT_BUDGET,
            threads: None,
            checkpoint_points: DEFAULT_CHECKPOINT_POINTS,
            bounds: None,
        }
    }
}

/// Checked tile parameters, threads resolved. What the grid becomes (the tile size when
/// automatic, the mode when not given, the transform) is decided by pass 1 and recorded
/// in the journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidTileParams {
    /// The halo width H ≥ 0.
    pub halo: f64,
    /// The tile size, > 0; `None` chooses one from the point density.
    pub tile_size: Option<f64>,
    /// `None`: `xy` when every input is LAS/LAZ, else `xyz`.
    pub mode: Option<Mode>,
    /// The coordinate transform asked for.
    pub normalize: Normalization,
    /// Bytes the tiler may use, at least [`MIN_BUDGET`].
    pub memory_budget: ByteSize,
    /// Threads for decoding and assembling, 1 to [`MAX_THREADS`].
    pub threads: usize,
    /// Points between checkpoints, ≥ 1.
    pub checkpoint_points: u64,
    /// Only the points in this box are tiled.
    pub bounds: Option<Window>,
}

impl TileParams {
    /// Validates every parameter and resolves the thread count (`None`: every core).
    pub fn check(&self) -> Result<ValidTileParams, ParamError> {
        non_negative("halo", self.halo)?;
        let tile_size = match self.tile_size {
            Some(s) => Some(positive("tile_size", s)?),
            None => None,
        };
        if self.memory_budget < MIN_BUDGET {
            return Err(ParamError::new(
                "memory_budget",
                self.memory_budget,
                format!("at least {MIN_BUDGET}: less is too small for the tiler"),
            ));
        }
        let threads = within(
            "threads",
            self.threads
                .unwrap_or_else(|| crate::params::threads_or_all(None)),
            1,
            MAX_THREADS,
        )?;
        let checkpoint_points = at_least("checkpoint_points", self.checkpoint_points, 1)?;
        Ok(ValidTileParams {
            halo: self.halo,
            tile_size,
            mode: self.mode,
            normalize: self.normalize,
            memory_budget: self.memory_budget,
            threads,
            checkpoint_points,
            bounds: self.bounds,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_halo(halo: f64) -> TileParams {
        TileParams {
            halo,
            ..Default::default()
        }
    }

    #[test]
    fn defaults_check() {
        let v = TileParams {
            threads: Some(3),
            ..with_halo(1.5)
        }
        .check()
        .unwrap();
        assert_eq!(v.halo, 1.5);
        assert_eq!(v.tile_size, None);
        assert_eq!(v.mode, None);
        assert_eq!(v.normalize, Normalization::None);
        assert_eq!(v.memory_budget, DEFAULT_BUDGET);
        assert_eq!(v.threads, 3);
        assert_eq!(v.checkpoint_points, DEFAULT_CHECKPOINT_POINTS);
        // A zero halo is a valid tiling (no copies); every core by default.
        assert!(with_halo(0.0).check().unwrap().threads >= 1);
        let min = TileParams {
            memory_budget: MIN_BUDGET,
            ..with_halo(0.0)
        };
        assert_eq!(min.check().unwrap().memory_budget, MIN_BUDGET);
    }

    #[test]
    fn every_refusal_names_its_key() {
        let cases: [(TileParams, &str); 9] = [
            (with_halo(-1.0), "halo"),
            (with_halo(f64::NAN), "halo"),
            (with_halo(f64::INFINITY), "halo"),
            (
                TileParams {
                    tile_size: Some(0.0),
                    ..with_halo(1.0)
                },
                "tile_size",
            ),
            (
                TileParams {
                    tile_size: Some(f64::INFINITY),
                    ..with_halo(1.0)
                },
                "tile_size",
            ),
            (
                TileParams {
                    memory_budget: ByteSize(MIN_BUDGET.bytes() - 1),
                    ..with_halo(1.0)
                },
                "memory_budget",
            ),
            (
                TileParams {
                    threads: Some(0),
                    ..with_halo(1.0)
                },
                "threads",
            ),
            (
                TileParams {
                    threads: Some(MAX_THREADS + 1),
                    ..with_halo(1.0)
                },
                "threads",
            ),
            (
                TileParams {
                    checkpoint_points: 0,
                    ..with_halo(1.0)
                },
                "checkpoint_points",
            ),
        ];
        for (p, key) in cases {
            assert_eq!(p.check().unwrap_err().key, key, "{p:?}");
        }
    }

    #[test]
    fn a_small_budget_states_the_minimum() {
        let e = TileParams {
            memory_budget: ByteSize::mib(1),
            ..with_halo(1.0)
        }
        .check()
        .unwrap_err();
        assert_eq!(
            e.for_cli(),
            "--memory-budget 1MiB: expected at least 64MiB: less is too small for the tiler"
        );
        let e = with_halo(-1.0).check().unwrap_err();
        assert_eq!(e.for_cli(), "--halo -1: expected a finite number ≥ 0");
    }

    #[test]
    fn enums_round_trip_through_text_and_json() {
        for s in ["none", "unit"] {
            assert_eq!(s.parse::<Normalization>().unwrap().to_string(), s);
        }
        for s in ["xy", "xyz"] {
            assert_eq!(s.parse::<Mode>().unwrap().to_string(), s);
        }
        assert!("scaled".parse::<Normalization>().is_err());
        assert!("xz".parse::<Mode>().is_err());
        let p = TileParams {
            mode: Some(Mode::Xyz),
            normalize: Normalization::Unit,
            ..with_halo(0.5)
        };
        let json = serde_json::to_string(&p).unwrap();
        assert!(
            json.contains("\"mode\":\"xyz\"") && json.contains("\"normalize\":\"unit\""),
            "{json}"
        );
        assert_eq!(serde_json::from_str::<TileParams>(&json).unwrap(), p);
        assert_eq!(
            serde_json::from_str::<TileParams>("{\"halo\": 2.0}").unwrap(),
            with_halo(2.0)
        );
    }
}
