//! Patch extraction (stage 3, paper §II.A–B): `patchdict patches TILES_DIR --out DIR`.
//!
//! Tiles are taken in key order, one at a time, each processed in parallel inside
//! ([`extract`]); results go through a bounded crossbeam channel to one writer thread
//! that appends them to Parquet shards ([`shards`]) and rolls a shard, at a tile boundary,
//! once it holds `--shard-rows` rows. `DIR/_manifest.json` (atomic) records the
//! parameters, the closed shards, how many tiles they cover and the totals; a rerun after
//! a kill deletes any shard it does not list and resumes at the first tile not covered, so
//! it ends with the same rows (and bytes) as an uninterrupted run.

pub mod auto;
pub mod basis;
pub mod extract;
pub mod fit;
pub mod knn;
pub mod manifest;
pub mod params;
pub mod shards;

pub use manifest::{verify_folder, PatchManifest, RunParams, ShardEntry, Totals};
pub use params::{
    AutoRadius, NormalSource, OrientChoice, PatchParams, Radius, ValidPatchParams, DEFAULT_SPACING,
};

use crate::error::{Error, Location, Result};
use crate::geoparquet::GeoContext;
use crate::io::{read_json, same_params, OutputFolder};
use crate::params::ByteSize;
use crate::progress::{Observer, Phase};
use crate::tiles::grid::Mode;
use crate::tiles::manifest::Manifest as TilesManifest;
use arrow_array::StringArray;
use crossbeam::channel::bounded;
use extract::{Orient, Params, TileResult};
use manifest::{check_entries, is_shard_name, open_tile, MANIFEST};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Bytes one tile point costs while its tile is processed (its copy, normal, k-d tree
/// node, priority, assignment and the mapped record).
pub const BYTES_PER_POINT: u64 = 200;
/// Bytes held for output besides the tile: the writer's open row group (at most
/// [`shards::ROW_GROUP_BYTES`]) and three row batches in flight (at most
/// [`extract::BATCH_BYTES`] each).
pub const OUTPUT_RESERVE: u64 = shards::ROW_GROUP_BYTES as u64 + 3 * extract::BATCH_BYTES as u64;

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
    /// R.
    pub radius: f64,
    /// How `--radius auto` chose R, when it did.
    pub radius_auto: Option<AutoRadius>,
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

/// The tiles manifest of `tiles`, checked, and its bytes.
fn tiles_manifest(tiles: &Path) -> Result<(TilesManifest, Vec<u8>)> {
    let path = tiles.join("manifest.json");
    if !path.exists() {
        return Err(Error::malformed(
            tiles,
            Location::File,
            "has no manifest.json: not a finished `patchdict tile` output",
        ));
    }
    let tm: TilesManifest = TilesManifest::read(&path)?;
    check_entries(&path, &tm)?;
    let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, "cannot read", e))?;
    Ok((tm, bytes))
}

/// The checked parameters for the tiling in `tiles`: [`PatchParams::check`] for a radius
/// given as a number; for `auto`, every other parameter first, then R measured from the
/// tiles ([`auto`]) on `threads` threads (which do not change it), told to `observer`
/// ([`Observer::info`]). A tiling whose halo is too small for that R is refused here,
/// before any work, naming R, the halo it needs and the fix.
pub fn resolve(
    tiles: &Path,
    params: &PatchParams,
    threads: usize,
    observer: &dyn Observer,
) -> Result<ValidPatchParams> {
    if params.radius != Radius::Auto {
        return Ok(params.check()?);
    }
    params.check_rest()?;
    let (tm, _) = tiles_manifest(tiles)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Internal(format!("cannot start threads: {e}")))?;
    let spacing = |r: f64| params.spacing(r);
    let m = auto::measure(tiles, &tm, params.auto_target(), &spacing, &pool)?;
    let v = params.check_auto(m.radius, m.how)?;
    observer.info(&auto::describe(v.radius, &m.how));
    check_halo(tiles, &tm, &v)?;
    Ok(v)
}

