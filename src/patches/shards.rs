//! Parquet shards of patch rows: `DIR/part-NNNNN.parquet`, row groups of 64Ki rows (zstd,
//! except `coeffs`: see `column_encodings`), each written under a temporary name, fsynced
//! and renamed when it closes.

use super::extract::Row;
use crate::error::{Error, Result};
use crate::geoparquet::{Extent, GeoContext};
use crate::io::AtomicFile;
use arrow_array::types::Int32Type;
use arrow_array::{
    ArrayRef, DictionaryArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array,
    RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Rows per Parquet row group, at most.
pub const ROW_GROUP_ROWS: usize = 64 * 1024;
/// Bytes a row group may buffer in the writer: 64Ki rows at G = 16 (~1.1 KB a row),
/// fewer rows for larger grids, so memory stays bounded whatever G.
pub const ROW_GROUP_BYTES: usize = 80 << 20;

/// Rows per row group for a G² signal.
pub fn row_group_rows(g2: usize) -> usize {
    (ROW_GROUP_BYTES / (g2 * 4 + 128)).clamp(1024, ROW_GROUP_ROWS)
}

/// The schema for a G×G signal.
pub fn schema(g2: usize) -> Arc<Schema> {
    let f = |n: &str, t: DataType| Field::new(n, t, false);
    let geo_fields = crate::geoparquet::fields();
    Arc::new(Schema::new(vec![
        f("patch_id", DataType::UInt64),
        f(
            "source",
            DataType::Dictionary(Box::new(DataType::Int32), Box::new(DataType::Utf8)),
        ),
        f("tile_x", DataType::Int32),
        f("tile_y", DataType::Int32),
        f("tile_z", DataType::Int32),
        f("center_x", DataType::Float64),
        f("center_y", DataType::Float64),
        f("center_z", DataType::Float64),
        f("normal_x", DataType::Float32),
        f("normal_y", DataType::Float32),
        f("normal_z", DataType::Float32),
        f("radius", DataType::Float32),
        f("rotation_deg", DataType::Float32),
        f("point_count", DataType::UInt32),
        f("support_points", DataType::UInt32),
        f("fit_rmse", DataType::Float32),
        f("fit_rmse_r", DataType::Float32),
        f("coverage", DataType::Float32),
        f(
            "coeffs",
            DataType::FixedSizeList(
                Arc::new(Field::new("item", DataType::Float32, false)),
                g2 as i32,
            ),
        ),
        // GeoParquet 1.1: the centre as WKB Point Z in input coordinates, and its covering.
        geo_fields[0].clone(),
        geo_fields[1].clone(),
    ]))
}

/// The columns whose values repeat within a row group (`coverage` is a count of G² centres
/// over G²): only these are dictionary-encoded.
/// Every other column is near-unique per row (ids, coordinates, fitted floats, WKB points),
/// where a dictionary only costs a hash per value and ends up larger than the values.
const DICTIONARY_COLUMNS: [&str; 9] = [
    "source",
    "tile_x",
    "tile_y",
    "tile_z",
    "radius",
    "rotation_deg",
    "point_count",
    "support_points",
    "coverage",
];

/// zstd and dictionaries where they pay, and `coeffs` stored plain and uncompressed. The
/// signals are noise-like floats: zstd saved 7.4 % of their bytes on a 2M-point terrain
/// (63.0 MB of 68.1 MB a row group) while compressing them was most of the writer's CPU,
/// and every `train` epoch and `encode` pays the decompression again on the read side.
/// Their min/max statistics serve no predicate, so they are not computed either.
fn column_encodings(
    b: parquet::file::properties::WriterPropertiesBuilder,
) -> parquet::file::properties::WriterPropertiesBuilder {
    use parquet::file::properties::EnabledStatistics;
    use parquet::schema::types::ColumnPath;
    let coeffs = ColumnPath::from(vec!["coeffs".into(), "list".into(), "item".into()]);
    let b = DICTIONARY_COLUMNS.iter().fold(
        b.set_compression(Compression::ZSTD(ZstdLevel::default()))
            .set_dictionary_enabled(false),
        |b, c| b.set_column_dictionary_enabled(ColumnPath::from(*c), true),
    );
    b.set_column_compression(coeffs.clone(), Compression::UNCOMPRESSED)
        .set_column_statistics_enabled(coeffs, EnabledStatistics::None)
}

/// One open shard.
pub struct Shard {
    path: PathBuf,
    file: AtomicFile,
    writer: ArrowWriter<Hashing>,
    schema: Arc<Schema>,
    sources: Arc<StringArray>,
    radius: f32,
    g2: usize,
    rows: u64,
    geo: Arc<GeoContext>,
    extent: Extent,
}

impl Shard {
    /// Opens `path` (under a temporary name) with the given file metadata. `sources` are
    /// the input paths; a row's `source` is looked up with `source_of`.
    pub fn create(
        path: &Path,
        g2: usize,
        radius: f32,
        sources: Arc<StringArray>,
        metadata: Vec<(String, String)>,
        geo: Arc<GeoContext>,
    ) -> Result<Shard> {
        let schema = schema(g2);
        let props = column_encodings(WriterProperties::builder())
            .set_max_row_group_row_count(Some(row_group_rows(g2)))
            .set_key_value_metadata(Some(
                metadata
                    .into_iter()
                    .map(|(k, v)| KeyValue::new(k, v))
                    .collect(),
            ))
            .set_created_by(format!("patchdict {}", env!("CARGO_PKG_VERSION")))
            .build();
        let file = AtomicFile::create(path)?;
        let writer =
            ArrowWriter::try_new(Hashing::new(file.handle()?), schema.clone(), Some(props))
                .map_err(|e| pq(path, e))?;
        Ok(Shard {
            path: path.to_path_buf(),
            file,
            writer,
            schema,
            sources,
            radius,
            g2,
            rows: 0,
            geo,
            extent: Extent::default(),
        })
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Appends rows; `source_of(row)` gives the index into the `sources` dictionary.
    pub fn write(&mut self, rows: &[Row], source_of: &dyn Fn(u64) -> i32) -> Result<()> {
        if rows.is_empty() {
            return Ok(());
        }
        let col_f64 = |f: &dyn Fn(&Row) -> f64| {
            Arc::new(Float64Array::from_iter_values(rows.iter().map(f))) as ArrayRef
        };
        let col_f32 = |f: &dyn Fn(&Row) -> f32| {
            Arc::new(Float32Array::from_iter_values(rows.iter().map(f))) as ArrayRef
        };
        let col_i32 = |f: &dyn Fn(&Row) -> i32| {
            Arc::new(Int32Array::from_iter_values(rows.iter().map(f))) as ArrayRef
        };
        let keys = Int32Array::from_iter_values(rows.iter().map(|r| source_of(r.source)));
        let source = DictionaryArray::<Int32Type>::try_new(keys, self.sources.clone())
            .map_err(|e| pq(&self.path, e))?;
        let mut values = Vec::with_capacity(rows.len() * self.g2);
        for r in rows {
            values.extend_from_slice(&r.fit.coeffs);
        }
        let coeffs = FixedSizeListArray::try_new(
            Arc::new(Field::new("item", DataType::Float32, false)),
            self.g2 as i32,
            Arc::new(Float32Array::from(values)),
            None,
        )
        .map_err(|e| pq(&self.path, e))?;
        let radius = self.radius;
        let centres: Vec<[f64; 3]> = rows.iter().map(|r| r.center).collect();
        let [geometry, bbox] = crate::geoparquet::columns(&self.geo, &centres, &mut self.extent);
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from_iter_values(
                rows.iter().map(|r| r.patch_id),
            )),
            Arc::new(source),
            col_i32(&|r| r.tile[0] as i32),
            col_i32(&|r| r.tile[1] as i32),
            col_i32(&|r| r.tile[2] as i32),
            col_f64(&|r| r.center[0]),
            col_f64(&|r| r.center[1]),
            col_f64(&|r| r.center[2]),
            col_f32(&|r| r.normal[0]),
            col_f32(&|r| r.normal[1]),
            col_f32(&|r| r.normal[2]),
            col_f32(&|_| radius),
            col_f32(&|r| r.rotation_deg),
            Arc::new(UInt32Array::from_iter_values(
                rows.iter().map(|r| r.point_count),
            )),
            Arc::new(UInt32Array::from_iter_values(
                rows.iter().map(|r| r.support_points),
            )),
            col_f32(&|r| r.fit.rmse as f32),
            col_f32(&|r| (r.fit.rmse / f64::from(radius)) as f32),
            col_f32(&|r| r.fit.coverage as f32),
            Arc::new(coeffs),
            geometry,
            bbox,
        ];
        let batch =
            RecordBatch::try_new(self.schema.clone(), cols).map_err(|e| pq(&self.path, e))?;
        self.writer.write(&batch).map_err(|e| pq(&self.path, e))?;
        self.rows += rows.len() as u64;
        Ok(())
    }

    /// Finishes the file and renames it into place. Returns its rows, bytes and XXH64.
    pub fn close(mut self) -> Result<Closed> {
        // The file's extent is known only now: the `geo` metadata goes in at the footer.
        self.writer.append_key_value_metadata(KeyValue::new(
            crate::geoparquet::GEO_KEY.to_string(),
            crate::geoparquet::metadata(&self.geo, self.extent.bbox()),
        ));
        let h = self.writer.into_inner().map_err(|e| pq(&self.path, e))?;
        let (bytes, xxh64) = (h.bytes, std::hash::Hasher::finish(&h.sum));
        drop(h);
        self.file.commit()?;
        Ok(Closed {
            rows: self.rows,
            bytes,
            xxh64,
        })
    }
}

