//! `grains.parquet`: the per-grain constants of a run (id, radius, mass,
//! whether the grain is glued), written once when the run starts.

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, BooleanArray, Float64Array, Int32Array};
use arrow_schema::DataType;

use super::columns::{self, CheckedReader, ColumnSpec};
use super::{RecordError, GRAINS_FILE};

/// The columns of `grains.parquet`, in file order.
const SPEC: &[ColumnSpec] = &[
    ("id", DataType::Int32),
    ("radius", DataType::Float64),
    ("mass", DataType::Float64),
    ("fixed", DataType::Boolean),
];

/// The content of `grains.parquet`, one entry per grain, as a structure of
/// arrays in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GrainTable {
    /// Grain id (the index of the grain in the body set).
    pub id: Vec<i32>,
    /// Radius, in metres.
    pub radius: Vec<f64>,
    /// Mass, in kilograms (areal density times disk area).
    pub mass: Vec<f64>,
    /// Whether the grain is fixed ("glued" floor disk, never moves).
    pub fixed: Vec<bool>,
}

impl GrainTable {
    /// The number of grains.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// Whether the table has no grain.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }
}

/// Writes `dir/grains.parquet` atomically (replacing any previous one).
///
/// # Arguments
/// * `ids` – grain ids, conventionally `0..n` in body-set order.
/// * `radius` – radii, in metres.
/// * `mass` – masses, in kilograms.
/// * `fixed` – whether each grain is glued.
///
/// All slices must have the length of `ids`, else
/// [`RecordError::LengthMismatch`] names the column.
pub fn write_grains(
    dir: &Path,
    ids: &[i32],
    radius: &[f64],
    mass: &[f64],
    fixed: &[bool],
) -> Result<(), RecordError> {
    columns::check_lengths(&[
        ("id", ids.len()),
        ("radius", radius.len()),
        ("mass", mass.len()),
        ("fixed", fixed.len()),
    ])?;
    let path = dir.join(GRAINS_FILE);
    let arrays: Vec<ArrayRef> = vec![
        Arc::new(Int32Array::from(ids.to_vec())),
        Arc::new(Float64Array::from(radius.to_vec())),
        Arc::new(Float64Array::from(mass.to_vec())),
        Arc::new(BooleanArray::from(fixed.to_vec())),
    ];
    let batch = columns::batch(&path, SPEC, arrays)?;
    columns::write_batch_atomic(&path, &batch, columns::writer_properties(&[], &[]))
}

/// Reads `dir/grains.parquet`.
///
/// # Errors
/// [`RecordError::Io`] if the file is absent; [`RecordError::Corrupt`],
/// [`RecordError::MissingColumn`], [`RecordError::WrongType`] or
/// [`RecordError::NullValues`] if it is not a valid grains table.
pub fn read_grains(dir: &Path) -> Result<GrainTable, RecordError> {
    let path = dir.join(GRAINS_FILE);
    let mut reader = CheckedReader::open(&path, SPEC)?;
    let rows = reader.rows_hint();
    let mut table = GrainTable {
        id: Vec::with_capacity(rows),
        radius: Vec::with_capacity(rows),
        mass: Vec::with_capacity(rows),
        fixed: Vec::with_capacity(rows),
    };
    while let Some(batch) = reader.next_batch()? {
        table.id.extend_from_slice(batch.i32s("id")?);
        table.radius.extend_from_slice(batch.f64s("radius")?);
        table.mass.extend_from_slice(batch.f64s("mass")?);
        batch.extend_bools("fixed", &mut table.fixed)?;
    }
    Ok(table)
}
