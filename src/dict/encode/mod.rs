//! `patchdict encode`: the sparse code of every input row under a trained dictionary,
//! written to `OUT/part-NNNNN.parquet` with `OUT/_manifest.json` last.
//!
//! A reader thread decodes Parquet into fixed-size blocks that flow through a bounded
//! channel to the coder (Batch-OMP on the rayon pool) and on to a writer thread, so memory
//! is a few blocks whatever the input size. Its parameters: [`params`].

pub mod params;

pub use params::{EncodeParams, ValidEncodeParams, DEFAULT_SHARD_ROWS};

use super::omp::{self, Codes, Dictionary};
use super::output;
use super::pages::Step;
use super::signals::{self, Cursor, SignalSet};
use super::surface::{SurfaceError, SurfaceNorm};
use crate::error::{Error, Result};
use crate::io::{AtomicFile, OutputFolder};
use crate::params::ParamError;
use crate::progress::{Observer, Phase};
use arrow_array::builder::{Float32Builder, ListBuilder, UInt16Builder};
use arrow_array::{ArrayRef, Float32Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use crossbeam::channel::bounded;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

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
    signals: Vec<f32>,
    file: Vec<u32>,
    row: Vec<u64>,
    patch_id: Vec<u64>,
    codes: Codes,
}

fn schema(with_patch_id: bool) -> Arc<Schema> {
    let mut f = vec![
        Field::new("source", DataType::Utf8, false),
        Field::new("row", DataType::UInt64, false),
    ];
    if with_patch_id {
        f.push(Field::new("patch_id", DataType::UInt64, false));
    }
    f.push(Field::new(
        "atoms",
        DataType::List(Arc::new(Field::new("item", DataType::UInt16, true))),
        false,
    ));
    f.push(Field::new(
        "values",
        DataType::List(Arc::new(Field::new("item", DataType::Float32, true))),
        false,
    ));
    f.push(Field::new("residual_norm", DataType::Float32, false));
    Arc::new(Schema::new(f))
}

