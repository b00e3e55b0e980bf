"""The ``granstep`` command: runs, analysis, figures, sweeps and the reproduction.

    granstep deposit --config step.toml|--demo --seed N --out DIR
    granstep collapse DEPOSIT_DIR --bond B --until T --out DIR
    granstep resume RUN_DIR
    granstep analyze RUN_DIR... --r-th 0.2 --out metrics.parquet
    granstep figures SWEEP_DIR --out DIR
    granstep sweep SWEEP.toml --out DIR [--jobs N] [--scheduler tcp://HOST:PORT|local]
    granstep reproduce --out DIR [--quick]
    granstep demo --out DIR                  (= reproduce --quick)
    granstep bench [--quick] [--full] [--out DIR]   (granstep.bench)

Errors in the input (a bad config, a missing file, a path that is not a run
directory, a permission refused, another sweep in the output directory)
print ``error: <message>`` and exit with status 2. A failure of the machine
rather than of the input (a full disk, an I/O error) prints the same one
line and exits with status 1, as a sweep with failed runs does; what was
written before it is intact (outputs are atomic, a run's last checkpoint
stays good). Ctrl-C exits with 130 after the run has been checkpointed.

An output path (``--out``) is created with its missing parent directories,
as ``mkdir -p`` does; a file where a directory is needed (or the reverse) is
an error.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from granstep._validate import OUT_DIR_HELP

__all__ = ["main", "build_parser"]

EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

#: OSErrors that say the input is wrong (a path, a permission), not the machine.
INPUT_OS_ERRORS = (
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    IsADirectoryError,
    PermissionError,
)

#: Subcommands whose --out is a file; every other --out is a directory.
FILE_OUTPUTS = ("analyze", "animate")


def _step_config(args: argparse.Namespace) -> object:
    from granstep.config import StepConfig

    if args.demo:
        return StepConfig.demo()
    if args.config:
        return StepConfig.from_toml(Path(args.config), base=args.base)
    return StepConfig.paper()


def _cmd_deposit(args: argparse.Namespace) -> int:
    from granstep import runs

    run = runs.deposit(_step_config(args), seed=args.seed, out=args.out, progress=True)  # type: ignore[arg-type]
    m = run.meta
    print(f"deposit {run.path}: {m['status']}, H = {m['H']:.4g} m, T = {m['T']:.4g} s")
    return 0 if run.status == "complete" else 1


def _cmd_collapse(args: argparse.Namespace) -> int:
    from granstep import runs

    run = runs.collapse(
        args.deposit,
        bond=args.bond,
        until=args.until,
        max_time=args.max_time,
        out=args.out,
        progress=True,
    )
    print(f"collapse {run.path}: {run.status}, wall time {run.meta.get('wall_time_s', 0):.1f} s")
    return 0 if run.status == "complete" else 1


def _cmd_resume(args: argparse.Namespace) -> int:
    from granstep import runs

    run = runs.resume(args.run_dir, progress=True)
    print(f"{run.kind} {run.path}: {run.status}")
    return 0 if run.status == "complete" else 1


def _cmd_figures(args: argparse.Namespace) -> int:
    from granstep import figures, sweep
    from granstep._validate import why_not_a_dir

    why = why_not_a_dir(Path(args.sweep_dir))
    if why is not None:
        raise FileNotFoundError(f"{args.sweep_dir} is not a sweep directory ({why})")
    # A run whose run.json cannot be read is left out with a warning line
    # naming the file (the figures of the other runs are still drawn); with
    # no other run, the error names it.
    damaged: list[str] = []
    runs = sweep.complete_collapses(args.sweep_dir, on_damaged=damaged.append)
    for line in damaged:
        print(f"warning: {line}", file=sys.stderr)
    if not runs:
        why = f"; {len(damaged)} left out, the first: {damaged[0]}" if damaged else ""
        raise ValueError(f"sweep_dir: {args.sweep_dir} has no complete collapse run{why}")
    from granstep.report import sweep_height_in_d

    written = figures.make_all_figures(
        runs,
        args.out,
        r_th=args.r_th,
        band=args.band,
        jobs=args.jobs,
        H_over_d=sweep_height_in_d(args.sweep_dir),
    )
    print(f"{len(written)} figure files in {args.out}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from granstep.sweep import Sweep, run_sweep

    sw = Sweep.from_toml(args.sweep_file)
    cat = run_sweep(sw, args.out, jobs=args.jobs, scheduler=args.scheduler)
    return _sweep_exit(cat)


def _sweep_exit(catalog: object) -> int:
    import polars as pl

    assert isinstance(catalog, pl.DataFrame)
    bad = catalog.filter(pl.col("status") != "complete")
    done = catalog.height - bad.height
    print(f"{done} of {catalog.height} runs complete")
    return 0 if bad.height == 0 else 1


def _until(text: str) -> float | str:
    """``--until``: seconds, or "auto"."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"invalid --until {text!r} (a time in seconds or 'auto')"
        ) from None


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from granstep.report import reproduce
    from granstep.sweep import Sweep

    if args.sweep is not None:
        sw = Sweep.from_toml(args.sweep)
    else:
        sw = Sweep.quick() if args.quick else Sweep.reference()
    if getattr(args, "until", None) is not None:
        sw = sw.replace(until=args.until)
    rep = reproduce(sw, args.out, jobs=args.jobs, scheduler=args.scheduler)
    return _sweep_exit(rep.catalog)


