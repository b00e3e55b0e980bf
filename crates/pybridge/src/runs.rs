//! The run API's native half: deposits, collapses and resumptions written
//! as run directories by the kernel's `runs` module (the same code as the
//! `cdsolver` binary), without the GIL. Every ~0.2 s of wall time the run
//! re-acquires the GIL to check for Ctrl-C and to call the progress
//! callback; a KeyboardInterrupt checkpoints the run, marks it
//! "interrupted" and is re-raised.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use cdsolver::runs::{self, Progress, RunOptions, RunSummary};
use cdsolver::scenario::StepConfig;
use cdsolver::CdError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{kernel_error, real, OrRaise};

const CALLBACK_INTERVAL: Duration = Duration::from_millis(200);

/// Runs `job` without the GIL, with signal checks and progress callbacks.
fn drive(
    py: Python<'_>,
    progress: Option<Py<PyAny>>,
    checkpoint_every: f64,
    job: impl FnOnce(&mut RunOptions) -> cdsolver::Result<RunSummary> + Send,
) -> PyResult<Py<PyDict>> {
    let checkpoint_interval =
        cdsolver::runs::checkpoint_interval("checkpoint_every", checkpoint_every).or_raise()?;
    // The Python error that stopped the run, re-raised after the checkpoint.
    let stopped_by: Mutex<Option<PyErr>> = Mutex::new(None);
    let result = py.detach(|| {
        let mut last = Instant::now();
        let mut callback = |p: &Progress| -> cdsolver::Result<()> {
            if last.elapsed() < CALLBACK_INTERVAL {
                return Ok(());
            }
            last = Instant::now();
            Python::attach(|py| -> PyResult<()> {
                py.check_signals()?;
                if let Some(cb) = &progress {
                    let d = PyDict::new(py);
                    d.set_item("kind", p.kind)?;
                    d.set_item("time", p.time)?;
                    d.set_item("until", p.until)?;
                    d.set_item("steps", p.steps)?;
                    d.set_item("contacts", p.report.contacts)?;
                    d.set_item("iterations", p.report.iterations)?;
                    d.set_item("max_speed", p.max_speed)?;
                    d.set_item("elapsed", p.elapsed.as_secs_f64())?;
                    cb.call1(py, (d,))?;
                }
                Ok(())
            })
            .map_err(|e| {
                *stopped_by.lock().unwrap() = Some(e);
                CdError::Interrupted {
                    time: p.time,
                    dir: String::new(),
                }
            })
        };
        let mut opts = RunOptions {
            checkpoint_interval,
            progress: Some(&mut callback),
            ..RunOptions::default()
        };
        job(&mut opts)
    });
    if let Some(e) = stopped_by.lock().unwrap().take() {
        return Err(e);
    }
    let s = result.or_raise()?;
    let d = PyDict::new(py);
    d.set_item("dir", s.dir.display().to_string())?;
    d.set_item("kind", s.kind)?;
    d.set_item("status", s.status)?;
    d.set_item("steps", s.steps)?;
    d.set_item("frames", s.frames)?;
    d.set_item("time", s.time)?;
    d.set_item("wall_time_s", s.wall_time_s)?;
    Ok(d.unbind())
}

fn config_from_json(config_json: &str) -> PyResult<StepConfig> {
    StepConfig::from_json(config_json).map_err(kernel_error)
}

/// Deposits the step of `config_json` for `seed` into `out`; returns a summary dict.
#[pyfunction]
#[pyo3(signature = (config_json, seed, out, checkpoint_every = 10.0, progress = None))]
fn run_deposit(
    py: Python<'_>,
    config_json: &str,
    seed: u64,
    out: PathBuf,
    checkpoint_every: f64,
    progress: Option<Py<PyAny>>,
) -> PyResult<Py<PyDict>> {
    let cfg = config_from_json(config_json)?;
    drive(py, progress, checkpoint_every, move |opts| {
        runs::deposit(&cfg, seed, &out, opts)
    })
}

/// Collapses the deposit in `deposit` at Bond number `bond` until `until` s, into `out`.
#[pyfunction]
#[pyo3(signature = (deposit, bond, until, out, checkpoint_every = 10.0, progress = None, auto_stop = false, stop_r_th = None, stop_margin_t = None, solver_json = None))]
#[allow(clippy::too_many_arguments)]
fn run_collapse(
    py: Python<'_>,
    deposit: PathBuf,
    bond: &Bound<'_, PyAny>,
    until: &Bound<'_, PyAny>,
    out: PathBuf,
    checkpoint_every: f64,
    progress: Option<Py<PyAny>>,
    auto_stop: bool,
    stop_r_th: Option<&Bound<'_, PyAny>>,
    stop_margin_t: Option<&Bound<'_, PyAny>>,
    solver_json: Option<String>,
) -> PyResult<Py<PyDict>> {
    let bond = real(bond, "bond")?;
    let until = real(until, "until")?;
    let d = cdsolver::scenario::AutoStop::default();
    let r_th = stop_r_th.map_or(Ok(d.r_th), |v| real(v, "stop_r_th"))?;
    let margin = stop_margin_t.map_or(Ok(d.margin), |v| real(v, "stop_margin_T"))?;
    let auto = auto_stop.then(|| cdsolver::scenario::AutoStop::new(r_th, margin, d.min_peak));
    let solver: serde_json::Value = match solver_json {
        None => serde_json::Value::Null,
        Some(text) => serde_json::from_str(&text).map_err(|e| {
            pyo3::exceptions::PyValueError::new_err(format!("solver: not JSON ({e})"))
        })?,
    };
    drive(py, progress, checkpoint_every, move |opts| {
        runs::collapse_with_solver(&deposit, bond, until, auto, &solver, &out, opts)
    })
}

