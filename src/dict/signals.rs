//! Signals from Parquet: any column that is a fixed-size list, list or large list of f32 or
//! f64, read with a column projection and row-group/row selection so that a resumed run
//! seeks straight to its cursor and no file is ever loaded whole.
//!
//! Files are taken in name order (folders expand to their `*.parquet` files), rows in file
//! order. A null, ragged, NaN or infinite row is an error naming the file and the row.

use crate::error::{Error, Location, Result};
use arrow_array::{Array, ArrayRef, FixedSizeListArray, LargeListArray, ListArray, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReader,
    ParquetRecordBatchReaderBuilder, RowSelection, RowSelector,
};
use parquet::arrow::ProjectionMask;
use std::fs::File;
use std::hash::Hasher;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Rows decoded per Arrow batch: bounds the decode buffers at `DECODE_ROWS · n · 8` bytes.
pub const DECODE_ROWS: usize = 2048;
/// Bytes reserved for the Parquet reader's page buffers (compressed and decompressed page,
/// level buffers) on top of the decoded batch; pages are ~1 MiB by default in every writer
/// we know of.
pub const PAGE_RESERVE: u64 = 16 << 20;

/// One input file.
#[derive(Debug, Clone)]
pub struct SignalFile {
    /// The path as given (or found in a folder).
    pub path: PathBuf,
    /// The file name, used as the `source` label and in the held-out hash.
    pub name: String,
    /// Rows in the file.
    pub rows: u64,
    /// Bytes of the file.
    pub bytes: u64,
    /// XXH64 of the file's last 64 KiB (its footer): detects a changed input cheaply.
    pub footer_hash: u64,
    /// Rows in each row group.
    pub row_groups: Vec<u64>,
    meta: ArrowReaderMetadata,
    column: usize,
    patch_id: Option<usize>,
}

impl SignalFile {
    /// The file's Parquet footer, as read at open.
    pub fn parquet_metadata(&self) -> std::sync::Arc<parquet::file::metadata::ParquetMetaData> {
        self.meta.metadata().clone()
    }

    /// The signal column's index among the schema's top-level fields.
    pub fn column_index(&self) -> usize {
        self.column
    }

    /// The `patch_id` column's index among the top-level fields, when the file has one.
    pub fn patch_id_index(&self) -> Option<usize> {
        self.patch_id
    }

    /// The row group holding `row` (the number of groups for a row past the end).
    pub fn row_group_of(&self, row: u64) -> usize {
        let mut start = 0;
        for (g, &n) in self.row_groups.iter().enumerate() {
            if row < start + n {
                return g;
            }
            start += n;
        }
        self.row_groups.len()
    }
}

/// The inputs, validated against one another.
#[derive(Debug, Clone)]
pub struct SignalSet {
    /// In name order.
    pub files: Vec<SignalFile>,
    /// The signal dimension.
    pub dim: usize,
    /// The column read.
    pub column: String,
    /// `patchdict.grid` from the file metadata, when every file has the same one.
    pub grid: Option<usize>,
    /// The RBF width in units of R (`patchdict.rbf_width / patchdict.radius`), when every
    /// file has the same one: with `grid`, the basis that renders a signal as a surface.
    pub width: Option<f64>,
    /// Sum of the files' rows.
    pub total_rows: u64,
}

/// Where a stream stands: the next row to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Cursor {
    /// Index into [`SignalSet::files`].
    pub file: usize,
    /// Row within that file.
    pub row: u64,
}

/// The metadata value the files agree on, after one more file says `this`: `seen` is `None`
/// before the first file, else the value so far (`Some(None)` once two files disagree).
fn agree<T: PartialEq>(seen: Option<Option<T>>, this: Option<T>) -> Option<T> {
    match seen {
        None => this,
        Some(prev) if prev == this => this,
        Some(_) => None,
    }
}

fn bad(path: &Path, what: impl Into<String>) -> Error {
    Error::malformed(path, Location::File, what)
}

fn row_err(path: &Path, row: u64, what: impl Into<String>) -> Error {
    Error::malformed(
        path,
        Location::Record {
            what: "row",
            index: row,
        },
        what,
    )
}

