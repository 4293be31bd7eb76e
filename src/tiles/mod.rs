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

pub mod assemble;
pub mod bin;
pub mod format;
pub mod grid;
pub mod manifest;

use crate::error::{Error, Location, Result};
use crate::points::{open_with, Bounds, Format, PointChunk, ReadOptions};
use grid::{auto_tile_size, Grid, Mode};
use indicatif::ProgressBar;
use manifest::{
    read_json, write_json, BoundsEntry, Fingerprint, InputEntry, Journal, Manifest, Normalize,
    Params, Phase, Stats, JOURNAL_VERSION, MANIFEST_VERSION,
};
use std::collections::HashSet;
use std::fs::File;
use std::path::{Component, Path, PathBuf};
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

/// One resolved input.
#[derive(Debug, Clone)]
pub(crate) struct Input {
    pub path: PathBuf,
    pub rel: String,
    pub format: Format,
    pub bytes: u64,
    pub mtime_ns: i128,
    pub points: u64,
    pub first: u64,
    pub crs: Option<String>,
    pub normals: bool,
    pub bounds: Option<Bounds>,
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
        let j = Journal {
            version: JOURNAL_VERSION,
            params,
            phase: Phase::Binning,
            next_input: 0,
            next_record: 0,
            done: Vec::new(),
            stats: Stats::default(),
            spills: Vec::new(),
        };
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
    crate::atomic::remove_stale_temporaries(&[out, &tiles_dir, &work])?;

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

/// Holds an exclusive `flock` on `DIR/.lock`. The kernel drops it when the process dies,
/// however it dies, so a `kill -9` never blocks the rerun.
pub(crate) fn lock(out: &Path) -> Result<File> {
    let path = out.join(".lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| Error::io(&path, "cannot create lock file", e))?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(std::fs::TryLockError::WouldBlock) => Err(Error::Usage(format!(
            "{} is in use by another running patchdict (it holds {}); wait for it or use another --out",
            out.display(),
            path.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&path, "cannot lock", e)),
    }
}

/// Expands folders (recursively, sorted) into their LAS/LAZ/PLY files and reads every
/// header.
fn resolve_inputs(opts: &TileOptions, warn: &dyn Fn(String)) -> Result<Vec<Input>> {
    let mut files = Vec::new();
    for p in &opts.inputs {
        let meta = std::fs::metadata(p).map_err(|e| Error::io(p, "cannot read input", e))?;
        if meta.is_dir() {
            let before = files.len();
            walk(p, &mut files)?;
            if files.len() == before {
                warn(format!(
                    "{}: folder holds no .las, .laz or .ply file",
                    p.display()
                ));
            }
        } else {
            files.push(p.clone());
        }
    }
    if files.is_empty() {
        return Err(Error::Usage(
            "no LAS, LAZ or PLY file among the inputs".into(),
        ));
    }
    let base = std::fs::canonicalize(&opts.out).ok();
    let mut seen = HashSet::new();
    let mut inputs = Vec::with_capacity(files.len());
    let mut first = 0u64;
    for path in files {
        let canon =
            std::fs::canonicalize(&path).map_err(|e| Error::io(&path, "cannot resolve", e))?;
        if !seen.insert(canon.clone()) {
            return Err(Error::Usage(format!(
                "{} is given twice among the inputs (its points would be tiled twice)",
                path.display()
            )));
        }
        let meta = std::fs::metadata(&path).map_err(|e| Error::io(&path, "cannot stat", e))?;
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as i128);
        let reader = open_with(
            &path,
            &ReadOptions {
                skip_face_normals: true,
                ..Default::default()
            },
        )?;
        let info = reader.info();
        for w in &info.warnings {
            warn(format!("{}: {w}", path.display()));
        }
        let rel = match &base {
            Some(b) => relative(&canon, b),
            None => path.display().to_string(),
        };
        inputs.push(Input {
            rel,
            format: info.format,
            bytes: meta.len(),
            mtime_ns,
            points: info.points,
            first,
            crs: info.crs.clone(),
            normals: info.attributes.normals,
            bounds: info.bounds,
            path,
        });
        first = first.saturating_add(info.points);
    }
    Ok(inputs)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<(PathBuf, bool)> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, "cannot list", e))?
        .map(|e| e.and_then(|e| Ok((e.path(), e.file_type()?.is_dir()))))
        .collect::<std::io::Result<_>>()
        .map_err(|e| Error::io(dir, "cannot list", e))?;
    entries.sort();
    for (p, real_dir) in entries {
        // `file_type` does not follow symlinks: a link to a folder is not entered, so a
        // link cycle cannot recurse forever. Links to files are followed.
        if real_dir {
            walk(&p, out)?;
        } else if p.is_dir() {
            continue;
        } else if p
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "las" | "laz" | "ply"))
        {
            out.push(p);
        }
    }
    Ok(())
}

/// `path` relative to `base` (both canonical), e.g. `../data/scan.laz`.
fn relative(path: &Path, base: &Path) -> String {
    let p: Vec<Component> = path.components().collect();
    let b: Vec<Component> = base.components().collect();
    let common = p.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut r = PathBuf::new();
    for _ in common..b.len() {
        r.push("..");
    }
    for c in &p[common..] {
        r.push(c.as_os_str());
    }
    r.display().to_string()
}

