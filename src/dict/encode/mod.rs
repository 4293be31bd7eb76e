//! `patchdict encode`: the sparse code of every input row under a trained dictionary,
//! written to `OUT/part-NNNNN.parquet` with `OUT/_manifest.json` last.
//!
//! A reader thread (`read.rs`) decodes Parquet into fixed-size blocks that flow through a
//! bounded channel to the coder (Batch-OMP on the rayon pool) and on to a writer thread
//! (`write.rs`), so memory is a few blocks whatever the input size. Its parameters:
//! [`params`].

pub mod params;
mod read;
mod write;

pub use params::{EncodeParams, ValidEncodeParams, DEFAULT_SHARD_ROWS};

use super::omp::{self, Codes, Dictionary};
use super::output;
use super::signals::{self, SignalSet};
use super::surface::{SurfaceError, SurfaceNorm};
use crate::error::{Error, Result};
use crate::io::OutputFolder;
use crate::params::ParamError;
use crate::progress::{Observer, Phase};
use crossbeam::channel::bounded;
use read::{read_blocks, Span};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use write::{schema, write_shards};

/// Rows coded per block.
pub const BLOCK_ROWS: usize = 8192;

/// The outcome.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EncodeSummary {
    /// Rows coded.
    pub rows: u64,
    /// Output shards.
    pub shards: Vec<String>,
    /// s used.
    pub sparsity: usize,
    /// RMSE of the reconstructions over every row, in coefficient units.
    pub rmse: f64,
    /// The relative surface error `‖Φ(x − x̂)‖/‖Φx‖` over every row: 0 for exact codes, 1
    /// for the plane alone (`dict::surface`); NaN when the inputs do not say their basis.
    pub surface_error: f64,
    /// Wall seconds.
    pub seconds: f64,
    /// Rows per second, whole process.
    pub signals_per_sec: f64,
    /// Rows per second of the coding alone.
    pub coding_signals_per_sec: f64,
    /// Whether `patch_id` was copied.
    pub patch_id: bool,
}

#[derive(Serialize)]
struct Manifest<'a> {
    version: u32,
    complete: bool,
    model: String,
    dictionary_xxh64: String,
    column: &'a str,
    inputs: Vec<String>,
    summary: &'a EncodeSummary,
}

/// A block of rows and, once coded, their codes. Blocks go back from the writer to the
/// reader, so their buffers are reused rather than faulted in afresh.
struct Block {
    /// The global index (over every input, in order) of its first row.
    start: u64,
    signals: Vec<f32>,
    file: Vec<u32>,
    row: Vec<u64>,
    patch_id: Vec<u64>,
    codes: Codes,
}

