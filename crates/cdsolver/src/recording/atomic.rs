//! Crash-safe file replacement: a file of the run directory is either its old
//! version or its complete new one, never a torn mix.
//!
//! The new content goes to `<name>.tmp-<pid>` beside the target, is fsynced,
//! renamed over the target (atomic on POSIX file systems, including NFS and
//! Lustre for a rename within one directory), and the directory is fsynced so
//! that the rename itself survives a power cut. A process killed mid-write
//! leaves only a temp file, which [`remove_stale_temps`] clears on resume.

use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io;
use std::path::{Path, PathBuf};

use super::RecordError;

/// The suffix that marks a temp file, followed by the writer's process id.
const TEMP_MARK: &str = ".tmp-";

/// Writes `path` atomically: `write` fills a fresh temp file in the same
/// directory, which is then fsynced and renamed over `path`, and the
/// directory is fsynced.
///
/// # Arguments
/// * `path` – the final file; its directory must exist.
/// * `write` – fills the temp file; it need not flush or sync it.
///
/// # Returns
/// `Ok(())` once the new content is durable under `path`. On any error the
/// temp file is removed and `path` is left as it was.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<(), RecordError>
where
    F: FnOnce(&mut File) -> io::Result<()>,
{
    write_atomic_with(path, |file| {
        write(file).map_err(|e| RecordError::io(path, e))
    })
}

/// As [`write_atomic`], for a writer whose errors are already
/// [`RecordError`]s (the Parquet writers of this module).
pub(crate) fn write_atomic_with<F>(path: &Path, write: F) -> Result<(), RecordError>
where
    F: FnOnce(&mut File) -> Result<(), RecordError>,
{
    let tmp = temp_path(path)?;
    let result = (|| {
        let mut file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&tmp)
            // The caller named the target, not the temp file beside it.
            .map_err(|e| RecordError::io(path, e))?;
        write(&mut file)?;
        file.sync_all().map_err(|e| RecordError::io(path, e))?;
        drop(file);
        fs::rename(&tmp, path).map_err(|e| RecordError::io(path, e))?;
        sync_dir(parent_dir(path))
    })();
    if result.is_err() {
        // Best effort: the temp file may not exist, and the original error is
        // the one worth reporting.
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Removes the temp files (`<name>.tmp-<pid>`) that interrupted writers left in
/// `dir`, except those of the current process (which may belong to a write in
/// progress on another thread). Only a run file's temporaries go: `<name>`
/// is run.json, grains.parquet, steps.parquet, checkpoint.bin or a frame
/// part (optionally behind a dot); a user's `data.tmp-1` in the directory
/// is not the kernel's to delete.
///
/// Call it when resuming a run, with no other process writing to `dir`.
///
/// # Returns
/// The number of files removed. A missing `dir` removes nothing.
pub fn remove_stale_temps(dir: &Path) -> Result<usize, RecordError> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(RecordError::io(dir, e)),
    };
    let own_pid = std::process::id();
    let mut removed = 0;
    for entry in entries {
        let entry = entry.map_err(|e| RecordError::io(dir, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        match temp_pid(&name) {
            Some(pid) if pid != own_pid && is_run_file_temp(&name) => {}
            _ => continue,
        }
        let is_file = entry
            .file_type()
            .map_err(|e| RecordError::io(entry.path(), e))?
            .is_file();
        if is_file {
            fs::remove_file(entry.path()).map_err(|e| RecordError::io(entry.path(), e))?;
            removed += 1;
        }
    }
    if removed > 0 {
        sync_dir(dir)?;
    }
    Ok(removed)
}

/// Fsyncs a directory so that the entries created, renamed or removed in it
/// are durable. A no-op where directories cannot be opened (Windows).
pub(crate) fn sync_dir(dir: &Path) -> Result<(), RecordError> {
    #[cfg(unix)]
    {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(|e| RecordError::io(dir, e))
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        Ok(())
    }
}

/// `dir/name` → `dir/name.tmp-<pid>`.
fn temp_path(path: &Path) -> Result<PathBuf, RecordError> {
    let Some(name) = path.file_name() else {
        return Err(RecordError::io(
            path,
            io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"),
        ));
    };
    let mut tmp_name = OsString::from(name);
    tmp_name.push(format!("{TEMP_MARK}{}", std::process::id()));
    Ok(path.with_file_name(tmp_name))
}

/// The process id of a temp file name `<name>.tmp-<pid>`, or `None` if the
/// name is not a temp file's.
pub(crate) fn temp_pid(name: &str) -> Option<u32> {
    let (stem, pid) = name.rsplit_once(TEMP_MARK)?;
    if stem.is_empty() || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// Whether `name` (`<stem>.tmp-<pid>`) is the temporary of a file a run
/// writes.
fn is_run_file_temp(name: &str) -> bool {
    let Some((stem, _)) = name.rsplit_once(TEMP_MARK) else {
        return false;
    };
    let stem = stem.strip_prefix('.').unwrap_or(stem);
    let part = stem
        .strip_prefix("part-")
        .and_then(|s| s.strip_suffix(".parquet"))
        .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
    part || [
        super::META_FILE,
        super::GRAINS_FILE,
        super::STEPS_FILE,
        "checkpoint.bin",
    ]
    .contains(&stem)
}

/// The directory holding `path` (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

#[cfg(test)]
mod tests {
    use super::temp_pid;

    #[test]
    fn temp_names_are_recognised_and_others_are_not() {
        assert_eq!(temp_pid("steps.parquet.tmp-1234"), Some(1234));
        assert_eq!(temp_pid("part-00003.parquet.tmp-7"), Some(7));
        assert_eq!(temp_pid("steps.parquet"), None);
        assert_eq!(temp_pid(".tmp-12"), None);
        assert_eq!(temp_pid("x.tmp-"), None);
        assert_eq!(temp_pid("x.tmp-12a"), None);
    }
}
