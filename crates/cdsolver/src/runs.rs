//! Runs you can keep: a deposit or a collapse written as a run directory
//! (docs/run-format.md), with frames recorded as the run goes, checkpoints
//! every few seconds of wall time, and exact resumption. The binary and the
//! Python bridge both call these functions, so both write the same files.
//!
//! Resumption protocol: at each checkpoint, (1) buffered frames are written
//! as the next part, (2) steps.parquet is rewritten, (3) checkpoint.bin is
//! written with the number of parts and steps on disk, (4) run.json is
//! updated. Every write is atomic. On resume, parts beyond the checkpoint's
//! count and step rows beyond its step are dropped, so a run killed at any
//! instant continues without gaps or duplicate frames.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::checkpoint::{self, Checkpoint};
use crate::error::{CdError, Result};
use crate::params::Parameters;
use crate::recording::{self, FrameWriter, RecordError, StepLog, StepRow};
use crate::scenario::{
    AutoStop, CollapseProgress, CollapseRun, DepositInfo, DepositProgress, DepositRun, StepConfig,
};
use crate::world::{StepReport, World};

/// Name of the checkpoint file in a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

impl From<RecordError> for CdError {
    /// An OS call's failure keeps its path and error number ([`CdError::Io`]);
    /// a file on disk that is not what the format says (corrupt, a wrong
    /// column, a missing part) is [`CdError::Damaged`], the caller's input;
    /// a writer refusing what it was handed is [`CdError::Record`].
    fn from(e: RecordError) -> Self {
        use RecordError as R;
        match e {
            R::Io { path, source } => CdError::io(&path, source),
            R::Corrupt { .. }
            | R::MissingColumn { .. }
            | R::WrongType { .. }
            | R::NullValues { .. }
            | R::Json { .. }
            | R::NotAnObject { .. }
            | R::PartsExist { .. }
            | R::MissingPart { .. }
            | R::FrameOrder { path: Some(_), .. }
            | R::StepOrder { path: Some(_), .. } => CdError::Damaged(e.to_string()),
            other => CdError::Record(other.to_string()),
        }
    }
}

/// What a progress callback sees, after every step.
#[derive(Debug, Clone, Copy)]
pub struct Progress<'a> {
    pub kind: &'a str,
    /// Simulated time, in seconds.
    pub time: f64,
    /// End time, if known (collapses), in seconds.
    pub until: Option<f64>,
    /// Steps done in this run.
    pub steps: u64,
    /// The last step's report.
    pub report: &'a StepReport,
    /// Largest grain speed at the last frame (deposits), in m/s.
    pub max_speed: f64,
    /// Wall time since this session of the run started.
    pub elapsed: Duration,
}

/// A progress callback: called after every step; an error stops the run.
pub type ProgressFn<'a> = dyn FnMut(&Progress) -> Result<()> + 'a;

/// How a run is driven.
pub struct RunOptions<'a> {
    /// Wall time between two checkpoints. Default 10 s.
    pub checkpoint_interval: Duration,
    /// Frames per Parquet part. Default 50.
    pub frames_per_part: usize,
    /// Set to true (e.g. by a Ctrl-C handler) to stop at the next step
    /// with a checkpoint written and the run marked "interrupted".
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Called after every step; an error stops the run as an interruption
    /// (the Python bridge uses it to notice Ctrl-C).
    pub progress: Option<&'a mut ProgressFn<'a>>,
    /// Test hook: stop (as if killed) after this many steps, without a final checkpoint.
    pub stop_after_steps: Option<u64>,
}

impl Default for RunOptions<'_> {
    fn default() -> Self {
        RunOptions {
            checkpoint_interval: Duration::from_secs(10),
            frames_per_part: 50,
            interrupt: None,
            progress: None,
            stop_after_steps: None,
        }
    }
}

/// The wall time between two checkpoints, from a number of seconds: finite,
/// at least 0 (0: at every step) and within a [`Duration`] (about 5.8e11
/// years), else an error naming `field`.
pub fn checkpoint_interval(field: &str, seconds: f64) -> Result<Duration> {
    match Duration::try_from_secs_f64(seconds) {
        Ok(d) if seconds.is_finite() => Ok(d),
        _ => Err(CdError::invalid(
            field,
            seconds,
            "a number of seconds >= 0 and below 1.8e19",
        )),
    }
}

