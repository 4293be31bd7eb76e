//! The stages, each a thin wrapper over the library function the command line calls, with
//! the GIL released for the work. Parameters come as keyword arguments named as in a
//! `[[run]]` table; each returns the stage's summary (what `--json` prints) as a dict.

use crate::convert::{self, paths, to_dict, PyObserver};
use crate::distributed::PyHook;
use crate::errors::{self, to_py};
use patchdict::dict::encode::EncodeParams;
use patchdict::dict::train::TrainParams;
use patchdict::error::Error;
use patchdict::params::{threads_or_all, ByteSize};
use patchdict::patches::PatchParams;
use patchdict::pipeline;
use patchdict::report::ReportParams;
use patchdict::tiles::TileParams;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use serde::Serialize;
use std::path::PathBuf;

/// Hands the kept warnings to Python, then the stage's result: its summary as a dict, or
/// its error as the matching exception (which wins over a warning filter's error).
fn finish<'py, T: Serialize>(
    py: Python<'py>,
    observer: &PyObserver,
    result: patchdict::Result<T>,
) -> PyResult<Bound<'py, PyAny>> {
    let warned = observer.emit(py);
    let summary = result.map_err(|e| to_py(py, &e))?;
    warned?;
    to_dict(py, &summary)
}

/// Adds the required parameters given as named arguments to the keyword arguments.
fn with<'py>(
    py: Python<'py>,
    kwargs: Option<&Bound<'py, PyDict>>,
    required: &[(&str, &Bound<'py, PyAny>)],
) -> PyResult<Bound<'py, PyDict>> {
    let all = match kwargs {
        Some(k) => k.copy()?,
        None => PyDict::new(py),
    };
    for (k, v) in required {
        all.set_item(*k, v)?;
    }
    Ok(all)
}

/// A memory budget given as `"512MiB"` or a number of bytes.
fn budget(py: Python<'_>, v: Option<&Bound<'_, PyAny>>, default: ByteSize) -> PyResult<ByteSize> {
    match v {
        None => Ok(default),
        Some(v) => pythonize::depythonize::<ByteSize>(v).map_err(|e| {
            let value = v.repr().map(|r| r.to_string()).unwrap_or_default();
            errors::param_serde(py, "memory_budget", &value, &e.to_string())
        }),
    }
}

/// Runs every run of a `patchdict run` config: tile, patches, train, report, each
/// resuming and skipping by its own manifest (`patchdict run CONFIG --work DIR`). With
/// `tile_units` (an object with `bin` and `assemble` methods), `patch_groups` and
/// `train_steps` (callables), the stages' units of work are handed to them to run anywhere
/// (see `distributed.rs`; `patchdict.dask` passes ones that run them on a cluster).
#[pyfunction]
// A Python signature of keywords: each is one argument here.
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (config=None, *, work=None, from_stage="tile", force=false, tile_units=None, patch_groups=None, train_steps=None))]
pub(crate) fn run<'py>(
    py: Python<'py>,
    config: Option<PathBuf>,
    work: Option<PathBuf>,
    from_stage: &str,
    force: bool,
    tile_units: Option<Py<PyAny>>,
    patch_groups: Option<Py<PyAny>>,
    train_steps: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let from: pipeline::From = from_stage
        .parse()
        .map_err(|m: String| to_py(py, &Error::Usage(format!("from_stage: {m}"))))?;
    let observer = PyObserver::default();
    let units = tile_units.map(PyHook::new);
    let groups = patch_groups.map(PyHook::new);
    let steps = train_steps.map(PyHook::new);
    let result = py.detach(|| {
        // As `patchdict run` reads its config.
        let (cfg, base, work) = pipeline::load(config.as_deref(), work.clone())?;
        let hooks = pipeline::Hooks {
            tile_units: units
                .as_ref()
                .map(|u| u as &dyn patchdict::tiles::units::Units),
            patch_groups: groups
                .as_ref()
                .map(|g| g as &dyn patchdict::patches::Groups),
            train_steps: steps
                .as_ref()
                .map(|c| c as &dyn patchdict::dict::train::StepCoder),
        };
        pipeline::run_with(&cfg, &base, &work, from, force, &observer, hooks)
    });
    // A runner's own exception (a worker's error, as the worker raised it) wins over the
    // library's report that the runner failed.
    let raised = units
        .as_ref()
        .and_then(|u| u.take_error())
        .or_else(|| groups.as_ref().and_then(|g| g.take_error()))
        .or_else(|| steps.as_ref().and_then(|c| c.take_error()));
    if let Some(e) = raised {
        let _ = observer.emit(py);
        return Err(e);
    }
    finish(py, &observer, result)
}

