//! `cdsolver`: the standalone binary for long runs (a cluster node, a batch
//! job). Writes the same run directories as the Python API.
//!
//!     cdsolver deposit --config step.toml --seed 3 --out deposits/s3
//!     cdsolver collapse deposits/s3 --bond 30 --until 0.3 --out runs/b30-s3
//!     cdsolver resume runs/b30-s3
//!
//! Ctrl-C writes a checkpoint, marks the run "interrupted" and exits with
//! status 130; `--resume` (or `resume`) continues it. Bad input (a value
//! out of its domain, a bad config, a path that is no run directory) exits
//! 2 with one line naming the field and the value, and so does a path that
//! is missing, in the way or not permitted; other errors (a full disk, an
//! I/O error, a non-finite state) exit 1.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use cdsolver::runs::{self, Progress, RunOptions};
use cdsolver::scenario::{AutoStop, StepConfig};
use cdsolver::CdError;

#[derive(Parser)]
#[command(
    name = "cdsolver",
    version,
    about = "Contact dynamics of cohesive granular steps"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// No progress bar (batch jobs); one line per finished run.
    #[arg(long, global = true)]
    quiet: bool,
    /// Wall-time seconds between checkpoints.
    #[arg(
        long,
        global = true,
        default_value_t = 10.0,
        allow_negative_numbers = true
    )]
    checkpoint_every: f64,
}

#[derive(Subcommand)]
enum Command {
    /// Deposit a step under gravity until every grain is at rest.
    Deposit {
        /// Step config (TOML); the paper's values where a key is absent.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Use the reduced demo step instead of the paper's as defaults.
        #[arg(long)]
        demo: bool,
        /// Seed of the grain sizes and the initial lattice's jitter
        /// (an integer from 0 to 2^64 - 1).
        #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
        seed: u64,
        /// The run directory to write (created with its missing parents).
        #[arg(long)]
        out: PathBuf,
        /// Continue an interrupted run in --out instead of starting one.
        #[arg(long)]
        resume: bool,
    },
    /// Collapse a deposit: cohesion on at the Bond number, right wall removed.
    Collapse {
        /// The deposit's run directory.
        deposit: PathBuf,
        /// Granular Bond number B: each contact's cohesion threshold is
        /// F_c = B m_ij g (0: cohesionless).
        #[arg(long, allow_negative_numbers = true)]
        bond: f64,
        /// End time in seconds, or "auto": stop once the failure is
        /// characterised (t90 passed by 0.5 T) or the grains are at rest.
        #[arg(long, allow_negative_numbers = true)]
        until: String,
        /// With --until auto: the latest end, in seconds.
        #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
        max_time: f64,
        /// With --until auto: the displacement threshold it follows, in d.
        #[arg(long, default_value_t = 0.2, allow_negative_numbers = true)]
        stop_r_th: f64,
        /// With --until auto: how long after t90 to stop, in T.
        #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
        stop_margin: f64,
        /// A solver parameter for this collapse only, over the deposit's:
        /// FIELD=VALUE (repeatable), e.g. --solver relaxation=1.4 --solver threads=2.
        #[arg(long, value_name = "FIELD=VALUE")]
        solver: Vec<String>,
        /// The run directory to write (created with its missing parents).
        #[arg(long)]
        out: PathBuf,
        /// Continue an interrupted run in --out instead of starting one.
        #[arg(long)]
        resume: bool,
    },
    /// Continue an interrupted or killed run from its checkpoint.
    Resume {
        /// The run directory (a deposit or a collapse).
        run: PathBuf,
    },
    /// Print the paper's step config as TOML (a starting point for --config).
    Config {
        /// The reduced demo step's config instead of the paper's.
        #[arg(long)]
        demo: bool,
    },
}

fn load_config(path: Option<&Path>, demo: bool) -> Result<StepConfig, CdError> {
    let base = if demo {
        StepConfig::demo()
    } else {
        StepConfig::paper()
    };
    let Some(path) = path else { return Ok(base) };
    let bytes = std::fs::read(path).map_err(|e| CdError::io(path, e))?;
    // Not UTF-8 is the file's content, the caller's input (exit 2), where
    // read_to_string's InvalidData would be an I/O failure.
    let text = String::from_utf8(bytes).map_err(|e| {
        CdError::Config(format!(
            "{}: not UTF-8 text (TOML is UTF-8): {e}",
            path.display()
        ))
    })?;
    if demo {
        // The demo values are the defaults under the file's keys.
        return StepConfig::from_toml_over(&base, &text).map_err(|e| in_file(path, e));
    }
    StepConfig::from_toml(&text).map_err(|e| in_file(path, e))
}