/// What a finished (or stopped) run reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub dir: PathBuf,
    pub kind: String,
    pub status: String,
    pub steps: u64,
    pub frames: u64,
    pub time: f64,
    pub wall_time_s: f64,
}

/// The scenario state stored beside the world in a run's checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunCheckpoint {
    kind: String,
    config: StepConfig,
    info: DepositInfo,
    deposit: Option<DepositProgress>,
    collapse: Option<CollapseProgress>,
    /// Frames parts and frames on disk at this checkpoint.
    parts: u32,
    frames: u64,
    /// Steps on disk at this checkpoint (rows of steps.parquet).
    steps: u64,
    /// Wall time spent before this session, in seconds.
    wall_time_s: f64,
}

/// Either scenario, driven by the same loop.
enum Scenario {
    Deposit(DepositRun),
    Collapse(CollapseRun),
}

impl Scenario {
    fn world(&self) -> &World {
        match self {
            Scenario::Deposit(d) => &d.world,
            Scenario::Collapse(c) => &c.world,
        }
    }
    fn step(&mut self) -> Result<(StepReport, bool)> {
        match self {
            Scenario::Deposit(d) => d.step(),
            Scenario::Collapse(c) => c.step(),
        }
    }
    fn is_done(&self) -> bool {
        match self {
            Scenario::Deposit(d) => d.is_done(),
            Scenario::Collapse(c) => c.is_done(),
        }
    }
    fn steps(&self) -> u64 {
        match self {
            Scenario::Deposit(d) => d.progress.steps,
            Scenario::Collapse(c) => c.progress.steps,
        }
    }
    fn config(&self) -> &StepConfig {
        match self {
            Scenario::Deposit(d) => &d.config,
            Scenario::Collapse(c) => &c.config,
        }
    }
    fn info(&self) -> &DepositInfo {
        match self {
            Scenario::Deposit(d) => &d.info,
            Scenario::Collapse(c) => &c.info,
        }
    }
    fn kind(&self) -> &'static str {
        match self {
            Scenario::Deposit(_) => "deposit",
            Scenario::Collapse(_) => "collapse",
        }
    }
}

/// The software version and commit recorded in run.json.
pub fn software() -> (String, String) {
    (
        env!("CARGO_PKG_VERSION").to_string(),
        env!("GRANSTEP_GIT_COMMIT").to_string(),
    )
}

