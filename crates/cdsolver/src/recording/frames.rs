//! `frames/part-NNNNN.parquet`: the recorded trajectory, one row per grain
//! per recorded frame, split into numbered parts of a fixed number of frames.
//!
//! A [`FrameWriter`] buffers at most one part in memory and writes it
//! atomically when full (or on [`FrameWriter::flush`], e.g. at a
//! checkpoint), so memory stays flat however long the run. A part on disk is
//! always complete; a resumed run deletes the parts written after its
//! checkpoint and goes on numbering from there, so the parts are always
//! `0..parts_written` without gaps or duplicates.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, Int32Array, Int64Array};
use arrow_schema::DataType;

use super::atomic::{remove_stale_temps, sync_dir};
use super::columns::{self, CheckedReader, ColumnSpec};
use super::{RecordError, FRAMES_DIR};

/// The columns of a frame part, in file order.
const SPEC: &[ColumnSpec] = &[
    ("frame", DataType::Int64),
    ("t", DataType::Float64),
    ("id", DataType::Int32),
    ("x", DataType::Float64),
    ("y", DataType::Float64),
    ("theta", DataType::Float64),
    ("vx", DataType::Float64),
    ("vy", DataType::Float64),
    ("omega", DataType::Float64),
];

/// Just the `frame` column, to count and order the frames of a part.
const FRAME_ONLY: &[ColumnSpec] = &[("frame", DataType::Int64)];

/// The file name of part `index`: `part-00042.parquet`.
pub fn part_file_name(index: u32) -> String {
    format!("part-{index:05}.parquet")
}

/// The part index of a file name `part-<digits>.parquet`, or `None`.
fn part_index(name: &str) -> Option<u32> {
    let digits = name.strip_prefix("part-")?.strip_suffix(".parquet")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// The parts in `frames_dir`, sorted by index (temp files and other names
/// are ignored). A missing directory has no parts.
fn list_parts(frames_dir: &Path) -> Result<Vec<(u32, PathBuf)>, RecordError> {
    let entries = match fs::read_dir(frames_dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(RecordError::io(frames_dir, e)),
    };
    let mut parts = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| RecordError::io(frames_dir, e))?;
        if let Some(index) = part_index(&entry.file_name().to_string_lossy()) {
            parts.push((index, entry.path()));
        }
    }
    parts.sort_unstable_by_key(|(index, _)| *index);
    Ok(parts)
}

/// Checks that `parts` (sorted) are numbered `0..parts.len()`.
fn check_contiguous(frames_dir: &Path, parts: &[(u32, PathBuf)]) -> Result<(), RecordError> {
    for (expected, (index, _)) in (0u32..).zip(parts) {
        if *index != expected {
            return Err(RecordError::MissingPart {
                dir: frames_dir.to_path_buf(),
                index: expected,
            });
        }
    }
    Ok(())
}

/// The frames of one part: how many, and the first and last frame numbers.
struct PartSummary {
    frames: u64,
    first: Option<i64>,
    last: Option<i64>,
}

/// Reads only the `frame` column of a part, checking that it is sorted.
fn summarise_part(path: &Path) -> Result<PartSummary, RecordError> {
    let mut reader = CheckedReader::open(path, FRAME_ONLY)?;
    let mut summary = PartSummary {
        frames: 0,
        first: None,
        last: None,
    };
    while let Some(batch) = reader.next_batch()? {
        for &frame in batch.i64s("frame")? {
            match summary.last {
                Some(last) if frame == last => continue,
                Some(last) if frame < last => {
                    return Err(RecordError::FrameOrder {
                        frame,
                        previous: last,
                        path: Some(path.to_path_buf()),
                    })
                }
                _ => {}
            }
            summary.first.get_or_insert(frame);
            summary.last = Some(frame);
            summary.frames += 1;
        }
    }
    Ok(summary)
}