fn pq(path: &Path, e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Error {
    Error::parquet(path, e)
}

/// What coding a span of rows needs, made by [`prepare`] the same way on every machine.
struct Ctx {
    dict: Dictionary,
    s: usize,
    n: usize,
    column: String,
    dict_hash: u64,
    set: SignalSet,
    with_pid: bool,
    norm: Option<SurfaceNorm>,
    shard_rows: u64,
}

/// Reads the model and opens the input files (expanded and ordered), with every check that
/// needs them.
fn prepare(files: Vec<PathBuf>, model: &Path, params: &ValidEncodeParams) -> Result<Ctx> {
    // A missing train.json is allowed (a dictionary from elsewhere); a corrupt one is not.
    let tj = if model.join("train.json").exists() {
        Some(output::read_train_json(model)?)
    } else {
        None
    };
    let (k, n, atoms, dict_path) = output::read_dictionary(model)?;
    let column = params
        .column
        .clone()
        .or_else(|| tj.as_ref().map(|t| t.params.column.clone()))
        .unwrap_or_else(|| crate::dict::train::DEFAULT_COLUMN.into());
    let s = match (params.sparsity, &tj) {
        (Some(s), _) => s,
        (None, Some(t)) => t.params.sparsity,
        (None, None) => {
            return Err(Error::Param(ParamError::new(
                "sparsity",
                "none",
                format!(
                    "a value: {} has no train.json to take it from",
                    model.display()
                ),
            )))
        }
    };
    if s == 0 || s > k.min(n) {
        return Err(Error::Param(ParamError::new(
            "sparsity",
            s,
            format!("an integer from 1 to min(atoms, dimension) = {}", k.min(n)),
        )));
    }
    if k > u16::MAX as usize + 1 {
        return Err(Error::Usage(format!(
            "{}: {k} atoms do not fit the u16 atom column",
            dict_path.display()
        )));
    }
    // The Gram matrix is K×K: refuse a header whose shape would make it absurd.
    if (k as u64) * (k as u64) * 4 > 4 << 30 {
        return Err(Error::malformed(
            &dict_path,
            crate::error::Location::File,
            format!("{k} atoms: the {k}×{k} Gram matrix would exceed 4 GiB"),
        ));
    }
    if atoms.iter().any(|v| !v.is_finite()) {
        return Err(Error::malformed(
            &dict_path,
            crate::error::Location::File,
            "the dictionary holds NaN or infinite values",
        ));
    }
    let set = SignalSet::open_files(files, &column)?;
    if set.dim != n {
        // Name an input: the refusal is about the pair, and a user with many inputs needs
        // to see which signals are meant (every input has the same dimension).
        let input = set
            .files
            .first()
            .map_or_else(String::new, |f| format!("{}: ", f.path.display()));
        return Err(Error::Usage(format!(
            "{input}`{column}` has {} values per row, but {} has atoms of dimension {n}",
            set.dim,
            dict_path.display()
        )));
    }
    let dict_hash = twox_hash::XxHash64::oneshot(
        0,
        &atoms
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>(),
    );
    let with_pid = set.has_patch_id();
    let norm = set
        .grid
        .zip(set.width)
        .and_then(|(g, w)| SurfaceNorm::new(g, w));
    Ok(Ctx {
        dict: Dictionary::new(n, k, atoms),
        s,
        n,
        column,
        dict_hash,
        set,
        with_pid,
        norm,
        shard_rows: params.shard_rows,
    })
}

/// One output shard written: what [`encode_shard`] returns and the client adds up, in
/// shard order. The sums are over the shard's blocks, in row order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardResult {
    /// The shard, `part-NNNNN.parquet`.
    pub name: String,
    /// Its rows.
    pub rows: u64,
    /// Σ ‖x − Dα‖² over its rows.
    pub err2: f64,
    /// Its surface error sums (zero when the inputs do not say their basis).
    pub surface: SurfaceError,
    /// Seconds spent coding it.
    pub coding_seconds: f64,
}

/// What every shard of one `encode` needs: the inputs, the model and the parameters as
/// given, and what the client found in them, which each worker checks it finds too.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EncodePlan {
    /// The input files, expanded and ordered by the client, as absolute paths: a worker
    /// opens exactly these, in this order (sorting them again could order ties of file
    /// names otherwise than the client's relative paths did).
    pub files: Vec<PathBuf>,
    /// The model folder.
    pub model: PathBuf,
    /// The parameters.
    pub params: ValidEncodeParams,
    /// Rows over every input.
    pub rows: u64,
    /// Output shards: shard j holds rows `j·shard_rows ..` of the inputs in order.
    pub shards: usize,
    /// The dictionary's XXH64, as the manifest writes it.
    pub dictionary_xxh64: String,
}

/// Where `encode`'s shards go ([`encode_on`]): returns one [`encode_shard`] result per
/// shard given, in that order; the shards may be coded anywhere that sees the folders at
/// the same paths, in any order, any number of times.
pub trait Shards: Sync {
    /// Codes `shards` (indices) of `plan` into `out`.
    fn run(&self, out: &Path, plan: &EncodePlan, shards: &[usize]) -> Result<Vec<ShardResult>>;
}

