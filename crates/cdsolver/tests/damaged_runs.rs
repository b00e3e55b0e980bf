//! Damaged run directories and bad run options: a resume or a restart that
//! cannot go on says why, naming the file and the key, and changes nothing
//! on disk; what it needs is read before anything is removed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use cdsolver::recording::{read_frames, read_meta, write_meta};
use cdsolver::runs::{self, RunOptions};
use cdsolver::scenario::StepConfig;
use cdsolver::CdError;
use serde_json::{json, Value};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cdsolver-damaged-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn config() -> StepConfig {
    StepConfig {
        grains: 120,
        width: 0.05,
        ..StepConfig::paper()
    }
}

/// Every file under `dir` with its bytes: what a refused resume must leave.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// A collapse "killed" after `steps` steps: with a checkpoint at every
/// step, or (`checkpoints = false`) before its first one, with frame parts
/// of 4 frames on disk all the same.
fn killed_collapse(dep: &Path, name: &str, steps: u64, checkpoints: bool) -> PathBuf {
    let out = tmp(name);
    let mut opts = RunOptions {
        checkpoint_interval: if checkpoints {
            Duration::ZERO
        } else {
            Duration::from_secs(3600)
        },
        frames_per_part: 4,
        stop_after_steps: Some(steps),
        ..RunOptions::default()
    };
    assert!(runs::collapse(dep, 20.0, 0.03, &out, &mut opts).is_err());
    assert_eq!(out.join("checkpoint.bin").exists(), checkpoints);
    out
}

fn edit_meta(dir: &Path, key: &str, value: Value) {
    let mut meta = read_meta(dir).unwrap();
    meta[key] = value;
    write_meta(dir, &meta).unwrap();
}

fn resume_error(dir: &Path) -> CdError {
    runs::resume(dir, &mut RunOptions::default()).unwrap_err()
}