/// Writes the trajectory of a run into `frames/`, one part at a time.
///
/// Typical use: [`FrameWriter::create`] at the start of a run,
/// [`FrameWriter::push_frame`] every recorded frame, [`FrameWriter::flush`]
/// before each checkpoint (storing [`FrameWriter::parts_written`] in it) and
/// at the end; [`FrameWriter::resume`] with that stored count when a run
/// restarts from the checkpoint. Dropping the writer does not write the
/// buffered frames: call `flush` (or [`FrameWriter::finish`]).
#[derive(Debug)]
pub struct FrameWriter {
    frames_dir: PathBuf,
    frames_per_part: usize,
    /// Complete parts on disk (the next part's index).
    parts_written: u32,
    /// Frames in the parts on disk.
    frames_written: u64,
    /// Frames in the buffer.
    frames_buffered: usize,
    /// The last frame number pushed (buffered or on disk).
    last_frame: Option<i64>,
    buf: FrameTable,
    /// Threads that encode a part ([`FrameWriter::set_encoding_threads`]).
    encoding_threads: usize,
}

impl FrameWriter {
    /// Starts a fresh `frames/` folder in `run_dir`, creating it.
    ///
    /// # Arguments
    /// * `run_dir` – the run directory; it must exist.
    /// * `frames_per_part` – frames per part file (at least 1). With 5572
    ///   grains, 100 frames make a part of about 0.56 M rows.
    ///
    /// # Errors
    /// [`RecordError::PartsExist`] if `frames/` already holds parts (use
    /// [`FrameWriter::resume`] to continue a run);
    /// [`RecordError::InvalidArgument`] if `frames_per_part` is 0.
    pub fn create(run_dir: &Path, frames_per_part: usize) -> Result<Self, RecordError> {
        let frames_dir = Self::prepare_dir(run_dir, frames_per_part)?;
        let parts = list_parts(&frames_dir)?;
        if !parts.is_empty() {
            return Err(RecordError::PartsExist {
                dir: frames_dir,
                count: parts.len(),
            });
        }
        Ok(Self::with_state(frames_dir, frames_per_part, 0, 0, None))
    }

    /// Continues a run: keeps the parts with index `< parts_kept`, deletes
    /// the others (written after the last checkpoint) and any stale temp
    /// files, and goes on numbering from `parts_kept`.
    ///
    /// The kept parts are read (their `frame` column only) to count their
    /// frames and to check that they are readable and in order.
    ///
    /// # Errors
    /// [`RecordError::MissingPart`] if a part below `parts_kept` is absent;
    /// a read error naming the file if a kept part is damaged;
    /// [`RecordError::InvalidArgument`] if `frames_per_part` is 0.
    pub fn resume(
        run_dir: &Path,
        frames_per_part: usize,
        parts_kept: u32,
    ) -> Result<Self, RecordError> {
        let frames_dir = Self::prepare_dir(run_dir, frames_per_part)?;
        remove_stale_temps(&frames_dir)?;
        let parts = list_parts(&frames_dir)?;
        let kept: Vec<&(u32, PathBuf)> = parts.iter().filter(|(i, _)| *i < parts_kept).collect();
        for (expected, (index, _)) in (0u32..).zip(&kept) {
            if *index != expected {
                return Err(RecordError::MissingPart {
                    dir: frames_dir,
                    index: expected,
                });
            }
        }
        if kept.len() < parts_kept as usize {
            return Err(RecordError::MissingPart {
                dir: frames_dir,
                index: kept.len() as u32,
            });
        }
        let mut frames_written = 0;
        let mut last_frame: Option<i64> = None;
        for (_, path) in &kept {
            let summary = summarise_part(path)?;
            if let (Some(previous), Some(first)) = (last_frame, summary.first) {
                if first <= previous {
                    return Err(RecordError::FrameOrder {
                        frame: first,
                        previous,
                        path: Some(path.clone()),
                    });
                }
            }
            frames_written += summary.frames;
            last_frame = summary.last.or(last_frame);
        }
        let mut removed = false;
        for (_, path) in parts.iter().filter(|(i, _)| *i >= parts_kept) {
            fs::remove_file(path).map_err(|e| RecordError::io(path, e))?;
            removed = true;
        }
        if removed {
            sync_dir(&frames_dir)?;
        }
        Ok(Self::with_state(
            frames_dir,
            frames_per_part,
            parts_kept,
            frames_written,
            last_frame,
        ))
    }