/// A closed shard's totals.
#[derive(Debug, Clone, Copy)]
pub struct Closed {
    /// Rows.
    pub rows: u64,
    /// File size.
    pub bytes: u64,
    /// XXH64 of the whole file.
    pub xxh64: u64,
}

/// Hashes what the Parquet writer writes, on the way to the file. Parquet has page CRCs in
/// the format, but arrow-rs writes none, and a flipped bit in a float page would decode as a
/// different number: a whole-file XXH64 in `_manifest.json` catches it (`verify`).
struct Hashing {
    file: File,
    sum: twox_hash::XxHash64,
    bytes: u64,
    /// Bytes whose writeback has been started ([`crate::io::start_writeback`]).
    flushed: u64,
}

impl Hashing {
    fn new(file: File) -> Self {
        Hashing {
            file,
            sum: twox_hash::XxHash64::with_seed(0),
            bytes: 0,
            flushed: 0,
        }
    }
}

impl std::io::Write for Hashing {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        std::hash::Hasher::write(&mut self.sum, &buf[..n]);
        self.bytes += n as u64;
        if self.bytes - self.flushed >= crate::io::WRITEBACK_BYTES {
            crate::io::start_writeback(&self.file, self.flushed, self.bytes - self.flushed);
            self.flushed = self.bytes;
        }
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

/// Checks a shard against the size and XXH64 recorded when it was written, reading it in
/// 1 MiB pieces. `train`, `encode` and a resumed `patches` call it before trusting a shard.
pub fn verify(path: &Path, bytes: u64, xxh64: u64) -> Result<()> {
    use std::io::Read;
    let mut f = File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
    let len = f
        .metadata()
        .map_err(|e| Error::io(path, "cannot stat", e))?
        .len();
    let bad = |what: String| Error::malformed(path, crate::error::Location::File, what);
    if len != bytes {
        return Err(bad(format!(
            "the shard is {len} bytes but _manifest.json records {bytes}; it was changed or \
             truncated after `patchdict patches` wrote it"
        )));
    }
    let mut sum = twox_hash::XxHash64::with_seed(0);
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f
            .read(&mut buf)
            .map_err(|e| Error::io(path, "cannot read", e))?;
        if n == 0 {
            break;
        }
        std::hash::Hasher::write(&mut sum, &buf[..n]);
    }
    let computed = std::hash::Hasher::finish(&sum);
    if computed != xxh64 {
        return Err(bad(format!(
            "shard checksum mismatch: _manifest.json records {xxh64:016x}, the file hashes \
             to {computed:016x}; it was changed or corrupted after `patchdict patches` wrote it"
        )));
    }
    Ok(())
}

fn pq(path: &Path, e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Error {
    Error::parquet(path, e)
}
