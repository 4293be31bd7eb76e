//! `omp_encode`: Batch-OMP over NumPy arrays (`patchdict::dict::omp::encode`, the coder of
//! `train` and `encode`), for callers that hold signals in memory.

use crate::errors::param;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2};
use patchdict::dict::omp::{self, Codes, Dictionary, MAX_ATOMS};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The most bytes the K×K Gram matrix may take, as `patchdict encode` allows.
const MAX_GRAM_BYTES: u64 = 4 << 30;

/// The C-contiguous f32 data of a 2-D array, or a `ParamError` naming it.
fn contiguous<'a>(
    py: Python<'_>,
    name: &str,
    a: &'a PyReadonlyArray2<'_, f32>,
) -> PyResult<&'a [f32]> {
    a.as_slice().map_err(|_| {
        param(
            py,
            name,
            "a strided or unaligned array",
            "a C-contiguous, aligned float32 array (numpy.require(a, numpy.float32, [\"C\", \"A\"]))",
        )
    })
}

/// Codes each row of `signals` (m × n, float32) with at most `sparsity` atoms of
/// `dictionary` (K × n, float32, unit-norm rows as `dictionary.npy` holds them).
#[pyfunction]
#[pyo3(signature = (dictionary, signals, sparsity, *, threads=None))]
pub(crate) fn omp_encode<'py>(
    py: Python<'py>,
    dictionary: PyReadonlyArray2<'py, f32>,
    signals: PyReadonlyArray2<'py, f32>,
    sparsity: usize,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let (k, n) = dictionary.as_array().dim();
    let (m, n2) = signals.as_array().dim();
    let shape = |r: usize, c: usize| format!("({r}, {c})");
    if k == 0 || n == 0 || k > MAX_ATOMS {
        return Err(param(
            py,
            "dictionary",
            &shape(k, n),
            &format!("a (K, n) array with 1 ≤ K ≤ {MAX_ATOMS} atoms and n ≥ 1"),
        ));
    }
    if (k as u64) * (k as u64) * 4 > MAX_GRAM_BYTES {
        return Err(param(
            py,
            "dictionary",
            &shape(k, n),
            "fewer atoms: the K×K Gram matrix would exceed 4 GiB",
        ));
    }
    if n2 != n {
        return Err(param(
            py,
            "signals",
            &shape(m, n2),
            &format!("an (m, {n}) array: rows as long as the dictionary's atoms"),
        ));
    }
    if sparsity == 0 || sparsity > k.min(n) {
        return Err(param(
            py,
            "sparsity",
            &sparsity.to_string(),
            &format!("an integer from 1 to min(atoms, dimension) = {}", k.min(n)),
        ));
    }
    let threads = patchdict::params::threads_or_all(threads);
    let atoms = contiguous(py, "dictionary", &dictionary)?;
    let f = contiguous(py, "signals", &signals)?;
    // The slices stay borrowed from the arrays while the GIL is released (no copy of the
    // signals). As with NumPy's own GIL-free loops, another Python thread writing these
    // arrays meanwhile would race; the read-only borrow stops Rust code, not Python.
    // Err: (key, value, expected) of a ParamError.
    let result = py.detach(|| -> Result<Codes, (&'static str, String, String)> {
        for (name, a) in [("dictionary", atoms), ("signals", f)] {
            if let Some(i) = a.iter().position(|v| !v.is_finite()) {
                return Err((
                    name,
                    format!("an array with a NaN or infinity in row {}", i / n),
                    "finite values".into(),
                ));
            }
        }
        let dict = Dictionary::new(n, k, atoms.to_vec());
        // A pool per call, not rayon's global one: a fork()ed worker process would have
        // the global pool's state but none of its threads. The codes are the same for any
        // thread count.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| {
                (
                    "threads",
                    threads.to_string(),
                    format!("threads that can start: {e}"),
                )
            })?;
        let mut codes = Codes::default();
        pool.install(|| omp::encode(&dict, f, sparsity, &mut codes));
        Ok(codes)
    });
    let codes = result.map_err(|(key, value, expected)| param(py, key, &value, &expected))?;
    // Fixed-width rows: unused slots hold atom -1 and value 0.
    let s = codes.s;
    let mut atom_rows = vec![-1i32; m * s];
    let mut value_rows = vec![0f32; m * s];
    for i in 0..m {
        let (a, v) = codes.get(i);
        for (j, (&a, &v)) in a.iter().zip(v).enumerate() {
            // Atom indices are below K ≤ MAX_ATOMS = 2^16, so they fit an i32.
            atom_rows[i * s + j] = a as i32;
            value_rows[i * s + j] = v;
        }
    }
    // As `patchdict encode`'s `residual_norm` column computes it.
    let residual: Vec<f32> = codes.residual2.iter().map(|&r| r.sqrt() as f32).collect();
    let nnz: Vec<i32> = codes.nnz.iter().map(|&c| i32::from(c)).collect();
    let out = PyDict::new(py);
    let reshape = |v: Vec<i32>| -> PyResult<Bound<'py, PyArray2<i32>>> {
        PyArray1::from_vec(py, v).reshape([m, s])
    };
    out.set_item("atoms", reshape(atom_rows)?)?;
    out.set_item(
        "values",
        PyArray1::from_vec(py, value_rows).reshape([m, s])?,
    )?;
    out.set_item("nnz", PyArray1::from_vec(py, nnz))?;
    out.set_item("residual_norm", PyArray1::from_vec(py, residual))?;
    Ok(out)
}
