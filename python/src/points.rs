//! `read_points`: a file's points as pyarrow RecordBatches, chunk by chunk, in bounded
//! memory (`patchdict::points::open_with`).
//!
//! Each chunk's columns move from the reader's vectors into Arrow buffers without a copy
//! and cross to pyarrow through the Arrow C data interface (arrow-pyarrow), again without
//! a copy. The columns and metadata are those of `patchdict convert`'s Parquet file.

use crate::errors::to_py;
use arrow_array::{ArrayRef, Float32Array, Float64Array, RecordBatch, UInt16Array, UInt8Array};
use arrow_pyarrow::ToPyArrow;
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use patchdict::error::Error;
use patchdict::points::{open_with, FileInfo, PointChunk, PointReader, ReadOptions};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// The columns a file's points have, in `convert`'s order, with its metadata.
fn schema_of(info: &FileInfo) -> SchemaRef {
    let a = info.attributes;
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
    let mut meta = HashMap::new();
    meta.insert(
        "patchdict.source".to_string(),
        info.path.display().to_string(),
    );
    meta.insert(
        "patchdict.format".to_string(),
        info.format.name().to_string(),
    );
    if let Some(crs) = &info.crs {
        meta.insert("patchdict.crs".to_string(), crs.clone());
    }
    Arc::new(Schema::new_with_metadata(fields, meta))
}

/// The chunk's columns as a batch of `schema`, moving each vector (the reader refills
/// fresh ones). A column the schema names but the chunk lacks is the reader breaking its
/// own contract, so an internal error naming the file.
fn batch(
    schema: &SchemaRef,
    c: &mut PointChunk,
    info: &FileInfo,
) -> patchdict::Result<RecordBatch> {
    let n = c.len();
    let missing = |name: &str| {
        Error::Internal(format!(
            "{}: the reader gave no {name} column for a chunk of {n} points, though the header announces it",
            info.path.display()
        ))
    };
    let f64col = |v: &mut Vec<f64>| Arc::new(Float64Array::from(std::mem::take(v))) as ArrayRef;
    let f32col = |v: &mut Vec<f32>| Arc::new(Float32Array::from(std::mem::take(v))) as ArrayRef;
    let u16col = |v: &mut Vec<u16>| Arc::new(UInt16Array::from(std::mem::take(v))) as ArrayRef;
    let mut cols = Vec::with_capacity(schema.fields().len());
    for f in schema.fields() {
        let name = f.name().as_str();
        let len = match name {
            "x" => c.x.len(),
            "y" => c.y.len(),
            "z" => c.z.len(),
            "nx" => c.nx.len(),
            "ny" => c.ny.len(),
            "nz" => c.nz.len(),
            "intensity" => c.intensity.len(),
            "classification" => c.classification.len(),
            "red" => c.red.len(),
            "green" => c.green.len(),
            "blue" => c.blue.len(),
            _ => return Err(missing(name)),
        };
        if len != n {
            return Err(missing(name));
        }
        cols.push(match name {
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
            _ => u16col(&mut c.blue),
        });
    }
    RecordBatch::try_new(schema.clone(), cols)
        .map_err(|e| Error::Internal(format!("{}: {e}", info.path.display())))
}

/// The reader and its chunk buffer, used by one `__next__` at a time.
struct Reading {
    reader: PointReader,
    chunk: PointChunk,
    /// The LAZ decoder is parallel (rayon): it runs on this pool, never on rayon's global
    /// one, whose threads a `fork()`ed worker (multiprocessing, Dask, Spark) would lack.
    pool: rayon::ThreadPool,
}

/// A file's points, one pyarrow.RecordBatch of at most `chunk_points` rows per iteration.
#[pyclass(module = "patchdict._native", name = "PointReader")]
pub(crate) struct PyPointReader {
    /// `None` once the file is read to its end or an error ended it.
    reading: Mutex<Option<Reading>>,
    info: FileInfo,
    schema: SchemaRef,
    /// points read, dropped (NaN/inf coordinates), outside the window, as of the last chunk.
    counts: Mutex<(u64, u64, u64)>,
}

