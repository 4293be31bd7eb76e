//! Out-of-core tiling with halos (stage 2 of the pipeline, `DESIGN.md`): `patchdict tile`.
//!
//! A regular grid ([`grid`]) over x/y (aerial scans) or x/y/z (objects) puts every point in
//! the **core** of exactly one tile and in the **halo** of every other tile whose core box,
//! grown by the halo width `H`, contains it. The patch stage then works on one tile at a
//! time, seeing everything a core patch depends on.
//!
//! Three passes, all streaming:
//!
//! 1. **Bounds and counts**: from LAS/LAZ headers; PLY files (whose headers have no bounds)
//!    and LAS files with unusable header bounds are read once. The grid origin, the
//!    optional `--normalize unit` transform (paper §II.A: the model is scaled into
//!    [−1, 1]) and the automatic tile size come from these.
//! 2. **Bin** ([`bin`]): points stream through bounded channels into a fixed pool of
//!    buffers and out to per-tile spill files, with checkpoints in a journal.
//! 3. **Assemble** ([`assemble`]): each tile's spill files become one tile file
//!    ([`mod@format`]), then `manifest.json` ([`manifest`]) is written atomically.
//!
//! The output folder:
//!
//! ```text
//! DIR/manifest.json         written last: its presence means the tiling is complete
//! DIR/tiles/IX_IY[_IZ].pdt  one file per tile, each renamed into place when complete
//! DIR/.work/journal.json    parameters, input fingerprints, progress (kept afterwards)
//! DIR/.work/spill/          per-tile spill files (removed when complete)
//! DIR/.lock                 flock held while a `patchdict tile` works in DIR
//! ```
//!
//! The result depends only on the inputs and the grid parameters, never on the thread
//! count, the memory budget or where a previous run was killed.
//!
//! The code, besides the public modules: `inputs.rs` finds the input files and reads
//! their headers, `bounds.rs` is pass 1 (bounds, grid parameters, grid checks), `plan.rs`
//! splits the memory budget for pass 2, and `resume.rs` checks a journal against the
//! command line and brings the spill files back to its checkpoint. [`params`] declares the
//! stage's parameters ([`TileParams`]). This file holds [`tile`], which runs the passes in
//! order and reports their progress to an [`Observer`] (the phases
//! [`progress::Phase::TileBounds`], `TileRead`, `TileWritten` and `TileAssemble`).

pub mod assemble;
pub mod bin;
mod bounds;
pub mod format;
pub mod grid;
mod inputs;
pub mod manifest;
pub mod params;
mod plan;
mod resume;
pub mod units;

pub use params::{
    Normalization, TileParams, ValidTileParams, DEFAULT_BUDGET, DEFAULT_CHECKPOINT_POINTS,
    MAX_THREADS, MIN_BUDGET,
};

use crate::error::{Error, Result};
use crate::io::OutputFolder;
use crate::points::Format;
use crate::progress::{self, Observer};
use bounds::{check_grid, plan_grid};
use grid::{Grid, Mode};
use inputs::{common_crs, resolve_inputs, Input};
use manifest::{
    BoundsEntry, InputEntry, Journal, Manifest, Phase, JOURNAL_VERSION, MANIFEST_VERSION,
};
use plan::plan_memory;
use resume::{check_same, restore_spills};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The most tiles pass 1's bounds may imply; beyond, the tile size is surely a mistake.
pub const MAX_TILES: f64 = (1u64 << 22) as f64;
/// The most a halo may exceed the tile size: each point is copied into up to
/// (2·ratio + 1)^dims tiles.
pub const MAX_HALO_RATIO: f64 = 4.0;

/// The journal, relative to the output folder.
const JOURNAL: &str = ".work/journal.json";
/// The manifest, relative to the output folder.
const MANIFEST: &str = "manifest.json";

fn sum_counts(counts: &[u64]) -> u64 {
    counts.iter().fold(0u64, |a, &b| a.saturating_add(b))
}

/// What a tiling did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TileSummary {
    /// The output folder.
    pub out: PathBuf,
    /// Tiles written.
    pub tiles: usize,
    /// Points tiled.
    pub points: u64,
    /// Halo copies.
    pub halo_points: u64,
    /// Points dropped for NaN/inf coordinates.
    pub dropped: u64,
    /// With `--bounds`: the points outside the window, left out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outside: Option<u64>,
    /// Inputs.
    pub inputs: usize,
    /// The grid mode.
    pub mode: Mode,
    /// The tile size used.
    pub tile_size: f64,
    /// This run continued an interrupted one.
    pub resumed: bool,
    /// Nothing was left to do.
    pub already_complete: bool,
    /// Wall time of this run.
    pub seconds: f64,
    /// Pass 1 wall time.
    pub bounds_seconds: f64,
    /// Pass 2 wall time.
    pub bin_seconds: f64,
    /// Pass 3 wall time.
    pub assemble_seconds: f64,
    /// Points tiled per second of this run's wall time.
    pub points_per_sec: f64,
}

