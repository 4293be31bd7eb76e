//! The units of work a distributed runner hands to its workers, and the hook through which
//! `run` hands them out. Everything crosses as JSON text (a plan, checked parameters, a
//! group's result), which any engine can ship: Dask, Ray, Spark or a process pool.
//!
//! The runner itself (`patchdict/dask.py`) lives in Python; the library decides what the
//! units are and how their results add up ([`patchdict::patches::run_on`]), so a
//! distributed run writes the bytes `patchdict run` writes.

use crate::convert::PyObserver;
use crate::errors::to_py;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use patchdict::dict::encode::{self, EncodePlan, ShardResult, Shards};
use patchdict::dict::omp::{Codes, Dictionary};
use patchdict::dict::train::{code_part, CodedPart, StepCoder};
use patchdict::error::Error;
use patchdict::params::threads_or_all;
use patchdict::patches::{self, GroupResult, Groups, Plan, ValidPatchParams};
use patchdict::tiles::{self, manifest::TileEntry, units};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Reads a JSON argument, naming it when it is not what the library wrote.
fn from_json<T: serde::de::DeserializeOwned>(what: &str, text: &str) -> patchdict::Result<T> {
    serde_json::from_str(text).map_err(|e| {
        Error::Usage(format!(
            "{what}: not the JSON the library wrote for it ({e}); pass the text the runner was given unchanged"
        ))
    })
}

fn to_json<T: serde::Serialize>(v: &T) -> patchdict::Result<String> {
    serde_json::to_string(v).map_err(|e| Error::Internal(format!("cannot write JSON: {e}")))
}

/// Runs a unit of work without the GIL, reporting to a fresh [`PyObserver`]; its warnings
/// are issued once the work returns, and the work's own error, if any, is raised before a
/// warning turned into an error is.
fn observed(
    py: Python<'_>,
    work: impl FnOnce(&PyObserver) -> patchdict::Result<String> + Send,
) -> PyResult<String> {
    let observer = PyObserver::default();
    let result = py.detach(|| work(&observer));
    let warned = observer.emit(py);
    let text = result.map_err(|e| to_py(py, &e))?;
    warned?;
    Ok(text)
}

/// Processes group `group` of a patch stage's `plan` and writes its shard into `out` (temp
/// file, fsync, rename), as `patchdict run` would: the patch stage's unit of work. `params`
/// and `plan` are the JSON texts `run`'s `patch_groups` hook receives. Returns the group's
/// result as JSON text, which the hook returns to `run` unchanged. Running a group twice,
/// or on any worker, writes the same bytes.
#[pyfunction]
#[pyo3(signature = (tiles, out, params, plan, group, *, threads=None))]
pub(crate) fn patches_group(
    py: Python<'_>,
    tiles: PathBuf,
    out: PathBuf,
    params: &str,
    plan: &str,
    group: usize,
    threads: Option<usize>,
) -> PyResult<String> {
    let threads = threads_or_all(threads);
    observed(py, |observer| {
        let params: ValidPatchParams = from_json("params", params)?;
        let plan: Plan = from_json("plan", plan)?;
        let r = patches::run_group(&tiles, &out, &params, &plan, group, threads, observer)?;
        to_json(&r)
    })
}

/// Bins input `input` of a tiling's `plan` into its part folder under `out` (the tile
/// stage's first unit of work, `patchdict::tiles::units::bin_input`), resuming the part's
/// own checkpoint after a kill. `plan` is the JSON text `run`'s `tile_units.bin` receives;
/// returns the part as JSON text, which the hook returns to `run` unchanged.
#[pyfunction]
#[pyo3(signature = (out, plan, input, *, threads=None))]
pub(crate) fn tile_bin(
    py: Python<'_>,
    out: PathBuf,
    plan: &str,
    input: usize,
    threads: Option<usize>,
) -> PyResult<String> {
    let threads = threads_or_all(threads);
    observed(py, |observer| {
        let plan: tiles::units::Plan = from_json("plan", plan)?;
        let part = tiles::units::bin_input(&out, &plan, input, threads, observer)?;
        to_json(&part)
    })
}

