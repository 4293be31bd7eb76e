//! The writer of `patchdict encode`: the codes' schema, and the thread that writes coded
//! blocks into `part-NNNNN.parquet` shards, each committed atomically when complete.

use super::{pq, shard_name, Block};
use crate::error::Result;
use crate::io::AtomicFile;
use arrow_array::builder::{Float32Builder, ListBuilder, UInt16Builder};
use arrow_array::{ArrayRef, Float32Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

/// The codes' schema: `source`, `row`, `patch_id` (when the input has one), `atoms`,
/// `values`, `residual_norm`.
pub(super) fn schema(with_patch_id: bool) -> Arc<Schema> {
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

struct Open {
    name: String,
    file: AtomicFile,
    writer: ArrowWriter<File>,
    rows: u64,
}

/// The writer thread: appends each coded block to its shard's file, closing (committing)
/// a shard when the next begins; returns each shard's name and rows.
pub(super) fn write_shards(
    out: &Path,
    schema: Arc<Schema>,
    names: Arc<Vec<String>>,
    shard_rows: u64,
    first_shard: usize,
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
                let name = shard_name(first_shard + done.len());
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
            // Fault tests: a worker killed with a shard half written.
            crate::io::kill_once("encode");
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
