//! `patchdict._native`: the Python extension module of the `patchdict` package.
//!
//! Thin wrappers over the library's public API: every stage (`run`, `tile`, `patches`,
//! `train`, `encode`, `report`), `info`, `read_points` (pyarrow RecordBatches through the
//! Arrow C data interface) and `omp_encode` (NumPy arrays). None depends on Dask: Ray or
//! Spark tasks call the same functions. Each releases the GIL while it works, and raises
//! the exception class of the library's error kind (`patchdict/errors.py`), with the
//! library's message, which names the file. The typed signatures and their documentation
//! are in `patchdict/_native.pyi`.

mod convert;
mod distributed;
mod errors;
mod omp;
mod points;
mod stages;

use pyo3::prelude::*;

#[pymodule]
#[pyo3(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // Rows of a training sub-batch: where a train_steps runner may cut a mini-batch.
    m.add("TRAIN_SUB_BATCH", patchdict::dict::train::SUB_BATCH)?;
    m.add_function(wrap_pyfunction!(stages::run, m)?)?;
    m.add_function(wrap_pyfunction!(stages::tile, m)?)?;
    m.add_function(wrap_pyfunction!(stages::patches, m)?)?;
    m.add_function(wrap_pyfunction!(stages::train, m)?)?;
    m.add_function(wrap_pyfunction!(stages::encode, m)?)?;
    m.add_function(wrap_pyfunction!(stages::report, m)?)?;
    m.add_function(wrap_pyfunction!(stages::info, m)?)?;
    m.add_function(wrap_pyfunction!(stages::_param_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(distributed::patches_group, m)?)?;
    m.add_function(wrap_pyfunction!(distributed::tile_bin, m)?)?;
    m.add_function(wrap_pyfunction!(distributed::tile_assemble, m)?)?;
    m.add_function(wrap_pyfunction!(distributed::encode_shard, m)?)?;
    m.add_function(wrap_pyfunction!(distributed::_work_folder, m)?)?;
    m.add_function(wrap_pyfunction!(distributed::train_code, m)?)?;
    m.add_function(wrap_pyfunction!(points::read_points, m)?)?;
    m.add_class::<points::PyPointReader>()?;
    m.add_function(wrap_pyfunction!(omp::omp_encode, m)?)?;
    Ok(())
}