/// Assembles one tile (`tile`, the JSON text of one of the units `run`'s
/// `tile_units.assemble` receives) into `out/tiles/` from the parts' spill files: the tile
/// stage's second unit of work (`patchdict::tiles::units::assemble_tile`). Returns the
/// tile's manifest entry as JSON text.
#[pyfunction]
pub(crate) fn tile_assemble(
    py: Python<'_>,
    out: PathBuf,
    plan: &str,
    tile: &str,
) -> PyResult<String> {
    py.detach(|| {
        let plan: tiles::units::Plan = from_json("plan", plan)?;
        let unit: tiles::units::TileUnit = from_json("tile", tile)?;
        to_json(&tiles::units::assemble_tile(&out, &plan, &unit)?)
    })
    .map_err(|e| to_py(py, &e))
}

/// Codes output shard `shard` of an `encode`'s `plan` into `out` (temporary file, fsync,
/// rename): the encode stage's unit of work (`patchdict::dict::encode::encode_shard`).
/// `plan` is the JSON text `encode`'s `shards` runner receives; returns the shard's
/// result as JSON text, which the runner returns to `encode` unchanged. A shard coded
/// twice, on any worker, is the same file.
#[pyfunction]
#[pyo3(signature = (out, plan, shard, *, threads=None))]
pub(crate) fn encode_shard(
    py: Python<'_>,
    out: PathBuf,
    plan: &str,
    shard: usize,
    threads: Option<usize>,
) -> PyResult<String> {
    let threads = threads_or_all(threads);
    py.detach(|| {
        let plan: EncodePlan = from_json("plan", plan)?;
        to_json(&encode::encode_shard(&out, &plan, shard, threads)?)
    })
    .map_err(|e| to_py(py, &e))
}

/// The work folder `run(config, work=work)` will use (the argument, else the config's
/// `work`, else `patchdict-work`), read as `run` reads the config: what a runner checks
/// every worker can see before it starts.
#[pyfunction]
#[pyo3(signature = (config=None, work=None))]
pub(crate) fn _work_folder(
    py: Python<'_>,
    config: Option<PathBuf>,
    work: Option<PathBuf>,
) -> PyResult<String> {
    py.detach(|| patchdict::pipeline::load(config.as_deref(), work).map(|(_, _, w)| w))
        .map(|w| w.display().to_string())
        .map_err(|e| to_py(py, &e))
}

/// A runner passed to `run` (`patch_groups`, `train_steps`): a Python callable the library
/// calls for its units of work. An exception it raises (a worker's, e.g. an `InputError`
/// naming the file) is kept, so that `run` raises it as it was, not a copy.
pub(crate) struct PyHook {
    callable: Py<PyAny>,
    failed: Mutex<Option<PyErr>>,
}

impl PyHook {
    pub(crate) fn new(callable: Py<PyAny>) -> PyHook {
        PyHook {
            callable,
            failed: Mutex::new(None),
        }
    }

    /// The exception the callable raised, if it did.
    pub(crate) fn take_error(&self) -> Option<PyErr> {
        self.failed.lock().ok().and_then(|mut f| f.take())
    }

