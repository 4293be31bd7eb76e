//! What `train` leaves in MODEL_DIR: `dictionary.parquet`, `dictionary.npy`, `metrics.csv`
//! and `train.json`, each written under a temporary name and renamed into place.
//!
//! `dictionary.*` depend only on the training state, so identical runs (and resumed ones)
//! give identical bytes; wall-clock figures live only in `metrics.csv` and `train.json`.

use super::record::{Metric, Params, TrainSummary};
use crate::error::{Error, Location, Result};
use crate::io::AtomicFile;
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, RecordBatch, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Signals/s per step, measured by whichever process ran the step.
pub type Timings = BTreeMap<u64, f64>;

/// `train.json`: the stage manifest `run` reads.
#[derive(Debug, Serialize, Deserialize)]
pub struct TrainJson {
    /// Format version.
    pub version: u32,
    /// True once `dictionary.*` are written and final.
    pub complete: bool,
    /// The parameters (and inputs) that decide the result.
    pub params: Params,
    /// The outcome and timings, once complete.
    pub summary: Option<serde_json::Value>,
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let file = AtomicFile::create(path)?;
    let mut h = file.handle()?;
    h.write_all(bytes)
        .map_err(|e| Error::io(file.temp_path(), "cannot write", e))?;
    drop(h);
    file.commit()
}

/// Writes a small text file atomically.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    write_atomic(path, text.as_bytes())
}

/// Writes `train.json`.
pub fn write_train_json(
    dir: &Path,
    params: &Params,
    complete: bool,
    summary: Option<&TrainSummary>,
) -> Result<()> {
    let j = TrainJson {
        version: 1,
        complete,
        params: params.clone(),
        summary: summary.and_then(|s| serde_json::to_value(s).ok()),
    };
    let text = serde_json::to_vec_pretty(&j)
        .map_err(|e| Error::Internal(format!("cannot encode train.json: {e}")))?;
    write_atomic(&dir.join("train.json"), &crate::io::seal(&text)?)
}

/// Reads `train.json`.
pub fn read_train_json(dir: &Path) -> Result<TrainJson> {
    let path = dir.join("train.json");
    let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, "cannot read", e))?;
    let text = crate::io::unseal(&path, &bytes)?;
    serde_json::from_slice(&text).map_err(|e| {
        Error::malformed(
            &path,
            Location::Line(e.line() as u64),
            format!("not a patchdict train.json: {e}"),
        )
    })
}

/// The NumPy `.npy` (format 1.0) bytes of a K × n f32 C-order array.
pub fn npy_bytes(k: usize, n: usize, data: &[f32]) -> Vec<u8> {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({k}, {n}), }}");
    // Magic (6) + version (2) + header length (2) + header, padded with spaces to a
    // multiple of 64 and ended by a newline.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Reads a K × n f32 `.npy` written by [`npy_bytes`] (or NumPy), checking its header.
pub fn read_npy(path: &Path) -> Result<(usize, usize, Vec<f32>)> {
    let b = std::fs::read(path).map_err(|e| Error::io(path, "cannot read", e))?;
    let bad = |what: &str| Error::malformed(path, Location::File, what.to_string());
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy file"));
    }
    let (hl, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        _ => return Err(bad("unsupported .npy version")),
    };
    let header = b
        .get(start..start + hl)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad(".npy header is cut short"))?;
    if !header.contains("'<f4'") || header.contains("'fortran_order': True") {
        return Err(bad("expected a little-endian float32 C-order array"));
    }
    let shape = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .map(|s| s.trim().trim_start_matches('('))
        .ok_or_else(|| bad(".npy header has no shape"))?;
    let dims: Vec<usize> = shape
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad(".npy shape is not a list of sizes"))?;
    let [k, n] = dims[..] else {
        return Err(bad("expected a 2-D (atoms × dimension) array"));
    };
    let body = &b[start + hl..];
    if k.checked_mul(n).and_then(|e| e.checked_mul(4)) != Some(body.len()) {
        return Err(bad(&format!(
            ".npy holds {} bytes of data; shape ({k}, {n}) needs {}",
            body.len(),
            k.saturating_mul(n).saturating_mul(4)
        )));
    }
    let data = body
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok((k, n, data))
}