#[pymethods]
impl PyPointReader {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let next = py.detach(|| -> patchdict::Result<Option<RecordBatch>> {
            let mut guard = self.reading.lock().unwrap_or_else(|p| p.into_inner());
            let Some(r) = guard.as_mut() else {
                return Ok(None);
            };
            let Reading {
                reader,
                chunk,
                pool,
            } = r;
            let got = pool.install(|| reader.read_chunk(chunk));
            *self.counts.lock().unwrap_or_else(|p| p.into_inner()) =
                (reader.points_read(), reader.dropped(), reader.outside());
            match got {
                Ok(0) => {
                    *guard = None;
                    Ok(None)
                }
                Ok(_) => batch(&self.schema, chunk, &self.info).map(Some),
                Err(e) => {
                    // A reader that failed is not resumable: the next call ends the loop.
                    *guard = None;
                    Err(e)
                }
            }
        });
        match next.map_err(|e| to_py(py, &e))? {
            Some(b) => Ok(Some(b.to_pyarrow(py)?)),
            None => Ok(None),
        }
    }

    /// The columns every batch has (x, y, z, then the attributes the file carries), with
    /// `patchdict.source`, `patchdict.format` and `patchdict.crs` in the metadata.
    #[getter]
    fn schema<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.schema.as_ref().to_pyarrow(py)
    }

    /// What the header says, as `info()` returns it.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::convert::to_dict(py, &self.info)
    }

    /// Points read from the file so far (dropped and outside ones included).
    #[getter]
    fn points_read(&self) -> u64 {
        self.counts.lock().unwrap_or_else(|p| p.into_inner()).0
    }

    /// Points left out so far for a NaN or infinite coordinate.
    #[getter]
    fn dropped(&self) -> u64 {
        self.counts.lock().unwrap_or_else(|p| p.into_inner()).1
    }

    /// Points left out so far for lying outside `bounds`.
    #[getter]
    fn outside(&self) -> u64 {
        self.counts.lock().unwrap_or_else(|p| p.into_inner()).2
    }
}

/// Opens a LAS, LAZ or PLY file for reading its points in chunks of at most
/// `chunk_points`, keeping only those in `bounds` when given.
#[pyfunction]
#[pyo3(signature = (path, *, chunk_points=1 << 19, bounds=None, threads=None))]
pub(crate) fn read_points(
    py: Python<'_>,
    path: PathBuf,
    chunk_points: usize,
    bounds: Option<&Bound<'_, PyAny>>,
    threads: Option<usize>,
) -> PyResult<PyPointReader> {
    if chunk_points == 0 {
        return Err(crate::errors::param(
            py,
            "chunk_points",
            "0",
            "an integer ≥ 1",
        ));
    }
    let window = match bounds {
        None => None,
        // The window's own syntax ("xmin,ymin,xmax,ymax[,zmin,zmax]"), or a sequence of
        // 4 or 6 numbers written in it.
        Some(b) => {
            let text = match b.extract::<String>() {
                Ok(s) => s,
                Err(_) => {
                    let v: Vec<f64> = b.extract().map_err(|_| {
                        PyValueError::new_err(
                            "bounds: expected \"xmin,ymin,xmax,ymax[,zmin,zmax]\" or 4 or 6 numbers",
                        )
                    })?;
                    v.iter()
                        .map(|x| x.to_string())
                        .collect::<Vec<_>>()
                        .join(",")
                }
            };
            Some(text.parse().map_err(|why: String| {
                crate::errors::param_serde(py, "bounds", &format!("{text:?}"), &why)
            })?)
        }
    };
    let threads = patchdict::params::threads_or_all(threads);
    let options = ReadOptions {
        chunk_points,
        window,
        ..Default::default()
    };
    let opened = py.detach(|| -> patchdict::Result<(PointReader, rayon::ThreadPool)> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| Error::Internal(format!("cannot start {threads} threads: {e}")))?;
        let reader = pool.install(|| open_with(&path, &options))?;
        Ok((reader, pool))
    });
    let (reader, pool) = opened.map_err(|e| to_py(py, &e))?;
    let info = reader.info().clone();
    let schema = schema_of(&info);
    Ok(PyPointReader {
        reading: Mutex::new(Some(Reading {
            reader,
            chunk: PointChunk::default(),
            pool,
        })),
        info,
        schema,
        counts: Mutex::new((0, 0, 0)),
    })
}
