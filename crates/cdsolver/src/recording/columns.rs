//! Shared Parquet plumbing of the run format: writer settings, the atomic
//! write of one record batch, and a checked reader that hands back typed
//! columns or an error naming the file and the column.

use std::fs::File;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BooleanArray, Float64Array, Int32Array, Int64Array, RecordBatch,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use parquet::arrow::arrow_writer::{compute_leaves, ArrowColumnChunk, ArrowRowGroupWriterFactory};
use parquet::arrow::{
    add_encoded_arrow_schema_to_metadata, ArrowSchemaConverter, ArrowWriter, ProjectionMask,
};
use parquet::basic::{Compression, ZstdLevel};
use parquet::errors::ParquetError;
use parquet::file::metadata::SortingColumn;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::ColumnPath;

use super::atomic::write_atomic_with;
use super::RecordError;

/// Rows per Parquet row group: about 1 MiB per f64 column, small enough for
/// readers to skip row groups by their `frame` statistics, large enough for
/// zstd to compress well.
pub(crate) const ROW_GROUP_ROWS: usize = 128 * 1024;

/// The zstd level of every file (zstd's own default; level 1 is barely
/// faster on these columns and compresses worse).
const ZSTD_LEVEL: i32 = 3;

/// One column of a table: its name and Arrow type. All columns are
/// non-nullable.
pub(crate) type ColumnSpec = (&'static str, DataType);

/// The Arrow schema of a table whose columns are `spec`, in that order.
pub(crate) fn schema(spec: &[ColumnSpec]) -> Arc<Schema> {
    Arc::new(Schema::new(
        spec.iter()
            .map(|(name, ty)| Field::new(*name, ty.clone(), false))
            .collect::<Vec<_>>(),
    ))
}

/// Writer settings shared by the run files.
///
/// # Arguments
/// * `sorted_by` – indices of the columns the rows are sorted by (recorded as
///   the row groups' sorting columns, so that query engines may rely on it).
/// * `dictionary` – the columns worth dictionary-encoding (few distinct
///   values: `frame`, `t`, `id`); positions and velocities are not.
pub(crate) fn writer_properties(sorted_by: &[i32], dictionary: &[&str]) -> WriterProperties {
    let level = ZstdLevel::try_new(ZSTD_LEVEL).expect("zstd level 3 is valid");
    let sorting: Vec<SortingColumn> = sorted_by
        .iter()
        .map(|&column_idx| SortingColumn {
            column_idx,
            descending: false,
            nulls_first: false,
        })
        .collect();
    let mut props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_dictionary_enabled(false)
        .set_created_by(format!("granstep cdsolver {}", env!("CARGO_PKG_VERSION")))
        .set_sorting_columns((!sorting.is_empty()).then_some(sorting));
    for name in dictionary {
        props = props.set_column_dictionary_enabled(ColumnPath::from(*name), true);
    }
    props.build()
}

/// Writes `batch` as the Parquet file `path`, atomically.
pub(crate) fn write_batch_atomic(
    path: &Path,
    batch: &RecordBatch,
    props: WriterProperties,
) -> Result<(), RecordError> {
    write_atomic_with(path, |file| {
        let parquet_err = |source| RecordError::ParquetWrite {
            path: path.to_path_buf(),
            source,
        };
        let mut writer =
            ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(parquet_err)?;
        writer.write(batch).map_err(parquet_err)?;
        writer.close().map_err(parquet_err)?;
        Ok(())
    })
}

/// [`write_batch_atomic`] with the column chunks (each column of each row
/// group) encoded on `threads` threads, the calling one and scoped others,
/// then written in file order: the same file, byte for byte, as
/// [`ArrowWriter`] writes (tested). A frame part of the reference step
/// takes 44-59 ms to encode on one thread, most of what a run does between
/// its steps; a 2-thread run's second core is idle then.
pub(crate) fn write_batch_atomic_on(
    path: &Path,
    batch: &RecordBatch,
    props: WriterProperties,
    threads: usize,
) -> Result<(), RecordError> {
    if threads <= 1 {
        return write_batch_atomic(path, batch, props);
    }
    let parquet_err = |source| RecordError::ParquetWrite {
        path: path.to_path_buf(),
        source,
    };
    write_atomic_with(path, |file| {
        encode_in_parts(file, batch, props, threads).map_err(parquet_err)
    })
}

/// What [`ArrowWriter::write`] and `close` do for one batch, with the
/// column chunks encoded on `threads` threads.
fn encode_in_parts(
    file: &mut File,
    batch: &RecordBatch,
    mut props: WriterProperties,
    threads: usize,
) -> Result<(), ParquetError> {
    let schema = batch.schema();
    let descr = ArrowSchemaConverter::new()
        .with_coerce_types(props.coerce_types())
        .convert(&schema)?;
    add_encoded_arrow_schema_to_metadata(&schema, &mut props);
    let group_rows = props.max_row_group_row_count().unwrap_or(usize::MAX).max(1);
    let props = Arc::new(props);
    let mut writer = SerializedFileWriter::new(file, descr.root_schema_ptr(), props)?;
    let factory = ArrowRowGroupWriterFactory::try_new(&writer, Arc::clone(&schema))?;
    // One job per column of each row group, in file order.
    let mut jobs = Vec::new();
    for (g, start) in (0..batch.num_rows()).step_by(group_rows).enumerate() {
        let rows = batch.slice(start, group_rows.min(batch.num_rows() - start));
        let mut leaves = Vec::new();
        for (field, column) in schema.fields().iter().zip(rows.columns()) {
            leaves.extend(compute_leaves(field, column)?);
        }
        let writers = factory.create_column_writers(g)?;
        assert_eq!(writers.len(), leaves.len(), "one writer per leaf column");
        jobs.push(writers.into_iter().zip(leaves).collect::<Vec<_>>());
    }
    let groups = jobs.len();
    let per_group = jobs.first().map_or(0, Vec::len);
    // The threads take the next job from one queue, numbered in file order.
    let queue = std::sync::Mutex::new(jobs.into_iter().flatten().enumerate());
    let encode = || {
        let mut done: Vec<(usize, Result<ArrowColumnChunk, ParquetError>)> = Vec::new();
        loop {
            let next = queue.lock().expect("no encoder panicked").next();
            let Some((k, (mut column, leaf))) = next else {
                break;
            };
            done.push((k, column.write(&leaf).and_then(|()| column.close())));
        }
        done
    };
    let mut chunks: Vec<_> = std::thread::scope(|scope| {
        let others: Vec<_> = (1..threads).map(|_| scope.spawn(encode)).collect();
        let mut all = encode();
        for other in others {
            all.extend(other.join().expect("a column encoder panicked"));
        }
        all
    });
    chunks.sort_by_key(|&(k, _)| k);
    let mut chunks = chunks.into_iter().map(|(_, chunk)| chunk);
    for _ in 0..groups {
        let mut group = writer.next_row_group()?;
        for chunk in chunks.by_ref().take(per_group) {
            chunk?.append_to_row_group(&mut group)?;
        }
        group.close()?;
    }
    writer.close()?;
    Ok(())
}

/// Builds a record batch from `columns` (already of the types of `spec`).
pub(crate) fn batch(
    path: &Path,
    spec: &[ColumnSpec],
    columns: Vec<ArrayRef>,
) -> Result<RecordBatch, RecordError> {
    RecordBatch::try_new(schema(spec), columns).map_err(|source| RecordError::Arrow {
        path: path.to_path_buf(),
        source,
    })
}

/// Checks that every slice has the length of the first.
pub(crate) fn check_lengths(columns: &[(&'static str, usize)]) -> Result<(), RecordError> {
    let Some(&(reference, expected)) = columns.first() else {
        return Ok(());
    };
    for &(column, found) in &columns[1..] {
        if found != expected {
            return Err(RecordError::LengthMismatch {
                column,
                reference,
                expected,
                found,
            });
        }
    }
    Ok(())
}

/// A Parquet file opened for reading the columns of `spec`, after checking
/// that each is present with its type. Other columns are ignored, so files
/// with extra columns stay readable.
pub(crate) struct CheckedReader {
    path: PathBuf,
    spec: &'static [ColumnSpec],
    reader: ParquetRecordBatchReader,
    rows: usize,
}

impl CheckedReader {
    /// Opens `path` and checks its schema against `spec`.
    pub(crate) fn open(path: &Path, spec: &'static [ColumnSpec]) -> Result<Self, RecordError> {
        guard_decoder(path, || Self::open_unguarded(path, spec))
    }

    fn open_unguarded(path: &Path, spec: &'static [ColumnSpec]) -> Result<Self, RecordError> {
        let file = File::open(path).map_err(|e| RecordError::io(path, e))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|e| corrupt(path, e.to_string()))?;
        let arrow_schema = builder.schema().clone();
        let mut roots = Vec::with_capacity(spec.len());
        for (name, expected) in spec {
            let Ok(index) = arrow_schema.index_of(name) else {
                return Err(RecordError::MissingColumn {
                    path: path.to_path_buf(),
                    column: name,
                });
            };
            let found = arrow_schema.field(index).data_type();
            if found != expected {
                return Err(RecordError::WrongType {
                    path: path.to_path_buf(),
                    column: name,
                    expected: expected.to_string(),
                    found: found.to_string(),
                });
            }
            roots.push(index);
        }
        let rows = usize::try_from(builder.metadata().file_metadata().num_rows())
            .map_err(|_| corrupt(path, "negative row count in the footer".into()))?;
        let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
        let reader = builder
            .with_projection(mask)
            .with_batch_size(64 * 1024)
            .build()
            .map_err(|e| corrupt(path, e.to_string()))?;
        Ok(CheckedReader {
            path: path.to_path_buf(),
            spec,
            reader,
            rows,
        })
    }

    /// The number of rows the footer announces (used to reserve capacity; a
    /// lying footer only costs an allocation, capped here at 64 Mi rows).
    pub(crate) fn rows_hint(&self) -> usize {
        self.rows.min(64 << 20)
    }

    /// The next batch, with every column of `spec` checked to be free of
    /// nulls, or `None` at the end of the file.
    pub(crate) fn next_batch(&mut self) -> Result<Option<Batch<'_>>, RecordError> {
        let reader = &mut self.reader;
        let Some(batch) = guard_decoder(&self.path, || Ok(reader.next()))? else {
            return Ok(None);
        };
        let batch = batch.map_err(|e| corrupt(&self.path, e.to_string()))?;
        for (name, _) in self.spec {
            let count = batch
                .column_by_name(name)
                .map_or(0, |column| column.null_count());
            if count > 0 {
                return Err(RecordError::NullValues {
                    path: self.path.clone(),
                    column: name,
                    count,
                });
            }
        }
        Ok(Some(Batch {
            path: &self.path,
            batch,
        }))
    }
}

/// One decoded batch of a [`CheckedReader`], with typed column access.
pub(crate) struct Batch<'a> {
    path: &'a Path,
    batch: RecordBatch,
}