/// Names the config file in a parse error.
fn in_file(path: &Path, e: CdError) -> CdError {
    match e {
        CdError::Config(m) => CdError::Config(format!("{}: {m}", path.display())),
        other => other,
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let interrupt = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupt.clone();
        // A second Ctrl-C while the checkpoint is written is ignored: nothing may be damaged.
        let _ = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst));
    }
    let checkpoint_interval =
        match cdsolver::runs::checkpoint_interval("--checkpoint-every", cli.checkpoint_every) {
            Ok(d) => d,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        };
    let bar = if cli.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {msg} (ETA {eta})")
            .unwrap()
            .progress_chars("=> "),
    );
    let mut last_draw = std::time::Instant::now();
    let mut on_progress = |p: &Progress| -> cdsolver::Result<()> {
        if last_draw.elapsed() < Duration::from_millis(200) {
            return Ok(());
        }
        last_draw = std::time::Instant::now();
        let rate = p.steps as f64 / p.elapsed.as_secs_f64().max(1e-9);
        if let Some(until) = p.until {
            bar.set_position(((p.time / until).min(1.0) * 1000.0) as u64);
        } else {
            bar.tick();
        }
        bar.set_message(format!(
            "{} t = {:.4} s  {:.0} steps/s  {} contacts  {} it{}",
            p.kind,
            p.time,
            rate,
            p.report.contacts,
            p.report.iterations,
            if p.kind == "deposit" {
                format!("  vmax {:.2e} m/s", p.max_speed)
            } else {
                String::new()
            }
        ));
        Ok(())
    };
    let mut opts = RunOptions {
        checkpoint_interval,
        interrupt: Some(interrupt.clone()),
        progress: Some(&mut on_progress),
        ..RunOptions::default()
    };
    let result = match &cli.command {
        Command::Deposit {
            resume: true, out, ..
        }
        | Command::Collapse {
            resume: true, out, ..
        } => runs::resume(out, &mut opts),
        Command::Resume { run } => runs::resume(run, &mut opts),
        Command::Deposit {
            config,
            demo,
            seed,
            out,
            ..
        } => load_config(config.as_deref(), *demo)
            .and_then(|cfg| runs::deposit(&cfg, *seed, out, &mut opts)),
        Command::Collapse {
            deposit,
            bond,
            until,
            max_time,
            stop_r_th,
            stop_margin,
            solver,
            out,
            ..
        } => solver_overrides(solver).and_then(|solver| match until.as_str() {
            "auto" if !(max_time.is_finite() && *max_time > 0.0) => Err(CdError::invalid(
                "--max-time",
                max_time,
                "a number of seconds > 0",
            )),
            "auto" => runs::collapse_with_solver(
                deposit,
                *bond,
                *max_time,
                Some(AutoStop::new(
                    *stop_r_th,
                    *stop_margin,
                    AutoStop::default().min_peak,
                )),
                &solver,
                out,
                &mut opts,
            ),
            t => match t.parse::<f64>() {
                Ok(t) => {
                    runs::collapse_with_solver(deposit, *bond, t, None, &solver, out, &mut opts)
                }
                Err(_) => Err(CdError::invalid(
                    "until",
                    format!("{t:?}"),
                    "a time in seconds or \"auto\"",
                )),
            },
        }),
        Command::Config { demo } => {
            let cfg = if *demo {
                StepConfig::demo()
            } else {
                StepConfig::paper()
            };
            print!(
                "{}",
                toml::to_string(&cfg).expect("a config always serialises")
            );
            return ExitCode::SUCCESS;
        }
    };
    bar.finish_and_clear();
    match result {
        Ok(s) => {
            println!(
                "{} {}: {} steps, {} frames, t = {:.4} s, {:.1} s wall -> {}",
                s.kind,
                s.status,
                s.steps,
                s.frames,
                s.time,
                s.wall_time_s,
                s.dir.display()
            );
            ExitCode::SUCCESS
        }
        Err(e @ CdError::Interrupted { .. }) => {
            eprintln!("{e}");
            ExitCode::from(130)
        }
        // Bad input exits 2, as clap's own usage errors and the Python CLI do.
        Err(e) if e.is_bad_input() => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `--solver FIELD=VALUE` options as a JSON object (values read as JSON,
/// else as strings: `sweep_order=random`).
fn solver_overrides(pairs: &[String]) -> cdsolver::Result<serde_json::Value> {
    if pairs.is_empty() {
        return Ok(serde_json::Value::Null);
    }
    let mut map = serde_json::Map::new();
    for pair in pairs {
        let Some((k, v)) = pair.split_once('=') else {
            return Err(CdError::invalid(
                "--solver",
                format!("{pair:?}"),
                "FIELD=VALUE",
            ));
        };
        let value = serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::from(v));
        map.insert(k.trim().to_string(), value);
    }
    Ok(serde_json::Value::Object(map))
}