/// Tiles LAS/LAZ/PLY files or folders into `out` (`patchdict tile`).
#[pyfunction]
#[pyo3(signature = (inputs, out, *, halo, force=false, **params))]
pub(crate) fn tile<'py>(
    py: Python<'py>,
    inputs: &Bound<'py, PyAny>,
    out: PathBuf,
    halo: &Bound<'py, PyAny>,
    force: bool,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let inputs = paths(inputs)?;
    let all = with(py, params, &[("halo", halo)])?;
    let p: TileParams = convert::params(py, "tile", Some(&all))?;
    let observer = PyObserver::default();
    let result = py.detach(|| {
        let p = p.check()?;
        patchdict::tiles::tile(&inputs, &out, &p, force, &observer)
    });
    finish(py, &observer, result)
}

/// Cuts the tiling in `tiles` into patches and their RBF signals in `out`
/// (`patchdict patches`).
#[pyfunction]
#[pyo3(signature = (tiles, out, *, radius, memory_budget=None, threads=None, **params))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn patches<'py>(
    py: Python<'py>,
    tiles: PathBuf,
    out: PathBuf,
    radius: &Bound<'py, PyAny>,
    memory_budget: Option<&Bound<'py, PyAny>>,
    threads: Option<usize>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let all = with(py, params, &[("radius", radius)])?;
    let p: PatchParams = convert::params(py, "patches", Some(&all))?;
    let budget = budget(
        py,
        memory_budget,
        patchdict::patches::params::DEFAULT_BUDGET,
    )?;
    let threads = threads_or_all(threads);
    let observer = PyObserver::default();
    let result = py.detach(|| {
        // `radius="auto"` is measured here, before any output is touched (as the CLI).
        let p = patchdict::patches::resolve(&tiles, &p, threads, &observer)?;
        patchdict::patches::run(&tiles, &out, &p, budget, threads, &observer)
    });
    finish(py, &observer, result)
}

/// Learns a dictionary from Parquet signal files or folders into the model folder `out`
/// (`patchdict train`).
#[pyfunction]
#[pyo3(signature = (inputs, out, *, atoms, sparsity, resume=false, **params))]
pub(crate) fn train<'py>(
    py: Python<'py>,
    inputs: &Bound<'py, PyAny>,
    out: PathBuf,
    atoms: &Bound<'py, PyAny>,
    sparsity: &Bound<'py, PyAny>,
    resume: bool,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let inputs = paths(inputs)?;
    let all = with(py, params, &[("atoms", atoms), ("sparsity", sparsity)])?;
    let p: TrainParams = convert::params(py, "train", Some(&all))?;
    let observer = PyObserver::default();
    let result = py.detach(|| {
        let p = p.check()?;
        patchdict::dict::train::train(&inputs, &out, &p, resume, &observer)
    });
    finish(py, &observer, result)
}

/// Sparse-codes every row of `inputs` with the dictionary of `model` into `out`
/// (`patchdict encode`). With `shards` (a callable), the output shards are handed to it
/// to code anywhere (see `distributed.rs`).
#[pyfunction]
#[pyo3(signature = (inputs, model, out, *, shards=None, **params))]
pub(crate) fn encode<'py>(
    py: Python<'py>,
    inputs: &Bound<'py, PyAny>,
    model: PathBuf,
    out: PathBuf,
    shards: Option<Py<PyAny>>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let inputs = paths(inputs)?;
    let p: EncodeParams = convert::params(py, "encode", params)?;
    let observer = PyObserver::default();
    let hook = shards.map(PyHook::new);
    let result = py.detach(|| {
        let p = p.check()?;
        let runner = hook
            .as_ref()
            .map(|h| h as &dyn patchdict::dict::encode::Shards);
        patchdict::dict::encode::encode_on(&inputs, &model, &out, &p, &observer, runner)
    });
    if let Some(e) = hook.as_ref().and_then(|h| h.take_error()) {
        let _ = observer.emit(py);
        return Err(e);
    }
    finish(py, &observer, result)
}

/// Draws the report of a model folder into `out` (default: the model folder)
/// (`patchdict report`).
#[pyfunction]
#[pyo3(signature = (model, out=None, **params))]
pub(crate) fn report<'py>(
    py: Python<'py>,
    model: PathBuf,
    out: Option<PathBuf>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let p: ReportParams = convert::params(py, "report", params)?;
    let observer = PyObserver::default();
    let result = py.detach(|| patchdict::report::report(&model, out.as_deref(), &p));
    finish(py, &observer, result)
}

/// What a LAS/LAZ/PLY file's header says (`patchdict info --json`, without `--verify`).
#[pyfunction]
pub(crate) fn info<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let observer = PyObserver::default();
    let result = py.detach(|| patchdict::points::open(&path).map(|r| r.info().clone()));
    finish(py, &observer, result)
}

/// Each parameter of a stage (`tile`, `patches`, `train`, `encode` or `report`) with its
/// default, as its parameter type declares them.
#[pyfunction]
pub(crate) fn _param_defaults<'py>(py: Python<'py>, stage: &str) -> PyResult<Bound<'py, PyAny>> {
    convert::stage_defaults(py, stage)?.ok_or_else(|| {
        pyo3::exceptions::PyValueError::new_err(format!(
            "{stage:?}: expected tile, patches, train, encode or report"
        ))
    })
}