impl Batch<'_> {
    fn column<A: Array + 'static>(&self, name: &'static str) -> Result<&A, RecordError> {
        let column = self
            .batch
            .column_by_name(name)
            .ok_or_else(|| RecordError::MissingColumn {
                path: self.path.to_path_buf(),
                column: name,
            })?;
        column
            .as_any()
            .downcast_ref::<A>()
            .ok_or_else(|| RecordError::WrongType {
                path: self.path.to_path_buf(),
                column: name,
                expected: std::any::type_name::<A>().to_string(),
                found: column.data_type().to_string(),
            })
    }

    /// The values of the Float64 column `name`.
    pub(crate) fn f64s(&self, name: &'static str) -> Result<&[f64], RecordError> {
        Ok(self.column::<Float64Array>(name)?.values())
    }

    /// The values of the Int64 column `name`.
    pub(crate) fn i64s(&self, name: &'static str) -> Result<&[i64], RecordError> {
        Ok(self.column::<Int64Array>(name)?.values())
    }

    /// The values of the Int32 column `name`.
    pub(crate) fn i32s(&self, name: &'static str) -> Result<&[i32], RecordError> {
        Ok(self.column::<Int32Array>(name)?.values())
    }

    /// Appends the values of the Boolean column `name` to `out`.
    pub(crate) fn extend_bools(
        &self,
        name: &'static str,
        out: &mut Vec<bool>,
    ) -> Result<(), RecordError> {
        out.extend(self.column::<BooleanArray>(name)?.values().iter());
        Ok(())
    }
}

/// Runs `decode`, turning a panic of the Parquet decoder into
/// [`RecordError::Corrupt`].
///
/// parquet 60 still panics on some damaged files (measured by flipping random
/// bytes of a part: about 1 in 700 damaged files panics, in the footer's
/// column offsets, the dictionary decoder and the byte-stream-split
/// decoder), so the readers must not rely on its errors alone. This only
/// works with `panic = "unwind"` (the default); the default panic hook still
/// prints the decoder's message to stderr.
fn guard_decoder<T>(
    path: &Path,
    decode: impl FnOnce() -> Result<T, RecordError>,
) -> Result<T, RecordError> {
    match panic::catch_unwind(AssertUnwindSafe(decode)) {
        Ok(result) => result,
        Err(payload) => {
            let message = payload
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| payload.downcast_ref::<&str>().copied())
                .unwrap_or("no message");
            Err(corrupt(
                path,
                format!("the Parquet decoder panicked: {message}"),
            ))
        }
    }
}

fn corrupt(path: &Path, reason: String) -> RecordError {
    RecordError::Corrupt {
        path: path.to_path_buf(),
        reason,
    }
}
