//! Recording: reading and writing the on-disk run format.
//!
//! A run is a directory (the format is documented in `docs/run-format.md`):
//!
//! ```text
//! run.json                 metadata, a JSON object            (meta.rs)
//! grains.parquet           per-grain constants                (grains.rs)
//! frames/part-00000.parquet, part-00001.parquet, ...
//!                          one row per grain per frame        (frames.rs)
//! steps.parquet            one row of diagnostics per step    (steps.rs)
//! ```
//!
//! Every file is replaced atomically (temp file, fsync, rename, directory
//! fsync; `atomic.rs`), so a run killed at any instant leaves each file
//! either in its previous complete state or its new one. Readers refuse
//! damaged or foreign files with a [`RecordError`] naming the file, and never
//! panic on them.
//!
//! This module depends on nothing else in the crate: its API takes plain
//! slices and `serde_json` values.

mod atomic;
mod columns;
mod error;
mod frames;
mod grains;
mod meta;
mod steps;

pub use atomic::{remove_stale_temps, write_atomic};
pub use error::RecordError;
pub use frames::{last_frame, part_file_name, read_frames, FrameTable, FrameWriter};
pub use grains::{read_grains, write_grains, GrainTable};
pub use meta::{read_meta, write_meta};
pub use steps::{StepLog, StepRow};

/// The version of the run format this module writes, stored by the caller
/// as `format_version` in `run.json`.
pub const FORMAT_VERSION: u32 = 1;

/// The metadata file of a run directory.
pub const META_FILE: &str = "run.json";

/// The per-grain constants file of a run directory.
pub const GRAINS_FILE: &str = "grains.parquet";

/// The per-step diagnostics file of a run directory.
pub const STEPS_FILE: &str = "steps.parquet";

/// The folder of frame parts in a run directory.
pub const FRAMES_DIR: &str = "frames";