/// Checks the shards of every input folder that is a `patchdict patches` output against the
/// sizes and checksums its `_manifest.json` recorded, so that a flipped bit is an error
/// naming the shard, not a silently different dictionary: one sequential read, before days
/// of training. `train` and `encode` call it once they hold their output's lock.
pub fn verify_patch_folders(inputs: &[PathBuf]) -> Result<()> {
    for p in inputs {
        if p.is_dir() {
            crate::patches::verify_folder(p)?;
        }
    }
    Ok(())
}

/// Expands folders to their `*.parquet` files; every file sorted by name.
pub fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        let md = std::fs::metadata(p).map_err(|e| Error::io(p, "cannot open", e))?;
        if md.is_dir() {
            let mut found = Vec::new();
            for e in std::fs::read_dir(p).map_err(|e| Error::io(p, "cannot list", e))? {
                let e = e.map_err(|e| Error::io(p, "cannot list", e))?;
                let path = e.path();
                let name = e.file_name().to_string_lossy().into_owned();
                if name.ends_with(".parquet") && !name.starts_with('.') && path.is_file() {
                    found.push(path);
                }
            }
            if found.is_empty() {
                return Err(Error::Usage(format!(
                    "{}: folder holds no *.parquet file",
                    p.display()
                )));
            }
            out.extend(found);
        } else {
            out.push(p.clone());
        }
    }
    out.sort_by(|a, b| a.file_name().cmp(&b.file_name()).then(a.cmp(b)));
    out.dedup();
    Ok(out)
}

impl SignalSet {
    /// Opens every input's footer and checks that `column` is a list of floats of one
    /// length everywhere (list columns are checked row by row as they are read).
    pub fn open(inputs: &[PathBuf], column: &str) -> Result<SignalSet> {
        Self::open_files(expand_inputs(inputs)?, column)
    }

    /// [`SignalSet::open`] of files already expanded and ordered ([`expand_inputs`]), in
    /// that order: how a worker opens the files its client listed.
    pub fn open_files(paths: Vec<PathBuf>, column: &str) -> Result<SignalSet> {
        if paths.is_empty() {
            return Err(Error::Usage("no input file".into()));
        }
        let mut files = Vec::with_capacity(paths.len());
        let mut dim: Option<(usize, PathBuf)> = None;
        let mut grid: Option<Option<usize>> = None;
        let mut width: Option<Option<f64>> = None;
        for path in paths {
            let (f, fixed, g, w) = open_file(&path, column)?;
            width = Some(agree(width, w));
            if let Some(n) = fixed {
                match &dim {
                    Some((d, first)) if *d != n => {
                        return Err(bad(
                            &path,
                            format!(
                                "column `{column}` has length {n}, but {} has {d}",
                                first.display()
                            ),
                        ))
                    }
                    None => dim = Some((n, path.clone())),
                    _ => {}
                }
            }
            grid = Some(agree(grid, g));
            files.push(f);
        }
        let dim = match dim {
            Some((d, _)) => d,
            None => match files.iter().find(|f| f.rows > 0) {
                Some(f) => first_list_length(f, column)?,
                None => return Err(bad(&files[0].path, "the inputs hold no rows")),
            },
        };
        if dim == 0 {
            return Err(bad(&files[0].path, format!("column `{column}` is empty")));
        }
        // A bound that keeps every size derived from n (the dictionary, its statistics,
        // the memory plan's products) far inside u64; a corrupt footer can claim any
        // list length.
        if dim > MAX_DIM {
            return Err(bad(
                &files[0].path,
                format!("column `{column}` has {dim} values per row; at most {MAX_DIM} are read"),
            ));
        }
        let total_rows = files.iter().map(|f| f.rows).sum();
        Ok(SignalSet {
            files,
            dim,
            column: column.to_string(),
            grid: grid.flatten().filter(|g| g * g == dim),
            width: width.flatten(),
            total_rows,
        })
    }

    /// True when every file has a `patch_id` u64 column.
    pub fn has_patch_id(&self) -> bool {
        self.files.iter().all(|f| f.patch_id.is_some())
    }

    /// Opens a stream at `cursor`, stopping at `end` (exclusive; `None`: the end of the
    /// last file).
    pub fn stream(&self, cursor: Cursor, with_patch_id: bool) -> SignalStream<'_> {
        SignalStream {
            set: self,
            cursor,
            reader: None,
            pending: None,
            with_patch_id,
        }
    }
}

