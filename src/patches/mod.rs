//! Patch extraction (stage 3, paper §II.A–B): `patchdict patches TILES_DIR --out DIR`.
//!
//! A shard is a fixed group of consecutive tiles, decided from the tiles manifest and the
//! parameters before any patch is computed ([`plan`](mod@plan)), so its bytes depend only on
//! the tiles, the parameters and its index, and [`run_group`] can make any one of them
//! anywhere (issue 17: a distributed runner). [`run`] runs the groups in order: a group's
//! tiles are taken in key order, one at a time, each processed in parallel inside
//! ([`extract`]); results go through a bounded crossbeam channel to one writer thread that
//! appends them to the group's Parquet shard ([`shards`]). `DIR/_manifest.json` (atomic)
//! records the parameters, the closed shards, the tiles they cover and the totals, the sum
//! of the groups' in group order; a rerun after a kill deletes any shard it does not list
//! and resumes at the first group without one, so it ends with the same rows (and bytes)
//! as an uninterrupted run.

pub mod auto;
pub mod basis;
pub mod extract;
pub mod fit;
pub mod grid;
pub mod knn;
mod linalg;
pub mod manifest;
pub mod params;
pub mod plan;
pub mod shards;

pub use manifest::{verify_folder, PatchManifest, RunParams, ShardEntry, Totals};
pub use params::{
    AutoRadius, NormalSource, OrientChoice, PatchParams, Radius, ValidPatchParams, DEFAULT_SPACING,
};
pub use plan::{Group, Plan};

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
    /// Rows of the current tile, in order.
    Rows(Vec<extract::Row>),
    /// The current tile is complete.
    Done(TileResult),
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
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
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

impl Timing {
    /// Adds `o`'s seconds and counts (`normals_per_sec` is derived, so left as it is).
    pub fn add(&mut self, o: &Timing) {
        self.normals_s += o.normals_s;
        self.normals_estimated += o.normals_estimated;
        self.seeds_s += o.seeds_s;
        self.assign_s += o.assign_s;
        self.fit_s += o.fit_s;
    }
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
    run_on(tiles, out, params, budget, threads, observer, None)
}

/// Where a patch run's groups are processed when not on this machine: a distributed front
/// end (the Python package's Dask runner) runs each group with [`run_group`] wherever it
/// likes, in any order, and hands back the results.
pub trait Groups: Sync {
    /// Runs groups `groups` (indices into `plan.groups`, ascending) of the patch stage from
    /// `tiles` into `out` with `params`; returns their results in the order of `groups`.
    fn run(
        &self,
        tiles: &Path,
        out: &Path,
        params: &ValidPatchParams,
        plan: &Plan,
        groups: &[usize],
    ) -> Result<Vec<GroupResult>>;
}