fn prepare_dir(out: &Path) -> Result<()> {
    if out.join("run.json").exists() {
        return Err(CdError::invalid(
            "out",
            out.display(),
            "a directory without a run (this one has run.json: resume it, or choose another)",
        ));
    }
    // A file on the way (the path itself or a parent) is the caller's input.
    if let Some(file) = out.ancestors().find(|a| a.is_file()) {
        return Err(CdError::invalid(
            "out",
            out.display(),
            format!("a run directory to create; {} is a file", file.display()),
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| CdError::io(out, e))?;
    // A session killed before its first run.json may have left a temp file.
    recording::remove_stale_temps(out)?;
    Ok(())
}

/// Deposits the step of `config` for `seed` into the run directory `out`.
pub fn deposit(
    config: &StepConfig,
    seed: u64,
    out: &Path,
    opts: &mut RunOptions,
) -> Result<RunSummary> {
    let (scenario, meta) = build_deposit(config, seed)?;
    prepare_dir(out)?;
    start_run(out, scenario, meta, opts)
}

/// `GRANSTEP_MAX_THREADS` checked before a run writes anything: the world
/// reads it at every step, and a bad value found at the first one would
/// leave a failed run directory behind that only deleting it clears.
fn check_thread_cap() -> Result<()> {
    crate::world::max_threads_from_env(std::env::var(crate::world::MAX_THREADS_ENV).ok().as_deref())
        .map(|_| ())
}

/// A deposit's scenario and run.json, checked, before anything is written.
fn build_deposit(config: &StepConfig, seed: u64) -> Result<(Scenario, Value)> {
    check_thread_cap()?;
    config.validate()?;
    let run = DepositRun::new(config, seed)?;
    let mut meta = base_meta("deposit", config, &run.info);
    meta["seed"] = json!(seed);
    Ok((Scenario::Deposit(run), meta))
}

/// Reads a run directory's run.json; a path that is no run directory is
/// refused by name, as the Python layer's `Run` does, rather than as an
/// I/O error on a run.json the caller never named.
fn read_run_meta(dir: &Path, field: &str) -> Result<Value> {
    let why = if !dir.exists() {
        "it does not exist"
    } else if !dir.is_dir() {
        "it is a file"
    } else if !dir.join(recording::META_FILE).is_file() {
        "no run.json"
    } else {
        return Ok(recording::read_meta(dir)?);
    };
    Err(CdError::invalid(
        field,
        dir.display(),
        format!("a run directory; {why}"),
    ))
}

/// Reads the deposit of a run directory: its final world and description.
pub fn load_deposit(deposit_dir: &Path) -> Result<(World, StepConfig, DepositInfo)> {
    let meta = read_run_meta(deposit_dir, "deposit")?;
    if meta["kind"] != "deposit" {
        return Err(CdError::invalid(
            "deposit",
            deposit_dir.display(),
            "a deposit run directory (run.json kind \"deposit\")",
        ));
    }
    if meta["status"] != "complete" {
        return Err(CdError::invalid(
            "deposit",
            deposit_dir.display(),
            format!("a complete deposit (its status is {})", meta["status"]),
        ));
    }
    let ckpt = checkpoint::load(&deposit_dir.join(CHECKPOINT_FILE))?;
    let rc: RunCheckpoint =
        serde_json::from_str(&ckpt.scenario).map_err(|e| CdError::Checkpoint {
            path: deposit_dir.join(CHECKPOINT_FILE).display().to_string(),
            reason: e.to_string(),
        })?;
    Ok((World::from_state(ckpt.world), rc.config, rc.info))
}

/// Collapses the deposit in `deposit_dir` at Bond number `bond` until `until` seconds, into `out`.
pub fn collapse(
    deposit_dir: &Path,
    bond: f64,
    until: f64,
    out: &Path,
    opts: &mut RunOptions,
) -> Result<RunSummary> {
    collapse_with(deposit_dir, bond, until, None, out, opts)
}

/// [`collapse`], optionally ended automatically once the failure is
/// characterised or the grains are at rest (`until` is then the latest end).
pub fn collapse_with(
    deposit_dir: &Path,
    bond: f64,
    until: f64,
    auto_stop: Option<AutoStop>,
    out: &Path,
    opts: &mut RunOptions,
) -> Result<RunSummary> {
    collapse_with_solver(deposit_dir, bond, until, auto_stop, &Value::Null, out, opts)
}

/// Solver parameters over the deposit's: `overrides` is a JSON object of
/// [`Parameters`] fields (`{"relaxation": 1.4, "threads": 2}`), or null.
/// Unknown fields and bad values are refused naming the field; the fields
/// named choose the acceleration ([`Parameters::choose_acceleration`]).
pub fn override_parameters(params: &Parameters, overrides: &Value) -> Result<Parameters> {
    let Some(map) = overrides.as_object() else {
        if overrides.is_null() {
            return Ok(params.clone());
        }
        return Err(CdError::Config(format!(
            "solver overrides: expected a table of solver fields, got {overrides}"
        )));
    };
    let mut merged = serde_json::to_value(params).map_err(|e| CdError::Config(e.to_string()))?;
    for (k, v) in map {
        merged[k] = v.clone();
    }
    let mut out: Parameters = serde_path_to_error::deserialize(merged)
        .map_err(|e| CdError::Config(format!("solver overrides: `{}`: {}", e.path(), e.inner())))?;
    out.choose_acceleration(|k| map.contains_key(k));
    out.validate()?;
    Ok(out)
}

/// [`collapse_with`] with solver parameters changed for the collapse only
/// (see [`override_parameters`]): the same deposit, another solver setting.
/// The overrides are recorded in run.json (`solver_overrides`).
pub fn collapse_with_solver(
    deposit_dir: &Path,
    bond: f64,
    until: f64,
    auto_stop: Option<AutoStop>,
    solver: &Value,
    out: &Path,
    opts: &mut RunOptions,
) -> Result<RunSummary> {
    let (scenario, meta) = build_collapse(deposit_dir, bond, until, auto_stop, solver)?;
    prepare_dir(out)?;
    start_run(out, scenario, meta, opts)
}

/// A collapse's scenario and run.json, checked (the deposit read, the
/// parameters validated), before anything is written.
fn build_collapse(
    deposit_dir: &Path,
    bond: f64,
    until: f64,
    auto_stop: Option<AutoStop>,
    solver: &Value,
) -> Result<(Scenario, Value)> {
    check_thread_cap()?;
    let (mut world, config, info) = load_deposit(deposit_dir)?;
    if !solver.is_null() {
        let params = override_parameters(world.params(), solver)?;
        world.set_params(params)?;
    }
    let mut run = CollapseRun::new(world, config.clone(), info.clone(), bond, until)?;
    let auto = auto_stop.clone();
    if let Some(a) = auto_stop {
        run = run.with_auto_stop(a)?;
    }
    let mut meta = base_meta("collapse", &config, &info);
    // The step the collapse takes, which a solver override may change.
    let dt = run.world.params().dt;
    meta["dt"] = json!(dt);
    meta["frame_dt"] = json!(dt * config.frame_interval as f64);
    meta["seed"] = json!(info.seed);
    meta["bond"] = json!(bond);
    meta["until"] = json!(until);
    meta["auto_stop"] = json!(auto.is_some());
    if !solver.is_null() {
        meta["solver_overrides"] = solver.clone();
    }
    if let Some(a) = &auto {
        // What a restart from scratch needs to stop the same way.
        meta["auto_stop_r_th"] = json!(a.r_th);
        meta["auto_stop_margin_T"] = json!(a.margin);
        meta["auto_stop_min_peak"] = json!(a.min_peak);
    }
    meta["deposit"] = json!(std::fs::canonicalize(deposit_dir)
        .unwrap_or(deposit_dir.to_path_buf())
        .display()
        .to_string());
    Ok((Scenario::Collapse(run), meta))
}

fn base_meta(kind: &str, config: &StepConfig, info: &DepositInfo) -> Value {
    let (version, commit) = software();
    let g = config.solver.gravity_norm();
    json!({
        "format_version": recording::FORMAT_VERSION,
        "kind": kind,
        "status": "running",
        "error": null,
        "config": config.to_json(),
        "seed": info.seed,
        "bond": 0.0,
        "until": null,
        "deposit": null,
        "H": info.height,
        "R": info.width,
        "d": info.mean_diameter,
        "T": if info.height > 0.0 { json!(info.time_scale(g)) } else { Value::Null },
        "g": g,
        "dt": config.solver.dt,
        "frame_interval": config.frame_interval,
        "frame_dt": config.frame_time(),
        "grains": info.grains,
        "glued": info.glued,
        "software_version": version,
        "git_commit": commit,
        "wall_time_s": 0.0,
        "frames_written": 0,
        "steps_written": 0,
    })
}

fn start_run(
    out: &Path,
    scenario: Scenario,
    meta: Value,
    opts: &mut RunOptions,
) -> Result<RunSummary> {
    recording::write_meta(out, &meta)?;
    let b = scenario.world().bodies();
    let ids: Vec<i32> = (0..b.len() as i32).collect();
    recording::write_grains(out, &ids, &b.radius, &b.mass, &b.fixed)?;
    let mut frames = FrameWriter::create(out, opts.frames_per_part)?;
    push_frame(&mut frames, &scenario, 0)?;
    drive(out, scenario, meta, frames, StepLog::new(), 0.0, opts)
}

/// Continues an interrupted or killed run from its checkpoint.
pub fn resume(out: &Path, opts: &mut RunOptions) -> Result<RunSummary> {
    check_thread_cap()?;
    let meta = read_run_meta(out, "run")?;
    // The killed session's half-written files (run.json, steps.parquet,
    // the checkpoint): never read, as their targets were never replaced.
    recording::remove_stale_temps(out)?;
    if meta["status"] == "complete" {
        return Err(CdError::invalid(
            "run",
            out.display(),
            "an unfinished run (this one is complete)",
        ));
    }
    let path = out.join(CHECKPOINT_FILE);
    if !path.exists() {
        // Killed before its first checkpoint: nothing to keep, start again.
        // But a run.json that counts steps written at a checkpoint says
        // there was one, and that it is lost: the frames on disk are not
        // thrown away for a run from t = 0.
        let kept = meta_u64(&meta, out, "steps_written")?;
        if kept > 0 {
            return Err(CdError::Damaged(format!(
                "{}: missing, where {} counts {kept} steps written at a checkpoint: the run's \
                 checkpoint was lost (delete {} to start the run again)",
                path.display(),
                out.join(recording::META_FILE).display(),
                out.display()
            )));
        }
        return restart(out, &meta, opts);
    }
    let ckpt = checkpoint::load(&path)?;
    let rc: RunCheckpoint =
        serde_json::from_str(&ckpt.scenario).map_err(|e| CdError::Checkpoint {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
    check_meta_matches(out, &meta, &rc)?;
    // Every file the run goes on from is read before anything is changed
    // on disk (FrameWriter::resume drops the parts past the checkpoint).
    let grains = recording::read_grains(out)?;
    let bodies = ckpt.world.bodies.len();
    if grains.len() != bodies {
        return Err(CdError::Damaged(format!(
            "{}: {} grains, where the run's checkpoint has {bodies}",
            out.join(recording::GRAINS_FILE).display(),
            grains.len(),
        )));
    }
    let steps = if rc.steps > 0 {
        StepLog::read(out, rc.steps as i64)?
    } else {
        StepLog::new()
    };
    let world = World::from_state(ckpt.world);
    let scenario = match (rc.kind.as_str(), rc.deposit, rc.collapse) {
        ("deposit", Some(p), _) => {
            Scenario::Deposit(DepositRun::resume(world, rc.config, rc.info, p))
        }
        ("collapse", _, Some(p)) => {
            Scenario::Collapse(CollapseRun::resume(world, rc.config, rc.info, p))
        }
        _ => {
            return Err(CdError::Checkpoint {
                path: path.display().to_string(),
                reason: "no scenario state".into(),
            })
        }
    };
    let frames = FrameWriter::resume(out, opts.frames_per_part, rc.parts)?;
    let mut meta = meta;
    meta["status"] = json!("running");
    meta["error"] = Value::Null;
    recording::write_meta(out, &meta)?;
    drive(out, scenario, meta, frames, steps, rc.wall_time_s, opts)
}

/// The run.json of `out` names `key` wrongly: missing, or not `what`.
fn bad_meta(out: &Path, meta: &Value, key: &str, what: &str) -> CdError {
    let found = meta
        .get(key)
        .map_or("missing".to_string(), |v| format!("{v}"));
    CdError::Damaged(format!(
        "{}: `{key}` is {found}, not {what}",
        out.join(recording::META_FILE).display()
    ))
}

fn meta_f64(meta: &Value, out: &Path, key: &str) -> Result<f64> {
    meta[key]
        .as_f64()
        .ok_or_else(|| bad_meta(out, meta, key, "a number"))
}

fn meta_u64(meta: &Value, out: &Path, key: &str) -> Result<u64> {
    meta[key]
        .as_u64()
        .ok_or_else(|| bad_meta(out, meta, key, "an integer >= 0"))
}

fn meta_str<'a>(meta: &'a Value, out: &Path, key: &str) -> Result<&'a str> {
    meta[key]
        .as_str()
        .ok_or_else(|| bad_meta(out, meta, key, "a string"))
}

/// An optional run.json key: absent or null is `None`, another type an error.
fn meta_opt<T>(
    meta: &Value,
    out: &Path,
    key: &str,
    what: &str,
    get: impl Fn(&Value) -> Option<T>,
) -> Result<Option<T>> {
    match meta.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => get(v)
            .map(Some)
            .ok_or_else(|| bad_meta(out, meta, key, what)),
    }
}

/// The run.json a resume goes on with says what the checkpoint holds: a
/// file edited or damaged since is refused by key, rather than carried
/// into the finished run (which the Python reader would then refuse).
fn check_meta_matches(out: &Path, meta: &Value, rc: &RunCheckpoint) -> Result<()> {
    let kind = meta_str(meta, out, "kind")?;
    if kind != rc.kind {
        return Err(bad_meta(
            out,
            meta,
            "kind",
            &format!("{:?} (its checkpoint's)", rc.kind),
        ));
    }
    let seed = meta_u64(meta, out, "seed")?;
    if seed != rc.info.seed {
        return Err(bad_meta(
            out,
            meta,
            "seed",
            &format!("{} (its checkpoint's)", rc.info.seed),
        ));
    }
    if let Some(p) = &rc.collapse {
        for (key, value) in [("bond", p.bond), ("until", p.until)] {
            if meta_f64(meta, out, key)? != value {
                return Err(bad_meta(
                    out,
                    meta,
                    key,
                    &format!("{value} (its checkpoint's)"),
                ));
            }
        }
    }
    Ok(())
}

/// A run killed before its first checkpoint, started again from its
/// run.json. Everything is read and checked (the deposit opened, the
/// collapse built) before the killed session's files are removed: a
/// restart that cannot happen changes nothing on disk.
fn restart(out: &Path, meta: &Value, opts: &mut RunOptions) -> Result<RunSummary> {
    let config: StepConfig = serde_json::from_value(meta["config"].clone()).map_err(|e| {
        CdError::Damaged(format!(
            "{}: `config`: {e}",
            out.join(recording::META_FILE).display()
        ))
    })?;
    let seed = meta_u64(meta, out, "seed")?;
    let (scenario, new_meta) = match meta_str(meta, out, "kind")? {
        "deposit" => build_deposit(&config, seed)?,
        "collapse" => {
            let dep = PathBuf::from(meta_str(meta, out, "deposit")?);
            let bond = meta_f64(meta, out, "bond")?;
            let until = meta_f64(meta, out, "until")?;
            let auto_stop = meta_opt(meta, out, "auto_stop", "a boolean", Value::as_bool)?;
            let auto = if auto_stop.unwrap_or(false) {
                let d = AutoStop::default();
                let num = |key| meta_opt(meta, out, key, "a number", Value::as_f64);
                let min_peak = meta_opt(meta, out, "auto_stop_min_peak", "an integer >= 0", |v| {
                    v.as_u64().and_then(|n| u32::try_from(n).ok())
                })?;
                Some(AutoStop::new(
                    num("auto_stop_r_th")?.unwrap_or(d.r_th),
                    num("auto_stop_margin_T")?.unwrap_or(d.margin),
                    min_peak.unwrap_or(d.min_peak),
                ))
            } else {
                None
            };
            let solver = match meta.get("solver_overrides") {
                None => Value::Null,
                Some(v @ (Value::Null | Value::Object(_))) => v.clone(),
                Some(_) => return Err(bad_meta(out, meta, "solver_overrides", "a table or null")),
            };
            build_collapse(&dep, bond, until, auto, &solver)?
        }
        other => {
            return Err(bad_meta(
                out,
                meta,
                "kind",
                &format!("\"deposit\" or \"collapse\" (found {other:?})"),
            ))
        }
    };
    // Clear what the killed session wrote, then start it again.
    for f in [recording::META_FILE, "grains.parquet", "steps.parquet"] {
        let _ = std::fs::remove_file(out.join(f));
    }
    let _ = std::fs::remove_dir_all(out.join("frames"));
    prepare_dir(out)?;
    start_run(out, scenario, new_meta, opts)
}

fn push_frame(frames: &mut FrameWriter, s: &Scenario, index: i64) -> Result<()> {
    let w = s.world();
    frames.set_encoding_threads(w.stage_threads())?;
    let b = w.bodies();
    let n = s.info().grains;
    let ids: Vec<i32> = (0..n as i32).collect();
    frames.push_frame(
        index,
        w.time(),
        &ids,
        &b.x[..n],
        &b.y[..n],
        &b.theta[..n],
        &b.vx[..n],
        &b.vy[..n],
        &b.omega[..n],
    )?;
    Ok(())
}

fn save_checkpoint(
    out: &Path,
    s: &Scenario,
    frames: &mut FrameWriter,
    steps: &StepLog,
    wall: f64,
) -> Result<()> {
    frames.set_encoding_threads(s.world().stage_threads())?;
    frames.flush()?;
    steps.write(out)?;
    let rc = RunCheckpoint {
        kind: s.kind().to_string(),
        config: s.config().clone(),
        info: s.info().clone(),
        deposit: if let Scenario::Deposit(d) = s {
            Some(d.progress.clone())
        } else {
            None
        },
        collapse: if let Scenario::Collapse(c) = s {
            Some(c.progress.clone())
        } else {
            None
        },
        parts: frames.parts_written(),
        frames: frames.frames_written(),
        steps: steps.len() as u64,
        wall_time_s: wall,
    };
    let scenario = serde_json::to_string(&rc).map_err(|e| CdError::Config(e.to_string()))?;
    checkpoint::save(
        &out.join(CHECKPOINT_FILE),
        &Checkpoint {
            world: s.world().state().clone(),
            scenario,
        },
    )
}

fn drive(
    out: &Path,
    mut s: Scenario,
    mut meta: Value,
    mut frames: FrameWriter,
    mut steps: StepLog,
    wall_before: f64,
    opts: &mut RunOptions,
) -> Result<RunSummary> {
    let session = Instant::now();
    let mut last_checkpoint = Instant::now();
    let frame_interval = s.config().frame_interval as u64;
    let until = if let Scenario::Collapse(c) = &s {
        Some(c.progress.until)
    } else {
        None
    };
    let mut session_steps = 0u64;
    let outcome: Result<()> = (|| {
        while !s.is_done() {
            let (report, frame) = s.step()?;
            session_steps += 1;
            steps.push(StepRow {
                step: s.steps() as i64,
                t: report.time,
                contacts: report.contacts as i64,
                iterations: report.iterations as i64,
                residual: report.residual,
                max_overlap_d: report.max_overlap_d,
                kinetic_energy: report.kinetic_energy,
                detect_s: report.detect_seconds,
                solve_s: report.solve_seconds,
            });
            if frame {
                push_frame(&mut frames, &s, (s.steps() / frame_interval) as i64)?;
            }
            if let Some(cb) = opts.progress.as_mut() {
                let max_speed = if let Scenario::Deposit(d) = &s {
                    d.progress.last_max_speed
                } else {
                    0.0
                };
                cb(&Progress {
                    kind: s.kind(),
                    time: report.time,
                    until,
                    steps: s.steps(),
                    report: &report,
                    max_speed,
                    elapsed: session.elapsed(),
                })?;
            }
            if opts.stop_after_steps.is_some_and(|n| session_steps >= n) {
                return Err(CdError::Scenario(
                    "stopped by the stop_after_steps test hook".into(),
                ));
            }
            let interrupted = opts
                .interrupt
                .as_ref()
                .is_some_and(|f| f.load(Ordering::SeqCst));
            if interrupted {
                return Err(CdError::Interrupted {
                    time: s.world().time(),
                    dir: out.display().to_string(),
                });
            }
            if last_checkpoint.elapsed() >= opts.checkpoint_interval && !s.is_done() {
                let wall = wall_before + session.elapsed().as_secs_f64();
                save_checkpoint(out, &s, &mut frames, &steps, wall)?;
                meta["wall_time_s"] = json!(wall);
                meta["frames_written"] = json!(frames.frames_written());
                meta["steps_written"] = json!(steps.len());
                recording::write_meta(out, &meta)?;
                last_checkpoint = Instant::now();
            }
        }
        Ok(())
    })();
    let wall = wall_before + session.elapsed().as_secs_f64();
    let status = match &outcome {
        Ok(()) => "complete",
        Err(CdError::Interrupted { .. }) => "interrupted",
        Err(CdError::Scenario(m)) if m.contains("stop_after_steps") => {
            // Behave like a kill: leave the files as they are.
            return Err(outcome.unwrap_err());
        }
        Err(_) => "failed",
    };
    // A state that went non-finite is not worth a checkpoint; keep the last good one.
    if !matches!(outcome, Err(CdError::NonFinite { .. })) {
        save_checkpoint(out, &s, &mut frames, &steps, wall)?;
    }
    if let Scenario::Deposit(d) = &s {
        let g = d.world.params().gravity_norm();
        meta["H"] = json!(d.info.height);
        meta["T"] = if d.info.height > 0.0 {
            json!(d.info.time_scale(g))
        } else {
            Value::Null
        };
        meta["time_to_rest"] = json!(d.world.time());
    }
    meta["status"] = json!(status);
    meta["error"] = match &outcome {
        Ok(()) => Value::Null,
        Err(e) => json!(e.to_string()),
    };
    meta["wall_time_s"] = json!(wall);
    meta["frames_written"] = json!(frames.frames_written());
    meta["steps_written"] = json!(steps.len());
    meta["end_time"] = json!(s.world().time());
    if let Scenario::Collapse(c) = &s {
        if let Some(a) = &c.progress.auto_stop {
            meta["stop_reason"] = json!(a.reason.clone().unwrap_or_else(|| "until reached".into()));
        }
    }
    recording::write_meta(out, &meta)?;
    outcome?;
    Ok(RunSummary {
        dir: out.to_path_buf(),
        kind: s.kind().to_string(),
        status: status.to_string(),
        steps: s.steps(),
        frames: frames.frames_written(),
        time: s.world().time(),
        wall_time_s: wall,
    })
}