/// A file, its fixed signal length (when the column is a fixed-size list), and its
/// `patchdict.grid` and RBF width in units of R from the metadata.
type Opened = (SignalFile, Option<usize>, Option<usize>, Option<f64>);

fn open_file(path: &Path, column: &str) -> Result<Opened> {
    let mut file = File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
    let bytes = file
        .metadata()
        .map_err(|e| Error::io(path, "cannot stat", e))?
        .len();
    let meta = ArrowReaderMetadata::load(&file, ArrowReaderOptions::new())
        .map_err(|e| bad(path, format!("not a readable Parquet file: {e}")))?;
    let schema = meta.schema().clone();
    let Some((idx, field)) = schema.column_with_name(column) else {
        let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
        return Err(bad(
            path,
            format!(
                "no column `{column}` (columns: {}); choose one with the column parameter",
                names.join(", ")
            ),
        ));
    };
    let item_ok = |t: &DataType| matches!(t, DataType::Float32 | DataType::Float64);
    let fixed = match field.data_type() {
        DataType::FixedSizeList(item, n) if item_ok(item.data_type()) => {
            Some(usize::try_from(*n).map_err(|_| {
                bad(
                    path,
                    format!("column `{column}` is a fixed-size list of length {n}"),
                )
            })?)
        }
        DataType::List(item) | DataType::LargeList(item) if item_ok(item.data_type()) => None,
        t => {
            return Err(bad(
                path,
                format!(
                    "column `{column}` is {t}; expected a fixed-size list, list or large \
                     list of float32 or float64"
                ),
            ))
        }
    };
    let patch_id = schema
        .column_with_name("patch_id")
        .filter(|(_, f)| f.data_type() == &DataType::UInt64)
        .map(|(i, _)| i);
    let md = meta.metadata();
    let rows = md.file_metadata().num_rows();
    let rows = u64::try_from(rows).map_err(|_| bad(path, format!("negative row count {rows}")))?;
    let row_groups: Vec<u64> = md
        .row_groups()
        .iter()
        .map(|rg| rg.num_rows().max(0) as u64)
        .collect();
    if row_groups.iter().sum::<u64>() != rows {
        return Err(bad(
            path,
            "row groups do not add up to the file's row count",
        ));
    }
    let key = |name: &str| -> Option<String> {
        md.file_metadata()
            .key_value_metadata()
            .and_then(|kv| kv.iter().find(|k| k.key == name))
            .and_then(|k| k.value.clone())
    };
    let grid = key("patchdict.grid").and_then(|v| v.parse::<usize>().ok());
    let width = match (
        key("patchdict.rbf_width").and_then(|v| v.parse::<f64>().ok()),
        key("patchdict.radius").and_then(|v| v.parse::<f64>().ok()),
    ) {
        (Some(w), Some(r)) if w > 0.0 && r > 0.0 && (w / r).is_finite() => Some(w / r),
        _ => None,
    };
    // A cheap identity for resume checks: the footer changes whenever the data does.
    let tail = bytes.min(64 << 10);
    file.seek(SeekFrom::Start(bytes - tail))
        .map_err(|e| Error::io(path, "cannot read", e))?;
    let mut buf = vec![0u8; tail as usize];
    file.read_exact(&mut buf)
        .map_err(|e| Error::io(path, "cannot read", e))?;
    let mut h = twox_hash::XxHash64::with_seed(0);
    h.write(&buf);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok((
        SignalFile {
            path: path.to_path_buf(),
            name,
            rows,
            bytes,
            footer_hash: h.finish(),
            row_groups,
            meta,
            column: idx,
            patch_id,
        },
        fixed,
        grid,
        width,
    ))
}

/// For list columns: the length of the first row.
fn first_list_length(f: &SignalFile, column: &str) -> Result<usize> {
    let set = SignalSet {
        files: vec![f.clone()],
        dim: 0,
        column: column.to_string(),
        grid: None,
        width: None,
        total_rows: f.rows,
    };
    let mut s = set.stream(Cursor::default(), false);
    match s.next_batch()? {
        Some(b) => {
            let col = b
                .batch
                .column_by_name(column)
                .ok_or_else(|| bad(&f.path, format!("column `{column}` missing")))?;
            if col.is_null(0) {
                return Err(row_err(&f.path, 0, "the signal is null"));
            }
            list_len(col, 0).ok_or_else(|| bad(&f.path, format!("column `{column}` is empty")))
        }
        None => Err(bad(&f.path, "holds no rows")),
    }
}

