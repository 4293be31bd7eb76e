//! Between Python values and the library's types: keyword arguments into a stage's
//! parameter type, summaries into dicts, paths, and the observer that forwards the
//! library's messages to Python.

use crate::errors;
use patchdict::params::keys_of;
use patchdict::progress::Observer;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Mutex;

/// `os.fspath(v)` for path-like values (so `pathlib.Path` works wherever a parameter is a
/// path), `v` itself otherwise.
fn fspath<'py>(v: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    if v.hasattr("__fspath__")? {
        v.py().import("os")?.call_method1("fspath", (v,))
    } else {
        Ok(v.clone())
    }
}

/// A stage's parameter type from keyword arguments, deserialised by the type's own serde
/// declaration, as a `[[run]]` table is (`pipeline::config`): each keyword must be one of
/// the type's keys (else `TypeError`, as Python says of an unknown keyword), and a value
/// the type refuses is a `ParamError` naming the key. `check()` then runs in the stage, as
/// it does for the command line.
pub(crate) fn params<T: DeserializeOwned + Serialize + Default>(
    py: Python<'_>,
    function: &str,
    kwargs: Option<&Bound<'_, PyDict>>,
) -> PyResult<T> {
    let keys = keys_of::<T>();
    let given = PyDict::new(py);
    if let Some(kwargs) = kwargs {
        for (k, v) in kwargs.iter() {
            let mut k: String = k.extract()?;
            // `lambda` is a Python keyword, so it is passed as `lambda_`, as Python names
            // do when they clash with one (`class_`).
            if let Some(bare) = k.strip_suffix('_') {
                if !keys.contains(&k) && keys.iter().any(|x| x == bare) {
                    k = bare.to_string();
                }
            }
            if !keys.contains(&k) {
                return Err(PyTypeError::new_err(format!(
                    "{function}() got an unexpected keyword argument '{k}' (its parameters: {})",
                    keys.join(", ")
                )));
            }
            given.set_item(&k, fspath(&v)?)?;
        }
    }
    pythonize::depythonize::<T>(given.as_any()).map_err(|e| {
        // serde does not say which member failed: find it by trying each alone.
        for (k, v) in given.iter() {
            let one = PyDict::new(py);
            if one.set_item(&k, &v).is_err() {
                continue;
            }
            if pythonize::depythonize::<T>(one.as_any()).is_err() {
                let key = k.to_string();
                let value = v.repr().map(|r| r.to_string()).unwrap_or_default();
                return errors::param_serde(py, &key, &value, &e.to_string());
            }
        }
        PyValueError::new_err(format!("{function}(): {e}"))
    })
}

/// Each parameter of a stage's type with its default, as a dict (its keys are the names
/// the keyword arguments may use): for `_param_defaults`, and so for the check that the
/// `.pyi` stubs list exactly these with the same defaults.
pub(crate) fn stage_defaults<'py>(
    py: Python<'py>,
    stage: &str,
) -> PyResult<Option<Bound<'py, PyAny>>> {
    use patchdict::dict::encode::EncodeParams;
    use patchdict::dict::train::TrainParams;
    use patchdict::patches::PatchParams;
    use patchdict::report::ReportParams;
    use patchdict::tiles::TileParams;
    Ok(Some(match stage {
        "tile" => to_dict(py, &TileParams::default())?,
        "patches" => to_dict(py, &PatchParams::default())?,
        "train" => to_dict(py, &TrainParams::default())?,
        "encode" => to_dict(py, &EncodeParams::default())?,
        "report" => to_dict(py, &ReportParams::default())?,
        _ => return Ok(None),
    }))
}

/// A summary (any `Serialize` value) as Python objects: dicts, lists, numbers, strings.
/// Through pythonize rather than JSON so that NaN (an encode of inputs without a basis
/// has a NaN surface error) stays a float.
pub(crate) fn to_dict<'py, T: Serialize>(
    py: Python<'py>,
    value: &T,
) -> PyResult<Bound<'py, PyAny>> {
    pythonize::pythonize(py, value).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// One path or a sequence of them (a bare `str` is one path, not a sequence of
/// one-letter paths).
pub(crate) fn paths(v: &Bound<'_, PyAny>) -> PyResult<Vec<PathBuf>> {
    if v.is_instance_of::<PyString>() || v.hasattr("__fspath__")? {
        return Ok(vec![v.extract()?]);
    }
    let mut out = Vec::new();
    for item in v.try_iter()? {
        out.push(item?.extract::<PathBuf>()?);
    }
    Ok(out)
}

/// What a stage reports while it runs with the GIL released: `info` lines go to the
/// `patchdict` logger at once (a `run` takes minutes; its stage lines are how a caller sees
/// where it is), taking the GIL for each (a handful of lines per stage); warnings are kept
/// and given to `warnings.warn` on the calling thread afterwards, where
/// `warnings.catch_warnings` and pytest see them. Progress counts are not forwarded.
#[derive(Default)]
pub(crate) struct PyObserver {
    warnings: Mutex<Vec<String>>,
}

impl Observer for PyObserver {
    fn info(&self, message: &str) {
        Python::attach(|py| {
            let log = || -> PyResult<()> {
                py.import("logging")?
                    .call_method1("getLogger", ("patchdict",))?
                    .call_method1("info", (message,))?;
                Ok(())
            };
            // A failing log handler must not fail the stage (the work goes on either
            // way); Python reports it as it reports any exception nobody can catch.
            if let Err(e) = log() {
                e.write_unraisable(py, None);
            }
        });
    }

    fn warn(&self, message: &str) {
        self.warnings
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(message.to_string());
    }
}

impl PyObserver {
    /// Gives every kept warning to `warnings.warn` as a `patchdict.PatchdictWarning`.
    /// An error here is one the caller asked for (a filter that turns warnings into
    /// errors), so it is returned.
    pub(crate) fn emit(&self, py: Python<'_>) -> PyResult<()> {
        let kept = std::mem::take(&mut *self.warnings.lock().unwrap_or_else(|p| p.into_inner()));
        if kept.is_empty() {
            return Ok(());
        }
        let category = py.import("patchdict.errors")?.getattr("PatchdictWarning")?;
        let warn = py.import("warnings")?.getattr("warn")?;
        for w in kept {
            // stacklevel 1 is the innermost Python frame, which (a native function having
            // none) is the caller's line that called into patchdict.
            warn.call1((w, &category, 1))?;
        }
        Ok(())
    }
}