/// Writes `dictionary.npy` and `dictionary.parquet` from the f64 master atoms.
pub fn write_model(
    dir: &Path,
    params: &Params,
    d: &[f64],
    usage: &[u64],
    k: usize,
    n: usize,
    (grid, width): (Option<usize>, Option<f64>),
) -> Result<()> {
    let atoms: Vec<f32> = d.iter().map(|&v| v as f32).collect();
    write_atomic(&dir.join("dictionary.npy"), &npy_bytes(k, n, &atoms))?;
    let path = dir.join("dictionary.parquet");
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    let schema = Arc::new(Schema::new(vec![
        Field::new("atom", DataType::UInt32, false),
        Field::new(
            "coeffs",
            DataType::FixedSizeList(item.clone(), n as i32),
            false,
        ),
        Field::new("usage", DataType::UInt64, false),
    ]));
    let pq = |e: &dyn std::fmt::Display| Error::parquet(&path, e.to_string());
    let coeffs =
        FixedSizeListArray::try_new(item, n as i32, Arc::new(Float32Array::from(atoms)), None)
            .map_err(|e| pq(&e))?;
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from_iter_values(0..k as u32)),
        Arc::new(coeffs),
        Arc::new(UInt64Array::from(usage.to_vec())),
    ];
    let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|e| pq(&e))?;
    let mut kv = vec![
        KeyValue::new(
            "patchdict.version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        KeyValue::new(
            "patchdict.train".to_string(),
            serde_json::to_string(params).map_err(|e| pq(&e))?,
        ),
        KeyValue::new("patchdict.atoms".to_string(), k.to_string()),
        KeyValue::new("patchdict.dim".to_string(), n.to_string()),
        KeyValue::new(
            "patchdict.sparsity".to_string(),
            params.sparsity.to_string(),
        ),
    ];
    if let Some(g) = grid {
        kv.push(KeyValue::new("patchdict.grid".to_string(), g.to_string()));
        // W/R of the signals' basis: with G, what renders an atom as a surface.
        if let Some(w) = width {
            kv.push(KeyValue::new(
                "patchdict.rbf_width_r".to_string(),
                w.to_string(),
            ));
        }
    }
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_key_value_metadata(Some(kv))
        .set_created_by(format!("patchdict {}", env!("CARGO_PKG_VERSION")))
        .build();
    let file = AtomicFile::create(&path)?;
    let mut w = ArrowWriter::try_new(file.handle()?, schema, Some(props)).map_err(|e| pq(&e))?;
    w.write(&batch).map_err(|e| pq(&e))?;
    w.close().map_err(|e| pq(&e))?;
    file.commit()
}

fn fmt_f(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v:.6e}")
    }
}

const METRICS_HEADER: &str =
    "step,epoch,signals_seen,batch_rmse,heldout_rmse,heldout_surface_error,atoms_replaced,max_coherence,signals_per_s\n";

fn metric_rows(metrics: &[Metric], timings: &Timings) -> String {
    let mut s = String::new();
    for m in metrics {
        let t = timings
            .get(&m.step)
            .map(|v| format!("{v:.0}"))
            .unwrap_or_default();
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            m.step,
            m.epoch,
            m.seen,
            fmt_f(m.batch_rmse),
            fmt_f(m.heldout_rmse),
            fmt_f(m.heldout_surface_error),
            m.replaced,
            fmt_f(m.max_coherence),
            t
        ));
    }
    s
}

/// `metrics.csv`, rewritten whole once per process (from the checkpointed metrics, so rows
/// past the checkpoint a killed run wrote disappear) and appended to after that, so a long
/// run's checkpoints cost O(new rows), not O(steps).
pub struct MetricsLog {
    path: PathBuf,
    written: usize,
}

impl MetricsLog {
    /// Rewrites `metrics.csv` with every metric but the last (which may still change).
    pub fn open(dir: &Path, metrics: &[Metric], timings: &Timings) -> Result<MetricsLog> {
        let path = dir.join("metrics.csv");
        let upto = metrics.len().saturating_sub(1);
        let text = format!("{METRICS_HEADER}{}", metric_rows(&metrics[..upto], timings));
        write_atomic(&path, text.as_bytes())?;
        Ok(MetricsLog {
            path,
            written: upto,
        })
    }

    /// Appends the metrics not yet written, all but the last unless `all`.
    pub fn append(&mut self, metrics: &[Metric], timings: &Timings, all: bool) -> Result<()> {
        let upto = if all {
            metrics.len()
        } else {
            metrics.len().saturating_sub(1)
        };
        if upto <= self.written {
            return Ok(());
        }
        let text = metric_rows(&metrics[self.written..upto], timings);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(|e| Error::io(&self.path, "cannot open", e))?;
        f.write_all(text.as_bytes())
            .map_err(|e| Error::io(&self.path, "cannot write", e))?;
        self.written = upto;
        Ok(())
    }
}

/// Timings of steps up to `upto` from an existing `metrics.csv` (a resumed run keeps the
/// figures the earlier process measured). Unreadable rows are skipped: they are only
/// timings.
pub fn read_timings(dir: &Path, upto: u64) -> Timings {
    let mut t = Timings::new();
    let Ok(text) = std::fs::read_to_string(dir.join("metrics.csv")) else {
        return t;
    };
    let mut lines = text.lines();
    // Found by name: the column's place moved when metrics gained a column.
    let Some(col) = lines
        .next()
        .and_then(|h| h.split(',').position(|c| c == "signals_per_s"))
    else {
        return t;
    };
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if let (Some(step), Some(rate)) = (
            f.first().and_then(|v| v.parse::<u64>().ok()),
            f.get(col).and_then(|v| v.parse::<f64>().ok()),
        ) {
            if step <= upto {
                t.insert(step, rate);
            }
        }
    }
    t
}

/// The model folder's dictionary, from `dictionary.npy`.
pub fn read_dictionary(model: &Path) -> Result<(usize, usize, Vec<f32>, PathBuf)> {
    let path = model.join("dictionary.npy");
    let (k, n, d) = read_npy(&path)?;
    Ok((k, n, d, path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trips_and_is_aligned() {
        let data: Vec<f32> = (0..12).map(|v| v as f32 * 0.5).collect();
        let b = npy_bytes(3, 4, &data);
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0);
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("d.npy");
        std::fs::write(&p, &b).expect("write");
        let (k, n, back) = read_npy(&p).expect("read");
        assert_eq!((k, n), (3, 4));
        assert_eq!(back, data);
        std::fs::write(&p, &b[..b.len() - 1]).expect("write");
        assert!(read_npy(&p)
            .expect_err("short")
            .to_string()
            .contains("needs 48"));
    }
}
