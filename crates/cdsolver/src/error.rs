//! The kernel's error type. Every variant names the field (or the object)
//! and the offending value, so that a user reading the message knows what
//! to change; nothing in the kernel panics on bad input.

use thiserror::Error;

/// Errors raised by the contact-dynamics kernel.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CdError {
    /// A parameter is outside its domain.
    #[error("invalid value for `{field}`: {value} ({expected})")]
    InvalidParameter {
        field: String,
        value: String,
        expected: String,
    },
    /// A body index does not exist.
    #[error("no disk with index {index} (the scene has {count} disks)")]
    NoSuchBody { index: usize, count: usize },
    /// A wall index does not exist or was removed.
    #[error("no active wall with index {index} (the scene has {count} walls)")]
    NoSuchWall { index: usize, count: usize },
    /// Two disks overlap beyond tolerance in a configuration given by the user.
    #[error(
        "disks {i} and {j} overlap by {overlap:.3e} m, more than the tolerance {tolerance:.3e} m \
         (field `max_initial_overlap`)"
    )]
    InitialOverlap {
        i: usize,
        j: usize,
        overlap: f64,
        tolerance: f64,
    },
    /// A disk overlaps a wall beyond tolerance in a configuration given by the user.
    #[error(
        "disk {i} penetrates wall {wall} by {overlap:.3e} m, more than the tolerance {tolerance:.3e} m \
         (field `max_initial_overlap`)"
    )]
    InitialWallOverlap {
        i: usize,
        wall: usize,
        overlap: f64,
        tolerance: f64,
    },
    /// The state became non-finite during a step (a diverging solve).
    #[error("non-finite state at step {step}: {what} of disk {index} is {value}")]
    NonFinite {
        step: u64,
        what: &'static str,
        index: usize,
        value: f64,
    },
    /// A checkpoint could not be read or written.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: String, reason: String },
    /// A configuration could not be parsed.
    #[error("config: {0}")]
    Config(String),
    /// An I/O error, with the path it concerns and the OS error number
    /// (so that a caller can tell a missing file from a full disk).
    #[error("{path}: {reason}")]
    Io {
        path: String,
        reason: String,
        errno: Option<i32>,
    },
    /// A scenario did not reach its goal (a deposit that never came to rest).
    #[error("{0}")]
    Scenario(String),
    /// A run file could not be written (the message names the file); an
    /// OS call's failure is [`CdError::Io`] instead.
    #[error("{0}")]
    Record(String),
    /// A run directory's file is not what the run format says (truncated,
    /// garbage, a wrong column, a missing part, a run.json value of the
    /// wrong type): the input is damaged. The message names the file.
    #[error("{0}")]
    Damaged(String),
    /// The run was interrupted (Ctrl-C); its checkpoint was written.
    #[error("interrupted at t = {time} s; resume with the checkpoint in {dir}")]
    Interrupted { time: f64, dir: String },
}

impl CdError {
    /// Shorthand for [`CdError::InvalidParameter`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        expected: impl Into<String>,
    ) -> Self {
        CdError::InvalidParameter {
            field: field.into(),
            value: value.to_string(),
            expected: expected.into(),
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: &std::path::Path, err: std::io::Error) -> Self {
        CdError::Io {
            path: path.display().to_string(),
            reason: err.to_string(),
            errno: err.raw_os_error(),
        }
    }

    /// Whether the error is about what the caller gave: a value, an index,
    /// a configuration, a checkpoint's content, or a path the OS finds
    /// missing, in the way or not permitted. The `cdsolver` binary exits 2
    /// for these (1 for the rest: a full disk, a non-finite state); Python
    /// raises `ValueError`, or for a path the matching `OSError` subclass.
    pub fn is_bad_input(&self) -> bool {
        use std::io::ErrorKind;
        match self {
            CdError::InvalidParameter { .. }
            | CdError::NoSuchBody { .. }
            | CdError::NoSuchWall { .. }
            | CdError::InitialOverlap { .. }
            | CdError::InitialWallOverlap { .. }
            | CdError::Config(_)
            | CdError::Checkpoint { .. }
            | CdError::Damaged(_) => true,
            CdError::Io {
                errno: Some(errno), ..
            } => matches!(
                std::io::Error::from_raw_os_error(*errno).kind(),
                ErrorKind::NotFound
                    | ErrorKind::AlreadyExists
                    | ErrorKind::NotADirectory
                    | ErrorKind::IsADirectory
                    | ErrorKind::PermissionDenied
            ),
            CdError::Io { .. }
            | CdError::NonFinite { .. }
            | CdError::Scenario(_)
            | CdError::Record(_)
            | CdError::Interrupted { .. } => false,
        }
    }

    /// The OS error number of an I/O failure, if this is one.
    pub fn os_errno(&self) -> Option<i32> {
        match self {
            CdError::Io { errno, .. } => *errno,
            _ => None,
        }
    }
}

/// The kernel's result type.
pub type Result<T, E = CdError> = std::result::Result<T, E>;

/// Checks that `value` is finite, naming `field` otherwise.
pub(crate) fn finite(field: &str, value: f64) -> Result<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(CdError::invalid(field, value, "a finite number"))
    }
}

/// Checks that `value` is finite and strictly positive.
pub(crate) fn positive(field: &str, value: f64) -> Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(CdError::invalid(field, value, "a finite number > 0"))
    }
}

/// Checks that `value` is finite and non-negative.
pub(crate) fn non_negative(field: &str, value: f64) -> Result<f64> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(CdError::invalid(field, value, "a finite number >= 0"))
    }
}
