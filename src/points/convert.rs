//! `patchdict convert`: stream a scan's points into one Parquet file.
//!
//! Columns `x`, `y`, `z` (f64) always; `nx`, `ny`, `nz` (f32), `intensity` (u16),
//! `classification` (u8) and `red`, `green`, `blue` (u16) when the source has them. zstd
//! pages, row groups of 128Ki rows, and file metadata `patchdict.source`,
//! `patchdict.format` and `patchdict.crs` (absent when the source has no CRS). The file is
//! written through [`AtomicFile`], so a failed run leaves nothing that looks complete.
//!
//! With a [`GeoContext`] (`convert --geoparquet`) the file is also GeoParquet 1.1: a WKB
//! `geometry` column, its `bbox` covering and the `geo` metadata (`crate::geoparquet`).
//! Not the default: the two columns take a zstd file from about 10 to about 30 bytes a
//! point (autzen_trim.laz), for readers that DuckDB and Polars users do not need.

use super::{PointChunk, PointReader};
use crate::error::{Error, Result};
use crate::geoparquet::{self, Extent, GeoContext};
use crate::io::AtomicFile;
use arrow_array::{ArrayRef, Float32Array, Float64Array, RecordBatch, UInt16Array, UInt8Array};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde::Serialize;
use std::path::Path;
use std::sync::Arc;

/// Rows per row group: large enough for good compression and scans, small enough that the
/// writer's buffered row group stays a few MiB.
pub const ROW_GROUP_ROWS: usize = 128 * 1024;

/// What a conversion did.
#[derive(Debug, Clone, Serialize)]
pub struct ConvertReport {
    /// Points read from the source, dropped ones included.
    pub points_read: u64,
    /// Rows written.
    pub points_written: u64,
    /// Points dropped for a NaN or infinite coordinate.
    pub dropped: u64,
    /// Points left out because they lie outside the reader's window (`--bounds`).
    pub outside: u64,
    /// Row groups in the output.
    pub row_groups: usize,
    /// For a window read of a COPC file: the octree nodes and bytes read.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub copc: Option<crate::points::CopcWindowRead>,
}

fn schema(reader: &PointReader, geo: bool) -> Arc<Schema> {
    let a = reader.info().attributes;
    let mut fields = vec![
        Field::new("x", DataType::Float64, false),
        Field::new("y", DataType::Float64, false),
        Field::new("z", DataType::Float64, false),
    ];
    if a.normals {
        for n in ["nx", "ny", "nz"] {
            fields.push(Field::new(n, DataType::Float32, false));
        }
    }
    if a.intensity {
        fields.push(Field::new("intensity", DataType::UInt16, false));
    }
    if a.classification {
        fields.push(Field::new("classification", DataType::UInt8, false));
    }
    if a.color {
        for n in ["red", "green", "blue"] {
            fields.push(Field::new(n, DataType::UInt16, false));
        }
    }
    if geo {
        fields.extend(geoparquet::fields());
    }
    Arc::new(Schema::new(fields))
}

fn batch(
    schema: &Arc<Schema>,
    c: &mut PointChunk,
    geo: Option<(&GeoContext, &mut Extent)>,
) -> std::result::Result<RecordBatch, String> {
    let mut cols: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
    // Before the coordinate vectors are taken.
    let mut geo_cols = geo.map(|(ctx, extent)| {
        let pts: Vec<[f64; 3]> = (0..c.x.len()).map(|i| [c.x[i], c.y[i], c.z[i]]).collect();
        geoparquet::columns(ctx, &pts, extent)
    });
    let f64col = |v: &mut Vec<f64>| Arc::new(Float64Array::from(std::mem::take(v))) as ArrayRef;
    let f32col = |v: &mut Vec<f32>| Arc::new(Float32Array::from(std::mem::take(v))) as ArrayRef;
    let u16col = |v: &mut Vec<u16>| Arc::new(UInt16Array::from(std::mem::take(v))) as ArrayRef;
    for f in schema.fields() {
        cols.push(match f.name().as_str() {
            "x" => f64col(&mut c.x),
            "y" => f64col(&mut c.y),
            "z" => f64col(&mut c.z),
            "nx" => f32col(&mut c.nx),
            "ny" => f32col(&mut c.ny),
            "nz" => f32col(&mut c.nz),
            "intensity" => u16col(&mut c.intensity),
            "classification" => {
                Arc::new(UInt8Array::from(std::mem::take(&mut c.classification))) as ArrayRef
            }
            "red" => u16col(&mut c.red),
            "green" => u16col(&mut c.green),
            "blue" => u16col(&mut c.blue),
            geoparquet::GEOMETRY | geoparquet::BBOX => {
                let i = usize::from(f.name() == geoparquet::BBOX);
                match &mut geo_cols {
                    Some(g) => g[i].clone(),
                    None => return Err(format!("no column {}", f.name())),
                }
            }
            other => return Err(format!("no column {other}")),
        });
    }
    RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
}

/// Streams every point of `reader` into `out`, calling `progress` with the points read so
/// far after each chunk; GeoParquet when `geo` is given (the points are in input
/// coordinates, so its `normalize` should be `None`).
pub fn convert(
    reader: &mut PointReader,
    out: &Path,
    geo: Option<&GeoContext>,
    progress: &mut dyn FnMut(u64),
) -> Result<ConvertReport> {
    let schema = schema(reader, geo.is_some());
    let info = reader.info();
    let mut kv = vec![
        KeyValue::new(
            "patchdict.source".to_string(),
            info.path.display().to_string(),
        ),
        KeyValue::new(
            "patchdict.format".to_string(),
            info.format.name().to_string(),
        ),
    ];
    if let Some(crs) = &info.crs {
        kv.push(KeyValue::new("patchdict.crs".to_string(), crs.clone()));
    }
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_key_value_metadata(Some(kv))
        .set_created_by(format!("patchdict {}", env!("CARGO_PKG_VERSION")))
        .build();
    let pq_err = |e: String| Error::parquet(out, e);
    let file = AtomicFile::create(out)?;
    let mut writer = ArrowWriter::try_new(file.handle()?, schema.clone(), Some(props))
        .map_err(|e| pq_err(e.to_string()))?;
    let mut chunk = PointChunk::default();
    let mut written = 0u64;
    let mut extent = Extent::default();
    while reader.read_chunk(&mut chunk)? > 0 {
        written += chunk.len() as u64;
        let b = batch(&schema, &mut chunk, geo.map(|g| (g, &mut extent))).map_err(pq_err)?;
        writer.write(&b).map_err(|e| pq_err(e.to_string()))?;
        progress(reader.points_read());
    }
    if let Some(g) = geo {
        writer.append_key_value_metadata(KeyValue::new(
            geoparquet::GEO_KEY.to_string(),
            geoparquet::metadata(g, extent.bbox()),
        ));
    }
    let meta = writer.close().map_err(|e| pq_err(e.to_string()))?;
    file.commit()?;
    Ok(ConvertReport {
        points_read: reader.points_read(),
        points_written: written,
        dropped: reader.dropped(),
        outside: reader.outside(),
        row_groups: meta.num_row_groups(),
        copc: reader.copc_read(),
    })
}