fn list_len(col: &ArrayRef, i: usize) -> Option<usize> {
    if let Some(a) = col.as_any().downcast_ref::<ListArray>() {
        return Some(a.value_length(i) as usize);
    }
    if let Some(a) = col.as_any().downcast_ref::<LargeListArray>() {
        return Some(a.value_length(i) as usize);
    }
    col.as_any()
        .downcast_ref::<FixedSizeListArray>()
        .map(|a| a.value_length() as usize)
}

/// A decoded Arrow batch and where its first row is.
pub struct Decoded {
    /// Projected batch: the signal column and, when asked for, `patch_id` (look them up by
    /// name: a projection keeps the file's column order).
    pub batch: RecordBatch,
    /// File index.
    pub file: usize,
    /// Row of the batch's first row within the file.
    pub first_row: u64,
}

/// Rows in order from a cursor to the end of the inputs.
pub struct SignalStream<'a> {
    set: &'a SignalSet,
    cursor: Cursor,
    reader: Option<ParquetRecordBatchReader>,
    pending: Option<Decoded>,
    with_patch_id: bool,
}

impl<'a> SignalStream<'a> {
    /// The next row to be returned.
    pub fn cursor(&self) -> Cursor {
        self.cursor
    }

    fn open_reader(&mut self) -> Result<()> {
        let f = &self.set.files[self.cursor.file];
        // Seek: the row groups from the one holding the cursor, and within it skip rows.
        let (mut rg, mut start) = (0usize, 0u64);
        while rg < f.row_groups.len() && start + f.row_groups[rg] <= self.cursor.row {
            start += f.row_groups[rg];
            rg += 1;
        }
        let file = File::open(&f.path).map_err(|e| Error::io(&f.path, "cannot open", e))?;
        let mut roots = vec![f.column];
        if self.with_patch_id {
            if let Some(p) = f.patch_id {
                roots.push(p);
            }
        }
        let mask = ProjectionMask::roots(f.meta.parquet_schema(), roots);
        let skip = (self.cursor.row - start) as usize;
        let remaining: u64 = f.row_groups[rg..].iter().sum::<u64>() - skip as u64;
        let mut sel = Vec::new();
        if skip > 0 {
            sel.push(RowSelector::skip(skip));
        }
        sel.push(RowSelector::select(remaining as usize));
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, f.meta.clone())
            .with_projection(mask)
            .with_row_groups((rg..f.row_groups.len()).collect())
            .with_row_selection(RowSelection::from(sel))
            .with_batch_size(DECODE_ROWS)
            .build()
            .map_err(|e| bad(&f.path, format!("cannot read: {e}")))?;
        self.reader = Some(reader);
        Ok(())
    }

    /// The next decoded batch, or `None` at the end of the inputs. The cursor moves past it.
    pub fn next_batch(&mut self) -> Result<Option<Decoded>> {
        if let Some(p) = self.pending.take() {
            return Ok(Some(p));
        }
        loop {
            if self.cursor.file >= self.set.files.len() {
                return Ok(None);
            }
            let f = &self.set.files[self.cursor.file];
            if self.cursor.row >= f.rows {
                self.cursor = Cursor {
                    file: self.cursor.file + 1,
                    row: 0,
                };
                self.reader = None;
                continue;
            }
            if self.reader.is_none() {
                self.open_reader()?;
            }
            let Some(reader) = self.reader.as_mut() else {
                continue;
            };
            match next_guarded(reader) {
                Some(Ok(batch)) => {
                    let d = Decoded {
                        file: self.cursor.file,
                        first_row: self.cursor.row,
                        batch,
                    };
                    self.cursor.row += d.batch.num_rows() as u64;
                    return Ok(Some(d));
                }
                Some(Err(e)) => {
                    self.reader = None;
                    return Err(row_err(
                        &f.path,
                        self.cursor.row,
                        format!("cannot decode: {e}"),
                    ));
                }
                None => {
                    return Err(bad(
                        &f.path,
                        format!(
                            "ended at row {} of the {} its footer promises",
                            self.cursor.row, f.rows
                        ),
                    ))
                }
            }
        }
    }
}

