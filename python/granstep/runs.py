"""Runs you can keep: deposits and collapses as run directories.

The simulation itself runs in the Rust kernel without the GIL
(``cdsolver::runs``, the same code as the ``cdsolver`` binary), so a run
written from Python and one written by the binary are the same files
(docs/run-format.md). Ctrl-C checkpoints the run and marks it
"interrupted"; :func:`resume` continues it exactly.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import polars as pl

from granstep._run_files import FRAME_COLUMNS, read_parquet, read_run_meta, scan_parquet_parts
from granstep._validate import SEED_RANGE, is_number, is_seed, why_not_a_dir
from granstep.config import StepConfig

__all__ = ["Run", "deposit", "collapse", "resume", "open_run"]

PathLike = str | os.PathLike[str]


class Run:
    """A run directory: ``run.json``, ``grains.parquet``, ``frames/``, ``steps.parquet``.

    ``frames`` is a polars LazyFrame (one row per grain per frame), so that a
    long run is scanned, not loaded; ``grains`` and ``steps`` are DataFrames;
    ``meta`` is run.json as a dict.
    """

    def __init__(self, path: PathLike) -> None:
        self.path = Path(path)
        meta_path = self.path / "run.json"
        if not meta_path.is_file():
            why = why_not_a_dir(self.path) or "no run.json"
            raise FileNotFoundError(f"{self.path} is not a run directory ({why})")
        self.meta: dict[str, Any] = read_run_meta(self.path)
        # Frame parts whose footer was read (views scan the frames per frame).
        self._checked_parts: set[Path] = set()

    def __repr__(self) -> str:
        m = self.meta
        return (
            f"Run({str(self.path)!r}, kind={m.get('kind')!r}, status={m.get('status')!r}, "
            f"seed={m.get('seed')}, bond={m.get('bond')})"
        )

    @property
    def frames(self) -> pl.LazyFrame:
        """One row per grain per frame: frame, t, id, x, y, theta, vx, vy, omega."""
        parts = sorted((self.path / "frames").glob("part-*.parquet"))
        if not parts:
            raise FileNotFoundError(f"{self.path}: no frames recorded")
        return scan_parquet_parts(parts, require=FRAME_COLUMNS, checked=self._checked_parts)

    @property
    def grains(self) -> pl.DataFrame:
        """One row per grain: id, radius, mass, fixed."""
        return read_parquet(self.path / "grains.parquet")

    @property
    def steps(self) -> pl.DataFrame:
        """One row per time step: step, t, contacts, iterations, residual, max_overlap_d, ..."""
        return read_parquet(self.path / "steps.parquet")

    @property
    def status(self) -> str:
        return str(self.meta.get("status"))

    @property
    def kind(self) -> str:
        return str(self.meta.get("kind"))

    @property
    def config(self) -> StepConfig:
        """The step config run.json records; a key of it that is not a
        field, or a field missing, is a ValueError naming run.json."""
        from granstep.config import config_fields_error

        config = self.meta.get("config")
        why = "no `config`" if not isinstance(config, dict) else config_fields_error(config)
        if why is not None:
            raise ValueError(f"{self.path / 'run.json'}: {why}")
        return StepConfig(**config)

    def to_vtk(self, out_dir: PathLike, every: int = 1) -> Path:
        """Writes a ``.vtp`` per frame and a ``.pvd`` series for ParaView; returns the ``.pvd``."""
        from granstep import views

        return views.to_vtk(self, out_dir, every=every)

    def frame(self, index: int) -> pl.DataFrame:
        """The grains of one frame (index -1: the last)."""
        frames = self.frames
        if index < 0:
            last = frames.select(pl.col("frame").max()).collect().item()
            index = last + 1 + index
        return frames.filter(pl.col("frame") == index).collect()


def open_run(path: PathLike) -> Run:
    """Opens a run directory written by Python or by the ``cdsolver`` binary."""
    return Run(path)


def _progress_bar(desc: str, until: float | None) -> Callable[[dict[str, Any]], None] | None:
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    # The bar is opened at the first report of the kernel: a run refused at
    # its validation shows its error alone, not an empty bar before it.
    bars: list[Any] = []
    state = {"t": 0.0}

    def update(p: dict[str, Any]) -> None:
        if not bars:
            bars.append(
                tqdm(
                    total=until,
                    desc=desc,
                    unit="s",
                    unit_scale=False,
                    leave=False,
                    dynamic_ncols=True,
                    # On a terminal only: in a log its carriage returns tangle lines.
                    disable=None,
                )
            )
        bar = bars[0]
        t = float(p["time"])
        if until is not None:
            bar.update(max(0.0, min(t, until) - state["t"]))
        state["t"] = t
        bar.set_postfix(t=f"{t:.4f}", contacts=p["contacts"], it=p["iterations"], refresh=False)

    def close() -> None:
        for bar in bars:
            bar.close()

    update.close = close  # type: ignore[attr-defined]
    return update


def _call(
    fn: Callable[..., dict[str, Any]],
    progress: Any,
    desc: str,
    until: float | None,
    *args: Any,
    **kw: Any,
) -> Run:
    cb = _progress_bar(desc, until) if progress is True else (progress or None)
    try:
        summary = fn(*args, progress=cb, **kw)
    finally:
        if progress is True and cb is not None:
            cb.close()  # type: ignore[attr-defined]
    return Run(summary["dir"])


def deposit(
    cfg: StepConfig,
    seed: int = 0,
    out: PathLike = "deposit",
    *,
    progress: bool | Callable[[dict[str, Any]], None] = False,
    checkpoint_every: float = 10.0,
) -> Run:
    """Deposits the step of ``cfg`` for ``seed`` into the run directory ``out``.

    ``progress=True`` shows a progress bar; a callable receives a dict
    (kind, time, steps, contacts, iterations, max_speed, elapsed) every ~0.2 s.
    """
    from granstep import _core

    if not isinstance(cfg, StepConfig):
        raise TypeError(f"cfg must be a StepConfig, not {type(cfg).__name__}")
    if not is_seed(seed):
        raise ValueError(f"invalid value for `seed`: {seed!r} ({SEED_RANGE})")
    _check_checkpoint_every(checkpoint_every)
    return _call(
        _core.run_deposit,
        progress,
        f"deposit s{seed}",
        None,
        cfg.to_json(),
        seed,
        os.fspath(out),
        checkpoint_every=checkpoint_every,
    )


def collapse(
    dep: Run | PathLike,
    bond: float,
    until: float | str = 0.3,
    out: PathLike = "collapse",
    *,
    max_time: float = 2.0,
    stop_r_th: float = 0.2,
    stop_margin_T: float = 0.5,
    solver: Mapping[str, Any] | None = None,
    progress: bool | Callable[[dict[str, Any]], None] = False,
    checkpoint_every: float = 10.0,
) -> Run:
    """Collapses a deposit at Bond number ``bond`` from t = 0 to ``until`` seconds.

    ``until="auto"`` ends the run once the failure has been characterised
    (the rate of grains passing ``stop_r_th`` d has fallen to 10 % of its
    peak, t_90, and ``stop_margin_T`` T more have passed) or the grains are
    back at rest, and at ``max_time`` seconds at the latest; run.json then
    says why in ``stop_reason``.

    ``solver``: solver parameters changed for this collapse only, over the
    deposit's (``{"relaxation": 1.4}``, ``{"threads": 2}``): the same grains
    under another solver setting. Recorded in run.json as ``solver_overrides``;
    unknown fields and bad values raise ValueError naming the field.
    """
    from granstep import _core

    # Opened here, not only in the kernel: a missing, empty or unreadable
    # deposit directory is an error naming it (the kernel's is an OSError).
    dep_path = (dep if isinstance(dep, Run) else Run(dep)).path
    # A bool is a number to Python, not to a run (bond=True ran at B = 1,
    # until=True for 1 s): every number is checked here, naming its field,
    # max_time too when until is a time (a bad value is an error, not unused).
    _check("bond", bond, is_number(bond) and bond >= 0, "a finite number >= 0")
    auto = isinstance(until, str)
    if auto and until != "auto":
        raise ValueError(f"invalid value for `until`: {until!r} (a time in seconds or 'auto')")
    if not auto:
        _check("until", until, is_number(until) and until > 0, "a time in seconds > 0 or 'auto'")
    _check("max_time", max_time, is_number(max_time) and max_time > 0, "a number of seconds > 0")
    _check("stop_r_th", stop_r_th, is_number(stop_r_th) and stop_r_th > 0, "a number > 0 (in d)")
    _check(
        "stop_margin_T",
        stop_margin_T,
        is_number(stop_margin_T) and stop_margin_T >= 0,
        "a finite number >= 0",
    )
    _check_checkpoint_every(checkpoint_every)
    solver_json = None if solver is None else _solver_json(solver)
    end = max_time if auto else until
    return _call(
        _core.run_collapse,
        progress,
        f"collapse B={bond}",
        float(end),
        os.fspath(dep_path),
        bond,
        end,
        os.fspath(out),
        checkpoint_every=checkpoint_every,
        auto_stop=auto,
        stop_r_th=stop_r_th,
        stop_margin_t=stop_margin_T,
        solver_json=solver_json,
    )


def _check(field: str, value: object, ok: bool, expected: str) -> None:
    if not ok:
        raise ValueError(f"invalid value for `{field}`: {value!r} ({expected})")


def _check_checkpoint_every(value: object) -> None:
    """A number (not a bool); its range is the kernel's to check."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    _check("checkpoint_every", value, number, "a number of seconds >= 0")