/// Tiles `inputs` (LAS/LAZ/PLY files, or folders searched recursively for them) into the
/// folder `out`, resuming an interrupted run there; with `force`, a tiling in `out` made
/// with other parameters or inputs is discarded first instead of refused. Progress and
/// warnings (a file without a CRS, a resumed run) go to `observer` as they arise.
pub fn tile(
    inputs: &[PathBuf],
    out: &Path,
    params: &ValidTileParams,
    force: bool,
    observer: &dyn Observer,
) -> Result<TileSummary> {
    tile_on(inputs, out, params, force, observer, None)
}

/// [`tile`], with passes 2 and 3 handed to `units` when given: every input binned as a
/// unit, then every tile assembled as one ([`units`]). Pass 1, the checks and the manifest
/// stay here; the folder is [`tile`]'s byte for byte.
pub fn tile_on(
    inputs: &[PathBuf],
    out: &Path,
    params: &ValidTileParams,
    force: bool,
    observer: &dyn Observer,
    units: Option<&dyn units::Units>,
) -> Result<TileSummary> {
    let started = Instant::now();
    if inputs.is_empty() {
        return Err(Error::Usage("no input given".into()));
    }
    let folder = OutputFolder::open(out, &["tiles", ".work"])?;
    let work = folder.join(".work");
    let spill_dir = work.join("spill");
    let tiles_dir = folder.join("tiles");
    let journal_path = folder.join(JOURNAL);
    let manifest_path = folder.join(MANIFEST);

    let threads = params.threads;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Internal(format!("cannot start {threads} threads: {e}")))?;
    let inputs = resolve_inputs(inputs, out, observer)?;
    let crs = common_crs(&inputs, observer)?;
    let mode = params
        .mode
        .unwrap_or(if inputs.iter().all(|i| i.format != Format::Ply) {
            Mode::Xy
        } else {
            Mode::Xyz
        });

    if force {
        for p in [&manifest_path, &tiles_dir, &work] {
            remove_any(p)?;
        }
    }
    let mut bounds_seconds = 0.0;
    let mut journal: Journal = match folder.read::<Journal>(JOURNAL)? {
        Some(j) => {
            if j.version != JOURNAL_VERSION {
                return Err(Error::Usage(format!(
                    "{} was written by another patchdict version (journal version {}); rerun with --force to start over",
                    journal_path.display(),
                    j.version
                )));
            }
            check_same(params, mode, &inputs, &j.params, out)?;
            j
        }
        None => {
            for p in [&manifest_path, &tiles_dir] {
                if p.exists() {
                    return Err(Error::Usage(format!(
                        "{} exists but {} holds no patchdict tiling journal; refusing to overwrite it (use --force, or another --out)",
                        p.display(),
                        out.display()
                    )));
                }
            }
            let t = Instant::now();
            let resolved = pool.install(|| plan_grid(params, mode, crs, &inputs, observer))?;
            check_grid(&resolved)?;
            bounds_seconds = t.elapsed().as_secs_f64();
            let j = Journal::start(resolved);
            // Parts of another tiling (its journal gone) would number their points by
            // that tiling's inputs: never reused.
            remove_any(&folder.join(units::PARTS))?;
            std::fs::create_dir_all(&spill_dir)
                .map_err(|e| Error::io(&spill_dir, "cannot create", e))?;
            folder.write(JOURNAL, &j)?;
            j
        }
    };
    let grid = Grid {
        mode: journal.params.mode,
        origin: journal.params.origin,
        size: journal.params.tile_size,
        halo: journal.params.halo,
    };
    let summary = |j: &Journal, m: &Manifest, resumed, already, b, bin, asm| {
        let seconds = started.elapsed().as_secs_f64();
        let totals = j.totals();
        TileSummary {
            out: out.to_path_buf(),
            tiles: m.tiles.len(),
            points: totals.points,
            halo_points: m.halo_points,
            dropped: totals.dropped,
            outside: m
                .bounds_window
                .map(|_| m.inputs.iter().filter_map(|i| i.outside).sum()),
            inputs: inputs.len(),
            mode: grid.mode,
            tile_size: grid.size,
            resumed,
            already_complete: already,
            seconds,
            bounds_seconds: b,
            bin_seconds: bin,
            assemble_seconds: asm,
            points_per_sec: if seconds > 0.0 {
                totals.points as f64 / seconds
            } else {
                0.0
            },
        }
    };
    if journal.phase == Phase::Complete && manifest_path.exists() {
        // A kill right after the journal said complete can leave the spill folder, or
        // the units' parts.
        remove_any(&spill_dir)?;
        remove_any(&folder.join(units::PARTS))?;
        let m = Manifest::read(&manifest_path)?;
        return Ok(summary(&journal, &m, false, true, 0.0, 0.0, 0.0));
    }
    let resumed =
        journal.next_input > 0 || journal.next_record > 0 || journal.phase != Phase::Binning;
    if resumed {
        observer.warn(&format!(
            "resuming the interrupted tiling in {} ({})",
            out.display(),
            match journal.phase {
                Phase::Binning => format!(
                    "binning input {} of {}, from point {}",
                    journal.next_input + 1,
                    inputs.len(),
                    journal.next_record
                ),
                _ => "assembling tiles".to_string(),
            }
        ));
    }

    let (tiles, bin_seconds, assemble_seconds) = match units {
        Some(u) => units::run(u, out, params, &inputs, &mut journal, observer)?,
        None => bin_and_assemble(
            &inputs,
            &grid,
            params,
            &mut journal,
            &journal_path,
            &spill_dir,
            &work,
            &tiles_dir,
            &pool,
            observer,
        )?,
    };
    let t = Instant::now();
    let manifest = build_manifest(&journal, &inputs, tiles);
    folder.write(MANIFEST, &manifest)?;
    journal.phase = Phase::Complete;
    folder.write(JOURNAL, &journal)?;
    // What either path left: one machine's spills, the units' parts and temporaries.
    remove_any(&spill_dir)?;
    remove_any(&folder.join(units::PARTS))?;
    crate::io::remove_stale_temporaries(&[&tiles_dir])?;
    let assemble_seconds = assemble_seconds + t.elapsed().as_secs_f64();
    Ok(summary(
        &journal,
        &manifest,
        resumed,
        false,
        bounds_seconds,
        bin_seconds,
        assemble_seconds,
    ))
}