enum Offsets<'a> {
    Fixed(usize),
    I32(&'a [i32]),
    I64(&'a [i64]),
}

enum Values<'a> {
    F32(&'a [f32]),
    F64(&'a [f64]),
}

/// A decoded batch's signal column, resolved once: rows are then copied out without any
/// per-row lookup or downcast.
pub struct Rows<'a> {
    dim: usize,
    col: &'a ArrayRef,
    values: Values<'a>,
    /// The values array, when it has nulls.
    value_nulls: Option<&'a ArrayRef>,
    offsets: Offsets<'a>,
}

impl<'a> Rows<'a> {
    /// Resolves the signal column of `d`.
    pub fn new(set: &SignalSet, d: &'a Decoded) -> std::result::Result<Rows<'a>, String> {
        let Some(col) = d.batch.column_by_name(&set.column) else {
            return Err(format!("column `{}` missing from the batch", set.column));
        };
        let (vals, offsets): (&ArrayRef, Offsets) =
            if let Some(a) = col.as_any().downcast_ref::<FixedSizeListArray>() {
                (a.values(), Offsets::Fixed(a.value_length() as usize))
            } else if let Some(a) = col.as_any().downcast_ref::<ListArray>() {
                (a.values(), Offsets::I32(a.value_offsets()))
            } else if let Some(a) = col.as_any().downcast_ref::<LargeListArray>() {
                (a.values(), Offsets::I64(a.value_offsets()))
            } else {
                return Err(format!("unexpected column type {}", col.data_type()));
            };
        let values = if let Some(a) = vals.as_any().downcast_ref::<arrow_array::Float32Array>() {
            Values::F32(a.values())
        } else if let Some(a) = vals.as_any().downcast_ref::<arrow_array::Float64Array>() {
            Values::F64(a.values())
        } else {
            return Err(format!("unexpected value type {}", vals.data_type()));
        };
        Ok(Rows {
            dim: set.dim,
            col,
            values,
            value_nulls: (vals.null_count() > 0).then_some(vals),
            offsets,
        })
    }

    /// Copies row `i` into `out` (length `dim`) as f32, checking length, nulls and
    /// finiteness.
    pub fn get(&self, i: usize, out: &mut [f32]) -> std::result::Result<(), String> {
        if self.col.is_null(i) {
            return Err("the signal is null".into());
        }
        let (off, len) = match self.offsets {
            Offsets::Fixed(n) => (i * n, n),
            Offsets::I32(o) => (o[i] as usize, (o[i + 1] - o[i]) as usize),
            Offsets::I64(o) => (o[i] as usize, (o[i + 1] - o[i]) as usize),
        };
        if len != self.dim {
            return Err(format!(
                "the signal has {len} values; expected {} like the first row",
                self.dim
            ));
        }
        if let Some(nulls) = self.value_nulls {
            if (off..off + len).any(|j| nulls.is_null(j)) {
                return Err("the signal holds a null value".into());
            }
        }
        match self.values {
            Values::F32(v) => out.copy_from_slice(&v[off..off + len]),
            Values::F64(v) => {
                for (o, &x) in out.iter_mut().zip(&v[off..off + len]) {
                    *o = x as f32;
                }
            }
        }
        if let Some(j) = out.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "value {j} is {} (NaN, infinite or beyond f32 range)",
                out[j]
            ));
        }
        Ok(())
    }
}

/// Copies row `i` of a decoded batch's signal column into `out`; see [`Rows::get`].
pub fn row_values(
    set: &SignalSet,
    d: &Decoded,
    i: usize,
    out: &mut [f32],
) -> std::result::Result<(), String> {
    Rows::new(set, d)?.get(i, out)
}

/// The `patch_id` of row `i`, when the batch carries it.
pub fn row_patch_id(d: &Decoded, i: usize) -> Option<u64> {
    d.batch.column_by_name("patch_id").and_then(|c| {
        c.as_any()
            .downcast_ref::<arrow_array::UInt64Array>()
            .filter(|a| !a.is_null(i))
            .map(|a| a.value(i))
    })
}