def _solver_json(solver: object) -> str:
    """``collapse(solver=)`` as the kernel's JSON: a mapping of plain values,
    each non-finite or non-JSON one named (the kernel's message was a JSON
    column, or a TypeError of json.dumps)."""
    from granstep.config import _refuse_non_finite, _refuse_non_json

    if not isinstance(solver, Mapping):
        raise ValueError(
            f"invalid value for `solver`: {solver!r} "
            "(a mapping of solver fields to values, e.g. {'relaxation': 1.4})"
        )
    _refuse_non_finite(solver, "solver.")
    _refuse_non_json(solver, "solver.")
    return json.dumps(dict(solver), allow_nan=False)


def resume(
    out: Run | PathLike,
    *,
    progress: bool | Callable[[dict[str, Any]], None] = False,
    checkpoint_every: float = 10.0,
) -> Run:
    """Continues an interrupted or killed run from its checkpoint."""
    from granstep import _core

    path = out.path if isinstance(out, Run) else Path(out)
    meta = Run(path).meta
    if meta.get("kind") not in ("deposit", "collapse"):
        raise ValueError(
            f"{path / 'run.json'}: not a granstep run description "
            f'(`kind` is {meta.get("kind")!r}, not "deposit" or "collapse")'
        )
    return _call(
        _core.resume_run,
        progress,
        "resume",
        meta.get("until"),
        os.fspath(path),
        checkpoint_every=checkpoint_every,
    )
