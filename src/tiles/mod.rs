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
//!    ([`format`]), then `manifest.json` ([`manifest`]) is written atomically.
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
//! command line and brings the spill files back to its checkpoint. This file holds the
//! options, the progress bars and [`tile`], which runs the passes in order.

pub mod assemble;
pub mod bin;
mod bounds;
pub mod format;
pub mod grid;
mod inputs;
pub mod manifest;
mod plan;
mod resume;

use crate::error::{Error, Result};
use crate::io::{lock, read_json, write_json};
use crate::points::Format;
use bounds::{check_grid, plan_grid};
use grid::{Grid, Mode};
use indicatif::ProgressBar;
use inputs::{common_crs, resolve_inputs, Input};
use manifest::{
    BoundsEntry, InputEntry, Journal, Manifest, Phase, JOURNAL_VERSION, MANIFEST_VERSION,
};
use plan::plan_memory;
use resume::{check_same, restore_spills};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The most threads accepted.
pub const MAX_THREADS: usize = 256;
/// The most tiles pass 1's bounds may imply; beyond, the tile size is surely a mistake.
pub const MAX_TILES: f64 = (1u64 << 22) as f64;
/// The most a halo may exceed the tile size: each point is copied into up to
/// (2·ratio + 1)^dims tiles.
pub const MAX_HALO_RATIO: f64 = 4.0;

/// The smallest `--memory-budget` accepted.
pub const MIN_BUDGET: u64 = 64 << 20;
/// Points between checkpoints, by default: a few seconds of work at full speed.
pub const DEFAULT_CHECKPOINT_POINTS: u64 = 32 << 20;

/// What to tile and how.
#[derive(Debug, Clone)]
pub struct TileOptions {
    /// LAS/LAZ/PLY files, or folders searched recursively for them.
    pub inputs: Vec<PathBuf>,
    /// The output folder.
    pub out: PathBuf,
    /// The halo width (normalised units under `normalize`).
    pub halo: f64,
    /// The tile size; `None` chooses one from the point density.
    pub tile_size: Option<f64>,
    /// `None`: `xy` when every input is LAS/LAZ, else `xyz`.
    pub mode: Option<Mode>,
    /// Scale and centre everything into [−1, 1] on the longest axis.
    pub normalize: bool,
    /// Bytes of memory the tiler may use (the OS-reported peak stays within this plus
    /// the program's fixed ~64 MiB).
    pub memory_budget: u64,
    /// Threads for decoding and assembling.
    pub threads: usize,
    /// Start over even if `out` holds a tiling with other parameters or inputs.
    pub force: bool,
    /// Points between checkpoints.
    pub checkpoint_points: u64,
}

/// Makes the progress bars the tiler advances, each when its pass starts: pass 1 "bounds"
/// (only inputs without usable header bounds are read), pass 2 "read" and "written" (core
/// points handed to spill files), pass 3 "tiles" (points written to tile files). The
/// argument is the bar's total in points.
pub struct Progress {
    make: Box<dyn Fn(u64, Pass) -> ProgressBar + Sync>,
}

/// Which bar [`Progress`] is asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// Pass 1, points read for bounds.
    Bounds,
    /// Pass 2, points read.
    Read,
    /// Pass 2, core points written.
    Written,
    /// Pass 3, points written to tiles.
    Tiles,
}

impl Progress {
    /// Bars from `make`, e.g. bars added to an `indicatif::MultiProgress`.
    pub fn new(make: impl Fn(u64, Pass) -> ProgressBar + Sync + 'static) -> Self {
        Progress {
            make: Box::new(make),
        }
    }

    /// No bars.
    pub fn hidden() -> Self {
        Progress::new(|_, _| ProgressBar::hidden())
    }

    pub(crate) fn bar(&self, total: u64, pass: Pass) -> ProgressBar {
        (self.make)(total, pass)
    }
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Progress")
    }
}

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

