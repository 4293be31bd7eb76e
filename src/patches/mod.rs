//! Patch extraction (stage 3, paper §II.A–B): `patchdict patches TILES_DIR --out DIR`.
//!
//! Tiles are taken in key order, one at a time, each processed in parallel inside
//! ([`extract`]); results go through a bounded crossbeam channel to one writer thread
//! that appends them to Parquet shards ([`shards`]) and rolls a shard, at a tile boundary,
//! once it holds `--shard-rows` rows. `DIR/_manifest.json` (atomic) records the
//! parameters, the closed shards, how many tiles they cover and the totals; a rerun after
//! a kill deletes any shard it does not list and resumes at the first tile not covered, so
//! it ends with the same rows (and bytes) as an uninterrupted run.

pub mod extract;
pub mod fit;
pub mod knn;
pub mod shards;

use crate::error::{Error, Location, Result};
use crate::io::{read_json, write_json};
use crate::tiles::format::TileFile;
use crate::tiles::grid::Mode;
use crate::tiles::manifest::Manifest as TilesManifest;
use arrow_array::StringArray;
use crossbeam::channel::bounded;
use extract::{NormalSource, Orient, Params, TileResult, SEED_ROUNDS};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// How normals are oriented, as asked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OrientChoice {
    /// `up` for xy tilings, `outward` for xyz.
    Auto,
    /// +z.
    Up,
    /// Away from the input's centroid.
    Outward,
    /// Towards a point.
    Viewpoint([f64; 3]),
}

/// What `patchdict patches` is asked to do.
#[derive(Debug, Clone)]
pub struct PatchOptions {
    /// The `patchdict tile` output.
    pub tiles: PathBuf,
    /// The output folder.
    pub out: PathBuf,
    /// Patch radius R (tile units).
    pub radius: f64,
    /// RBF grid size G.
    pub grid: usize,
    /// Rotated copies per patch.
    pub rotations: usize,
    /// Seed spacing S; default [`DEFAULT_SPACING`]·R.
    pub seed_spacing: Option<f64>,
    /// Normal source.
    pub normals: NormalSource,
    /// Neighbours for PCA normals.
    pub knn: usize,
    /// Orientation.
    pub orient: OrientChoice,
    /// RBF width W; default the grid spacing 2R/(G−1).
    pub rbf_width: Option<f64>,
    /// Ridge λ.
    pub lambda: f64,
    /// Rows per shard (shards close at tile boundaries once they reach it).
    pub shard_rows: u64,
    /// Memory budget in bytes.
    pub memory_budget: u64,
    /// Threads.
    pub threads: usize,
}

/// The default seed spacing as a fraction of R, calibrated on the paper's Experiment A
/// (§III.A, 5,500-point unit sphere): with our seed rule it gives the paper's 196/74/38
/// patches for R = 0.3/0.5/0.7 exactly (0.7 gave 175/69/34).
/// `datasets-tools/tests/paper_counts.rs` asserts the issue's ±12%.
pub const DEFAULT_SPACING: f64 = 0.66;
/// Bytes one tile point costs while its tile is processed (its copy, normal, k-d tree
/// node, priority, assignment and the mapped record).
pub const BYTES_PER_POINT: u64 = 200;
/// Bytes held for output besides the tile: the writer's open row group (at most
/// [`shards::ROW_GROUP_BYTES`]) and three row batches in flight (at most
/// [`extract::BATCH_BYTES`] each).
pub const OUTPUT_RESERVE: u64 = shards::ROW_GROUP_BYTES as u64 + 3 * extract::BATCH_BYTES as u64;

/// The resolved parameters, as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunParams {
    /// R.
    pub radius: f64,
    /// G.
    pub grid: usize,
    /// Rotations.
    pub rotations: usize,
    /// S.
    pub seed_spacing: f64,
    /// The seed rule's reach D = (2·rounds − 1)·S.
    pub seed_reach: f64,
    /// `input`, `pca` or `auto`.
    pub normals: String,
    /// k.
    pub knn: usize,
    /// `up`, `outward`, `viewpoint:x,y,z`.
    pub orient: String,
    /// W.
    pub rbf_width: f64,
    /// λ.
    pub lambda: f64,
    /// Rows per shard.
    pub shard_rows: u64,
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
                &dir.join("_manifest.json"),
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
    let path = dir.join("_manifest.json");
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
    /// Rows (patches × rotations).
    pub rows: u64,
    /// Tile points processed (core and halo).
    pub points: u64,
    /// Core points whose normal neighbourhood reached past the halo.
    pub normals_at_halo_edge: u64,
    /// Points with no seed within R.
    pub unassigned: u64,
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
}

