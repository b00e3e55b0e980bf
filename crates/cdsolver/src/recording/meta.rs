//! `run.json`: the run's metadata (what was run, with which parameters, and
//! how far it got), a JSON object whose keys the caller decides; the expected
//! keys are listed in `docs/run-format.md`.

use std::io::{BufReader, Write};
use std::path::Path;

use serde_json::Value;

use super::atomic::write_atomic_with;
use super::{RecordError, META_FILE};

/// Writes `dir/run.json` atomically, pretty-printed with a final newline.
///
/// # Errors
/// [`RecordError::NotAnObject`] if `meta` is not a JSON object (nothing is
/// written then); I/O errors naming the file.
pub fn write_meta(dir: &Path, meta: &Value) -> Result<(), RecordError> {
    let path = dir.join(META_FILE);
    if !meta.is_object() {
        return Err(RecordError::NotAnObject {
            path,
            found: json_kind(meta),
        });
    }
    let mut text = serde_json::to_vec_pretty(meta).map_err(|source| RecordError::Json {
        path: path.clone(),
        source,
    })?;
    text.push(b'\n');
    write_atomic_with(&path, |file| {
        file.write_all(&text).map_err(|e| RecordError::io(&path, e))
    })
}

/// Reads `dir/run.json`.
///
/// # Errors
/// [`RecordError::Io`] if it is absent, [`RecordError::Json`] if it is not
/// valid JSON, [`RecordError::NotAnObject`] if it is not a JSON object.
pub fn read_meta(dir: &Path) -> Result<Value, RecordError> {
    let path = dir.join(META_FILE);
    let file = std::fs::File::open(&path).map_err(|e| RecordError::io(&path, e))?;
    let meta: Value =
        serde_json::from_reader(BufReader::new(file)).map_err(|source| RecordError::Json {
            path: path.clone(),
            source,
        })?;
    if !meta.is_object() {
        return Err(RecordError::NotAnObject {
            path,
            found: json_kind(&meta),
        });
    }
    Ok(meta)
}

/// The JSON kind of a value, for error messages.
fn json_kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}
