//! # granstep._core — the Python bridge to the cdsolver kernel
//!
//! A private native module, re-exported by `granstep` (as pydantic-core and
//! polars do). One Rust module per Python-facing concept, each with a
//! `register` function; this file only lists them.
//!
//! * [`scene`]: the low-level `Scene` API (build, step, read arrays, save, load).
//! * [`runs`]: deposits, collapses and resumptions as run directories.
//! * [`errors`]: kernel errors as Python exceptions, and the argument helpers.

mod errors;
mod runs;
mod scene;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    scene::register(m)?;
    runs::register(m)?;
    Ok(())
}