/// From the tile loop to the writer.
enum Msg {
    /// Rows of tile `.0`, in order.
    Rows(usize, Vec<extract::Row>),
    /// Tile `.0` is complete.
    Done(usize, TileResult),
}

/// What a run did.
#[derive(Debug, Clone, Serialize)]
pub struct PatchSummary {
    /// Output folder.
    pub out: PathBuf,
    /// Totals.
    pub totals: Totals,
    /// Shards.
    pub shards: usize,
    /// Seconds.
    pub seconds: f64,
    /// Patches per second.
    pub patches_per_sec: f64,
    /// Tile points per second.
    pub points_per_sec: f64,
    /// Continued an interrupted run.
    pub resumed: bool,
    /// This run's time per phase (tiles of earlier runs not included).
    pub timing: Timing,
}

/// Where this run's time went. Not in the manifest, so that stays deterministic.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timing {
    /// Normal estimation (k-NN + PCA), seconds.
    pub normals_s: f64,
    /// Normals estimated by PCA.
    pub normals_estimated: u64,
    /// PCA normals per second of normal estimation.
    pub normals_per_sec: f64,
    /// The seed rule, seconds.
    pub seeds_s: f64,
    /// Nearest-seed assignment, seconds.
    pub assign_s: f64,
    /// Frames, height fields and fits, seconds.
    pub fit_s: f64,
}

