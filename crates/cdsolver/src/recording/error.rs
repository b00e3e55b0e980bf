//! The error type of the run-format I/O: every variant names the file (or the
//! column) and the offending value, so that a message alone says what to fix.

use std::io;
use std::path::PathBuf;

/// Everything that can go wrong while writing or reading a run directory.
///
/// Reading never panics on a bad file: a truncated, garbage or foreign file
/// comes back as [`RecordError::Corrupt`], [`RecordError::MissingColumn`],
/// [`RecordError::WrongType`] or [`RecordError::NullValues`], naming the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// An operating-system error on a file or directory.
    #[error("I/O error on {}: {source}", path.display())]
    Io {
        /// The file or directory the operation was on.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },

    /// The file is not a readable Parquet file (truncated, garbage, or a
    /// damaged page).
    #[error("{} is not a readable Parquet file (corrupt or truncated): {reason}", path.display())]
    Corrupt {
        /// The refused file.
        path: PathBuf,
        /// What the Parquet decoder reported.
        reason: String,
    },

    /// A column the run format requires is absent from a Parquet file.
    #[error("{} has no column `{column}`", path.display())]
    MissingColumn {
        /// The refused file.
        path: PathBuf,
        /// The missing column.
        column: &'static str,
    },

    /// A column has another Arrow type than the run format prescribes.
    #[error("{}: column `{column}` has type {found}, expected {expected}", path.display())]
    WrongType {
        /// The refused file.
        path: PathBuf,
        /// The column.
        column: &'static str,
        /// The prescribed Arrow type.
        expected: String,
        /// The type found in the file.
        found: String,
    },

    /// A column holds nulls; the run format has none.
    #[error("{}: column `{column}` holds {count} null value(s); the run format has none", path.display())]
    NullValues {
        /// The refused file.
        path: PathBuf,
        /// The column.
        column: &'static str,
        /// How many nulls were found.
        count: usize,
    },

    /// Columns handed to a writer have different lengths.
    #[error("column `{column}` has {found} values but `{reference}` has {expected}")]
    LengthMismatch {
        /// The column whose length differs.
        column: &'static str,
        /// The column whose length is taken as the reference.
        reference: &'static str,
        /// The reference length.
        expected: usize,
        /// The length of `column`.
        found: usize,
    },

    /// Arrow refused to build a record batch while writing a file.
    #[error("could not build the Arrow batch for {}: {source}", path.display())]
    Arrow {
        /// The file being written.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: arrow_schema::ArrowError,
    },

    /// The Parquet encoder failed while writing a file.
    #[error("could not write Parquet file {}: {source}", path.display())]
    ParquetWrite {
        /// The file being written.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: parquet::errors::ParquetError,
    },

    /// `run.json` is not valid JSON, or a value could not be serialised.
    #[error("{}: invalid JSON: {source}", path.display())]
    Json {
        /// The metadata file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },

    /// `run.json` must hold a JSON object at its top level.
    #[error("{}: run metadata must be a JSON object, found {found}", path.display())]
    NotAnObject {
        /// The metadata file.
        path: PathBuf,
        /// The JSON kind found instead (`"an array"`, `"a string"`, ...).
        found: &'static str,
    },

    /// [`FrameWriter::create`](super::FrameWriter::create) found frame parts
    /// already on disk.
    #[error("{} already holds {count} frame part(s); use FrameWriter::resume to continue a run", dir.display())]
    PartsExist {
        /// The `frames/` directory.
        dir: PathBuf,
        /// How many parts it holds.
        count: usize,
    },

    /// The frame parts on disk are not numbered 0, 1, 2, ... without a gap,
    /// or a resume asks to keep more parts than there are.
    #[error("{}: frame part {index} is missing (parts are numbered 0, 1, 2, ... without gaps)", dir.display())]
    MissingPart {
        /// The `frames/` directory.
        dir: PathBuf,
        /// The first missing part index.
        index: u32,
    },

    /// A frame number does not increase: pushed out of order, or a part on
    /// disk starts at or before the end of the previous one.
    #[error(
        "frame {frame} comes after frame {previous}{}: frame numbers must increase",
        in_file(path)
    )]
    FrameOrder {
        /// The offending frame number.
        frame: i64,
        /// The frame number before it.
        previous: i64,
        /// The part file, when the disorder was found on disk.
        path: Option<PathBuf>,
    },

    /// Grain ids of a frame are not strictly increasing (rows are sorted by
    /// `(frame, id)`).
    #[error("frame {frame}: id {id} at position {position} follows id {previous}; ids must be strictly increasing")]
    IdOrder {
        /// The frame number.
        frame: i64,
        /// Index of the offending id in the slice.
        position: usize,
        /// The offending id.
        id: i32,
        /// The id before it.
        previous: i32,
    },

    /// Step numbers of a [`StepLog`](super::StepLog) do not increase.
    #[error(
        "step {step} comes after step {previous}{}: step numbers must increase",
        in_file(path)
    )]
    StepOrder {
        /// The offending step number.
        step: i64,
        /// The step number before it.
        previous: i64,
        /// The file, when the disorder was found on disk.
        path: Option<PathBuf>,
    },

    /// An argument is outside its valid range.
    #[error("invalid argument `{name}` = {value}: {reason}")]
    InvalidArgument {
        /// The argument.
        name: &'static str,
        /// Its value, formatted.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
}

impl RecordError {
    /// An [`RecordError::Io`] on `path`.
    pub(crate) fn io(path: impl Into<PathBuf>, source: io::Error) -> Self {
        RecordError::Io {
            path: path.into(),
            source,
        }
    }
}

fn in_file(path: &Option<PathBuf>) -> String {
    match path {
        Some(p) => format!(" in {}", p.display()),
        None => String::new(),
    }
}