/// [`run`], with the groups left to do processed by `groups` when given (else here, in
/// order). The folder protocol is the same either way (lock, resume, the manifest as the
/// sum of the groups' results in group order), so the folder's bytes are too.
pub fn run_on(
    tiles: &Path,
    out: &Path,
    params: &ValidPatchParams,
    budget: ByteSize,
    threads: usize,
    observer: &dyn Observer,
    groups: Option<&dyn Groups>,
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
    let plan = plan_for(&tm, &tm_bytes, params);
    if resumed {
        // A folder a version with another shard layout left unfinished (its parameters
        // are the same): resuming would mix the layouts.
        let agrees = m.shards.len() <= plan.groups.len()
            && m.shards
                .iter()
                .zip(&plan.groups)
                .all(|(s, g)| s.file == g.file && s.tiles == g.tiles);
        if !agrees {
            return Err(Error::Usage(format!(
                "{} holds an unfinished patch run whose shards are not this version's fixed groups of tiles; delete the folder and run again",
                out.display()
            )));
        }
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
    let pool = thread_pool(threads)?;
    // The budget: one tile in flight (its results queue behind it, two at most).
    for t in &tm.tiles {
        let need = (t.core.saturating_add(t.halo))
            .saturating_mul(BYTES_PER_POINT)
            .saturating_add(OUTPUT_RESERVE)
            .saturating_add(fit::table_bytes(params.grid));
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
    let ctx = Context::new(tiles, &tm, params, observer);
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
    let mut timing = Timing::default();
    if let Some(runner) = groups.filter(|_| m.shards.len() < plan.groups.len()) {
        let pending: Vec<usize> = (m.shards.len()..plan.groups.len()).collect();
        let results = runner.run(tiles, out, params, &plan, &pending)?;
        if results.len() != pending.len() {
            return Err(Error::Internal(format!(
                "the group runner returned {} results for {} groups",
                results.len(),
                pending.len()
            )));
        }
        for (&index, r) in pending.iter().zip(results) {
            let g = &plan.groups[index];
            if r.shard.file != g.file || r.shard.tiles != g.tiles {
                return Err(Error::Internal(format!(
                    "the group runner returned shard {} (tiles {:?}) for group {index}, which is {} (tiles {:?})",
                    r.shard.file, r.shard.tiles, g.file, g.tiles
                )));
            }
            // Written elsewhere: the shard must be here, as the worker described it (a
            // worker that wrote to another folder than this one is caught here).
            r.shard.verify(out)?;
            timing.add(&r.timing);
            m.shards.push(r.shard);
            m.totals.add(&r.totals);
        }
        m.complete = true;
        folder.write(MANIFEST, &m)?;
    }
    // The groups in order, the manifest the sum of their results in that order: what a
    // distributed runner that ran the groups anywhere, in any order, assembles too.
    for (index, group) in plan.groups.iter().enumerate().skip(m.shards.len()) {
        let r = write_group(tiles, out, params, &ctx, &tm, group, &pool, observer)?;
        timing.add(&r.timing);
        m.shards.push(r.shard);
        m.totals.add(&r.totals);
        m.complete = index + 1 == plan.groups.len();
        folder.write(MANIFEST, &m)?;
    }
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

fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Internal(format!("cannot start threads: {e}")))
}

/// The shard plan for the tiling in `tiles` ([`plan`](mod@plan)): which tiles each shard
/// holds, from the tiles manifest and `params` alone, before any patch is computed.
pub fn plan(tiles: &Path, params: &ValidPatchParams) -> Result<Plan> {
    let (tm, bytes) = tiles_manifest(tiles)?;
    Ok(plan_for(&tm, &bytes, params))
}

fn plan_for(tm: &TilesManifest, bytes: &[u8], params: &ValidPatchParams) -> Plan {
    let core_points = plan::core_points_per_shard(tm, params);
    Plan {
        core_points,
        groups: plan::groups(tm, core_points),
        tiles_manifest: crate::hash::xxh64_hex(bytes),
    }
}

/// What one group gave: its shard, its totals (`tiles` its tile count, so that adding the
/// groups' totals in order gives the manifest's) and its time per phase.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct GroupResult {
    /// The shard, as `_manifest.json` lists it.
    pub shard: ShardEntry,
    /// The group's totals.
    pub totals: Totals,
    /// The group's time per phase (not in any output).
    pub timing: Timing,
}

/// Processes group `group` of `plan` (from [`plan()`] for the same `tiles` and `params`) and
/// writes its shard `out/part-{group:05}.parquet` under a temporary name, fsynced and
/// renamed: the unit of work of a distributed run. The shard's bytes depend only on the
/// tiles, `params` and `group` (not on `threads`, the order groups run in or how often), so
/// a group run twice writes the same file, and [`run`] writes it through the same code.
/// A temporary of this shard that a killed run on this machine left is removed first.
///
/// Takes no lock and writes no manifest: the caller runs each group once at a time and
/// assembles `_manifest.json` from the results in group order. No memory budget is
/// checked (the caller sizes its workers). Progress: [`Observer::advance`] of
/// [`Phase::Patches`] by each tile's points, no `begin` or `end`.
pub fn run_group(
    tiles: &Path,
    out: &Path,
    params: &ValidPatchParams,
    plan: &Plan,
    group: usize,
    threads: usize,
    observer: &dyn Observer,
) -> Result<GroupResult> {
    let (tm, bytes) = tiles_manifest(tiles)?;
    if *plan != plan_for(&tm, &bytes, params) {
        return Err(Error::Usage(format!(
            "the shard plan was made for another tiling or other parameters than {} with these: make it again with patches::plan",
            tiles.display()
        )));
    }
    let Some(g) = plan.groups.get(group) else {
        return Err(Error::Usage(format!(
            "group {group} is not in the plan, which has {} groups",
            plan.groups.len()
        )));
    };
    check_halo(tiles, &tm, params)?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, "cannot create", e))?;
    // Only this shard's, and only those of dead processes: other groups may be running
    // into the same folder.
    crate::io::remove_dead_temporaries(out, &[g.file.as_str()])?;
    let pool = thread_pool(threads)?;
    let ctx = Context::new(tiles, &tm, params, observer);
    write_group(tiles, out, params, &ctx, &tm, g, &pool, observer)
}

/// What every group of a run shares, derived from the tiling and the parameters.
struct Context {
    p: Params,
    sources: Arc<StringArray>,
    firsts: Vec<u64>,
    metadata: Vec<(String, String)>,
    geo: Arc<GeoContext>,
}