    /// Runs `f` with the GIL and the callable; its exception is kept and reported to the
    /// library as the runner `what` failing.
    fn call<T>(
        &self,
        what: &str,
        f: impl FnOnce(Python<'_>, &Py<PyAny>) -> PyResult<T>,
    ) -> patchdict::Result<T> {
        Python::attach(|py| {
            f(py, &self.callable).map_err(|e| {
                let msg = e.value(py).to_string();
                if let Ok(mut slot) = self.failed.lock() {
                    *slot = Some(e);
                }
                Error::Internal(format!("the {what} runner failed: {msg}"))
            })
        })
    }
}

/// As `patch_groups`: called with `(tiles, out, params, plan, groups)` (paths as `str`,
/// the parameters and the plan as JSON text, the group indices as a list), the callable
/// returns one [`patches_group`] result per group, in that order.
impl Groups for PyHook {
    fn run(
        &self,
        tiles: &Path,
        out: &Path,
        params: &ValidPatchParams,
        plan: &Plan,
        groups: &[usize],
    ) -> patchdict::Result<Vec<GroupResult>> {
        let (params, plan) = (to_json(params)?, to_json(plan)?);
        let texts = self.call("patch_groups", |py, callable| {
            let list = PyList::new(py, groups)?;
            let got = callable.call1(
                py,
                (
                    tiles.display().to_string(),
                    out.display().to_string(),
                    params,
                    plan,
                    list,
                ),
            )?;
            got.extract::<Vec<String>>(py)
        })?;
        texts
            .iter()
            .map(|t| from_json::<GroupResult>("a patch group's result", t))
            .collect()
    }
}

/// As `tile_units`: an object whose `bin(out, plan, inputs)` (the output folder as `str`,
/// the plan as JSON text, the input indices as a list) returns one [`tile_bin`] result per
/// input, and whose `assemble(out, plan, tiles)` (the tiles as a list of JSON texts)
/// returns one [`tile_assemble`] result per tile, each in the order given.
impl units::Units for PyHook {
    fn bin(
        &self,
        out: &Path,
        plan: &units::Plan,
        inputs: &[usize],
    ) -> patchdict::Result<Vec<units::InputPart>> {
        let plan = to_json(plan)?;
        let texts = self.call("tile_units.bin", |py, obj| {
            let list = PyList::new(py, inputs)?;
            obj.call_method1(py, "bin", (out.display().to_string(), plan, list))?
                .extract::<Vec<String>>(py)
        })?;
        texts
            .iter()
            .map(|t| from_json::<units::InputPart>("an input's binning result", t))
            .collect()
    }

    fn assemble(
        &self,
        out: &Path,
        plan: &units::Plan,
        tiles: &[units::TileUnit],
    ) -> patchdict::Result<Vec<TileEntry>> {
        let plan = to_json(plan)?;
        let units = tiles
            .iter()
            .map(to_json)
            .collect::<patchdict::Result<Vec<_>>>()?;
        let texts = self.call("tile_units.assemble", |py, obj| {
            let list = PyList::new(py, units)?;
            obj.call_method1(py, "assemble", (out.display().to_string(), plan, list))?
                .extract::<Vec<String>>(py)
        })?;
        texts
            .iter()
            .map(|t| from_json::<TileEntry>("a tile's assembly result", t))
            .collect()
    }
}

/// As `encode`'s `shards`: called with `(out, plan, shards)` (the output folder as `str`,
/// the plan as JSON text, the shard indices as a list), the callable returns one
/// [`encode_shard`] result per shard, in that order.
impl Shards for PyHook {
    fn run(
        &self,
        out: &Path,
        plan: &EncodePlan,
        shards: &[usize],
    ) -> patchdict::Result<Vec<ShardResult>> {
        let plan = to_json(plan)?;
        let texts = self.call("encode shards", |py, callable| {
            let list = PyList::new(py, shards)?;
            callable
                .call1(py, (out.display().to_string(), plan, list))?
                .extract::<Vec<String>>(py)
        })?;
        texts
            .iter()
            .map(|t| from_json::<ShardResult>("an encode shard's result", t))
            .collect()
    }
}

/// Codes `signals` (m × n float32, a part of a training mini-batch starting at a sub-batch
/// boundary) with `dictionary` (K × n float32) at `sparsity`, and sums each sub-batch's
/// statistics: the unit of work of a distributed training step
/// (`patchdict::dict::train::code_part`). Returns a dict of flat NumPy arrays, which a
/// `train_steps` runner returns to `run` unchanged: `atoms` (uint32, m·s), `values`
/// (float32, m·s), `nnz` (uint16, m), `residual2` (float64, m), `da` (float64, one K×K
/// block per sub-batch), `db` (float64, one K×n block per sub-batch).
#[pyfunction]
#[pyo3(signature = (dictionary, signals, sparsity, *, threads=None))]
pub(crate) fn train_code<'py>(
    py: Python<'py>,
    dictionary: PyReadonlyArray2<'py, f32>,
    signals: PyReadonlyArray2<'py, f32>,
    sparsity: usize,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let (k, n) = dictionary.as_array().dim();
    let (_, n2) = signals.as_array().dim();
    let bad = |what: &str| {
        to_py(
            py,
            &Error::Usage(format!(
                "train_code: {what}; pass the arrays the train_steps runner was given"
            )),
        )
    };
    if k == 0 || n == 0 || n2 != n || sparsity == 0 || sparsity > k.min(n) {
        return Err(bad(
            "the dictionary, signals and sparsity do not fit together",
        ));
    }
    let atoms = dictionary
        .as_slice()
        .map_err(|_| bad("the dictionary is not a C-contiguous, aligned array"))?;
    let f = signals
        .as_slice()
        .map_err(|_| bad("the signals are not a C-contiguous, aligned array"))?;
    let threads = threads_or_all(threads);
    let part = py
        .detach(|| {
            let dict = Dictionary::new(n, k, atoms.to_vec());
            // A pool of its own, as omp_encode: a forked worker has no global pool threads.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| Error::Internal(format!("cannot start {threads} threads: {e}")))?;
            Ok::<_, Error>(pool.install(|| code_part(&dict, f, sparsity)))
        })
        .map_err(|e| to_py(py, &e))?;
    let out = PyDict::new(py);
    out.set_item("atoms", PyArray1::from_vec(py, part.codes.atoms))?;
    out.set_item("values", PyArray1::from_vec(py, part.codes.values))?;
    out.set_item("nnz", PyArray1::from_vec(py, part.codes.nnz))?;
    out.set_item("residual2", PyArray1::from_vec(py, part.codes.residual2))?;
    out.set_item("da", PyArray1::from_vec(py, part.da))?;
    out.set_item("db", PyArray1::from_vec(py, part.db))?;
    Ok(out)
}

