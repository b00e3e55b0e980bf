//! Round trips and failure modes of the run format (`cdsolver::recording`):
//! every value comes back bit for bit, resume leaves the frame parts numbered
//! without gaps or duplicates, and damaged files are refused with an error
//! naming them (never a panic).

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use cdsolver::recording::{
    last_frame, part_file_name, read_frames, read_grains, read_meta, remove_stale_temps,
    write_atomic, write_grains, write_meta, FrameTable, FrameWriter, RecordError, StepLog, StepRow,
    FRAMES_DIR, GRAINS_FILE, STEPS_FILE,
};

/// A fresh, empty run directory under Cargo's per-target temp folder.
fn run_dir(name: &str) -> PathBuf {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("recording_roundtrip")
        .join(format!("{name}-{}-{n}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// Values that a lossy float path would mangle: signed zero, subnormals,
/// infinities, NaNs with payloads, extremes.
const AWKWARD: [f64; 9] = [
    -0.0,
    f64::MIN_POSITIVE / 3.0,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::MAX,
    f64::MIN,
    1.0 / 3.0,
    -2.5e-300,
    0.1 + 0.2,
];

fn nan_with_payload(payload: u64) -> f64 {
    f64::from_bits(0x7ff8_0000_0000_0000 | (payload & 0x0007_ffff_ffff_ffff))
}

/// A deterministic, awkward value for grain `i` of frame `f`, column `c`.
fn value(f: i64, i: usize, c: u64) -> f64 {
    let k = (f as u64).wrapping_mul(1_000_003) ^ (i as u64).wrapping_mul(7919) ^ c;
    match k % 13 {
        0..=8 => AWKWARD[(k % 9) as usize],
        9 => nan_with_payload(k),
        _ => (k as f64).sin() * 1e-3 + f as f64 * 1e-4,
    }
}

const GRAINS: usize = 37;

/// The columns of frame `f` for `GRAINS` grains.
struct Frame {
    frame: i64,
    t: f64,
    id: Vec<i32>,
    cols: [Vec<f64>; 6],
}

fn frame(f: i64) -> Frame {
    Frame {
        frame: f,
        t: f as f64 * 1e-3,
        id: (0..GRAINS as i32).map(|i| i * 2 + 1).collect(),
        cols: std::array::from_fn(|c| (0..GRAINS).map(|i| value(f, i, c as u64)).collect()),
    }
}

fn push(writer: &mut FrameWriter, fr: &Frame) -> Result<(), RecordError> {
    let [x, y, theta, vx, vy, omega] = &fr.cols;
    writer.push_frame(fr.frame, fr.t, &fr.id, x, y, theta, vx, vy, omega)
}

/// What `read_frames` should give for frames `frames`, in order.
fn expected_table(frames: impl IntoIterator<Item = i64>) -> FrameTable {
    let mut table = FrameTable::default();
    for f in frames {
        let fr = frame(f);
        table.frame.extend(std::iter::repeat_n(fr.frame, GRAINS));
        table.t.extend(std::iter::repeat_n(fr.t, GRAINS));
        table.id.extend_from_slice(&fr.id);
        let [x, y, theta, vx, vy, omega] = fr.cols;
        table.x.extend(x);
        table.y.extend(y);
        table.theta.extend(theta);
        table.vx.extend(vx);
        table.vy.extend(vy);
        table.omega.extend(omega);
    }
    table
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Compares two frame tables column by column, floats by their bits.
fn assert_same_frames(found: &FrameTable, expected: &FrameTable) {
    assert_eq!(found.frame, expected.frame, "frame");
    assert_eq!(found.id, expected.id, "id");
    for (name, a, b) in [
        ("t", &found.t, &expected.t),
        ("x", &found.x, &expected.x),
        ("y", &found.y, &expected.y),
        ("theta", &found.theta, &expected.theta),
        ("vx", &found.vx, &expected.vx),
        ("vy", &found.vy, &expected.vy),
        ("omega", &found.omega, &expected.omega),
    ] {
        assert_eq!(bits(a), bits(b), "column {name}");
    }
}

fn part_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir.join(FRAMES_DIR))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn all_names(dir: &Path) -> Vec<String> {
    let mut names = Vec::new();
    for entry in fs::read_dir(dir).unwrap() {
        let entry = entry.unwrap();
        names.push(entry.file_name().to_string_lossy().into_owned());
        if entry.file_type().unwrap().is_dir() {
            names.extend(all_names(&entry.path()));
        }
    }
    names
}

/// Writes frames `0..n` with `per_part` frames per part and flushes.
fn write_frames(dir: &Path, n: i64, per_part: usize) -> FrameWriter {
    let mut writer = FrameWriter::create(dir, per_part).unwrap();
    for f in 0..n {
        push(&mut writer, &frame(f)).unwrap();
    }
    writer.flush().unwrap();
    writer
}

fn step_row(step: i64) -> StepRow {
    StepRow {
        step,
        t: step as f64 * 2e-4,
        contacts: 10_000 + step,
        iterations: 37 + step % 5,
        residual: value(step, 0, 1),
        max_overlap_d: value(step, 1, 2),
        kinetic_energy: value(step, 2, 3),
        detect_s: value(step, 3, 4),
        solve_s: nan_with_payload(step as u64 + 1),
    }
}

fn assert_same_steps(found: &[StepRow], expected: &[StepRow]) {
    assert_eq!(found.len(), expected.len());
    for (a, b) in found.iter().zip(expected) {
        assert_eq!(a.step, b.step);
        assert_eq!((a.contacts, a.iterations), (b.contacts, b.iterations));
        let fa = [
            a.t,
            a.residual,
            a.max_overlap_d,
            a.kinetic_energy,
            a.detect_s,
            a.solve_s,
        ];
        let fb = [
            b.t,
            b.residual,
            b.max_overlap_d,
            b.kinetic_energy,
            b.detect_s,
            b.solve_s,
        ];
        assert_eq!(bits(&fa), bits(&fb), "step {}", a.step);
    }
}

/// Asserts `err` is a refusal of `file` (by variant and by message).
fn assert_refuses(err: RecordError, file: &Path) {
    let message = err.to_string();
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        message.contains(&name),
        "message {message:?} does not name {name}"
    );
    match err {
        RecordError::Corrupt { path, .. }
        | RecordError::MissingColumn { path, .. }
        | RecordError::WrongType { path, .. } => assert_eq!(path, file),
        other => panic!("expected a refusal of {}, got {other:?}", file.display()),
    }
}

#[test]
fn grains_round_trip_exactly() {
    let dir = run_dir("grains");
    let ids: Vec<i32> = (0..100).collect();
    let radius: Vec<f64> = (0..100)
        .map(|i| 0.002 + value(0, i, 9).abs() % 1e-3)
        .collect();
    let mass: Vec<f64> = (0..100).map(|i| value(1, i, 5)).collect();
    let fixed: Vec<bool> = (0..100).map(|i| i % 7 == 0).collect();
    write_grains(&dir, &ids, &radius, &mass, &fixed).unwrap();
    let table = read_grains(&dir).unwrap();
    assert_eq!(table.len(), 100);
    assert_eq!(table.id, ids);
    assert_eq!(bits(&table.radius), bits(&radius));
    assert_eq!(bits(&table.mass), bits(&mass));
    assert_eq!(table.fixed, fixed);
}

#[test]
fn frames_round_trip_exactly_over_several_parts() {
    let dir = run_dir("frames");
    let mut writer = FrameWriter::create(&dir, 3).unwrap();
    for f in 0..8 {
        push(&mut writer, &frame(f * 5)).unwrap();
    }
    // Two full parts were written automatically; two frames are buffered.
    assert_eq!((writer.parts_written(), writer.frames_written()), (2, 6));
    assert_eq!(writer.frames_buffered(), 2);
    assert_eq!(writer.flush().unwrap(), 3);
    assert_eq!(
        writer.flush().unwrap(),
        3,
        "flush with nothing buffered is a no-op"
    );
    assert_eq!(writer.finish().unwrap(), (3, 8));
    assert_eq!(
        part_names(&dir),
        [part_file_name(0), part_file_name(1), part_file_name(2)]
    );
    let table = read_frames(&dir).unwrap();
    assert_eq!(table.len(), 8 * GRAINS);
    assert_same_frames(&table, &expected_table((0..8).map(|f| f * 5)));
    assert_eq!(last_frame(&dir).unwrap(), Some(35));
}

#[test]
fn a_run_without_frames_reads_as_empty() {
    let dir = run_dir("no-frames");
    assert!(read_frames(&dir).unwrap().is_empty());
    assert_eq!(last_frame(&dir).unwrap(), None);
    let writer = FrameWriter::create(&dir, 4).unwrap();
    assert_eq!(writer.finish().unwrap(), (0, 0));
    assert_eq!(last_frame(&dir).unwrap(), None);
}

#[test]
fn steps_round_trip_exactly() {
    let dir = run_dir("steps");
    let mut log = StepLog::new();
    for step in 0..1000 {
        log.push(step_row(step));
    }
    log.write(&dir).unwrap();
    let read = StepLog::read(&dir, i64::MAX).unwrap();
    assert_same_steps(read.rows(), log.rows());
    assert_eq!(read.last_step(), Some(999));
}

#[test]
fn step_log_read_keeps_the_rows_up_to_the_checkpoint_step() {
    let dir = run_dir("steps-truncate");
    let mut log = StepLog::new();
    for step in 0..500 {
        log.push(step_row(step));
    }
    log.write(&dir).unwrap();
    let kept = StepLog::read(&dir, 249).unwrap();
    assert_eq!(kept.len(), 250);
    assert_same_steps(kept.rows(), &log.rows()[..250]);
    assert!(StepLog::read(&dir, -1).unwrap().is_empty());
    // Resume: the kept rows plus the redone steps rewrite the file.
    let mut resumed = kept;
    for step in 250..300 {
        resumed.push(step_row(step));
    }
    resumed.write(&dir).unwrap();
    assert_same_steps(
        StepLog::read(&dir, i64::MAX).unwrap().rows(),
        &log.rows()[..300],
    );
}

#[test]
fn step_log_refuses_steps_out_of_order() {
    let dir = run_dir("steps-order");
    let mut log = StepLog::new();
    log.push(step_row(3));
    log.push(step_row(3));
    let err = log.write(&dir).unwrap_err();
    assert!(
        matches!(
            err,
            RecordError::StepOrder {
                step: 3,
                previous: 3,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(!dir.join(STEPS_FILE).exists());
}

#[test]
fn resume_deletes_the_parts_after_the_checkpoint_and_numbering_continues() {
    let dir = run_dir("resume");
    let writer = write_frames(&dir, 10, 2); // parts 0..5, frames 0..10
    assert_eq!(writer.parts_written(), 5);
    drop(writer);

    // The checkpoint was taken after part 1 (frames 0..4).
    let mut writer = FrameWriter::resume(&dir, 2, 2).unwrap();
    assert_eq!(writer.parts_written(), 2);
    assert_eq!(writer.frames_written(), 4);
    assert_eq!(writer.last_frame(), Some(3));
    assert_eq!(part_names(&dir), [part_file_name(0), part_file_name(1)]);

    // Frames already on disk cannot be pushed again.
    let err = push(&mut writer, &frame(3)).unwrap_err();
    assert!(
        matches!(
            err,
            RecordError::FrameOrder {
                frame: 3,
                previous: 3,
                ..
            }
        ),
        "{err:?}"
    );

    for f in 4..9 {
        push(&mut writer, &frame(f)).unwrap();
    }
    assert_eq!(writer.finish().unwrap(), (5, 9));
    assert_eq!(
        part_names(&dir),
        (0..5).map(part_file_name).collect::<Vec<_>>(),
        "parts numbered without gaps or duplicates"
    );
    assert_same_frames(&read_frames(&dir).unwrap(), &expected_table(0..9));
    assert_eq!(last_frame(&dir).unwrap(), Some(8));

    // Resuming with all parts kept deletes nothing; with none, everything.
    assert_eq!(FrameWriter::resume(&dir, 2, 5).unwrap().frames_written(), 9);
    assert_eq!(FrameWriter::resume(&dir, 2, 0).unwrap().frames_written(), 0);
    assert!(part_names(&dir).is_empty());
}

#[test]
fn resume_refuses_to_keep_parts_that_are_missing() {
    let dir = run_dir("resume-missing");
    drop(write_frames(&dir, 4, 2)); // parts 0, 1
    let err = FrameWriter::resume(&dir, 2, 3).unwrap_err();
    assert!(
        matches!(err, RecordError::MissingPart { index: 2, .. }),
        "{err:?}"
    );
    fs::remove_file(dir.join(FRAMES_DIR).join(part_file_name(0))).unwrap();
    let err = FrameWriter::resume(&dir, 2, 2).unwrap_err();
    assert!(
        matches!(err, RecordError::MissingPart { index: 0, .. }),
        "{err:?}"
    );
    let err = read_frames(&dir).unwrap_err();
    assert!(
        matches!(err, RecordError::MissingPart { index: 0, .. }),
        "{err:?}"
    );
}

#[test]
fn create_refuses_a_frames_folder_that_has_parts() {
    let dir = run_dir("create-twice");
    drop(write_frames(&dir, 3, 2));
    let err = FrameWriter::create(&dir, 2).unwrap_err();
    assert!(
        matches!(err, RecordError::PartsExist { count: 2, .. }),
        "{err:?}"
    );
    let err = FrameWriter::create(&dir, 0).unwrap_err();
    assert!(matches!(
        err,
        RecordError::InvalidArgument {
            name: "frames_per_part",
            ..
        }
    ));
}

#[test]
fn push_frame_names_the_column_of_another_length_and_checks_order() {
    let dir = run_dir("push-errors");
    let mut writer = FrameWriter::create(&dir, 10).unwrap();
    let fr = frame(0);
    let [x, y, theta, vx, vy, omega] = &fr.cols;
    let err = writer
        .push_frame(0, 0.0, &fr.id, x, y, &theta[1..], vx, vy, omega)
        .unwrap_err();
    assert!(err.to_string().contains("`theta`"), "{err}");
    assert!(
        matches!(
            err,
            RecordError::LengthMismatch {
                column: "theta",
                reference: "id",
                expected: 37,
                found: 36
            }
        ),
        "{err:?}"
    );
    let mut ids = fr.id.clone();
    ids.swap(4, 5);
    let err = writer
        .push_frame(0, 0.0, &ids, x, y, theta, vx, vy, omega)
        .unwrap_err();
    assert!(
        matches!(err, RecordError::IdOrder { position: 5, .. }),
        "{err:?}"
    );
    assert_eq!(
        writer.frames_buffered(),
        0,
        "refused frames are not buffered"
    );
    push(&mut writer, &fr).unwrap();
    let err = push(&mut writer, &frame(0)).unwrap_err();
    assert!(matches!(err, RecordError::FrameOrder { .. }), "{err:?}");

    let err = write_grains(&dir, &[0, 1], &[1.0, 2.0], &[1.0], &[false, true]).unwrap_err();
    assert!(
        matches!(
            err,
            RecordError::LengthMismatch {
                column: "mass",
                expected: 2,
                found: 1,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn a_truncated_part_is_refused_naming_the_file() {
    let dir = run_dir("truncated");
    drop(write_frames(&dir, 6, 2));
    let part = dir.join(FRAMES_DIR).join(part_file_name(1));
    let full = fs::read(&part).unwrap();
    fs::write(&part, &full[..full.len() / 2]).unwrap();

    assert_refuses(read_frames(&dir).unwrap_err(), &part);
    assert_refuses(FrameWriter::resume(&dir, 2, 2).unwrap_err(), &part);
    // Keeping only part 0 deletes the damaged part instead.
    assert_eq!(FrameWriter::resume(&dir, 2, 1).unwrap().frames_written(), 2);

    // Every truncation length is refused, none panics.
    let step = (full.len() / 97).max(1);
    for len in (0..full.len()).step_by(step).chain([full.len() - 1]) {
        fs::write(&part, &full[..len]).unwrap();
        let result = std::panic::catch_unwind(|| read_frames(&dir));
        let err =
            result.unwrap_or_else(|_| panic!("reading a part truncated to {len} bytes panicked"));
        assert_refuses(err.unwrap_err(), &part);
    }
}

#[test]
fn damaged_bytes_never_panic() {
    // parquet 60 panics on about 1 in 700 such files (footer offsets,
    // dictionary and byte-stream-split decoders); the readers must turn
    // those into errors naming the file.
    let dir = run_dir("bitflip");
    drop(write_frames(&dir, 2, 2));
    let part = dir.join(FRAMES_DIR).join(part_file_name(0));
    let full = fs::read(&part).unwrap();
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut random = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut refused = 0;
    for _ in 0..3000 {
        let mut bytes = full.clone();
        for _ in 0..1 + random() % 4 {
            let at = random() as usize % bytes.len();
            bytes[at] = match random() % 3 {
                0 => bytes[at] ^ (1 << (random() % 8)),
                1 => random() as u8,
                _ => 0xff,
            };
        }
        fs::write(&part, &bytes).unwrap();
        match std::panic::catch_unwind(|| read_frames(&dir)) {
            Err(_) => panic!("reading a damaged part panicked"),
            Ok(Err(err)) => {
                assert!(err.to_string().contains("part-00000.parquet"), "{err}");
                refused += 1;
            }
            // A damaged value or an unchecked statistic decodes to other
            // numbers; that is not detectable without page checksums.
            Ok(Ok(_)) => {}
        }
    }
    assert!(refused > 0);
}

#[test]
fn a_garbage_file_is_refused_naming_the_file() {
    let dir = run_dir("garbage");
    let garbage = b"PAR1 this is not a parquet file at all, just text PAR1";
    for name in [GRAINS_FILE, STEPS_FILE] {
        fs::write(dir.join(name), garbage).unwrap();
    }
    assert_refuses(read_grains(&dir).unwrap_err(), &dir.join(GRAINS_FILE));
    assert_refuses(StepLog::read(&dir, 10).unwrap_err(), &dir.join(STEPS_FILE));
    fs::create_dir(dir.join(FRAMES_DIR)).unwrap();
    let part = dir.join(FRAMES_DIR).join(part_file_name(0));
    fs::write(&part, b"").unwrap();
    assert_refuses(read_frames(&dir).unwrap_err(), &part);
    assert_refuses(last_frame(&dir).unwrap_err(), &part);
}

#[test]
fn a_file_of_another_table_or_type_is_refused_naming_the_column() {
    let dir = run_dir("foreign");
    let mut log = StepLog::new();
    log.push(step_row(0));
    log.write(&dir).unwrap();
    fs::copy(dir.join(STEPS_FILE), dir.join(GRAINS_FILE)).unwrap();
    let err = read_grains(&dir).unwrap_err();
    assert!(
        matches!(err, RecordError::MissingColumn { column: "id", .. }),
        "{err:?}"
    );
    assert_refuses(err, &dir.join(GRAINS_FILE));

    // A grains table whose id is Int64 (what a careless pandas export does).
    use arrow_array::{ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch};
    let batch = RecordBatch::try_from_iter([
        ("id", Arc::new(Int64Array::from(vec![0i64, 1])) as ArrayRef),
        (
            "radius",
            Arc::new(Float64Array::from(vec![1.0, 2.0])) as ArrayRef,
        ),
        (
            "mass",
            Arc::new(Float64Array::from(vec![1.0, 2.0])) as ArrayRef,
        ),
        (
            "fixed",
            Arc::new(BooleanArray::from(vec![false, true])) as ArrayRef,
        ),
    ])
    .unwrap();
    let file = fs::File::create(dir.join(GRAINS_FILE)).unwrap();
    let mut writer = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None).unwrap();
    writer.write(&batch).unwrap();
    writer.close().unwrap();
    let err = read_grains(&dir).unwrap_err();
    assert!(
        matches!(&err, RecordError::WrongType { column: "id", expected, found, .. }
            if expected == "Int32" && found == "Int64"),
        "{err:?}"
    );
    assert_refuses(err, &dir.join(GRAINS_FILE));

    // Nulls in a column are refused too.
    let batch = RecordBatch::try_from_iter([
        (
            "id",
            Arc::new(arrow_array::Int32Array::from(vec![Some(0), None])) as ArrayRef,
        ),
        (
            "radius",
            Arc::new(Float64Array::from(vec![1.0, 2.0])) as ArrayRef,
        ),
        (
            "mass",
            Arc::new(Float64Array::from(vec![1.0, 2.0])) as ArrayRef,
        ),
        (
            "fixed",
            Arc::new(BooleanArray::from(vec![false, true])) as ArrayRef,
        ),
    ])
    .unwrap();
    let file = fs::File::create(dir.join(GRAINS_FILE)).unwrap();
    let mut writer = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None).unwrap();
    writer.write(&batch).unwrap();
    writer.close().unwrap();
    let err = read_grains(&dir).unwrap_err();
    assert!(
        matches!(
            err,
            RecordError::NullValues {
                column: "id",
                count: 1,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn atomic_writes_leave_no_temp_files() {
    let dir = run_dir("atomic");
    write_meta(
        &dir,
        &serde_json::json!({"format_version": 1, "status": "running"}),
    )
    .unwrap();
    write_grains(&dir, &[0], &[0.0025], &[1.9e-6], &[false]).unwrap();
    let mut log = StepLog::new();
    log.push(step_row(0));
    log.write(&dir).unwrap();
    log.write(&dir).unwrap();
    drop(write_frames(&dir, 7, 3));
    let names = all_names(&dir);
    assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");

    // A failing writer leaves the previous file intact and no temp file.
    let target = dir.join("note.txt");
    write_atomic(&target, |f| std::io::Write::write_all(f, b"old")).unwrap();
    let err = write_atomic(&target, |f| {
        std::io::Write::write_all(f, b"half-written")?;
        Err(std::io::Error::other("disk on fire"))
    })
    .unwrap_err();
    assert!(err.to_string().contains("note.txt"), "{err}");
    assert_eq!(fs::read(&target).unwrap(), b"old");
    assert!(all_names(&dir).iter().all(|n| !n.contains(".tmp-")));
}

#[test]
fn stale_temp_files_are_removed() {
    let dir = run_dir("stale");
    drop(write_frames(&dir, 4, 2));
    // What a process killed mid-write (pid 4000000000, not ours) leaves.
    fs::write(dir.join("steps.parquet.tmp-4000000000"), b"half").unwrap();
    let own = format!("run.json.tmp-{}", std::process::id());
    fs::write(dir.join(&own), b"in progress").unwrap();
    let frames = dir.join(FRAMES_DIR);
    fs::write(frames.join("part-00002.parquet.tmp-4000000000"), b"half").unwrap();
    // A user's files that look like temporaries are not the kernel's.
    for name in ["data.tmp-1", "notes.json.tmp-4000000000"] {
        fs::write(dir.join(name), b"keep").unwrap();
    }

    assert_eq!(remove_stale_temps(&dir).unwrap(), 1);
    assert!(
        dir.join(&own).exists(),
        "the current process's temp files are kept"
    );
    assert!(dir.join("data.tmp-1").exists() && dir.join("notes.json.tmp-4000000000").exists());
    // Resume clears frames/ and ignores the temp file as a part.
    let writer = FrameWriter::resume(&dir, 2, 2).unwrap();
    assert_eq!(writer.parts_written(), 2);
    assert_eq!(part_names(&dir), [part_file_name(0), part_file_name(1)]);
    assert_eq!(remove_stale_temps(&dir.join("missing")).unwrap(), 0);
}

#[test]
fn meta_round_trips_and_refuses_non_objects() {
    let dir = run_dir("meta");
    let meta = serde_json::json!({
        "format_version": 1,
        "kind": "collapse",
        "status": "complete",
        "error": null,
        "config": {"bond": 20.0, "dt": 2e-4},
        "seed": 7,
        "bond": 20.0,
        "dt": 0.0002,
        "T": 0.1515,
        "frames_written": 500,
    });
    write_meta(&dir, &meta).unwrap();
    assert_eq!(read_meta(&dir).unwrap(), meta);

    let err = write_meta(&dir, &serde_json::json!([1, 2])).unwrap_err();
    assert!(
        matches!(
            err,
            RecordError::NotAnObject {
                found: "an array",
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(
        read_meta(&dir).unwrap(),
        meta,
        "a refused write changes nothing"
    );

    fs::write(dir.join("run.json"), b"{\"status\": \"runn").unwrap();
    let err = read_meta(&dir).unwrap_err();
    assert!(matches!(err, RecordError::Json { .. }), "{err:?}");
    assert!(err.to_string().contains("run.json"), "{err}");
    fs::write(dir.join("run.json"), b"\"complete\"").unwrap();
    assert!(matches!(
        read_meta(&dir),
        Err(RecordError::NotAnObject { .. })
    ));
    fs::remove_file(dir.join("run.json")).unwrap();
    assert!(matches!(read_meta(&dir), Err(RecordError::Io { .. })));
}

/// A part encoded on 2 or 3 threads is the file one thread writes, byte
/// for byte, with parts of one row group and of several (here 3 x 60,000
/// grains x 2 frames over the 131,072 rows of a row group), and it reads
/// back bit for bit.
#[test]
fn frame_parts_encoded_on_threads_are_the_same_files() {
    let grains = 60_000;
    let id: Vec<i32> = (0..grains as i32).collect();
    let cols: Vec<[Vec<f64>; 6]> = (0..6i64)
        .map(|f| std::array::from_fn(|c| (0..grains).map(|i| value(f, i, c as u64)).collect()))
        .collect();
    let write = |threads: usize, frames_per_part: usize| {
        let dir = run_dir(&format!("threads-{threads}-{frames_per_part}"));
        let mut writer = FrameWriter::create(&dir, frames_per_part).unwrap();
        writer.set_encoding_threads(threads).unwrap();
        for (f, [x, y, theta, vx, vy, omega]) in cols.iter().enumerate() {
            writer
                .push_frame(f as i64, f as f64 * 1e-3, &id, x, y, theta, vx, vy, omega)
                .unwrap();
        }
        assert_eq!(writer.finish().unwrap().1, 6);
        dir
    };
    for frames_per_part in [1, 3] {
        let one = write(1, frames_per_part);
        let parts = fs::read_dir(one.join(FRAMES_DIR)).unwrap().count();
        assert_eq!(parts, 6 / frames_per_part);
        for threads in [2, 3] {
            let other = write(threads, frames_per_part);
            for k in 0..parts as u32 {
                let name = part_file_name(k);
                let a = fs::read(one.join(FRAMES_DIR).join(&name)).unwrap();
                let b = fs::read(other.join(FRAMES_DIR).join(&name)).unwrap();
                assert!(
                    a == b,
                    "{name} at {threads} threads, {frames_per_part} frames a part"
                );
            }
            let back = read_frames(&other).unwrap();
            assert_eq!(back.len(), 6 * grains);
            let last = &cols[5][3];
            assert!(back.vx[5 * grains..]
                .iter()
                .zip(last)
                .all(|(p, q)| p.to_bits() == q.to_bits()));
        }
    }
}

#[test]
fn zero_encoding_threads_are_refused_by_name() {
    let dir = run_dir("zero-threads");
    let mut writer = FrameWriter::create(&dir, 2).unwrap();
    let err = writer.set_encoding_threads(0).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("threads") && text.contains('0'), "{text}");
    assert!(matches!(
        err,
        RecordError::InvalidArgument {
            name: "threads",
            ..
        }
    ));
    // The writer still works, on its one thread.
    push(&mut writer, &frame(0)).unwrap();
    assert_eq!(writer.finish().unwrap(), (1, 1));
}