#[test]
fn a_restart_that_cannot_happen_changes_nothing_on_disk() {
    let dep = tmp("dep-restart");
    runs::deposit(&config(), 1, &dep, &mut RunOptions::default()).unwrap();
    let straight = tmp("straight-restart");
    runs::collapse(&dep, 20.0, 0.03, &straight, &mut RunOptions::default()).unwrap();
    let run = killed_collapse(&dep, "restart", 60, false);
    assert!(run.join("frames").read_dir().unwrap().count() > 0);
    let good = read_meta(&run).unwrap();
    for (key, value, said) in [
        // A deposit moved away: its path in run.json names nothing.
        (
            "deposit",
            json!("/nonexistent/deposit"),
            "it does not exist",
        ),
        ("bond", json!("5"), "`bond` is \"5\", not a number"),
        ("until", json!("0.05"), "`until` is \"0.05\", not a number"),
        ("seed", json!(-1), "`seed` is -1, not an integer >= 0"),
        ("kind", json!(7), "`kind` is 7, not a string"),
        (
            "solver_overrides",
            json!([1]),
            "`solver_overrides` is [1], not a table or null",
        ),
    ] {
        edit_meta(&run, key, value);
        let before = snapshot(&run);
        let e = resume_error(&run);
        assert!(e.to_string().contains(said), "{key}: {e}");
        assert!(e.is_bad_input(), "{key}: {e:?}");
        assert_eq!(
            snapshot(&run),
            before,
            "{key}: the refused restart changed files"
        );
        write_meta(&run, &good).unwrap();
    }
    // Put right, the restart runs from t = 0 and gives the straight run.
    let s = runs::resume(&run, &mut RunOptions::default()).unwrap();
    assert_eq!(s.status, "complete");
    let (a, b) = (read_frames(&straight).unwrap(), read_frames(&run).unwrap());
    assert_eq!(a.frame, b.frame);
    assert!(a
        .x
        .iter()
        .zip(&b.x)
        .all(|(p, q)| p.to_bits() == q.to_bits()));
    for d in [dep, straight, run] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn a_lost_checkpoint_is_refused_rather_than_the_run_started_again() {
    let dep = tmp("dep-lost");
    runs::deposit(&config(), 2, &dep, &mut RunOptions::default()).unwrap();
    let run = killed_collapse(&dep, "lost", 37, true);
    std::fs::remove_file(run.join("checkpoint.bin")).unwrap();
    let before = snapshot(&run);
    let e = resume_error(&run);
    let text = e.to_string();
    assert!(
        text.contains("checkpoint.bin: missing") && text.contains("checkpoint was lost"),
        "{text}"
    );
    assert!(
        matches!(e, CdError::Damaged(_)) && e.is_bad_input(),
        "{e:?}"
    );
    assert_eq!(snapshot(&run), before, "the frames on disk are kept");
    for d in [dep, run] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn a_resume_reads_every_file_it_goes_on_from_before_changing_any() {
    let dep = tmp("dep-files");
    runs::deposit(&config(), 3, &dep, &mut RunOptions::default()).unwrap();
    // Killed after 37 steps with a checkpoint at every step: parts of 4
    // frames, the last ones past the checkpoint's count dropped on resume.
    let run = killed_collapse(&dep, "files", 37, true);
    for (file, said) in [
        (
            "grains.parquet",
            "grains.parquet is not a readable Parquet file",
        ),
        (
            "steps.parquet",
            "steps.parquet is not a readable Parquet file",
        ),
    ] {
        let path = run.join(file);
        let good = std::fs::read(&path).unwrap();
        std::fs::write(&path, &good[..100]).unwrap();
        let before = snapshot(&run);
        let e = resume_error(&run);
        assert!(e.to_string().contains(said), "{file}: {e}");
        assert!(matches!(e, CdError::Damaged(_)), "{file}: {e:?}");
        assert_eq!(snapshot(&run), before, "{file}: files changed");
        std::fs::write(&path, &good).unwrap();
    }
    // run.json edited since the checkpoint: refused by key, not carried on.
    let good = read_meta(&run).unwrap();
    for (key, value, said) in [
        ("bond", json!("5"), "`bond` is \"5\", not a number"),
        (
            "bond",
            json!(5.0),
            "`bond` is 5.0, not 20 (its checkpoint's)",
        ),
        (
            "until",
            json!(1.0),
            "`until` is 1.0, not 0.03 (its checkpoint's)",
        ),
        ("seed", json!(4), "`seed` is 4, not 3 (its checkpoint's)"),
        (
            "kind",
            json!("deposit"),
            "not \"collapse\" (its checkpoint's)",
        ),
    ] {
        edit_meta(&run, key, value);
        let e = resume_error(&run);
        assert!(e.to_string().contains(said), "{key}: {e}");
        write_meta(&run, &good).unwrap();
    }
    assert_eq!(
        runs::resume(&run, &mut RunOptions::default())
            .unwrap()
            .status,
        "complete"
    );
    for d in [dep, run] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn the_checkpoint_interval_is_a_duration_or_an_error_naming_the_field() {
    assert_eq!(
        runs::checkpoint_interval("every", 0.0).unwrap(),
        Duration::ZERO
    );
    assert_eq!(
        runs::checkpoint_interval("every", 2.5).unwrap(),
        Duration::from_millis(2500)
    );
    for bad in [-1.0, f64::NAN, f64::INFINITY, 1e20] {
        let e = runs::checkpoint_interval("every", bad).unwrap_err();
        assert!(e.to_string().contains("`every`"), "{bad}: {e}");
        assert!(e.is_bad_input());
    }
}

#[test]
fn a_collapse_shorter_than_a_step_is_refused_and_run_json_has_the_step_it_takes() {
    let dep = tmp("dep-dt");
    runs::deposit(&config(), 4, &dep, &mut RunOptions::default()).unwrap();
    let out = tmp("short");
    let e = runs::collapse(&dep, 0.0, 1e-9, &out, &mut RunOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("`until`") && e.to_string().contains("dt = "),
        "{e}"
    );
    assert!(!out.exists());
    // A solver override of dt: run.json says the step the collapse takes.
    let over = tmp("dt-over");
    runs::collapse_with_solver(
        &dep,
        0.0,
        0.004,
        None,
        &json!({"dt": 1e-4}),
        &over,
        &mut RunOptions::default(),
    )
    .unwrap();
    let meta = read_meta(&over).unwrap();
    assert_eq!(meta["dt"], 1e-4);
    let frame_interval = meta["frame_interval"].as_f64().unwrap();
    assert_eq!(meta["frame_dt"].as_f64().unwrap(), 1e-4 * frame_interval);
    for d in [dep, over] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn a_bad_thread_cap_is_refused_before_the_binary_writes_a_run() {
    // The binary in its own process: the variable is process-wide, and
    // the other tests of this file step worlds that read it.
    let out = tmp("threads-env");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_cdsolver"))
        .args(["--quiet", "deposit", "--demo", "--out"])
        .arg(&out)
        .env("GRANSTEP_MAX_THREADS", "0")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&status.stderr);
    assert_eq!(status.status.code(), Some(2), "{err}");
    assert!(err.contains("GRANSTEP_MAX_THREADS"), "{err}");
    assert!(!out.exists(), "no run directory is left for a bad variable");
}
