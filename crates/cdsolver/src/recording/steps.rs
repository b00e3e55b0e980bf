//! `steps.parquet`: one row of solver diagnostics per time step (contacts,
//! NLGS iterations and residual, largest overlap, kinetic energy, timings).
//!
//! The rows accumulate in memory in a [`StepLog`] (about 72 bytes a step:
//! 100 000 steps are 7 MB) and the whole file is rewritten atomically at each
//! [`StepLog::write`], typically at every checkpoint and at the end of a run.

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, Int64Array};
use arrow_schema::DataType;

use super::columns::{self, CheckedReader, ColumnSpec};
use super::{RecordError, STEPS_FILE};

/// The columns of `steps.parquet`, in file order.
const SPEC: &[ColumnSpec] = &[
    ("step", DataType::Int64),
    ("t", DataType::Float64),
    ("contacts", DataType::Int64),
    ("iterations", DataType::Int64),
    ("residual", DataType::Float64),
    ("max_overlap_d", DataType::Float64),
    ("kinetic_energy", DataType::Float64),
    ("detect_s", DataType::Float64),
    ("solve_s", DataType::Float64),
];

/// The diagnostics of one time step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRow {
    /// Step number: the number of steps done at the end of this step (the
    /// run drivers number the first step 1), so that a checkpoint taken after
    /// `n` steps keeps the rows `step <= n`.
    pub step: i64,
    /// Time at the end of the step, in seconds.
    pub t: f64,
    /// Number of active contacts in the step.
    pub contacts: i64,
    /// NLGS iterations done.
    pub iterations: i64,
    /// Final NLGS residual (the relative quadratic-mean velocity change of
    /// the check pass; dimensionless).
    pub residual: f64,
    /// Largest overlap (minus the most negative gap), in units of the mean
    /// grain diameter d.
    pub max_overlap_d: f64,
    /// Total kinetic energy (translation and rotation), in joules.
    pub kinetic_energy: f64,
    /// Wall-clock time of contact detection, in seconds.
    pub detect_s: f64,
    /// Wall-clock time of the NLGS solve, in seconds.
    pub solve_s: f64,
}

/// The step diagnostics of a run, held in memory and written whole.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepLog {
    rows: Vec<StepRow>,
}

impl StepLog {
    /// An empty log.
    pub fn new() -> Self {
        StepLog::default()
    }

    /// Appends the row of one step. Step numbers must increase; this is
    /// checked by [`StepLog::write`].
    pub fn push(&mut self, row: StepRow) {
        self.rows.push(row);
    }

    /// The rows, in push order.
    pub fn rows(&self) -> &[StepRow] {
        &self.rows
    }

    /// The number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether the log has no row.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The number of the last step logged, if any.
    pub fn last_step(&self) -> Option<i64> {
        self.rows.last().map(|r| r.step)
    }

    /// Rewrites `dir/steps.parquet` atomically with all rows.
    ///
    /// # Errors
    /// [`RecordError::StepOrder`] if step numbers do not strictly increase
    /// (nothing is written then); I/O or encoding errors naming the file.
    ///
    /// # Performance
    /// Rewrites the whole file: O(rows), under 0.1 s per 100 000 rows
    /// (measured: 85 ms to write, 25 ms to read back).
    pub fn write(&self, dir: &Path) -> Result<(), RecordError> {
        for pair in self.rows.windows(2) {
            if pair[1].step <= pair[0].step {
                return Err(RecordError::StepOrder {
                    step: pair[1].step,
                    previous: pair[0].step,
                    path: None,
                });
            }
        }
        let path = dir.join(STEPS_FILE);
        let i64s = |f: fn(&StepRow) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from_iter_values(self.rows.iter().map(f)))
        };
        let f64s = |f: fn(&StepRow) -> f64| -> ArrayRef {
            Arc::new(Float64Array::from_iter_values(self.rows.iter().map(f)))
        };
        let arrays = vec![
            i64s(|r| r.step),
            f64s(|r| r.t),
            i64s(|r| r.contacts),
            i64s(|r| r.iterations),
            f64s(|r| r.residual),
            f64s(|r| r.max_overlap_d),
            f64s(|r| r.kinetic_energy),
            f64s(|r| r.detect_s),
            f64s(|r| r.solve_s),
        ];
        let batch = columns::batch(&path, SPEC, arrays)?;
        columns::write_batch_atomic(&path, &batch, columns::writer_properties(&[0], &[]))
    }

    /// Loads `dir/steps.parquet`, keeping the rows with
    /// `step <= keep_up_to_step` (on resume: the last step of the
    /// checkpoint; rows written after it are dropped and will be redone).
    ///
    /// # Errors
    /// [`RecordError::Io`] if the file is absent; [`RecordError::Corrupt`],
    /// [`RecordError::MissingColumn`], [`RecordError::WrongType`] or
    /// [`RecordError::NullValues`] if it is not a valid steps table;
    /// [`RecordError::StepOrder`] if its step numbers do not increase.
    pub fn read(dir: &Path, keep_up_to_step: i64) -> Result<StepLog, RecordError> {
        let path = dir.join(STEPS_FILE);
        let mut reader = CheckedReader::open(&path, SPEC)?;
        let mut rows: Vec<StepRow> = Vec::with_capacity(reader.rows_hint());
        while let Some(batch) = reader.next_batch()? {
            let step = batch.i64s("step")?;
            let t = batch.f64s("t")?;
            let contacts = batch.i64s("contacts")?;
            let iterations = batch.i64s("iterations")?;
            let residual = batch.f64s("residual")?;
            let max_overlap_d = batch.f64s("max_overlap_d")?;
            let kinetic_energy = batch.f64s("kinetic_energy")?;
            let detect_s = batch.f64s("detect_s")?;
            let solve_s = batch.f64s("solve_s")?;
            for i in 0..step.len() {
                if let Some(previous) = rows.last().map(|r| r.step) {
                    if step[i] <= previous {
                        return Err(RecordError::StepOrder {
                            step: step[i],
                            previous,
                            path: Some(path.clone()),
                        });
                    }
                }
                if step[i] > keep_up_to_step {
                    return Ok(StepLog { rows });
                }
                rows.push(StepRow {
                    step: step[i],
                    t: t[i],
                    contacts: contacts[i],
                    iterations: iterations[i],
                    residual: residual[i],
                    max_overlap_d: max_overlap_d[i],
                    kinetic_energy: kinetic_energy[i],
                    detect_s: detect_s[i],
                    solve_s: solve_s[i],
                });
            }
        }
        Ok(StepLog { rows })
    }
}
