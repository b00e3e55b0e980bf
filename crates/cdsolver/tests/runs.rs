//! Runs on disk: a deposit and a collapse written as run directories, and a
//! run stopped mid-way (as if killed) and resumed equals one that never stopped.

use std::path::PathBuf;
use std::time::Duration;

use cdsolver::recording::{read_frames, read_grains, read_meta, StepLog};
use cdsolver::runs::{self, RunOptions};
use cdsolver::scenario::StepConfig;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cdsolver-runs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn config() -> StepConfig {
    StepConfig {
        grains: 150,
        width: 0.06,
        ..StepConfig::paper()
    }
}

#[test]
fn deposit_and_collapse_write_complete_run_directories() {
    let dep = tmp("dep");
    let s = runs::deposit(&config(), 3, &dep, &mut RunOptions::default()).unwrap();
    assert_eq!(s.status, "complete");
    let meta = read_meta(&dep).unwrap();
    assert_eq!(meta["status"], "complete");
    assert_eq!(meta["kind"], "deposit");
    let h = meta["H"].as_f64().unwrap();
    let t = meta["T"].as_f64().unwrap();
    assert!((t - (h / 9.81).sqrt()).abs() < 1e-12);
    let grains = read_grains(&dep).unwrap();
    assert_eq!(grains.fixed.iter().filter(|f| !**f).count(), 150);

    let run = tmp("col");
    let s = runs::collapse(&dep, 10.0, 0.02, &run, &mut RunOptions::default()).unwrap();
    assert_eq!(s.steps, 100);
    let frames = read_frames(&run).unwrap();
    // Frames 0..=20 (t = 0 to 20 ms), 150 grains each, in order.
    assert_eq!(frames.len(), 21 * 150);
    assert_eq!(*frames.frame.first().unwrap(), 0);
    assert_eq!(*frames.frame.last().unwrap(), 20);
    // The clock counts steps: frame k is at k ms to the last bit.
    for (&k, &t) in frames.frame.iter().zip(&frames.t) {
        assert_eq!(t, k as f64 / 1000.0, "frame {k}");
    }
    assert_eq!(read_meta(&run).unwrap()["end_time"], 0.02);
    let meta = read_meta(&run).unwrap();
    assert_eq!(meta["bond"], 10.0);
    assert_eq!(meta["H"].as_f64().unwrap(), h);
    assert_eq!(StepLog::read(&run, i64::MAX).unwrap().len(), 100);
    // A second run into the same directory is refused, naming it.
    let e = runs::collapse(&dep, 10.0, 0.02, &run, &mut RunOptions::default()).unwrap_err();
    assert!(e.to_string().contains("out"), "{e}");
    // A collapse from something that is not a complete deposit is refused.
    assert!(runs::collapse(&run, 10.0, 0.02, &tmp("bad"), &mut RunOptions::default()).is_err());
    std::fs::remove_dir_all(&dep).ok();
    std::fs::remove_dir_all(&run).ok();
}

