//! The units of work a distributed runner hands to its workers, and the hook through which
//! `run` hands them out. Everything crosses as JSON text (a plan, checked parameters, a
//! group's result), which any engine can ship: Dask, Ray, Spark or a process pool.
//!
//! The runner itself (`patchdict/dask.py`) lives in Python; the library decides what the
//! units are and how their results add up ([`patchdict::patches::run_on`]), so a
//! distributed run writes the bytes `patchdict run` writes.

use crate::convert::PyObserver;
use crate::errors::to_py;
use patchdict::error::Error;
use patchdict::params::threads_or_all;
use patchdict::patches::{self, GroupResult, Groups, Plan, ValidPatchParams};
use pyo3::prelude::*;
use pyo3::types::PyList;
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
    let observer = PyObserver::default();
    let threads = threads_or_all(threads);
    let result = py.detach(|| {
        let params: ValidPatchParams = from_json("params", params)?;
        let plan: Plan = from_json("plan", plan)?;
        let r = patches::run_group(&tiles, &out, &params, &plan, group, threads, &observer)?;
        to_json(&r)
    });
    let warned = observer.emit(py);
    let text = result.map_err(|e| to_py(py, &e))?;
    warned?;
    Ok(text)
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

/// `patch_groups`, a Python callable, as the library's [`Groups`]: called with
/// `(tiles, out, params, plan, groups)` (paths as `str`, the parameters and the plan as JSON
/// text, the group indices as a list), it returns one [`patches_group`] result per group,
/// in that order. An exception it raises (a worker's, e.g. an `InputError` naming the
/// file) is kept, so that `run` raises it as it was, not a copy.
pub(crate) struct PyGroups {
    pub(crate) callable: Py<PyAny>,
    pub(crate) failed: Mutex<Option<PyErr>>,
}

impl PyGroups {
    pub(crate) fn new(callable: Py<PyAny>) -> PyGroups {
        PyGroups {
            callable,
            failed: Mutex::new(None),
        }
    }

    /// The exception the callable raised, if it did.
    pub(crate) fn take_error(&self) -> Option<PyErr> {
        self.failed.lock().ok().and_then(|mut f| f.take())
    }
}

impl Groups for PyGroups {
    fn run(
        &self,
        tiles: &Path,
        out: &Path,
        params: &ValidPatchParams,
        plan: &Plan,
        groups: &[usize],
    ) -> patchdict::Result<Vec<GroupResult>> {
        let (params, plan) = (to_json(params)?, to_json(plan)?);
        let texts: Result<Vec<String>, PyErr> = Python::attach(|py| {
            let list = PyList::new(py, groups)?;
            let got = self.callable.call1(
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
        });
        let texts = match texts {
            Ok(t) => t,
            Err(e) => {
                let msg = Python::attach(|py| e.value(py).to_string());
                if let Ok(mut f) = self.failed.lock() {
                    *f = Some(e);
                }
                return Err(Error::Internal(format!(
                    "the patch_groups runner failed: {msg}"
                )));
            }
        };
        texts
            .iter()
            .map(|t| from_json::<GroupResult>("a patch group's result", t))
            .collect()
    }
}