/// An error for row `i` of a decoded batch.
pub fn decoded_row_error(set: &SignalSet, d: &Decoded, i: usize, what: String) -> Error {
    row_err(&set.files[d.file].path, d.first_row + i as u64, what)
}

/// The most values per signal row: 2²⁰ (a 1024 × 1024 grid), far beyond the patch stage's
/// grids and a bound for a footer that claims more.
pub const MAX_DIM: usize = 1 << 20;

/// Bytes the stream's decoding holds at most for dimension `n` (a decoded batch in the
/// widest type, with offsets, plus the page buffers).
pub fn decode_bytes(n: usize) -> u64 {
    (DECODE_ROWS * (n * 8 + 16)) as u64 + PAGE_RESERVE
}

/// A file's `patch_id` column alone, row by row, for the direct decoder (which reads only
/// the signal column). A null reads as 0, as [`row_patch_id`] does for the Arrow path.
pub struct PatchIds {
    path: PathBuf,
    reader: ParquetRecordBatchReader,
    batch: Option<arrow_array::UInt64Array>,
    at: usize,
}

impl PatchIds {
    /// Opens the `patch_id` column of `f` (which must have one) from its first row.
    pub fn open(f: &SignalFile) -> Result<PatchIds> {
        Self::open_at(f, 0)
    }

    /// Opens the `patch_id` column of `f` (which must have one) from row `row`.
    pub fn open_at(f: &SignalFile, row: u64) -> Result<PatchIds> {
        let Some(pid) = f.patch_id else {
            return Err(bad(&f.path, "no patch_id column"));
        };
        let file = File::open(&f.path).map_err(|e| Error::io(&f.path, "cannot open", e))?;
        let mask = ProjectionMask::roots(f.meta.parquet_schema(), [pid]);
        let row = row.min(f.rows);
        let mut sel = Vec::new();
        if row > 0 {
            sel.push(RowSelector::skip(row as usize));
        }
        sel.push(RowSelector::select((f.rows - row) as usize));
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, f.meta.clone())
            .with_projection(mask)
            .with_row_selection(RowSelection::from(sel))
            .with_batch_size(8192)
            .build()
            .map_err(|e| bad(&f.path, format!("cannot read: {e}")))?;
        Ok(PatchIds {
            path: f.path.clone(),
            reader,
            batch: None,
            at: 0,
        })
    }

    /// The next row's `patch_id`; `row` (the row it is for) only names it in an error.
    pub fn next(&mut self, row: u64) -> Result<u64> {
        loop {
            if let Some(b) = &self.batch {
                if self.at < b.len() {
                    let v = if b.is_null(self.at) {
                        0
                    } else {
                        b.value(self.at)
                    };
                    self.at += 1;
                    return Ok(v);
                }
            }
            let batch = match next_guarded(&mut self.reader) {
                Some(Ok(b)) => b,
                Some(Err(e)) => {
                    return Err(row_err(&self.path, row, format!("cannot decode: {e}")))
                }
                None => return Err(row_err(&self.path, row, "the patch_id column ended early")),
            };
            let col = batch
                .column(0)
                .as_any()
                .downcast_ref::<arrow_array::UInt64Array>()
                .cloned()
                .ok_or_else(|| bad(&self.path, "patch_id is not u64"))?;
            self.batch = Some(col);
            self.at = 0;
        }
    }
}

/// The next batch of `reader`, with a panic inside the parquet crate turned into the error
/// it should have been. Its level decoder panics on a few corrupt pages (an overlong
/// run-length header overflows a shift in `BitReader::get_vlq_int` where overflow checks
/// are on, found by `tests/mutants.rs` on a Polars-written file); a panic on input is a
/// bug for us. After an error the reader is not used again.
fn next_guarded(
    reader: &mut ParquetRecordBatchReader,
) -> Option<std::result::Result<arrow_array::RecordBatch, String>> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reader.next())) {
        Ok(Some(Ok(b))) => Some(Ok(b)),
        Ok(Some(Err(e))) => Some(Err(e.to_string())),
        Ok(None) => None,
        Err(_) => Some(Err("the Parquet decoder failed on corrupt data".to_string())),
    }
}