/// A flat array of a part's dict as a Vec.
fn field<T: numpy::Element + Copy>(d: &Bound<'_, PyAny>, key: &str) -> PyResult<Vec<T>> {
    let a = d.get_item(key)?;
    let a: PyReadonlyArray1<'_, T> = a.extract().map_err(|e| {
        pyo3::exceptions::PyTypeError::new_err(format!(
            "a train_steps part's {key:?} is not the array train_code returned: {e}"
        ))
    })?;
    Ok(a.as_array().iter().copied().collect())
}

/// As `train_steps`: called with `(dictionary, signals, sparsity)` (NumPy float32 arrays
/// K × n and m × n, an int), the callable returns the parts of the batch in order, each
/// what [`train_code`] returned for consecutive rows starting at a sub-batch boundary
/// (multiples of `TRAIN_SUB_BATCH` rows but for the last).
impl StepCoder for PyHook {
    fn code(
        &self,
        dict: &Dictionary,
        signals: &[f32],
        s: usize,
    ) -> patchdict::Result<Vec<CodedPart>> {
        let (k, n) = (dict.k, dict.n);
        let m = signals.len() / n;
        self.call("train_steps", |py, callable| {
            let d = PyArray1::from_slice(py, &dict.atoms).reshape([k, n])?;
            let x = PyArray1::from_slice(py, signals).reshape([m, n])?;
            let parts = callable.call1(py, (d, x, s))?;
            let mut out = Vec::new();
            for p in parts.bind(py).try_iter()? {
                let p = p?;
                let codes = Codes {
                    s,
                    atoms: field(&p, "atoms")?,
                    values: field(&p, "values")?,
                    nnz: field(&p, "nnz")?,
                    residual2: field(&p, "residual2")?,
                };
                out.push(CodedPart {
                    codes,
                    da: field(&p, "da")?,
                    db: field(&p, "db")?,
                });
            }
            Ok(out)
        })
    }
}