    /// Buffers one frame; writes the buffered part when it is full.
    ///
    /// # Arguments
    /// * `frame` – frame number, strictly greater than the previous one.
    /// * `t` – simulated time of the frame, in seconds.
    /// * `id` – grain ids, strictly increasing (rows are sorted by
    ///   `(frame, id)`).
    /// * `x`, `y` – centre positions, in metres.
    /// * `theta` – rotation angles, in radians (counter-clockwise).
    /// * `vx`, `vy` – centre velocities, in metres per second.
    /// * `omega` – angular velocities, in radians per second.
    ///
    /// # Errors
    /// [`RecordError::LengthMismatch`] if a slice has another length than
    /// `id`; [`RecordError::FrameOrder`] or [`RecordError::IdOrder`] if the
    /// order is broken (the frame is not buffered then); write errors of the
    /// automatic flush.
    #[allow(clippy::too_many_arguments)] // one slice per column, as recorded
    pub fn push_frame(
        &mut self,
        frame: i64,
        t: f64,
        id: &[i32],
        x: &[f64],
        y: &[f64],
        theta: &[f64],
        vx: &[f64],
        vy: &[f64],
        omega: &[f64],
    ) -> Result<(), RecordError> {
        columns::check_lengths(&[
            ("id", id.len()),
            ("x", x.len()),
            ("y", y.len()),
            ("theta", theta.len()),
            ("vx", vx.len()),
            ("vy", vy.len()),
            ("omega", omega.len()),
        ])?;
        if let Some(previous) = self.last_frame {
            if frame <= previous {
                return Err(RecordError::FrameOrder {
                    frame,
                    previous,
                    path: None,
                });
            }
        }
        for (position, pair) in id.windows(2).enumerate() {
            if pair[1] <= pair[0] {
                return Err(RecordError::IdOrder {
                    frame,
                    position: position + 1,
                    id: pair[1],
                    previous: pair[0],
                });
            }
        }
        let b = &mut self.buf;
        b.frame.extend(std::iter::repeat_n(frame, id.len()));
        b.t.extend(std::iter::repeat_n(t, id.len()));
        b.id.extend_from_slice(id);
        b.x.extend_from_slice(x);
        b.y.extend_from_slice(y);
        b.theta.extend_from_slice(theta);
        b.vx.extend_from_slice(vx);
        b.vy.extend_from_slice(vy);
        b.omega.extend_from_slice(omega);
        self.frames_buffered += 1;
        self.last_frame = Some(frame);
        if self.frames_buffered >= self.frames_per_part {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the buffered frames as the next part (temp file, fsync,
    /// rename, directory fsync). A no-op if nothing is buffered.
    ///
    /// # Returns
    /// The number of complete parts on disk, to store in a checkpoint.
    ///
    /// # Errors
    /// I/O or encoding errors naming the part file. The buffered frames are
    /// dropped then and no part is counted: the run should stop and resume
    /// from its last checkpoint.
    pub fn flush(&mut self) -> Result<u32, RecordError> {
        if self.frames_buffered == 0 {
            return Ok(self.parts_written);
        }
        let path = self.frames_dir.join(part_file_name(self.parts_written));
        // Hand the buffer to Arrow without copying; the next part gets a
        // buffer of the same capacity.
        let rows = self.buf.len();
        let b = std::mem::replace(&mut self.buf, FrameTable::with_capacity(rows));
        let frames = std::mem::take(&mut self.frames_buffered);
        let arrays: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from(b.frame)),
            Arc::new(Float64Array::from(b.t)),
            Arc::new(Int32Array::from(b.id)),
            Arc::new(Float64Array::from(b.x)),
            Arc::new(Float64Array::from(b.y)),
            Arc::new(Float64Array::from(b.theta)),
            Arc::new(Float64Array::from(b.vx)),
            Arc::new(Float64Array::from(b.vy)),
            Arc::new(Float64Array::from(b.omega)),
        ];
        let batch = columns::batch(&path, SPEC, arrays)?;
        let props = columns::writer_properties(&[0, 2], &["frame", "t", "id"]);
        columns::write_batch_atomic_on(&path, &batch, props, self.encoding_threads)?;
        self.parts_written += 1;
        self.frames_written += frames as u64;
        Ok(self.parts_written)
    }

    /// Flushes and closes the writer.
    ///
    /// # Returns
    /// `(parts_written, frames_written)`.
    pub fn finish(mut self) -> Result<(u32, u64), RecordError> {
        self.flush()?;
        Ok((self.parts_written, self.frames_written))
    }

    /// The number of complete parts on disk (kept ones included after a
    /// resume).
    pub fn parts_written(&self) -> u32 {
        self.parts_written
    }

    /// The number of frames in the parts on disk (flushed; kept ones included
    /// after a resume).
    pub fn frames_written(&self) -> u64 {
        self.frames_written
    }

    /// The number of frames buffered, not yet on disk.
    pub fn frames_buffered(&self) -> usize {
        self.frames_buffered
    }

    /// The last frame number pushed (buffered or on disk), if any.
    pub fn last_frame(&self) -> Option<i64> {
        self.last_frame
    }

    /// The `frames/` directory written to.
    pub fn frames_dir(&self) -> &Path {
        &self.frames_dir
    }

    fn prepare_dir(run_dir: &Path, frames_per_part: usize) -> Result<PathBuf, RecordError> {
        if frames_per_part == 0 {
            return Err(RecordError::InvalidArgument {
                name: "frames_per_part",
                value: "0".into(),
                reason: "a part holds at least one frame",
            });
        }
        if !run_dir.is_dir() {
            return Err(RecordError::io(
                run_dir,
                io::Error::new(io::ErrorKind::NotFound, "run directory does not exist"),
            ));
        }
        let frames_dir = run_dir.join(FRAMES_DIR);
        if !frames_dir.is_dir() {
            fs::create_dir(&frames_dir).map_err(|e| RecordError::io(&frames_dir, e))?;
            sync_dir(run_dir)?;
        }
        Ok(frames_dir)
    }

    fn with_state(
        frames_dir: PathBuf,
        frames_per_part: usize,
        parts_written: u32,
        frames_written: u64,
        last_frame: Option<i64>,
    ) -> Self {
        FrameWriter {
            frames_dir,
            frames_per_part,
            parts_written,
            frames_written,
            frames_buffered: 0,
            last_frame,
            buf: FrameTable::default(),
            encoding_threads: 1,
        }
    }

    /// Encodes the next parts on `threads` threads (the calling one and
    /// scoped others; 1 by default): the same files. A run sets the threads
    /// its steps use, whose second core is idle while it records.
    ///
    /// # Errors
    /// [`RecordError::InvalidArgument`] if `threads` is 0 (the setting is
    /// then unchanged).
    pub fn set_encoding_threads(&mut self, threads: usize) -> Result<(), RecordError> {
        if threads == 0 {
            return Err(RecordError::InvalidArgument {
                name: "threads",
                value: "0".into(),
                reason: "a part is encoded on at least one thread",
            });
        }
        self.encoding_threads = threads;
        Ok(())
    }
}

/// Recorded frames as a structure of arrays: one entry per grain per frame,
/// sorted by `(frame, id)`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameTable {
    /// Frame number.
    pub frame: Vec<i64>,
    /// Simulated time of the frame, in seconds.
    pub t: Vec<f64>,
    /// Grain id.
    pub id: Vec<i32>,
    /// Centre abscissa, in metres.
    pub x: Vec<f64>,
    /// Centre ordinate, in metres.
    pub y: Vec<f64>,
    /// Rotation angle, in radians (counter-clockwise).
    pub theta: Vec<f64>,
    /// Horizontal velocity, in metres per second.
    pub vx: Vec<f64>,
    /// Vertical velocity, in metres per second.
    pub vy: Vec<f64>,
    /// Angular velocity, in radians per second (counter-clockwise).
    pub omega: Vec<f64>,
}