/// Runs the patch stage. `bar` advances by tile points processed.
pub fn run(opts: &PatchOptions, bar: &ProgressBar, warn: &dyn Fn(String)) -> Result<PatchSummary> {
    let started = Instant::now();
    let tiles_manifest_path = opts.tiles.join("manifest.json");
    if !tiles_manifest_path.exists() {
        return Err(Error::malformed(
            &opts.tiles,
            Location::File,
            "has no manifest.json: not a finished `patchdict tile` output",
        ));
    }
    let tm: TilesManifest = TilesManifest::read(&tiles_manifest_path)?;
    check_entries(&tiles_manifest_path, &tm)?;
    let tm_bytes = std::fs::read(&tiles_manifest_path)
        .map_err(|e| Error::io(&tiles_manifest_path, "cannot read", e))?;
    let mut params = resolve(opts, &tm)?;
    params.tiles_manifest = {
        let mut h = twox_hash::XxHash64::with_seed(0);
        std::hash::Hasher::write(&mut h, &tm_bytes);
        format!("{:016x}", std::hash::Hasher::finish(&h))
    };
    let required = 2.0 * params.radius + params.seed_reach;
    if tm.tiles.len() > 1 && tm.halo < required {
        return Err(Error::Usage(format!(
            "the tiles in {} have halo {} but --radius {} needs at least {required} (2R + the seed rule's reach {} = 7S); retile with --halo {required}",
            opts.tiles.display(),
            tm.halo,
            params.radius,
            params.seed_reach
        )));
    }
    std::fs::create_dir_all(&opts.out)
        .map_err(|e| Error::io(&opts.out, "cannot create output folder", e))?;
    let _lock = crate::io::lock(&opts.out)?;
    // A killed run's temporaries (a shard, or the manifest it was rewriting).
    crate::atomic::remove_stale_temporaries(&[&opts.out])?;
    let manifest_path = opts.out.join("_manifest.json");
    let mut m = if manifest_path.exists() {
        let m: PatchManifest = read_json(&manifest_path)?;
        if m.params != params {
            return Err(Error::Usage(format!(
                "{} holds patches made with other parameters or tiles ({:?}); use another --out or delete it",
                opts.out.display(),
                m.params
            )));
        }
        m
    } else {
        m_empty(params.clone())
    };
    let resumed = !m.shards.is_empty() && !m.complete;
    // Anything not listed (a shard a killed run was writing, a temporary) goes.
    let listed: std::collections::HashSet<String> =
        m.shards.iter().map(|s| s.file.clone()).collect();
    for e in std::fs::read_dir(&opts.out).map_err(|e| Error::io(&opts.out, "cannot list", e))? {
        let e = e.map_err(|e| Error::io(&opts.out, "cannot list", e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let ours = is_shard_name(&name)
            || name
                .strip_prefix('.')
                .and_then(|n| n.split_once(".partial-"))
                .is_some_and(|(shard, pid)| {
                    is_shard_name(shard) && pid.bytes().all(|b| b.is_ascii_digit())
                });
        if ours && !listed.contains(&name) {
            let p = e.path();
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, "cannot remove", e))?;
        }
    }
    if m.complete {
        return Ok(summary(opts, &m, started, false));
    }
    if resumed {
        // The shards kept become part of the finished folder, which `train` trusts: check
        // each before building on them.
        for s in &m.shards {
            s.verify(&opts.out)?;
        }
        warn(format!(
            "resuming in {} at tile {} of {}",
            opts.out.display(),
            m.totals.tiles + 1,
            tm.tiles.len()
        ));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads.max(1))
        .build()
        .map_err(|e| Error::Internal(format!("cannot start threads: {e}")))?;
    let p = Params {
        radius: params.radius,
        spacing: params.seed_spacing,
        knn: params.knn,
        normals: opts.normals,
        orient: match opts.orient {
            OrientChoice::Auto if tm.mode == Mode::Xy => Orient::Up,
            OrientChoice::Auto | OrientChoice::Outward => Orient::Outward(tm.centroid),
            OrientChoice::Up => Orient::Up,
            OrientChoice::Viewpoint(v) => Orient::Viewpoint(v),
        },
        grid: params.grid,
        width: params.rbf_width,
        lambda: params.lambda,
        rotations: params.rotations,
        dims: tm.mode.dims(),
        halo: tm.halo,
    };
    // The budget: one tile in flight (its results queue behind it, two at most).
    for t in &tm.tiles {
        let need = (t.core.saturating_add(t.halo))
            .saturating_mul(BYTES_PER_POINT)
            .saturating_add(OUTPUT_RESERVE);
        if need.saturating_add(64 << 20) > opts.memory_budget {
            return Err(Error::Usage(format!(
                "tile {} ({} points) needs about {} MiB, more than --memory-budget {} MiB allows; retile with a smaller --tile-size or give more memory",
                t.file,
                t.core + t.halo,
                need >> 20,
                opts.memory_budget >> 20
            )));
        }
    }
    let sources = Arc::new(StringArray::from_iter_values(tm.inputs.iter().map(|i| {
        Path::new(&i.path)
            .file_name()
            .map_or(i.path.clone(), |f| f.to_string_lossy().into_owned())
    })));
    let firsts: Vec<u64> = tm.inputs.iter().map(|i| i.first).collect();
    let metadata = metadata(&params, &tm);
    bar.set_length(tm.tiles.iter().map(|t| t.core + t.halo).sum());
    bar.set_position(
        tm.tiles[..m.totals.tiles.min(tm.tiles.len())]
            .iter()
            .map(|t| t.core + t.halo)
            .sum(),
    );
    let start_tile = m.totals.tiles;
    let (tx, rx) = bounded::<Msg>(2);
    let out = opts.out.clone();
    let mut totals = m.totals.clone();
    let mut timing = Timing::default();
    let result = std::thread::scope(|s| -> Result<()> {
        let writer = s.spawn(|| -> Result<()> {
            // Owned by this thread, so that a writer that fails (a full disk) drops the
            // receiver and the tile loop's next send fails instead of blocking for ever.
            let rx = rx;
            let source_of =
                |src: u64| -> i32 { (firsts.partition_point(|&f| f <= src).max(1) - 1) as i32 };
            let mut shard: Option<(shards::Shard, usize)> = None;
            // The open shard, created at the first tile it will hold; `count` is the
            // number of shards already closed, which names the next one.
            let open = |shard: &mut Option<(shards::Shard, usize)>, index: usize, count: usize| {
                if shard.is_none() {
                    let sh = shards::Shard::create(
                        &out.join(format!("part-{count:05}.parquet")),
                        params.grid * params.grid,
                        params.radius as f32,
                        sources.clone(),
                        metadata.clone(),
                    )?;
                    *shard = Some((sh, index));
                }
                Ok::<(), Error>(())
            };
            for msg in rx.iter() {
                let (index, r) = match msg {
                    Msg::Rows(index, rows) => {
                        open(&mut shard, index, m.shards.len())?;
                        if let Some((sh, _)) = shard.as_mut() {
                            sh.write(&rows, &source_of)?;
                        }
                        continue;
                    }
                    Msg::Done(index, r) => (index, r),
                };
                // A tile without rows still belongs to a shard.
                open(&mut shard, index, m.shards.len())?;
                totals.tiles = index + 1;
                totals.patches += r.patches;
                totals.rows += r.rows;
                totals.points += r.points;
                totals.normals_at_halo_edge += r.normals_at_halo_edge;
                totals.unassigned += r.unassigned;
                let last = index + 1 == tm.tiles.len();
                let full = shard
                    .as_ref()
                    .is_some_and(|(sh, _)| sh.rows() >= params.shard_rows);
                if full || last {
                    if let Some((sh, first)) = shard.take() {
                        let name = format!("part-{:05}.parquet", m.shards.len());
                        let closed = sh.close()?;
                        m.shards.push(ShardEntry {
                            file: name,
                            rows: closed.rows,
                            tiles: [first, index + 1],
                            bytes: closed.bytes,
                            xxh64: format!("{:016x}", closed.xxh64),
                        });
                        m.totals = totals.clone();
                        m.complete = last;
                        write_json(&manifest_path, &m)?;
                    }
                }
            }
            Ok(())
        });
        let mut outcome = Ok(());
        for (index, t) in tm.tiles.iter().enumerate().skip(start_tile) {
            let path = opts.tiles.join(&t.file);
            let r = (|| {
                let tile = TileFile::open(&path)?;
                tile.verify()?;
                let h = tile.header();
                if h.core != t.core || h.halo != t.halo || h.key[..t.key.len()] != t.key[..] {
                    return Err(Error::malformed(
                        &path,
                        Location::File,
                        format!("the tile holds key {:?} with {} core and {} halo points, the tiles manifest says {:?}, {} and {}", h.key, h.core, h.halo, t.key, t.core, t.halo),
                    ));
                }
                let mut key = [0i64; 3];
                for (a, k) in t.key.iter().enumerate() {
                    key[a] = *k;
                }
                let mut emit = |rows: Vec<extract::Row>| {
                    tx.send(Msg::Rows(index, rows))
                        .map_err(|_| Error::Internal("the shard writer stopped".into()))
                };
                pool.install(|| extract::process(&path, tile, key, &t.min, &t.max, &p, &mut emit))
            })();
            match r {
                Ok(r) => {
                    bar.inc(t.core + t.halo);
                    timing.normals_s += r.seconds[0];
                    timing.seeds_s += r.seconds[1];
                    timing.assign_s += r.seconds[2];
                    timing.fit_s += r.seconds[3];
                    timing.normals_estimated += r.normals_estimated;
                    if tx.send(Msg::Done(index, r)).is_err() {
                        break;
                    }
                }
                Err(e) => {
                    outcome = Err(e);
                    break;
                }
            }
        }
        drop(tx);
        let w = writer
            .join()
            .unwrap_or_else(|_| Err(Error::Internal("the shard writer panicked".into())));
        // The writer's own error (a full disk) explains a "writer stopped".
        match (outcome, w) {
            (_, Err(e)) => Err(e),
            (o, Ok(())) => o,
        }
    });
    result?;
    if tm.tiles.is_empty() {
        let mut m = m_empty(params);
        m.complete = true;
        write_json(&manifest_path, &m)?;
    }
    let m: PatchManifest = read_json(&manifest_path)?;
    timing.normals_per_sec = timing.normals_estimated as f64 / timing.normals_s.max(1e-9);
    let mut out = summary(opts, &m, started, resumed);
    out.timing = timing;
    Ok(out)
}

