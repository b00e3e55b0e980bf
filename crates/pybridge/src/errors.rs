//! Errors at the boundary: the kernel's [`CdError`] mapped to Python
//! exceptions, and the argument helpers that turn whatever Python passes
//! into checked Rust values.
//!
//! Mapping: every error about what the user gave (a parameter, an index, a
//! configuration, a checkpoint file's content) is a `ValueError` carrying the
//! kernel's message, which names the field and the value; an I/O failure
//! (and a run file that cannot be written or read) is an `OSError`, of the
//! subclass its OS error number picks (`FileNotFoundError`, ...); a state
//! that went non-finite, or a scenario that missed its goal, is a
//! `RuntimeError`; a run interrupted by Ctrl-C is a `KeyboardInterrupt`.
//!
//! Why own argument helpers rather than typed pyo3 arguments: since pyo3
//! 0.27 an extraction error names the argument only in a `__notes__` entry,
//! not in the message, and an out-of-range integer raises `OverflowError`.
//! The helpers below name the argument in the message, raise `TypeError`
//! for a wrong type and `ValueError` for a wrong value, always.

use std::path::PathBuf;

use cdsolver::CdError;
use pyo3::exceptions::{
    PyKeyboardInterrupt, PyOSError, PyOverflowError, PyRuntimeError, PyTypeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyString};

/// The Python exception for a kernel error.
pub fn kernel_error(e: CdError) -> PyErr {
    let msg = e.to_string();
    match e {
        // With the OS error number Python picks the subclass
        // (FileNotFoundError, PermissionError, ...), as for its own calls.
        CdError::Io {
            path,
            reason,
            errno: Some(errno),
        } => PyOSError::new_err((errno, without_errno_suffix(&reason, errno), path)),
        CdError::Io { .. } | CdError::Record(_) => PyOSError::new_err(msg),
        CdError::Interrupted { .. } => PyKeyboardInterrupt::new_err(msg),
        // The same errors the binary exits 2 for.
        e if e.is_bad_input() => PyValueError::new_err(msg),
        // A non-finite state, a scenario that missed its goal (is_bad_input's
        // exhaustive match decides for a new variant).
        _ => PyRuntimeError::new_err(msg),
    }
}

/// `.or_raise()` on a kernel result: the error becomes its Python exception.
pub trait OrRaise<T> {
    fn or_raise(self) -> PyResult<T>;
}

impl<T> OrRaise<T> for cdsolver::Result<T> {
    fn or_raise(self) -> PyResult<T> {
        self.map_err(kernel_error)
    }
}

/// An OS error on `path` with its errno, so that Python picks the subclass
/// (`FileNotFoundError`, `PermissionError`, ...) and sets `filename`.
pub fn os_error(path: &std::path::Path, e: &std::io::Error) -> PyErr {
    let path = path.display().to_string();
    match e.raw_os_error() {
        Some(errno) => {
            PyOSError::new_err((errno, without_errno_suffix(&e.to_string(), errno), path))
        }
        None => PyOSError::new_err(format!("{path}: {e}")),
    }
}

/// io::Error's Display appends " (os error N)"; Python shows the errno itself.
fn without_errno_suffix(text: &str, errno: i32) -> String {
    text.replace(&format!(" (os error {errno})"), "")
}

/// `ValueError` in the kernel's wording: ``invalid value for `field`: value (expected)``.
pub fn invalid(field: &str, value: impl std::fmt::Display, expected: &str) -> PyErr {
    PyValueError::new_err(format!("invalid value for `{field}`: {value} ({expected})"))
}

/// `TypeError` naming the argument, what it must be and what it was.
pub fn wrong_type(field: &str, expected: &str, obj: &Bound<'_, PyAny>) -> PyErr {
    let got = obj
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into());
    PyTypeError::new_err(format!("argument `{field}` must be {expected}, not {got}"))
}