/// The inputs' shared CRS. Two different non-null CRSs are an error naming both files; a
/// LAS/LAZ file without one (or any file without one when others have one) is a warning.
fn common_crs(inputs: &[Input], warn: &dyn Fn(String)) -> Result<Option<String>> {
    let mut crs: Option<(&Input, &String)> = None;
    for i in inputs {
        if let Some(c) = &i.crs {
            match crs {
                None => crs = Some((i, c)),
                Some((first, fc)) if fc != c => {
                    return Err(Error::Usage(format!(
                        "the inputs have different CRSs: {} has {:?}, {} has {:?}; reproject them to one CRS first",
                        first.path.display(),
                        short(fc),
                        i.path.display(),
                        short(c)
                    )))
                }
                Some(_) => {}
            }
        }
    }
    for i in inputs {
        if i.crs.is_none() && (crs.is_some() || i.format != Format::Ply) {
            warn(format!(
                "{}: no CRS; assuming it shares the others' coordinates",
                i.path.display()
            ));
        }
    }
    Ok(crs.map(|(_, c)| c.clone()))
}

fn short(s: &str) -> String {
    if s.chars().count() > 80 {
        format!("{}…", s.chars().take(80).collect::<String>())
    } else {
        s.to_string()
    }
}

/// Refuses to resume a tiling started with other inputs or parameters.
fn check_same(
    opts: &TileOptions,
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
        diffs.push(format!(
            "--mode {} then, {} now",
            p.mode.name(),
            mode.name()
        ));
    }
    if opts.halo != p.halo {
        diffs.push(format!("--halo {} then, {} now", p.halo, opts.halo));
    }
    if opts.normalize != p.normalize.is_some() {
        let name = |n: bool| if n { "unit" } else { "none" };
        diffs.push(format!(
            "--normalize {} then, {} now",
            name(p.normalize.is_some()),
            name(opts.normalize)
        ));
    }
    match opts.tile_size {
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

/// Refuses grids that would explode: a halo many times the tile size (each point copied
/// into (2·ratio+1)^dims tiles), more than [`MAX_TILES`] tiles over the bounds, a tile
/// size below what f64 resolves at these coordinates, or edges that overflow.
fn check_grid(p: &Params) -> Result<()> {
    let dims = p.mode.dims();
    if p.halo > MAX_HALO_RATIO * p.tile_size {
        return Err(Error::Usage(format!(
            "--halo {} is more than {MAX_HALO_RATIO} times the tile size {}: every point would be copied into hundreds of tiles; use a larger --tile-size",
            p.halo, p.tile_size
        )));
    }
    let magnitude = (0..dims)
        .map(|a| p.origin[a].abs().max(p.max[a].abs()))
        .fold(1e-300, f64::max);
    if p.tile_size < magnitude * 1e-9 {
        return Err(Error::Usage(format!(
            "--tile-size {} is too small for coordinates of magnitude {magnitude:e} (below f64's useful resolution there)",
            p.tile_size
        )));
    }
    let mut tiles = 1f64;
    for a in 0..dims {
        let n = ((p.max[a] - p.origin[a]) / p.tile_size).floor() + 1.0;
        let far = p.origin[a] + (n + 2.0 + MAX_HALO_RATIO) * p.tile_size;
        if !far.is_finite() || !n.is_finite() {
            return Err(Error::Usage(format!(
                "--tile-size {} overflows at coordinates of magnitude {magnitude:e}",
                p.tile_size
            )));
        }
        tiles *= n;
    }
    if tiles > MAX_TILES {
        return Err(Error::Usage(format!(
            "tile size {} would make {tiles:.0} tiles over the inputs' bounds (at most {MAX_TILES}); use a larger --tile-size",
            p.tile_size
        )));
    }
    Ok(())
}

/// Pass 1: the bounds, then the grid parameters.
fn plan_grid(
    opts: &TileOptions,
    mode: Mode,
    crs: Option<String>,
    inputs: &[Input],
    progress: &Progress,
) -> Result<Params> {
    let usable = |b: &Option<Bounds>| {
        b.as_ref().is_some_and(|b| {
            (0..3).all(|a| b.min[a].is_finite() && b.max[a].is_finite() && b.min[a] <= b.max[a])
        })
    };
    let to_read = inputs
        .iter()
        .filter(|i| !usable(&i.bounds) && i.points > 0)
        .fold(0u64, |a, i| a.saturating_add(i.points));
    let bar = if to_read > 0 {
        progress.bar(to_read, Pass::Bounds)
    } else {
        ProgressBar::hidden()
    };
    let mut all = Bounds::empty();
    for i in inputs {
        if i.points == 0 {
            continue;
        }
        let b = match (usable(&i.bounds), i.bounds) {
            (true, Some(b)) => b,
            _ => read_bounds(&i.path, &bar)?,
        };
        if !b.is_empty() {
            for a in 0..3 {
                all.min[a] = all.min[a].min(b.min[a]);
                all.max[a] = all.max[a].max(b.max[a]);
            }
        }
    }
    bar.finish_and_clear();
    if all.is_empty() {
        all = Bounds {
            min: [0.0; 3],
            max: [0.0; 3],
        };
    }
    let normalize = opts.normalize.then(|| {
        let longest = (0..3).map(|a| all.max[a] - all.min[a]).fold(0.0, f64::max);
        Normalize {
            scale: if longest > 0.0 { 2.0 / longest } else { 1.0 },
            offset: [0, 1, 2].map(|a| 0.5 * (all.min[a] + all.max[a])),
        }
    });
    let (min, max) = match &normalize {
        Some(n) => (n.apply(all.min), n.apply(all.max)),
        None => (all.min, all.max),
    };
    let points = inputs.iter().fold(0u64, |a, i| a.saturating_add(i.points));
    let tile_size = opts
        .tile_size
        .unwrap_or_else(|| auto_tile_size(mode, points, min, max, opts.halo));
    Ok(Params {
        mode,
        tile_size,
        tile_size_auto: opts.tile_size.is_none(),
        halo: opts.halo,
        origin: min,
        max,
        normalize,
        crs,
        normals: inputs.iter().any(|i| i.normals),
        inputs: inputs
            .iter()
            .map(|i| Fingerprint {
                path: i.rel.clone(),
                bytes: i.bytes,
                mtime_ns: i.mtime_ns,
            })
            .collect(),
        counts: inputs.iter().map(|i| i.points).collect(),
        formats: inputs.iter().map(|i| i.format.name().to_string()).collect(),
    })
}

fn read_bounds(path: &Path, bar: &ProgressBar) -> Result<Bounds> {
    let mut reader = open_with(
        path,
        &ReadOptions {
            skip_face_normals: true,
            ..Default::default()
        },
    )?;
    let mut chunk = PointChunk::default();
    let mut b = Bounds::empty();
    let mut last = 0;
    while reader.read_chunk(&mut chunk)? > 0 {
        b.grow(&chunk);
        bar.inc(reader.points_read() - last);
        last = reader.points_read();
    }
    Ok(b)
}

/// Splits the memory budget (see ARCHITECTURE.md, "Tiling memory"):
/// - reader: three chunks in flight (decoding, queued, binning), ~100 bytes a point with
///   the LAS map window or LAZ decoder state, capped at 2^19 points a chunk;
/// - assembly: one copy buffer per thread;
/// - the tile table: ~256 bytes a tile;
/// - 16 MiB of slack for allocator fragmentation and channels;
/// - the rest is the buffer pool, in buffers sized so each spill file can hold about two.
fn plan_memory(opts: &TileOptions, journal: &Journal, grid: &Grid) -> Result<bin::BinPlan> {
    let budget = opts.memory_budget;
    let per_point = 100u64;
    let chunk_points = ((budget / 8) / (3 * per_point)).clamp(4096, 1 << 19);
    let reader = 3 * per_point * chunk_points;
    let assembly = opts.threads.clamp(1, MAX_THREADS) as u64 * assemble::COPY_BYTES as u64;
    // Tiles the pass-1 bounds imply; points outside them add more, charged as they appear
    // (`Binner::buffer_cap`). Only the parameters decide this, so a resumed run plans the
    // same as the first.
    let est_tiles = estimate_tiles(journal, grid) as u64;
    let table = est_tiles * bin::TILE_BYTES;
    let slack = 16u64 << 20;
    let pool = budget
        .checked_sub(reader + assembly + table + slack)
        .filter(|p| *p >= 8 << 20)
        .ok_or_else(|| {
            Error::Usage(format!(
                "--memory-budget {} MiB is too small for {est_tiles} tiles; give more memory or a larger --tile-size",
                budget >> 20
            ))
        })?;
    let rb = format::record_bytes(journal.params.normals) as u64;
    let buffer_bytes = (pool / (4 * est_tiles.max(1))).clamp(16 << 10, 1 << 20) / rb * rb;
    let threads = opts.threads.clamp(1, MAX_THREADS);
    Ok(bin::BinPlan {
        chunk_points: chunk_points as usize,
        buffer_bytes: buffer_bytes as usize,
        pool_bytes: pool,
        tiles_planned: est_tiles as usize,
        writers: (threads / 2).clamp(1, 4),
        checkpoint_points: opts.checkpoint_points,
    })
}

/// The number of tiles over pass 1's bounds (in tile units), capped.
fn estimate_tiles(journal: &Journal, grid: &Grid) -> usize {
    let mut n = 1f64;
    for a in 0..grid.mode.dims() {
        let span = (journal.params.max[a] - grid.origin[a]) / grid.size;
        n *= span.max(0.0).floor() + 1.0;
    }
    n.min((1u64 << 24) as f64) as usize
}

/// Brings the spill files to exactly the journal's checkpoint: longer ones are truncated
/// (records written after the checkpoint are binned again), unknown ones removed. A spill
/// shorter than the journal records means data was lost (a machine crash before the page
/// cache reached disk); that cannot be repaired, only restarted.
fn restore_spills(journal: &Journal, dir: &Path, dims: usize) -> Result<()> {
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