/// Codes shard `shard` of `plan` into `out` with `threads` threads (temporary file,
/// fsync, rename): `encode`'s unit of work. Its bytes are those of the same shard of a
/// whole `encode`, since blocks are cut at the same rows (multiples of [`BLOCK_ROWS`] and
/// the shard boundaries).
pub fn encode_shard(
    out: &Path,
    plan: &EncodePlan,
    shard: usize,
    threads: usize,
) -> Result<ShardResult> {
    let shards = plan.rows.div_ceil(plan.params.shard_rows.max(1));
    if plan.params.shard_rows == 0 || shard as u64 >= shards || plan.shards as u64 != shards {
        return Err(Error::Usage(format!(
            "encode shard {shard}: not a shard of this plan ({} rows in shards of {}, {} shards): pass the plan the runner was given",
            plan.rows, plan.params.shard_rows, plan.shards
        )));
    }
    let ctx = prepare(plan.files.clone(), &plan.model, &plan.params)?;
    if format!("{:016x}", ctx.dict_hash) != plan.dictionary_xxh64 || ctx.set.total_rows != plan.rows
    {
        return Err(Error::Usage(format!(
            "encode shard {shard}: this worker sees another dictionary in {} or other inputs ({} rows, the plan says {}): every worker must see the same folders at the same paths",
            plan.model.display(),
            ctx.set.total_rows,
            plan.rows
        )));
    }
    let lo = shard as u64 * ctx.shard_rows;
    let hi = (lo + ctx.shard_rows).min(ctx.set.total_rows);
    let pool = super::pool(threads)?;
    let mut r = code_span(&ctx, out, lo, hi, &pool, &crate::progress::Silent)?;
    match (r.pop(), r.is_empty()) {
        (Some(one), true) => Ok(one),
        _ => Err(Error::Internal(format!(
            "encode shard {shard}: rows {lo}..{hi} did not make one shard"
        ))),
    }
}

/// Encodes every row of `inputs` (Parquet files or folders) with the dictionary of the
/// model folder `model` into the folder `out`, replacing any codes a previous run left
/// there. Progress ([`Phase::Encode`]) counts rows.
pub fn encode(
    inputs: &[PathBuf],
    model: &Path,
    out: &Path,
    params: &ValidEncodeParams,
    observer: &dyn Observer,
) -> Result<EncodeSummary> {
    encode_on(inputs, model, out, params, observer, None)
}