def _add_executor_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jobs", type=int, default=None, help="parallel runs (default: one per core)")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT|local",
        help="run on a dask.distributed scheduler, or on a dask LocalCluster ('local')",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``granstep`` (one subcommand per action)."""
    from granstep import __version__, analysis

    parser = argparse.ArgumentParser(
        prog="granstep",
        description="Contact dynamics of cohesive granular steps: runs, analysis, figures.",
    )
    parser.add_argument("--version", action="version", version=f"granstep {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("deposit", help="deposit a step under gravity into a run directory")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", metavar="STEP.toml", help="step config (over --base defaults)")
    src.add_argument("--demo", action="store_true", help="the reduced demo step (600 grains)")
    p.add_argument("--base", choices=("paper", "demo"), default="paper", help="defaults")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="DIR", help=OUT_DIR_HELP)
    p.set_defaults(func=_cmd_deposit)

    p = sub.add_parser("collapse", help="collapse a deposit at a Bond number")
    p.add_argument("deposit", metavar="DEPOSIT_DIR")
    p.add_argument("--bond", type=float, required=True, help="granular Bond number B")
    p.add_argument(
        "--until",
        type=_until,
        default=0.3,
        help="end time in s (default 0.3), or 'auto': once the failure is characterised",
    )
    p.add_argument(
        "--max-time", type=float, default=2.0, help="with --until auto: the latest end, in s"
    )
    p.add_argument("--out", required=True, metavar="DIR", help=OUT_DIR_HELP)
    p.set_defaults(func=_cmd_collapse)

    p = sub.add_parser("resume", help="continue an interrupted or killed run exactly")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.set_defaults(func=_cmd_resume)

    analysis.add_analyze_parser(sub)
    # Beyond the paper (issue 7): threshold sensitivity, yield height, views.
    from granstep import sensitivity, views, yield_height

    sensitivity.add_sensitivity_parser(sub)
    yield_height.add_yield_height_parser(sub)
    views.add_vtk_parser(sub)
    views.add_animate_parser(sub)
    from granstep import compare, variants

    variants.add_variants_parser(sub)
    compare.add_compare_parser(sub)

    # Listed for --help; its arguments go to granstep.bench.main untouched (see main).
    sub.add_parser(
        "bench",
        help="benchmarks: granstep against pymunk, Siconos (when installed) and itself",
    )

    p = sub.add_parser("figures", help="draw every figure of a sweep directory")
    p.add_argument("sweep_dir", metavar="SWEEP_DIR")
    p.add_argument("--out", required=True, metavar="DIR", help=OUT_DIR_HELP)
    p.add_argument("--r-th", type=float, default=0.2, help="threshold in units of d")
    p.add_argument("--band", type=float, default=0.10, help="relative width of the failure band")
    p.add_argument(
        "--jobs", type=int, default=None, help="threads analysing the runs (default: the cores)"
    )
    p.set_defaults(func=_cmd_figures)

    p = sub.add_parser("sweep", help="run (or resume) a sweep of deposits and collapses")
    p.add_argument("sweep_file", metavar="SWEEP.toml")
    p.add_argument("--out", required=True, metavar="DIR", help=OUT_DIR_HELP)
    _add_executor_options(p)
    p.set_defaults(func=_cmd_sweep)

    for name, text in (
        ("reproduce", "the reference study end to end: sweep, analysis, fits, figures, report"),
        ("demo", "the reduced study (alias of reproduce --quick)"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--out", required=True, metavar="DIR", help=OUT_DIR_HELP)
        if name == "reproduce":
            p.add_argument("--quick", action="store_true", help="the reduced step and grid")
            p.add_argument(
                "--until",
                type=_until,
                default=None,
                help="collapse end in s, or 'auto' (the reference study's default)",
            )
        p.add_argument("--sweep", default=None, help=argparse.SUPPRESS)
        _add_executor_options(p)
        p.set_defaults(func=_cmd_reproduce)
        if name == "demo":
            p.set_defaults(quick=True)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``granstep`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv[:1] == ["bench"]:
        from granstep import bench

        args = argparse.Namespace(command="bench", func=lambda _: bench.main(argv[1:]))
    else:
        args = parser.parse_args(argv)
    try:
        if getattr(args, "out", None) is not None:
            from granstep._validate import check_out_path

            check_out_path(args.out, file=args.command in FILE_OUTPUTS)
        return int(args.func(args))
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: the run was checkpointed; {_resume_hint(args)}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except INPUT_OS_ERRORS as e:
        # A missing input, a file where a directory belongs, a permission
        # refused: the path and the reason, without a traceback.
        print(f"error: {_os_error_text(e)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        # A full disk, an I/O error: not the caller's input, so not status 2.
        print(
            f"error: {_os_error_text(e)} (what was written before it is intact)",
            file=sys.stderr,
        )
        return EXIT_FAILURE


def _os_error_text(e: OSError) -> str:
    """``path: reason`` for an OSError that carries them, else its message."""
    if e.filename is not None and e.strerror:
        where = os.fsdecode(e.filename)
        if e.filename2 is not None:
            where += f" -> {os.fsdecode(e.filename2)}"
        return f"{where}: {e.strerror}"
    return str(e)


def _resume_hint(args: argparse.Namespace) -> str:
    if args.command in ("sweep", "reproduce", "demo"):
        return "run the same command again to resume"
    if args.command == "resume":
        return f"continue it with `granstep resume {args.run_dir}`"
    if args.command in ("deposit", "collapse"):
        return f"continue it with `granstep resume {args.out}`"
    return "nothing was lost"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