impl Context {
    /// Warns `observer` when the shards' GeoParquet metadata cannot name a CRS.
    fn new(
        tiles: &Path,
        tm: &TilesManifest,
        params: &ValidPatchParams,
        observer: &dyn Observer,
    ) -> Context {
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
        let sources = Arc::new(StringArray::from_iter_values(tm.inputs.iter().map(|i| {
            Path::new(&i.path)
                .file_name()
                .map_or(i.path.clone(), |f| f.to_string_lossy().into_owned())
        })));
        Context {
            p,
            sources,
            firsts: tm.inputs.iter().map(|i| i.first).collect(),
            metadata: metadata(params, tm),
            geo: Arc::new(geo_context(tiles, tm, observer)),
        }
    }
}

/// The tiles of `group`, one at a time, each in parallel on `pool`, their rows through a
/// bounded channel to a writer thread that fills the group's shard.
#[allow(clippy::too_many_arguments)]
fn write_group(
    tiles: &Path,
    out: &Path,
    params: &ValidPatchParams,
    ctx: &Context,
    tm: &TilesManifest,
    group: &Group,
    pool: &rayon::ThreadPool,
    observer: &dyn Observer,
) -> Result<GroupResult> {
    let [first, end] = group.tiles;
    let Some(entries) = tm.tiles.get(first..end) else {
        return Err(Error::Internal(format!(
            "group {} covers tiles {first}..{end} of {}",
            group.file,
            tm.tiles.len()
        )));
    };
    let (tx, rx) = bounded::<Msg>(2);
    let mut timing = Timing::default();
    let result = std::thread::scope(|s| -> Result<(ShardEntry, Totals)> {
        let writer = s.spawn(|| -> Result<Option<(ShardEntry, Totals)>> {
            // Owned by this thread, so that a writer that fails (a full disk) drops the
            // receiver and the tile loop's next send fails instead of blocking for ever.
            let rx = rx;
            let source_of =
                |src: u64| -> i32 { (ctx.firsts.partition_point(|&f| f <= src).max(1) - 1) as i32 };
            // Created before the first tile: a group without rows still has its shard.
            let mut shard = shards::Shard::create(
                &out.join(&group.file),
                params.grid * params.grid,
                params.radius as f32,
                ctx.sources.clone(),
                ctx.metadata.clone(),
                ctx.geo.clone(),
            )?;
            let mut totals = Totals::default();
            for msg in rx.iter() {
                match msg {
                    Msg::Rows(rows) => shard.write(&rows, &source_of)?,
                    Msg::Done(r) => totals.add(&Totals::of_tile(&r)),
                }
            }
            // The tile loop stopped early (its error is the one to report): the shard is
            // dropped uncommitted, which deletes its temporary.
            if totals.tiles != entries.len() {
                return Ok(None);
            }
            let closed = shard.close()?;
            Ok(Some((
                ShardEntry {
                    file: group.file.clone(),
                    rows: closed.rows,
                    tiles: [first, end],
                    bytes: closed.bytes,
                    xxh64: format!("{:016x}", closed.xxh64),
                },
                totals,
            )))
        });
        let mut outcome = Ok(());
        for t in entries {
            let path = tiles.join(&t.file);
            let r = (|| {
                let tile = open_tile(&path, t)?;
                let mut key = [0i64; 3];
                for (a, k) in t.key.iter().enumerate() {
                    key[a] = *k;
                }
                let mut emit = |rows: Vec<extract::Row>| {
                    tx.send(Msg::Rows(rows))
                        .map_err(|_| Error::Internal("the shard writer stopped".into()))
                };
                pool.install(|| {
                    extract::process(&path, tile, key, &t.min, &t.max, &ctx.p, &mut emit)
                })
            })();
            match r {
                Ok(r) => {
                    observer.advance(Phase::Patches, t.core + t.halo);
                    timing.normals_s += r.seconds[0];
                    timing.seeds_s += r.seconds[1];
                    timing.assign_s += r.seconds[2];
                    timing.fit_s += r.seconds[3];
                    timing.normals_estimated += r.normals_estimated;
                    if tx.send(Msg::Done(r)).is_err() {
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
            (Err(e), Ok(_)) => Err(e),
            (Ok(()), Ok(Some(done))) => Ok(done),
            (Ok(()), Ok(None)) => Err(Error::Internal(
                "the shard writer stopped before the group's last tile".into(),
            )),
        }
    });
    let (shard, totals) = result?;
    Ok(GroupResult {
        shard,
        totals,
        timing,
    })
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