/// Refuses a tiling whose halo is less than `params` need (unless it has one tile).
fn check_halo(tiles: &Path, tm: &TilesManifest, params: &ValidPatchParams) -> Result<()> {
    let required = params.required_halo();
    if tm.tiles.len() <= 1 || tm.halo >= required {
        return Ok(());
    }
    Err(Error::Usage(match &params.radius_auto {
        None => format!(
            "the tiles in {} have halo {} but radius {} needs at least {required} (2R + the seed rule's reach {} = 7S); retile with halo {required}",
            tiles.display(),
            tm.halo,
            params.radius,
            params.seed_reach
        ),
        Some(how) => format!(
            "{}; it needs a halo of at least {required} (2R + 7S = {} + {}), but the tiles in {} have halo {}: retile with --halo {} (in `patchdict run`: halo = {} in the [[run]] table), or give --radius yourself",
            auto::describe(params.radius, how),
            2.0 * params.radius,
            params.seed_reach,
            tiles.display(),
            tm.halo,
            required,
            required
        ),
    }))
}

/// Runs the patch stage on the tiling in `tiles`, writing shards and `_manifest.json` to
/// `out`, within `budget` bytes on `threads` threads (neither changes the output).
/// Progress ([`Phase::Patches`]) counts tile points processed. `params` come from
/// [`resolve`] (or [`PatchParams::check`]).
pub fn run(
    tiles: &Path,
    out: &Path,
    params: &ValidPatchParams,
    budget: ByteSize,
    threads: usize,
    observer: &dyn Observer,
) -> Result<PatchSummary> {
    let started = Instant::now();
    let (tm, tm_bytes) = tiles_manifest(tiles)?;
    let recorded = RunParams {
        patch: params.clone(),
        tiles: tm.tiles.len(),
        points: tm.points,
        tiles_manifest: crate::hash::xxh64_hex(&tm_bytes),
    };
    check_halo(tiles, &tm, params)?;
    // The stage protocol (lock, a killed run's temporaries, the sealed manifest and its
    // parameters): `io::folder`.
    let folder = OutputFolder::open(out, &[])?;
    let tiles_dir = relative_path(out, tiles);
    let mut m = match folder.read::<PatchManifest>(MANIFEST)? {
        Some(mut m) => {
            same_params(out, "patches", &m.params, &recorded)?;
            m.tiles_dir = tiles_dir.clone();
            m
        }
        None => manifest::empty(recorded.clone(), tiles_dir.clone()),
    };
    let resumed = !m.shards.is_empty() && !m.complete;
    // Anything not listed (a shard a killed run was writing, a temporary) goes.
    let listed: std::collections::HashSet<String> =
        m.shards.iter().map(|s| s.file.clone()).collect();
    for e in std::fs::read_dir(out).map_err(|e| Error::io(out, "cannot list", e))? {
        let e = e.map_err(|e| Error::io(out, "cannot list", e))?;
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
        return Ok(summary(out, &m, started, false));
    }
    if resumed {
        // The shards kept become part of the finished folder, which `train` trusts: check
        // each before building on them.
        for s in &m.shards {
            s.verify(out)?;
        }
        observer.warn(&format!(
            "resuming in {} at tile {} of {}",
            out.display(),
            m.totals.tiles + 1,
            tm.tiles.len()
        ));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Internal(format!("cannot start threads: {e}")))?;
    let p = Params {
        radius: params.radius,
        spacing: params.seed_spacing,
        knn: params.knn,
        normals: params.normals,
        orient: match params.orient {
            OrientChoice::Auto if tm.mode == Mode::Xy => Orient::Up,
            OrientChoice::Auto | OrientChoice::Outward => Orient::Outward(tm.centroid),
            OrientChoice::Up => Orient::Up,
            OrientChoice::Viewpoint(v) => Orient::Viewpoint(v),
        },
        prior: Arc::new(fit::Prior::new(
            params.grid,
            params.rbf_width / params.radius,
        )),
        support: params.support,
        min_points: params.min_points,
        smoothness: params.smoothness,
        lambda: params.lambda,
        rotations: params.rotations,
        dims: tm.mode.dims(),
        halo: tm.halo,
    };
    // The budget: one tile in flight (its results queue behind it, two at most).
    for t in &tm.tiles {
        let need = (t.core.saturating_add(t.halo))
            .saturating_mul(BYTES_PER_POINT)
            .saturating_add(OUTPUT_RESERVE)
            .saturating_add(fit::inverse_cache_bytes(params.grid));
        if need.saturating_add(64 << 20) > budget.bytes() {
            return Err(Error::Usage(format!(
                "tile {} ({} points) needs about {} MiB, more than the memory budget of {} MiB allows; retile with a smaller tile size or give more memory",
                t.file,
                t.core + t.halo,
                need >> 20,
                budget.bytes() >> 20
            )));
        }
    }
    let sources = Arc::new(StringArray::from_iter_values(tm.inputs.iter().map(|i| {
        Path::new(&i.path)
            .file_name()
            .map_or(i.path.clone(), |f| f.to_string_lossy().into_owned())
    })));
    let firsts: Vec<u64> = tm.inputs.iter().map(|i| i.first).collect();
    let metadata = metadata(params, &tm);
    let geo = Arc::new(geo_context(tiles, &tm, observer));
    observer.begin(
        Phase::Patches,
        tm.tiles.iter().map(|t| t.core + t.halo).sum(),
    );
    observer.position(
        Phase::Patches,
        tm.tiles[..m.totals.tiles.min(tm.tiles.len())]
            .iter()
            .map(|t| t.core + t.halo)
            .sum(),
    );
    let start_tile = m.totals.tiles;
    let (tx, rx) = bounded::<Msg>(2);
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
                        geo.clone(),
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
                totals.few_points += r.few_points;
                for (&size, &count) in &r.support_sizes {
                    *totals.support_sizes.entry(size).or_insert(0) += count;
                }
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
                        folder.write(MANIFEST, &m)?;
                    }
                }
            }
            Ok(())
        });
        let mut outcome = Ok(());
        for (index, t) in tm.tiles.iter().enumerate().skip(start_tile) {
            let path = tiles.join(&t.file);
            let r = (|| {
                let tile = open_tile(&path, t)?;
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
                    observer.advance(Phase::Patches, t.core + t.halo);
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
        let mut m = manifest::empty(recorded, tiles_dir);
        m.complete = true;
        folder.write(MANIFEST, &m)?;
    }
    let m: PatchManifest = read_json(&folder.join(MANIFEST))?;
    timing.normals_per_sec = timing.normals_estimated as f64 / timing.normals_s.max(1e-9);
    observer.end(Phase::Patches);
    if let Some(w) = sparse_support_warning(&m.totals, params) {
        observer.warn(&w);
    }
    let mut s = summary(out, &m, started, resumed);
    s.timing = timing;
    Ok(s)
}

/// The median support a suggested radius aims at, as a multiple of `min_points`.
pub const SUGGESTED_SUPPORT: u32 = 4;

/// A warning when the median patch's support is under twice `min_points`: such patches
/// describe little of the surface, and many are skipped. The suggested radius scales R so
/// that the median support would be [`SUGGESTED_SUPPORT`] × `min_points`, since on a
/// surface the points within R grow as R².
fn sparse_support_warning(t: &Totals, p: &ValidPatchParams) -> Option<String> {
    let median = t.median_support()?;
    let min = p.min_points as u32;
    if median >= 2 * min {
        return None;
    }
    let target = f64::from(SUGGESTED_SUPPORT * min);
    let r = p.radius * (target / f64::from(median.max(1))).sqrt();
    // Two significant digits: a radius to type, not a false precision.
    let exp = r.log10().floor() as i32 - 1;
    let suggested = (r / 10f64.powi(exp)).ceil() * 10f64.powi(exp);
    let decimals = (-exp).max(0) as usize;
    let suggested = format!("{suggested:.decimals$}");
    Some(format!(
        "the median patch is fitted from {median} points, under twice the minimum of {min} \
         ({} of {} patches had fewer and were skipped); a radius of about {} would give a \
         median of about {} points (the radius is {} now)",
        t.few_points, t.patches, suggested, target, p.radius
    ))
}

fn summary(out: &Path, m: &PatchManifest, started: Instant, resumed: bool) -> PatchSummary {
    let seconds = started.elapsed().as_secs_f64();
    PatchSummary {
        out: out.to_path_buf(),
        totals: m.totals.clone(),
        shards: m.shards.len(),
        seconds,
        patches_per_sec: m.totals.patches as f64 / seconds.max(1e-9),
        points_per_sec: m.totals.points as f64 / seconds.max(1e-9),
        resumed,
        radius: m.params.patch.radius,
        radius_auto: m.params.patch.radius_auto,
        timing: Timing::default(),
    }
}

fn metadata(p: &ValidPatchParams, tm: &TilesManifest) -> Vec<(String, String)> {
    let mut v = vec![
        (
            "patchdict.version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        ("patchdict.grid".to_string(), p.grid.to_string()),
        ("patchdict.radius".to_string(), p.radius.to_string()),
    ];
    // Only when auto chose R, so that the shards of a radius given as a number keep their
    // bytes.
    if let Some(a) = &p.radius_auto {
        v.push((
            "patchdict.radius_auto".to_string(),
            format!(
                "target={} points={} first={} seeds={}",
                a.target, a.points, a.first, a.seeds
            ),
        ));
    }
    v.extend([
        ("patchdict.rbf_width".to_string(), p.rbf_width.to_string()),
        ("patchdict.lambda".to_string(), p.lambda.to_string()),
        ("patchdict.support".to_string(), p.support.to_string()),
        ("patchdict.min_points".to_string(), p.min_points.to_string()),
        ("patchdict.smoothness".to_string(), p.smoothness.to_string()),
        (
            "patchdict.seed_spacing".to_string(),
            p.seed_spacing.to_string(),
        ),
        ("patchdict.rotations".to_string(), p.rotations.to_string()),
        ("patchdict.normals".to_string(), p.normals.to_string()),
        ("patchdict.knn".to_string(), p.knn.to_string()),
        ("patchdict.orient".to_string(), p.orient.to_string()),
    ]);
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

/// `to` as seen from the folder `from`: relative when both resolve and share a prefix (so
/// a run's record is the same wherever its work folder is, and survives moving both), else
/// `to` resolved, else as given.
fn relative_path(from: &Path, to: &Path) -> String {
    let (Ok(f), Ok(t)) = (std::fs::canonicalize(from), std::fs::canonicalize(to)) else {
        return to.display().to_string();
    };
    let (fc, tc): (Vec<_>, Vec<_>) = (f.components().collect(), t.components().collect());
    let common = fc.iter().zip(&tc).take_while(|(a, b)| a == b).count();
    // Only the root in common: a relative path would climb to it anyway.
    if common <= 1 {
        return t.display().to_string();
    }
    let mut rel = PathBuf::new();
    for _ in common..fc.len() {
        rel.push("..");
    }
    for c in &tc[common..] {
        rel.push(c);
    }
    if rel.as_os_str().is_empty() {
        rel.push(".");
    }
    rel.display().to_string()
}

/// The shards' GeoParquet context: the tiles' CRS as PROJJSON (`null`, with a warning, when
/// there is none or it cannot be converted) and their normalisation, undone for geometry.
fn geo_context(tiles: &Path, tm: &TilesManifest, observer: &dyn Observer) -> GeoContext {
    let crs = match tm.crs.as_deref() {
        None => {
            observer.warn(&format!(
                "{}: the inputs record no CRS, so the shards' GeoParquet metadata says \
                 `crs: null` (unknown)",
                tiles.display()
            ));
            None
        }
        Some(c) => match crate::crs::projjson(c) {
            Ok(v) => Some(v),
            Err(why) => {
                observer.warn(&format!(
                    "{}: the inputs' CRS cannot be written as PROJJSON ({why}), so the shards' \
                     GeoParquet metadata says `crs: null` (unknown)",
                    tiles.display()
                ));
                None
            }
        },
    };
    GeoContext {
        crs,
        normalize: tm.normalize,
    }
}

#[cfg(test)]
mod relative_tests {
    use super::relative_path;

    #[test]
    fn siblings_are_recorded_relative_to_the_patch_folder() {
        let d = tempfile::tempdir().unwrap();
        let (a, b) = (d.path().join("run/patches"), d.path().join("run/tiles"));
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&b).unwrap();
        assert_eq!(relative_path(&a, &b), "../tiles");
        assert_eq!(relative_path(&a, &a), ".");
        // A folder that does not resolve is kept as given.
        assert_eq!(
            relative_path(&a, &d.path().join("nope")),
            d.path().join("nope").display().to_string()
        );
    }
}