/// Tiles `opts.inputs` into `opts.out`, resuming an interrupted run there. `warn` receives
/// warnings (a file without a CRS, a resumed run) as they arise.
pub fn tile(opts: &TileOptions, progress: &Progress, warn: &dyn Fn(String)) -> Result<TileSummary> {
    let started = Instant::now();
    check_options(opts)?;
    let out = &opts.out;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, "cannot create output folder", e))?;
    let _lock = lock(out)?;
    let work = out.join(".work");
    let spill_dir = work.join("spill");
    let tiles_dir = out.join("tiles");
    let journal_path = work.join("journal.json");
    let manifest_path = out.join("manifest.json");

    let threads = opts.threads;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Internal(format!("cannot start {threads} threads: {e}")))?;
    let inputs = resolve_inputs(opts, warn)?;
    let crs = common_crs(&inputs, warn)?;
    let mode = opts
        .mode
        .unwrap_or(if inputs.iter().all(|i| i.format != Format::Ply) {
            Mode::Xy
        } else {
            Mode::Xyz
        });

    if opts.force {
        for p in [&manifest_path, &tiles_dir, &work] {
            remove_any(p)?;
        }
    }
    let mut bounds_seconds = 0.0;
    let mut journal: Journal = if journal_path.exists() {
        let j: Journal = read_json(&journal_path)?;
        if j.version != JOURNAL_VERSION {
            return Err(Error::Usage(format!(
                "{} was written by another patchdict version (journal version {}); rerun with --force to start over",
                journal_path.display(),
                j.version
            )));
        }
        check_same(opts, mode, &inputs, &j.params, out)?;
        j
    } else {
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
        let params = pool.install(|| plan_grid(opts, mode, crs, &inputs, progress))?;
        check_grid(&params)?;
        bounds_seconds = t.elapsed().as_secs_f64();
        let j = Journal::start(params);
        std::fs::create_dir_all(&spill_dir)
            .map_err(|e| Error::io(&spill_dir, "cannot create", e))?;
        write_json(&journal_path, &j)?;
        j
    };
    let grid = Grid {
        mode: journal.params.mode,
        origin: journal.params.origin,
        size: journal.params.tile_size,
        halo: journal.params.halo,
    };
    let summary = |j: &Journal, m: &Manifest, resumed, already, b, bin, asm| {
        let seconds = started.elapsed().as_secs_f64();
        TileSummary {
            out: out.clone(),
            tiles: m.tiles.len(),
            points: j.stats.points,
            halo_points: m.halo_points,
            dropped: j.stats.dropped,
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
                j.stats.points as f64 / seconds
            } else {
                0.0
            },
        }
    };
    if journal.phase == Phase::Complete && manifest_path.exists() {
        // A kill right after the journal said complete can leave the spill folder.
        remove_any(&spill_dir)?;
        let m = Manifest::read(&manifest_path)?;
        return Ok(summary(&journal, &m, false, true, 0.0, 0.0, 0.0));
    }
    let resumed =
        journal.next_input > 0 || journal.next_record > 0 || journal.phase != Phase::Binning;
    if resumed {
        warn(format!(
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
    crate::io::remove_stale_temporaries(&[out, &tiles_dir, &work])?;

    let t = Instant::now();
    if journal.phase == Phase::Binning {
        std::fs::create_dir_all(&spill_dir)
            .map_err(|e| Error::io(&spill_dir, "cannot create", e))?;
        restore_spills(&journal, &spill_dir, grid.mode.dims())?;
        let plan = plan_memory(opts, &journal, &grid)?;
        bin::run(
            &inputs,
            grid,
            &mut journal,
            &journal_path,
            &spill_dir,
            &work,
            plan,
            &pool,
            progress,
        )?;
    }
    let bin_seconds = t.elapsed().as_secs_f64();

    let t = Instant::now();
    std::fs::create_dir_all(&tiles_dir).map_err(|e| Error::io(&tiles_dir, "cannot create", e))?;
    // A tile with halo points but no core (just outside the data) has nothing for the
    // patch stage to do: patches are seeded in cores only.
    let spills: Vec<_> = journal
        .spills
        .iter()
        .filter(|s| s.core > 0)
        .cloned()
        .collect();
    let bar = progress.bar(
        spills
            .iter()
            .fold(0u64, |a, s| a.saturating_add(s.core + s.halo)),
        Pass::Tiles,
    );
    let tiles = assemble::run(
        &grid,
        journal.params.normals,
        &spills,
        &spill_dir,
        &tiles_dir,
        &pool,
        &bar,
    )?;
    bar.finish_and_clear();
    let manifest = build_manifest(&journal, &inputs, tiles);
    write_json(&manifest_path, &manifest)?;
    journal.phase = Phase::Complete;
    write_json(&journal_path, &journal)?;
    remove_any(&spill_dir)?;
    let assemble_seconds = t.elapsed().as_secs_f64();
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

fn check_options(opts: &TileOptions) -> Result<()> {
    if !(opts.halo >= 0.0 && opts.halo.is_finite()) {
        return Err(Error::Usage(format!(
            "--halo {} must be a finite number ≥ 0",
            opts.halo
        )));
    }
    if let Some(s) = opts.tile_size {
        if !(s > 0.0 && s.is_finite()) {
            return Err(Error::Usage(format!(
                "--tile-size {s} must be a finite number > 0"
            )));
        }
    }
    if opts.memory_budget < MIN_BUDGET {
        return Err(Error::Usage(format!(
            "--memory-budget {} bytes is too small: the tiler needs at least {} MiB",
            opts.memory_budget,
            MIN_BUDGET >> 20
        )));
    }
    if opts.inputs.is_empty() {
        return Err(Error::Usage("no input given".into()));
    }
    if opts.threads == 0 || opts.threads > MAX_THREADS {
        return Err(Error::Usage(format!(
            "--threads {} must be between 1 and {MAX_THREADS}",
            opts.threads
        )));
    }
    if opts.checkpoint_points == 0 {
        return Err(Error::Usage(
            "--checkpoint-points must be at least 1".into(),
        ));
    }
    Ok(())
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
    let empty = j.stats.points == 0;
    Manifest {
        version: MANIFEST_VERSION,
        mode: p.mode,
        tile_size: p.tile_size,
        halo: p.halo,
        origin: p.origin,
        normalize: p.normalize,
        crs: p.crs.clone(),
        normals: p.normals,
        points: j.stats.points,
        halo_points: tiles.iter().map(|t| t.halo).sum(),
        dropped: j.stats.dropped,
        centroid: j.stats.centroid(p.origin),
        bounds: BoundsEntry {
            min: if empty { p.origin } else { j.stats.min },
            max: if empty { p.origin } else { j.stats.max },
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
                first: i.first,
                done: true,
            })
            .collect(),
        tiles,
    }
}