impl FrameTable {
    /// The number of rows (grains times frames).
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// Whether the table has no row.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    fn with_capacity(rows: usize) -> Self {
        FrameTable {
            frame: Vec::with_capacity(rows),
            t: Vec::with_capacity(rows),
            id: Vec::with_capacity(rows),
            x: Vec::with_capacity(rows),
            y: Vec::with_capacity(rows),
            theta: Vec::with_capacity(rows),
            vx: Vec::with_capacity(rows),
            vy: Vec::with_capacity(rows),
            omega: Vec::with_capacity(rows),
        }
    }
}

/// Reads all frame parts of `run_dir`, concatenated in part order.
///
/// Meant for tests, resume checks and verification on the Rust side; the
/// analysis reads the parts lazily with polars instead. Memory is the whole
/// trajectory: 72 bytes a row.
///
/// # Errors
/// [`RecordError::MissingPart`] if the parts are not numbered without gaps;
/// a read error naming the part if one is damaged; [`RecordError::FrameOrder`]
/// if a part starts at or before the end of the previous one. A run without
/// a `frames/` directory gives an empty table.
pub fn read_frames(run_dir: &Path) -> Result<FrameTable, RecordError> {
    let frames_dir = run_dir.join(FRAMES_DIR);
    let parts = list_parts(&frames_dir)?;
    check_contiguous(&frames_dir, &parts)?;
    let mut table = FrameTable::default();
    for (_, path) in &parts {
        let mut reader = CheckedReader::open(path, SPEC)?;
        let first_row = table.len();
        while let Some(batch) = reader.next_batch()? {
            table.frame.extend_from_slice(batch.i64s("frame")?);
            table.t.extend_from_slice(batch.f64s("t")?);
            table.id.extend_from_slice(batch.i32s("id")?);
            table.x.extend_from_slice(batch.f64s("x")?);
            table.y.extend_from_slice(batch.f64s("y")?);
            table.theta.extend_from_slice(batch.f64s("theta")?);
            table.vx.extend_from_slice(batch.f64s("vx")?);
            table.vy.extend_from_slice(batch.f64s("vy")?);
            table.omega.extend_from_slice(batch.f64s("omega")?);
        }
        if first_row > 0 && first_row < table.len() {
            let (previous, first) = (table.frame[first_row - 1], table.frame[first_row]);
            if first <= previous {
                return Err(RecordError::FrameOrder {
                    frame: first,
                    previous,
                    path: Some(path.clone()),
                });
            }
        }
    }
    Ok(table)
}

/// The number of the last frame on disk in `run_dir`, or `None` if no frame
/// was written. Reads only the `frame` column of the last part.
///
/// # Errors
/// [`RecordError::MissingPart`] if the parts are not numbered without gaps;
/// a read error naming the last part if it is damaged.
pub fn last_frame(run_dir: &Path) -> Result<Option<i64>, RecordError> {
    let frames_dir = run_dir.join(FRAMES_DIR);
    let parts = list_parts(&frames_dir)?;
    check_contiguous(&frames_dir, &parts)?;
    for (_, path) in parts.iter().rev() {
        if let Some(last) = summarise_part(path)?.last {
            return Ok(Some(last));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::{part_file_name, part_index};

    #[test]
    fn part_names_round_trip_and_temp_files_are_not_parts() {
        assert_eq!(part_file_name(3), "part-00003.parquet");
        assert_eq!(part_index(&part_file_name(3)), Some(3));
        assert_eq!(part_index(&part_file_name(123_456)), Some(123_456));
        assert_eq!(part_index("part-00003.parquet.tmp-99"), None);
        assert_eq!(part_index("part-.parquet"), None);
        assert_eq!(part_index("part-0x1.parquet"), None);
    }
}