/// Passes 2 and 3 on this machine: returns the tiles and the two passes' wall times.
#[allow(clippy::too_many_arguments)]
fn bin_and_assemble(
    inputs: &[Input],
    grid: &Grid,
    params: &ValidTileParams,
    journal: &mut Journal,
    journal_path: &Path,
    spill_dir: &Path,
    work: &Path,
    tiles_dir: &Path,
    pool: &rayon::ThreadPool,
    observer: &dyn Observer,
) -> Result<(Vec<manifest::TileEntry>, f64, f64)> {
    let grid = *grid;
    let t = Instant::now();
    if journal.phase == Phase::Binning {
        std::fs::create_dir_all(spill_dir).map_err(|e| Error::io(spill_dir, "cannot create", e))?;
        restore_spills(journal, spill_dir, grid.mode.dims())?;
        let plan = plan_memory(params, journal, &grid)?;
        bin::run(
            inputs,
            grid,
            journal,
            journal_path,
            spill_dir,
            work,
            plan,
            pool,
            observer,
        )?;
    }
    let bin_seconds = t.elapsed().as_secs_f64();
    let t = Instant::now();
    std::fs::create_dir_all(tiles_dir).map_err(|e| Error::io(tiles_dir, "cannot create", e))?;
    // A tile with halo points but no core (just outside the data) has nothing for the
    // patch stage to do: patches are seeded in cores only.
    let spills: Vec<_> = journal
        .spills
        .iter()
        .filter(|s| s.core > 0)
        .cloned()
        .collect();
    let assembling = progress::Phase::TileAssemble;
    observer.begin(assembling, spills.len() as u64);
    observer.position(assembling, 0);
    let tiles = assemble::run(
        &grid,
        journal.params.normals,
        &spills,
        spill_dir,
        tiles_dir,
        pool,
        observer,
    )?;
    observer.end(assembling);
    Ok((tiles, bin_seconds, t.elapsed().as_secs_f64()))
}

fn remove_any(p: &Path) -> Result<()> {
    let r = if p.is_dir() {
        std::fs::remove_dir_all(p)
    } else {
        std::fs::remove_file(p)
    };
    match r {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(p, "cannot remove", e)),
        _ => Ok(()),
    }
}

fn build_manifest(j: &Journal, inputs: &[Input], tiles: Vec<manifest::TileEntry>) -> Manifest {
    let p = &j.params;
    let stats = j.totals();
    let empty = stats.points == 0;
    Manifest {
        version: MANIFEST_VERSION,
        mode: p.mode,
        tile_size: p.tile_size,
        halo: p.halo,
        origin: p.origin,
        normalize: p.normalize,
        crs: p.crs.clone(),
        normals: p.normals,
        bounds_window: p.bounds,
        points: stats.points,
        halo_points: tiles.iter().map(|t| t.halo).sum(),
        dropped: stats.dropped,
        centroid: stats.centroid(p.origin),
        bounds: BoundsEntry {
            min: if empty { p.origin } else { stats.min },
            max: if empty { p.origin } else { stats.max },
        },
        inputs: inputs
            .iter()
            .zip(&j.done)
            .map(|(i, d)| InputEntry {
                path: i.rel.clone(),
                format: i.format.name().to_string(),
                bytes: i.bytes,
                points: i.points,
                dropped: d.dropped,
                outside: p.bounds.map(|_| d.outside),
                first: i.first,
                done: true,
            })
            .collect(),
        tiles,
    }
}