#[test]
fn killed_and_resumed_run_equals_the_uninterrupted_one() {
    let dep = tmp("dep2");
    runs::deposit(&config(), 5, &dep, &mut RunOptions::default()).unwrap();
    let straight = tmp("straight");
    runs::collapse(&dep, 20.0, 0.03, &straight, &mut RunOptions::default()).unwrap();

    let killed = tmp("killed");
    // Checkpoint at every step, then "die" after 37 steps (mid-part, mid-frame).
    let mut opts = RunOptions {
        checkpoint_interval: Duration::ZERO,
        frames_per_part: 4,
        stop_after_steps: Some(37),
        ..RunOptions::default()
    };
    assert!(runs::collapse(&dep, 20.0, 0.03, &killed, &mut opts).is_err());
    assert_eq!(read_meta(&killed).unwrap()["status"], "running");
    // What a SIGKILL mid-write leaves: temp files of another process.
    let other = std::process::id().wrapping_add(1);
    let stale = [
        format!("run.json.tmp-{other}"),
        format!("steps.parquet.tmp-{other}"),
        format!(".checkpoint.bin.tmp-{other}"),
    ];
    for name in &stale {
        std::fs::write(killed.join(name), b"half a file").unwrap();
    }
    let mut opts = RunOptions {
        frames_per_part: 4,
        ..RunOptions::default()
    };
    let s = runs::resume(&killed, &mut opts).unwrap();
    assert_eq!(s.status, "complete");
    for name in &stale {
        assert!(!killed.join(name).exists(), "{name} left behind");
    }
    let a = read_frames(&straight).unwrap();
    let b = read_frames(&killed).unwrap();
    assert_eq!(a.frame, b.frame, "no gap, no duplicate frame");
    for (u, v) in [
        (&a.x, &b.x),
        (&a.y, &b.y),
        (&a.vx, &b.vx),
        (&a.omega, &b.omega),
        (&a.t, &b.t),
    ] {
        assert!(
            u.iter().zip(v).all(|(p, q)| p.to_bits() == q.to_bits()),
            "bit-identical frames"
        );
    }
    assert_eq!(StepLog::read(&killed, i64::MAX).unwrap().len(), 150);
    for d in [dep, straight, killed] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn auto_stop_ends_a_failing_collapse_after_t90_and_a_standing_one_at_rest() {
    use cdsolver::recording::read_meta;
    use cdsolver::scenario::AutoStop;
    let cfg = StepConfig {
        grains: 400,
        width: 0.12,
        ..StepConfig::paper()
    };
    let dep = tmp("dep-auto");
    runs::deposit(&cfg, 1, &dep, &mut RunOptions::default()).unwrap();
    let fail = tmp("auto-b0");
    runs::collapse_with(
        &dep,
        0.0,
        2.0,
        Some(AutoStop::default()),
        &fail,
        &mut RunOptions::default(),
    )
    .unwrap();
    let meta = read_meta(&fail).unwrap();
    let reason = meta["stop_reason"].as_str().unwrap();
    assert!(reason.starts_with("failure characterised"), "{reason}");
    let end = meta["end_time"].as_f64().unwrap();
    let t = meta["T"].as_f64().unwrap();
    assert!(end < 2.0 && end > 0.5 * t, "stopped at {end} s (T = {t} s)");
    let stand = tmp("auto-b200");
    runs::collapse_with(
        &dep,
        200.0,
        2.0,
        Some(AutoStop::default()),
        &stand,
        &mut RunOptions::default(),
    )
    .unwrap();
    let meta = read_meta(&stand).unwrap();
    assert_eq!(meta["stop_reason"], "grains back at rest");
    assert!(meta["end_time"].as_f64().unwrap() < 2.0);
    for d in [dep, fail, stand] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn solver_overrides_change_the_collapse_only_and_are_recorded() {
    use cdsolver::checkpoint;
    use serde_json::json;
    let cfg = config();
    let dep = tmp("dep-solver");
    runs::deposit(&cfg, 2, &dep, &mut RunOptions::default()).unwrap();
    let out = tmp("solver-w14");
    let over = json!({"relaxation": 1.4, "sweep_order": "random"});
    runs::collapse_with_solver(
        &dep,
        0.0,
        0.01,
        None,
        &over,
        &out,
        &mut RunOptions::default(),
    )
    .unwrap();
    let meta = read_meta(&out).unwrap();
    assert_eq!(meta["solver_overrides"], over);
    let world = checkpoint::load(&out.join("checkpoint.bin")).unwrap().world;
    assert_eq!(world.params.relaxation, 1.4);
    assert_eq!(world.params.sweep_order, cdsolver::SweepOrder::Random);
    // The deposit keeps its own solver.
    let dep_world = checkpoint::load(&dep.join("checkpoint.bin")).unwrap().world;
    assert_eq!(dep_world.params.relaxation, 1.0);
    // Unknown fields and bad values are refused, naming the field.
    for (bad, field) in [
        (json!({"relaxaton": 1.4}), "relaxaton"),
        (json!({"relaxation": "fast"}), "relaxation"),
        (json!({"relaxation": 2.5}), "relaxation"),
        (json!([1, 2]), "solver overrides"),
    ] {
        let e = runs::collapse_with_solver(
            &dep,
            0.0,
            0.01,
            None,
            &bad,
            &tmp("solver-bad"),
            &mut RunOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(field), "{bad}: {e}");
    }
    for d in [dep, out, tmp("solver-bad")] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn a_path_that_is_no_run_directory_is_refused_by_name() {
    let base = tmp("norun");
    std::fs::create_dir_all(&base).unwrap();
    let afile = base.join("afile");
    std::fs::write(&afile, b"x").unwrap();
    let missing = base.join("missing");
    for (dir, why) in [
        (&missing, "it does not exist"),
        (&base, "no run.json"),
        (&afile, "it is a file"),
    ] {
        let out = base.join("out");
        let err = runs::collapse(dir, 0.0, 0.01, &out, &mut RunOptions::default()).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, cdsolver::CdError::InvalidParameter { .. }),
            "{err:?}"
        );
        assert!(text.contains("`deposit`") && text.contains(why), "{text}");
        assert!(!out.exists(), "nothing is written for a refused deposit");
        let err = runs::resume(dir, &mut RunOptions::default()).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("`run`") && text.contains(why), "{text}");
    }
    // An output path through a file, the file itself or below it.
    for out in [afile.clone(), afile.join("d")] {
        let err = runs::deposit(&config(), 0, &out, &mut RunOptions::default()).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, cdsolver::CdError::InvalidParameter { .. }),
            "{err:?}"
        );
        let said = format!("{} is a file", afile.display());
        assert!(text.contains("`out`") && text.contains(&said), "{text}");
    }
}

#[test]
fn an_os_failure_keeps_its_path_and_error_number() {
    use cdsolver::recording::RecordError;
    use cdsolver::CdError;
    // ENOSPC (28) on a frame part: the number survives the conversion, so
    // that the CLIs and Python can tell a full disk from a missing path.
    let full: CdError = RecordError::Io {
        path: "/runs/b0/frames/part-00003.parquet".into(),
        source: std::io::Error::from_raw_os_error(28),
    }
    .into();
    assert_eq!(full.os_errno(), Some(28));
    assert!(
        !full.is_bad_input(),
        "a full disk is not the caller's input"
    );
    let missing: CdError = RecordError::Io {
        path: "/runs/b0/run.json".into(),
        source: std::io::Error::from_raw_os_error(2),
    }
    .into();
    assert!(missing.is_bad_input(), "a missing path is the caller's");
    let ckpt = CdError::Checkpoint {
        path: "c.bin".into(),
        reason: "truncated".into(),
    };
    assert!(ckpt.is_bad_input() && ckpt.os_errno().is_none());
    assert!(
        full.to_string()
            .starts_with("/runs/b0/frames/part-00003.parquet: "),
        "{full}"
    );
    let corrupt: CdError = RecordError::MissingColumn {
        path: "/runs/b0/grains.parquet".into(),
        column: "radius",
    }
    .into();
    assert_eq!(corrupt.os_errno(), None);
    assert!(corrupt.to_string().contains("radius"), "{corrupt}");
    // A damaged run file is the caller's input (exit 2, a ValueError).
    assert!(
        matches!(corrupt, CdError::Damaged(_)) && corrupt.is_bad_input(),
        "{corrupt:?}"
    );
}