fn pq(path: &Path, e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Error {
    Error::parquet(path, e)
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
    let started = Instant::now();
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
    let set = SignalSet::open(inputs, &column)?;
    if set.dim != n {
        return Err(Error::Usage(format!(
            "the inputs' `{column}` has {} values per row, but {} has atoms of dimension {n}",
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
    let dict = Dictionary::new(n, k, atoms);
    // The stage protocol (lock, a killed run's temporaries): `io::folder`. Nothing is
    // resumed: a run replaces whatever codes the folder held.
    let _folder = OutputFolder::open(out, &[])?;
    // Checked before the previous codes are cleared, so a bad input leaves them intact.
    super::signals::verify_patch_folders(inputs)?;
    clean(out)?;
    let with_pid = set.has_patch_id();
    let pool = super::pool(params.threads)?;
    let names: Arc<Vec<String>> = Arc::new(set.files.iter().map(|f| f.name.clone()).collect());
    let total = set.total_rows;
    let (tx, rx) = bounded::<Result<Block>>(2);
    let (wtx, wrx) = bounded::<Block>(2);
    // At most the blocks in flight: two each in the two channels, one in each stage.
    let (back_tx, back_rx) = bounded::<Block>(8);
    let mut coding = 0f64;
    let mut err2 = 0f64;
    let norm = set
        .grid
        .zip(set.width)
        .and_then(|(g, w)| SurfaceNorm::new(g, w));
    let mut surface = SurfaceError::default();
    let mut rows_done = 0u64;
    let schema = schema(with_pid);
    let shard_rows = params.shard_rows;
    observer.begin(Phase::Encode, total);
    let result: Result<Vec<(String, u64)>> = std::thread::scope(|scope| {
        let set_ref = &set;
        scope.spawn(move || read_blocks(set_ref, n, with_pid, tx, back_rx));
        let names_w = names.clone();
        let writer =
            scope.spawn(move || write_shards(out, schema, names_w, shard_rows, wrx, back_tx));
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
            pool.install(|| omp::encode(&dict, signals, s, codes));
            coding += t.elapsed().as_secs_f64();
            if let Some(norm) = &norm {
                pool.install(|| norm.add_codes(&dict.atoms, signals, codes, &mut surface));
            }
            err2 += block.codes.residual2.iter().sum::<f64>();
            rows_done += block.codes.len() as u64;
            observer.position(Phase::Encode, rows_done);
            if wtx.send(block).is_err() {
                break;
            }
        }
        drop(rx);
        drop(wtx);
        let shards = writer
            .join()
            .map_err(|_| Error::Internal("the shard writer panicked".into()))?;
        match fail {
            Some(e) => Err(e),
            None => shards,
        }
    });
    let shards = match result {
        Ok(s) => s,
        Err(e) => {
            // Leave no shard set that could pass for a finished one.
            let _ = clean(out);
            return Err(e);
        }
    };
    observer.end(Phase::Encode);
    let seconds = started.elapsed().as_secs_f64();
    let summary = EncodeSummary {
        rows: rows_done,
        shards: shards.iter().map(|s| s.0.clone()).collect(),
        sparsity: s,
        rmse: if rows_done > 0 {
            (err2 / (rows_done as f64 * n as f64)).sqrt()
        } else {
            f64::NAN
        },
        surface_error: surface.relative(),
        seconds,
        signals_per_sec: rows_done as f64 / seconds.max(1e-9),
        coding_signals_per_sec: rows_done as f64 / coding.max(1e-9),
        patch_id: with_pid,
    };
    let m = Manifest {
        version: 1,
        complete: true,
        model: model.display().to_string(),
        dictionary_xxh64: format!("{dict_hash:016x}"),
        column: &column,
        inputs: set
            .files
            .iter()
            .map(|f| f.path.display().to_string())
            .collect(),
        summary: &summary,
    };
    crate::io::write_json(&out.join("_manifest.json"), &m)?;
    Ok(summary)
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

/// The reader's state: the block being filled and where full ones go.
struct Filler<'a> {
    n: usize,
    with_pid: bool,
    block: Block,
    tx: crossbeam::channel::Sender<Result<Block>>,
    back: &'a crossbeam::channel::Receiver<Block>,
}

impl Filler<'_> {
    fn fresh(&self) -> Block {
        match self.back.try_recv() {
            Ok(mut b) => {
                b.signals.clear();
                b.file.clear();
                b.row.clear();
                b.patch_id.clear();
                b
            }
            Err(_) => Block {
                signals: Vec::with_capacity(BLOCK_ROWS * self.n),
                file: Vec::with_capacity(BLOCK_ROWS),
                row: Vec::with_capacity(BLOCK_ROWS),
                patch_id: Vec::new(),
                codes: Codes::default(),
            },
        }
    }

    /// Sends the block on once it holds `BLOCK_ROWS` rows (the writer's bytes depend on the
    /// batch sizes it is given, so blocks are always full but the last). Any rows past
    /// `BLOCK_ROWS` (the direct decoder appends a page at a time) start the next block.
    /// False when the coder has gone.
    fn flush_full(&mut self) -> bool {
        while self.block.row.len() >= BLOCK_ROWS {
            let mut next = self.fresh();
            let b = &mut self.block;
            next.signals
                .extend_from_slice(&b.signals[BLOCK_ROWS * self.n..]);
            b.signals.truncate(BLOCK_ROWS * self.n);
            next.file.extend_from_slice(&b.file[BLOCK_ROWS..]);
            b.file.truncate(BLOCK_ROWS);
            next.row.extend_from_slice(&b.row[BLOCK_ROWS..]);
            b.row.truncate(BLOCK_ROWS);
            if b.patch_id.len() > BLOCK_ROWS {
                next.patch_id.extend_from_slice(&b.patch_id[BLOCK_ROWS..]);
                b.patch_id.truncate(BLOCK_ROWS);
            }
            let full = std::mem::replace(&mut self.block, next);
            if self.tx.send(Ok(full)).is_err() {
                return false;
            }
        }
        true
    }

    /// File `fi` from row `from` through the Arrow path.
    fn arrow_rows(&mut self, set: &SignalSet, fi: usize, from: u64) -> Result<bool> {
        let n = self.n;
        let rows = set.files[fi].rows;
        let mut stream = set.stream(
            Cursor {
                file: fi,
                row: from,
            },
            self.with_pid,
        );
        while stream.cursor().file == fi && stream.cursor().row < rows {
            let Some(d) = stream.next_batch()? else { break };
            let view = signals::Rows::new(set, &d)
                .map_err(|w| signals::decoded_row_error(set, &d, 0, w))?;
            for i in 0..d.batch.num_rows() {
                let b = &mut self.block;
                let at = b.signals.len();
                b.signals.resize(at + n, 0.0);
                view.get(i, &mut b.signals[at..])
                    .map_err(|w| signals::decoded_row_error(set, &d, i, w))?;
                b.file.push(d.file as u32);
                b.row.push(d.first_row + i as u64);
                if self.with_pid {
                    b.patch_id.push(signals::row_patch_id(&d, i).unwrap_or(0));
                }
                if !self.flush_full() {
                    return Ok(false);
                }
            }
        }
        Ok(true)
    }

    /// File `fi` through the direct decoder as far as it goes, then the Arrow path for the
    /// rest (`dict::pages`). False when the coder has gone.
    fn file_rows(&mut self, set: &SignalSet, fi: usize) -> Result<bool> {
        let f = &set.files[fi];
        let Ok(mut direct) = super::pages::Direct::open(set, fi) else {
            return self.arrow_rows(set, fi, 0);
        };
        let mut pids = if self.with_pid {
            Some(signals::PatchIds::open(f)?)
        } else {
            None
        };
        let mut row = 0u64;
        loop {
            match direct.next(&mut self.block.signals) {
                Step::Rows(r) => {
                    let b = &mut self.block;
                    for _ in 0..r {
                        b.file.push(fi as u32);
                        b.row.push(row);
                        if let Some(p) = pids.as_mut() {
                            b.patch_id.push(p.next(row)?);
                        }
                        row += 1;
                    }
                    if !self.flush_full() {
                        return Ok(false);
                    }
                }
                Step::End => return Ok(true),
                Step::Fallback { row: from, .. } => return self.arrow_rows(set, fi, from),
            }
        }
    }
}

fn read_blocks(
    set: &SignalSet,
    n: usize,
    with_pid: bool,
    tx: crossbeam::channel::Sender<Result<Block>>,
    back: crossbeam::channel::Receiver<Block>,
) {
    let mut fill = Filler {
        n,
        with_pid,
        block: Block {
            signals: Vec::with_capacity(BLOCK_ROWS * n),
            file: Vec::with_capacity(BLOCK_ROWS),
            row: Vec::with_capacity(BLOCK_ROWS),
            patch_id: Vec::new(),
            codes: Codes::default(),
        },
        tx,
        back: &back,
    };
    for fi in 0..set.files.len() {
        match fill.file_rows(set, fi) {
            Ok(true) => {}
            Ok(false) => return,
            Err(e) => {
                let _ = fill.tx.send(Err(e));
                return;
            }
        }
    }
    if !fill.block.row.is_empty() {
        let _ = fill.tx.send(Ok(fill.block));
    }
}

struct Open {
    name: String,
    file: AtomicFile,
    writer: ArrowWriter<File>,
    rows: u64,
}

fn write_shards(
    out: &Path,
    schema: Arc<Schema>,
    names: Arc<Vec<String>>,
    shard_rows: u64,
    rx: crossbeam::channel::Receiver<Block>,
    back: crossbeam::channel::Sender<Block>,
) -> Result<Vec<(String, u64)>> {
    let mut done = Vec::new();
    let mut open: Option<Open> = None;
    let with_pid = schema.fields().len() == 6;
    for block in rx.iter() {
        let codes = &block.codes;
        let mut start = 0usize;
        while start < block.row.len() {
            if open.is_none() {
                let name = format!("part-{:05}.parquet", done.len());
                let path = out.join(&name);
                let props = WriterProperties::builder()
                    .set_compression(Compression::ZSTD(ZstdLevel::default()))
                    .set_max_row_group_row_count(Some(64 * 1024))
                    // Dictionary encoding pays only for the repeated file names; codes
                    // and values would spend time building dictionaries they then drop.
                    .set_dictionary_enabled(false)
                    .set_column_dictionary_enabled("source".into(), true)
                    .set_key_value_metadata(Some(vec![KeyValue::new(
                        "patchdict.version".to_string(),
                        env!("CARGO_PKG_VERSION").to_string(),
                    )]))
                    .build();
                let file = AtomicFile::create(&path)?;
                let writer = ArrowWriter::try_new(file.handle()?, schema.clone(), Some(props))
                    .map_err(|e| pq(&path, e))?;
                open = Some(Open {
                    name,
                    file,
                    writer,
                    rows: 0,
                });
            }
            let Some(o) = open.as_mut() else { break };
            let room = (shard_rows - o.rows) as usize;
            let end = (start + room).min(block.row.len());
            let path = out.join(&o.name);
            let mut atoms = ListBuilder::new(UInt16Builder::new());
            let mut values = ListBuilder::new(Float32Builder::new());
            for i in start..end {
                let (a, v) = codes.get(i);
                for &x in a {
                    atoms.values().append_value(x as u16);
                }
                atoms.append(true);
                values.values().append_slice(v);
                values.append(true);
            }
            let mut cols: Vec<ArrayRef> = vec![
                Arc::new(StringArray::from_iter_values(
                    block.file[start..end]
                        .iter()
                        .map(|&f| names[f as usize].as_str()),
                )),
                Arc::new(UInt64Array::from(block.row[start..end].to_vec())),
            ];
            if with_pid {
                cols.push(Arc::new(UInt64Array::from(
                    block.patch_id[start..end].to_vec(),
                )));
            }
            cols.push(Arc::new(atoms.finish()));
            cols.push(Arc::new(values.finish()));
            cols.push(Arc::new(Float32Array::from_iter_values(
                codes.residual2[start..end].iter().map(|&r| r.sqrt() as f32),
            )));
            let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|e| pq(&path, e))?;
            o.writer.write(&batch).map_err(|e| pq(&path, e))?;
            o.rows += (end - start) as u64;
            start = end;
            if o.rows >= shard_rows {
                if let Some(o) = open.take() {
                    done.push(close(o, out)?);
                }
            }
        }
        // Back to the reader for reuse; dropped if it has enough already.
        let _ = back.try_send(block);
    }
    if let Some(o) = open.take() {
        done.push(close(o, out)?);
    }
    Ok(done)
}

fn close(o: Open, out: &Path) -> Result<(String, u64)> {
    let path = out.join(&o.name);
    o.writer.close().map_err(|e| pq(&path, e))?;
    o.file.commit()?;
    Ok((o.name, o.rows))
}
