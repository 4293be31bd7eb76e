//! `patchdict::Error` as Python exceptions.
//!
//! The classes live in `patchdict/errors.py` (one place for the hierarchy, its docstrings
//! and the `OSError`/`ValueError` bases, which a Rust-made exception type cannot combine).
//! Here each error becomes `errors._from_native(kind, message, attrs)`: `kind` is the Rust
//! variant's name, `message` its `Display` (which names the file), `attrs` the values the
//! variant carries. A `Stage` error (`patchdict run`'s "in run …, stage …") is raised as
//! the class of the stage's own error, with `run` and `stage` set and the whole message.

use patchdict::error::{Error, Location};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyList};

/// `patchdict.errors._from_native`, looked up once.
fn factory(py: Python<'_>) -> PyResult<&Bound<'_, PyAny>> {
    static FACTORY: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    FACTORY
        .get_or_try_init(py, || {
            Ok::<_, PyErr>(
                py.import("patchdict.errors")?
                    .getattr("_from_native")?
                    .unbind(),
            )
        })
        .map(|f| f.bind(py))
}

/// The innermost error of a chain of `Stage` wrappers, and the run and stage named by the
/// outermost one (the pipeline wraps once, but nothing stops a caller from wrapping again).
fn innermost(e: &Error) -> (&Error, Option<(&str, &str)>) {
    let mut at = None;
    let mut cur = e;
    while let Error::Stage { run, stage, source } = cur {
        at.get_or_insert((run.as_str(), *stage));
        cur = source;
    }
    (cur, at)
}

/// The variant's name and the values it carries.
fn describe<'py>(py: Python<'py>, e: &Error) -> PyResult<(&'static str, Bound<'py, PyDict>)> {
    let attrs = PyDict::new(py);
    let kind = match e {
        Error::Io { path, what, source } => {
            attrs.set_item("path", path)?;
            attrs.set_item("what", *what)?;
            attrs.set_item("errno", source.raw_os_error())?;
            attrs.set_item("strerror", source.to_string())?;
            "Io"
        }
        Error::Malformed { path, at, .. } => {
            attrs.set_item("path", path)?;
            match at {
                Location::File => {}
                Location::Byte(b) => attrs.set_item("byte", *b)?,
                Location::Line(l) => attrs.set_item("line", *l)?,
                Location::Record { what, index } => {
                    attrs.set_item("record", (*what, *index))?;
                }
            }
            "Malformed"
        }
        Error::Truncated {
            path,
            what,
            read,
            expected,
            ..
        } => {
            attrs.set_item("path", path)?;
            attrs.set_item("counted", *what)?;
            attrs.set_item("read", *read)?;
            attrs.set_item("expected", *expected)?;
            "Truncated"
        }
        Error::Las { path, .. } => {
            attrs.set_item("path", path)?;
            "Las"
        }
        Error::Parquet { path, .. } => {
            attrs.set_item("path", path)?;
            "Parquet"
        }
        Error::Busy { path, lock } => {
            attrs.set_item("path", path)?;
            attrs.set_item("lock", lock)?;
            "Busy"
        }
        Error::Param(p) => {
            attrs.set_item("key", p.key)?;
            attrs.set_item("value", &p.value)?;
            attrs.set_item("expected", &p.expected)?;
            "Param"
        }
        Error::Mismatch {
            path,
            what,
            differences,
        } => {
            attrs.set_item("path", path)?;
            attrs.set_item("what", *what)?;
            let list = PyList::empty(py);
            for d in differences {
                list.append((d.key.as_str(), d.recorded.as_str(), d.now.as_str()))?;
            }
            attrs.set_item("differences", list)?;
            "Mismatch"
        }
        Error::Usage(_) => "Usage",
        Error::Internal(_) => "Internal",
        // `innermost` has unwrapped every `Stage`; this arm keeps the match total.
        Error::Stage { .. } => "Stage",
        // `Error` is `#[non_exhaustive]`: a variant added later is still a PatchdictError
        // with its message, until it gets a class of its own.
        _ => "Other",
    };
    Ok((kind, attrs))
}

/// The Python exception for `e`: its class from the (innermost) variant, its message the
/// whole `Display`.
pub(crate) fn to_py(py: Python<'_>, e: &Error) -> PyErr {
    let build = || -> PyResult<PyErr> {
        let (inner, at) = innermost(e);
        let (kind, attrs) = describe(py, inner)?;
        if let Some((run, stage)) = at {
            attrs.set_item("run", run)?;
            attrs.set_item("stage", stage)?;
        }
        attrs.set_item("input_error", e.is_input_error())?;
        let exc = factory(py)?.call1((kind, e.to_string(), attrs))?;
        Ok(PyErr::from_value(exc))
    };
    // Building the exception can only fail if `patchdict.errors` cannot be imported (a
    // broken install); the message must still reach the caller.
    build().unwrap_or_else(|why| {
        PyRuntimeError::new_err(format!("{e} (and patchdict.errors failed: {why})"))
    })
}

/// A Python `ParamError` for a value the library refuses before `check()` sees it: a
/// keyword argument of the wrong type or an unknown enum name (`message`: serde's words,
/// as a config's `key = value: message`), or an array `omp_encode` cannot code.
pub(crate) fn param(py: Python<'_>, key: &str, value: &str, expected: &str) -> PyErr {
    raise_param(
        py,
        key,
        value,
        expected,
        format!("{key} = {value}: expected {expected}"),
    )
}

/// [`param`] for a deserialiser's message, which says what it expected in its own words.
pub(crate) fn param_serde(py: Python<'_>, key: &str, value: &str, why: &str) -> PyErr {
    raise_param(py, key, value, why, format!("{key} = {value}: {why}"))
}

fn raise_param(py: Python<'_>, key: &str, value: &str, expected: &str, message: String) -> PyErr {
    let build = || -> PyResult<PyErr> {
        let attrs = PyDict::new(py);
        attrs.set_item("key", key)?;
        attrs.set_item("value", value)?;
        attrs.set_item("expected", expected)?;
        attrs.set_item("input_error", true)?;
        let exc = factory(py)?.call1(("Param", &message, attrs))?;
        Ok(PyErr::from_value(exc))
    };
    build().unwrap_or_else(|why| {
        PyRuntimeError::new_err(format!("{message} (and patchdict.errors failed: {why})"))
    })
}