/// [`encode`], with the shards handed to `shards` when given: the folder is [`encode`]'s
/// byte for byte (timings aside).
pub fn encode_on(
    inputs: &[PathBuf],
    model: &Path,
    out: &Path,
    params: &ValidEncodeParams,
    observer: &dyn Observer,
    shards: Option<&dyn Shards>,
) -> Result<EncodeSummary> {
    let started = Instant::now();
    let ctx = prepare(signals::expand_inputs(inputs)?, model, params)?;
    // The stage protocol (lock, a killed run's temporaries): `io::folder`. Nothing is
    // resumed: a run replaces whatever codes the folder held.
    let _folder = OutputFolder::open(out, &[])?;
    // Checked before the previous codes are cleared, so a bad input leaves them intact.
    super::signals::verify_patch_folders(inputs)?;
    clean(out)?;
    let total = ctx.set.total_rows;
    let result = match shards {
        None => super::pool(params.threads)
            .and_then(|pool| code_span(&ctx, out, 0, total, &pool, observer)),
        Some(runner) => {
            // Absolute paths: the workers may run in other folders.
            let abs =
                |p: &Path| std::path::absolute(p).map_err(|e| Error::io(p, "cannot resolve", e));
            let plan = EncodePlan {
                files: ctx
                    .set
                    .files
                    .iter()
                    .map(|f| abs(&f.path))
                    .collect::<Result<_>>()?,
                model: abs(model)?,
                params: params.clone(),
                rows: total,
                shards: total.div_ceil(ctx.shard_rows) as usize,
                dictionary_xxh64: format!("{:016x}", ctx.dict_hash),
            };
            observer.begin(Phase::Encode, total);
            let all: Vec<usize> = (0..plan.shards).collect();
            runner
                .run(out, &plan, &all)
                .and_then(|r| check_shards(out, &ctx, &plan, r))
        }
    };
    let shards = match result {
        Ok(s) => s,
        Err(e) => {
            // Leave no shard set that could pass for a finished one.
            let _ = clean(out);
            return Err(e);
        }
    };
    observer.end(Phase::Encode);
    // A killed worker's temporary (its task ran again elsewhere); every task is over.
    crate::io::remove_stale_temporaries(&[out])?;
    // Each shard's sums, added in shard order: the same bits however the shards ran.
    let (mut rows, mut err2, mut coding) = (0u64, 0f64, 0f64);
    let mut surface = SurfaceError::default();
    for s in &shards {
        rows += s.rows;
        err2 += s.err2;
        surface.missed += s.surface.missed;
        surface.total += s.surface.total;
        coding += s.coding_seconds;
    }
    let n = ctx.n;
    let seconds = started.elapsed().as_secs_f64();
    let summary = EncodeSummary {
        rows,
        shards: shards.iter().map(|s| s.name.clone()).collect(),
        sparsity: ctx.s,
        rmse: if rows > 0 {
            (err2 / (rows as f64 * n as f64)).sqrt()
        } else {
            f64::NAN
        },
        surface_error: surface.relative(),
        seconds,
        signals_per_sec: rows as f64 / seconds.max(1e-9),
        coding_signals_per_sec: rows as f64 / coding.max(1e-9),
        patch_id: ctx.with_pid,
    };
    let m = Manifest {
        version: 1,
        complete: true,
        model: model.display().to_string(),
        dictionary_xxh64: format!("{:016x}", ctx.dict_hash),
        column: &ctx.column,
        inputs: ctx
            .set
            .files
            .iter()
            .map(|f| f.path.display().to_string())
            .collect(),
        summary: &summary,
    };
    crate::io::write_json(&out.join("_manifest.json"), &m)?;
    Ok(summary)
}

/// A runner's results, checked: one per shard, in order, of the rows the plan gives it,
/// each file present as this process sees it.
fn check_shards(
    out: &Path,
    ctx: &Ctx,
    plan: &EncodePlan,
    r: Vec<ShardResult>,
) -> Result<Vec<ShardResult>> {
    let bad = |what: String| {
        Error::Internal(format!(
            "the encode runner returned {what}; it must return each shard's result, in the order given"
        ))
    };
    if r.len() != plan.shards {
        return Err(bad(format!("{} shards for {}", r.len(), plan.shards)));
    }
    for (j, s) in r.iter().enumerate() {
        let lo = j as u64 * ctx.shard_rows;
        let rows = (lo + ctx.shard_rows).min(plan.rows) - lo;
        if s.name != shard_name(j) || s.rows != rows {
            return Err(bad(format!("{} ({} rows) for shard {j}", s.name, s.rows)));
        }
        let p = out.join(&s.name);
        if !p.is_file() {
            return Err(Error::Usage(format!(
                "{}: the worker that wrote it reported it, but it is not here: does every worker see this folder?",
                p.display()
            )));
        }
    }
    Ok(r)
}

fn shard_name(j: usize) -> String {
    format!("part-{j:05}.parquet")
}