/// Continues an interrupted or killed run in `out`.
#[pyfunction]
#[pyo3(signature = (out, checkpoint_every = 10.0, progress = None))]
fn resume_run(
    py: Python<'_>,
    out: PathBuf,
    checkpoint_every: f64,
    progress: Option<Py<PyAny>>,
) -> PyResult<Py<PyDict>> {
    drive(py, progress, checkpoint_every, move |opts| {
        runs::resume(&out, opts)
    })
}

/// The config `"paper"` or `"demo"` as a JSON document.
#[pyfunction]
fn default_config(name: &str) -> PyResult<String> {
    let cfg = match name {
        "paper" => StepConfig::paper(),
        "demo" => StepConfig::demo(),
        other => {
            return Err(crate::errors::invalid(
                "name",
                format!("{other:?}"),
                "\"paper\" or \"demo\"",
            ))
        }
    };
    Ok(cfg.to_json().to_string())
}

/// Parses and validates a config; returns it complete (defaults filled in) as JSON.
#[pyfunction]
fn validate_config(config_json: &str) -> PyResult<String> {
    Ok(config_from_json(config_json)?.to_json().to_string())
}

/// The software version and git commit of the kernel.
#[pyfunction]
fn software() -> (String, String) {
    runs::software()
}

/// Whether the NLGS sweeps update four contacts at once here (AVX): the
/// same bits either way, recorded with benchmarks.
#[pyfunction]
fn four_row_updates() -> bool {
    cdsolver::nlgs::four_row_updates()
}

/// The round trip of a cache line between two threads here, in
/// nanoseconds (`None` on one core or an oversubscribed machine): recorded
/// with benchmarks, as what two band threads pay to share a body.
#[pyfunction]
#[pyo3(signature = (round_trips = None))]
fn core_round_trip_ns(
    py: Python<'_>,
    round_trips: Option<&Bound<'_, PyAny>>,
) -> PyResult<Option<f64>> {
    let n = count_or(round_trips, "round_trips", 20_000)?;
    Ok(py.detach(|| cdsolver::fork::core_round_trip_ns(n)))
}

/// A count argument: `default` when absent, else an integer from 1 to
/// u32::MAX (not a bool), or an error naming `field` and the value.
fn count_or(value: Option<&Bound<'_, PyAny>>, field: &str, default: u32) -> PyResult<u32> {
    let Some(v) = value else {
        return Ok(default);
    };
    v.extract::<i64>()
        .ok()
        .filter(|_| !v.is_instance_of::<pyo3::types::PyBool>())
        .and_then(|n| u32::try_from(n).ok())
        .filter(|&n| n >= 1)
        .ok_or_else(|| {
            pyo3::exceptions::PyValueError::new_err(format!(
                "invalid value for `{field}`: {} (an integer from 1 to {})",
                v.repr().map_or_else(|_| "?".into(), |r| r.to_string()),
                u32::MAX
            ))
        })
}

/// What a fork-join of nothing on a pool of one thread costs here, in
/// microseconds: `{"asleep_us": ..., "warm_us": ...}`, the medians of
/// `samples` after 300 us without a fork and with the thread kept awake
/// as the stages' forks keep it (`None` on one core). Recorded with the
/// threads benchmark: what each fork of a 2-thread step pays.
#[pyfunction]
#[pyo3(signature = (samples = None))]
fn fork_join_us<'py>(
    py: Python<'py>,
    samples: Option<&Bound<'py, PyAny>>,
) -> PyResult<Option<Bound<'py, pyo3::types::PyDict>>> {
    let n = count_or(samples, "samples", 200)?;
    let Some(cost) = py.detach(|| cdsolver::fork::fork_join_us(n)) else {
        return Ok(None);
    };
    let d = pyo3::types::PyDict::new(py);
    d.set_item("asleep_us", cost.asleep_us)?;
    d.set_item("warm_us", cost.warm_us)?;
    Ok(Some(d))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_deposit, m)?)?;
    m.add_function(wrap_pyfunction!(run_collapse, m)?)?;
    m.add_function(wrap_pyfunction!(resume_run, m)?)?;
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add_function(wrap_pyfunction!(validate_config, m)?)?;
    m.add_function(wrap_pyfunction!(software, m)?)?;
    m.add_function(wrap_pyfunction!(four_row_updates, m)?)?;
    m.add_function(wrap_pyfunction!(core_round_trip_ns, m)?)?;
    m.add_function(wrap_pyfunction!(fork_join_us, m)?)?;
    Ok(())
}