/// A real number (int, float or numpy scalar), finite.
pub fn real(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<f64> {
    if obj.is_instance_of::<PyString>() || obj.is_instance_of::<PyBytes>() {
        return Err(wrong_type(field, "a real number", obj));
    }
    let py = obj.py();
    let value = match obj.extract::<f64>() {
        Ok(v) => v,
        // An int too large for a float is a value out of range, not a type error.
        Err(e) if e.is_instance_of::<PyOverflowError>(py) => {
            return Err(invalid(field, short_repr(obj), "a finite number"))
        }
        Err(_) => return Err(wrong_type(field, "a real number", obj)),
    };
    if !value.is_finite() {
        return Err(invalid(field, value, "a finite number"));
    }
    Ok(value)
}

/// Two real numbers from any iterable of length 2 (tuple, list, array).
pub fn real_pair(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<[f64; 2]> {
    let expected = "a pair of real numbers";
    if obj.is_instance_of::<PyString>() || obj.is_instance_of::<PyBytes>() {
        return Err(wrong_type(field, expected, obj));
    }
    let items: Vec<Bound<'_, PyAny>> = match obj.try_iter() {
        Ok(it) => it
            .collect::<PyResult<_>>()
            .map_err(|_| wrong_type(field, expected, obj))?,
        Err(_) => return Err(wrong_type(field, expected, obj)),
    };
    if items.len() != 2 {
        return Err(invalid(
            field,
            format!("{} components", items.len()),
            "exactly 2 components",
        ));
    }
    Ok([
        real(&items[0], &format!("{field}[0]"))?,
        real(&items[1], &format!("{field}[1]"))?,
    ])
}

/// An integer (int or numpy integer, not bool, not float) in `[lo, hi]`.
pub fn integer(obj: &Bound<'_, PyAny>, field: &str, lo: i128, hi: i128) -> PyResult<i128> {
    let expected = "an integer";
    if obj.is_instance_of::<PyBool>() {
        return Err(wrong_type(field, expected, obj));
    }
    let py = obj.py();
    let value = match obj.extract::<i128>() {
        Ok(v) => v,
        Err(e) if e.is_instance_of::<PyOverflowError>(py) => {
            return Err(invalid(field, short_repr(obj), &range_text(lo, hi)))
        }
        Err(_) => return Err(wrong_type(field, expected, obj)),
    };
    if value < lo || value > hi {
        return Err(invalid(field, value, &range_text(lo, hi)));
    }
    Ok(value)
}

/// The value's repr, shortened: a huge int would flood the message.
fn short_repr(obj: &Bound<'_, PyAny>) -> String {
    let r = obj
        .repr()
        .map(|r| r.to_string())
        .unwrap_or_else(|_| "?".into());
    if r.chars().count() > 40 {
        let head: String = r.chars().take(12).collect();
        format!("{head}... ({} digits)", r.chars().count())
    } else {
        r
    }
}

fn range_text(lo: i128, hi: i128) -> String {
    // A value past 2^64 - 1 is >= lo too: the bound it broke is said.
    if hi == u64::MAX as i128 || hi == usize::MAX as i128 {
        format!("an integer from {lo} to 2^64 - 1")
    } else {
        format!("an integer in [{lo}, {hi}]")
    }
}

/// A disk or wall index: an integer >= 0 (negative indices are refused,
/// not counted from the end).
pub fn index(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<usize> {
    integer(obj, field, 0, usize::MAX as i128).map(|v| v as usize)
}

/// A boolean (Python bool or numpy bool).
pub fn flag(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<bool> {
    obj.extract::<bool>()
        .map_err(|_| wrong_type(field, "a bool", obj))
}

/// One of `choices`, by name; returns its position.
pub fn choice(obj: &Bound<'_, PyAny>, field: &str, choices: &[&str]) -> PyResult<usize> {
    let list = choices
        .iter()
        .map(|c| format!("\"{c}\""))
        .collect::<Vec<_>>()
        .join(", ");
    let expected = format!("one of {list}");
    let s: String = obj
        .extract()
        .map_err(|_| wrong_type(field, "a string", obj))?;
    choices
        .iter()
        .position(|c| *c == s)
        .ok_or_else(|| invalid(field, format!("\"{s}\""), &expected))
}

/// A file path (str or os.PathLike).
pub fn path(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<PathBuf> {
    obj.extract::<PathBuf>()
        .map_err(|_| wrong_type(field, "a str or os.PathLike path", obj))
}