/// Codes the rows `lo..hi` of the inputs (in order) into the shards that hold them,
/// pipelined: a reader thread fills blocks, this thread codes them on `pool`, a writer
/// thread writes them. Returns each shard's result, in order.
fn code_span(
    ctx: &Ctx,
    out: &Path,
    lo: u64,
    hi: u64,
    pool: &rayon::ThreadPool,
    observer: &dyn Observer,
) -> Result<Vec<ShardResult>> {
    let (n, s) = (ctx.n, ctx.s);
    let dict = &ctx.dict;
    let set = &ctx.set;
    let with_pid = ctx.with_pid;
    let names: Arc<Vec<String>> = Arc::new(set.files.iter().map(|f| f.name.clone()).collect());
    let (tx, rx) = bounded::<Result<Block>>(2);
    let (wtx, wrx) = bounded::<Block>(2);
    // At most the blocks in flight: two each in the two channels, one in each stage.
    let (back_tx, back_rx) = bounded::<Block>(8);
    let mut accs: Vec<ShardResult> = Vec::new();
    let mut rows_done = 0u64;
    let schema = schema(with_pid);
    let shard_rows = ctx.shard_rows;
    let first_shard = (lo / shard_rows) as usize;
    observer.begin(Phase::Encode, hi - lo);
    std::thread::scope(|scope| {
        let span = Span { lo, hi, shard_rows };
        scope.spawn(move || read_blocks(set, n, with_pid, span, tx, back_rx));
        let names_w = names.clone();
        let writer = scope.spawn(move || {
            write_shards(out, schema, names_w, shard_rows, first_shard, wrx, back_tx)
        });
        let mut fail = None;
        for block in rx.iter() {
            let mut block = match block {
                Ok(b) => b,
                Err(e) => {
                    fail = Some(e);
                    break;
                }
            };
            let t = Instant::now();
            let Block { signals, codes, .. } = &mut block;
            pool.install(|| omp::encode(dict, signals, s, codes));
            let secs = t.elapsed().as_secs_f64();
            // Blocks never straddle shards (`Filler::cut`): each adds to its own shard.
            let shard = (block.start / shard_rows) as usize;
            if accs.len() + first_shard <= shard {
                accs.push(ShardResult {
                    name: shard_name(shard),
                    rows: 0,
                    err2: 0.0,
                    surface: SurfaceError::default(),
                    coding_seconds: 0.0,
                });
            }
            let Some(acc) = accs.last_mut() else { break };
            if let Some(norm) = &ctx.norm {
                let sum = &mut acc.surface;
                pool.install(|| norm.add_codes(&dict.atoms, &block.signals, &block.codes, sum));
            }
            acc.err2 += block.codes.residual2.iter().sum::<f64>();
            acc.rows += block.codes.len() as u64;
            acc.coding_seconds += secs;
            rows_done += block.codes.len() as u64;
            observer.position(Phase::Encode, rows_done);
            if wtx.send(block).is_err() {
                break;
            }
        }
        drop(rx);
        drop(wtx);
        let written = writer
            .join()
            .map_err(|_| Error::Internal("the shard writer panicked".into()))?;
        if let Some(e) = fail {
            return Err(e);
        }
        let written = written?;
        let same = written.len() == accs.len()
            && written
                .iter()
                .zip(&accs)
                .all(|(w, a)| w.0 == a.name && w.1 == a.rows);
        if !same || rows_done != hi - lo {
            return Err(Error::Internal(format!(
                "encode: rows {lo}..{hi} gave {rows_done} rows in {} shards",
                written.len()
            )));
        }
        Ok(accs)
    })
}

/// Removes a previous run's shards and manifest (only files this stage writes).
fn clean(dir: &Path) -> Result<()> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, "cannot list", e))?;
    for e in rd {
        let e = e.map_err(|e| Error::io(dir, "cannot list", e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let ours = name == "_manifest.json"
            || (name.starts_with("part-") && name.ends_with(".parquet"))
            || (name.starts_with(".part-") && name.contains(".parquet.partial-"));
        if ours {
            let p = e.path();
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, "cannot remove", e))?;
        }
    }
    Ok(())
}