/// `part-NNNNN.parquet`.
fn is_shard_name(name: &str) -> bool {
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

fn m_empty(params: RunParams) -> PatchManifest {
    PatchManifest {
        version: 1,
        params,
        shards: Vec::new(),
        totals: Totals::default(),
        complete: false,
    }
}

fn summary(
    opts: &PatchOptions,
    m: &PatchManifest,
    started: Instant,
    resumed: bool,
) -> PatchSummary {
    let seconds = started.elapsed().as_secs_f64();
    PatchSummary {
        out: opts.out.clone(),
        totals: m.totals.clone(),
        shards: m.shards.len(),
        seconds,
        patches_per_sec: m.totals.patches as f64 / seconds.max(1e-9),
        points_per_sec: m.totals.points as f64 / seconds.max(1e-9),
        resumed,
        timing: Timing::default(),
    }
}

fn resolve(opts: &PatchOptions, tm: &TilesManifest) -> Result<RunParams> {
    let r = opts.radius;
    if !(r.is_finite() && r > 0.0) {
        return Err(Error::Usage(format!(
            "--radius {r} must be a finite number > 0"
        )));
    }
    if opts.grid < 2 || opts.grid > 64 {
        return Err(Error::Usage(format!(
            "--grid {} must be between 2 and 64",
            opts.grid
        )));
    }
    if opts.rotations == 0 || opts.rotations > 360 {
        return Err(Error::Usage(format!(
            "--rotations {} must be between 1 and 360",
            opts.rotations
        )));
    }
    if opts.knn < 3 {
        return Err(Error::Usage(format!(
            "--knn {} must be at least 3",
            opts.knn
        )));
    }
    if !(opts.lambda.is_finite() && opts.lambda > 0.0) {
        return Err(Error::Usage(format!(
            "--lambda {} must be > 0",
            opts.lambda
        )));
    }
    if opts.shard_rows == 0 {
        return Err(Error::Usage("--shard-rows must be at least 1".into()));
    }
    let s = opts.seed_spacing.unwrap_or(DEFAULT_SPACING * r);
    if !(s.is_finite() && s > 0.0) {
        return Err(Error::Usage(format!("--seed-spacing {s} must be > 0")));
    }
    let w = opts.rbf_width.unwrap_or(2.0 * r / (opts.grid - 1) as f64);
    if !(r * r).is_normal() || !(w * w).is_normal() || !(s * s).is_normal() {
        return Err(Error::Usage(format!(
            "--radius {r}, spacing {s} and RBF width {w} must have squares that are normal f64 numbers"
        )));
    }
    if !(w.is_finite() && w > 0.0) {
        return Err(Error::Usage(format!("--rbf-width {w} must be > 0")));
    }
    Ok(RunParams {
        radius: r,
        grid: opts.grid,
        rotations: opts.rotations,
        seed_spacing: s,
        seed_reach: (2 * SEED_ROUNDS - 1) as f64 * s,
        normals: match opts.normals {
            NormalSource::Auto => "auto",
            NormalSource::Input => "input",
            NormalSource::Pca => "pca",
        }
        .into(),
        knn: opts.knn,
        orient: match opts.orient {
            OrientChoice::Auto => "auto".to_string(),
            OrientChoice::Up => "up".to_string(),
            OrientChoice::Outward => "outward".to_string(),
            OrientChoice::Viewpoint(v) => format!("viewpoint:{},{},{}", v[0], v[1], v[2]),
        },
        rbf_width: w,
        lambda: opts.lambda,
        shard_rows: opts.shard_rows,
        tiles: tm.tiles.len(),
        points: tm.points,
        tiles_manifest: String::new(),
    })
}

fn metadata(p: &RunParams, tm: &TilesManifest) -> Vec<(String, String)> {
    let mut v = vec![
        (
            "patchdict.version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        ("patchdict.grid".to_string(), p.grid.to_string()),
        ("patchdict.radius".to_string(), p.radius.to_string()),
        ("patchdict.rbf_width".to_string(), p.rbf_width.to_string()),
        ("patchdict.lambda".to_string(), p.lambda.to_string()),
        (
            "patchdict.seed_spacing".to_string(),
            p.seed_spacing.to_string(),
        ),
        ("patchdict.rotations".to_string(), p.rotations.to_string()),
        ("patchdict.normals".to_string(), p.normals.clone()),
        ("patchdict.knn".to_string(), p.knn.to_string()),
        ("patchdict.orient".to_string(), p.orient.clone()),
    ];
    if let Some(c) = &tm.crs {
        v.push(("patchdict.crs".to_string(), c.clone()));
    }
    if let Some(n) = &tm.normalize {
        v.push((
            "patchdict.normalize".to_string(),
            format!(
                "scale={} offset={},{},{}",
                n.scale, n.offset[0], n.offset[1], n.offset[2]
            ),
        ));
    }
    v
}
