"""Sweeps: many deposits, each collapsed at several Bond numbers, run in parallel.

A sweep is a :class:`Sweep` (or a TOML file, see docs/sweeps.md): a step
configuration, a list of seeds, a list of Bond numbers, how long each collapse
runs, and the analysis thresholds. :func:`run_sweep` lays it down in one
directory::

    DIR/sweep.toml              the resolved sweep (written once; a different sweep is refused)
    DIR/deposits/s{seed}/       one deposit per seed, shared by all its Bond numbers
    DIR/runs/b{bond}-s{seed}/   one collapse per (seed, bond)
    DIR/catalog.parquet         one row per run: status, wall time, H, T, failure metrics
    DIR/metrics.parquet         the full metrics table of the complete collapses

Every run directory is owned by one task and follows the kernel's atomic
protocol (docs/run-format.md); only a run whose run.json says "complete" counts.
Running the same command again resumes an interrupted sweep: complete runs are
skipped, unfinished ones resumed exactly from their checkpoint
(:func:`granstep.runs.resume`, which restarts a run killed before its first
checkpoint), and a directory without run.json (killed while being created) is
started afresh. A run whose run.json is damaged is never deleted: the catalog
gives it as failed, its error naming the file and the directory to delete to
start it again (as for a damaged checkpoint).

Tasks are plain module-level functions (:func:`deposit_task`,
:func:`collapse_task`) so that the local process pool and a dask.distributed
cluster run the very same code.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import multiprocessing as mp
import os
import re
import shutil
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from granstep._run_files import (
    read_parquet,
    read_run_meta,
    run_meta_or_none,
    run_meta_or_report,
)
from granstep._validate import is_integer, is_number, is_seed
from granstep.analysis import block_note, write_parquet_atomic
from granstep.atomic import remove_stale_temps, write_text_atomic
from granstep.config import StepConfig, read_toml_text, toml_dumps

__all__ = [
    "CATALOG_SCHEMA",
    "Sweep",
    "SweepMismatchError",
    "collapse_task",
    "deposit_task",
    "load_catalog",
    "run_name",
    "run_sweep",
]

PathLike = str | os.PathLike[str]

SWEEP_FILE = "sweep.toml"
CATALOG_FILE = "catalog.parquet"
METRICS_FILE = "metrics.parquet"
LOCK_FILE = ".sweep.lock"
BASES = ("paper", "demo")
SWEEP_KEYS = (
    "name",
    "seeds",
    "bonds",
    "until",
    "until_T",
    "max_until_T",
    "r_th",
    "band",
    "jobs",
    "step",
)
AUTO = "auto"
#: The largest seed of a sweep (the catalog's ``seed`` is an Int64 column).
MAX_SWEEP_SEED = 2**63 - 1
MAX_POOL_RESTARTS = 3

# Failure metrics copied from analysis.FailureMetrics.as_row into the catalog.
METRIC_COLUMNS: dict[str, Any] = {
    "t0_T": pl.Float64,
    "t_on_T": pl.Float64,
    "tm_T": pl.Float64,
    "t50_T": pl.Float64,
    "t80_T": pl.Float64,
    "t90_T": pl.Float64,
    "alpha_deg": pl.Float64,
    "slope_stderr_pct": pl.Float64,
    "alpha_orthogonal_deg": pl.Float64,
    "band_elongation": pl.Float64,
    "band_line": pl.Boolean,
    "line_at": pl.Int64,
    "alpha_line_deg": pl.Float64,
    "n_peak": pl.Int64,
    "failed": pl.Boolean,
    "missing": pl.String,
}
CATALOG_SCHEMA: dict[str, Any] = {
    "kind": pl.String,
    "name": pl.String,
    "seed": pl.Int64,
    "bond": pl.Float64,
    "status": pl.String,
    "path": pl.String,
    "wall_time_s": pl.Float64,
    "analysis_s": pl.Float64,
    "d": pl.Float64,
    "H": pl.Float64,
    "T": pl.Float64,
    "until": pl.Float64,
    "end_time": pl.Float64,
    "stop_reason": pl.String,
    **METRIC_COLUMNS,
    "error": pl.String,
}


class SweepMismatchError(ValueError):
    """The output directory already holds a different sweep."""


# ---------------------------------------------------------------------------
# The sweep description
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Sweep:
    """A set of deposits (one per seed) each collapsed at every Bond number.

    # Fields
    * ``step``: the step configuration (validated by the kernel).
    * ``seeds``: deposit seeds (distinct integers from 0 to 2**63 - 1).
    * ``bonds``: granular Bond numbers B (distinct, finite, >= 0).
    * ``until``: collapse duration in seconds, or ``"auto"``, or ``until_T``:
      in units of the deposit's T = sqrt(H/g) (exactly one of the two).
      ``"auto"`` ends each collapse once its failure is characterised (t_90 at
      the sweep's ``r_th`` passed by 0.5 T) or its grains are back at rest,
      and at ``max_until_T`` T at the latest (default 2).
    * ``r_th``: displacement threshold in units of d (default 0.2).
    * ``band``: relative width of the failure band (default 0.1).
    * ``jobs``: parallel runs (default: one per core); not part of the sweep's
      identity, so a sweep may be resumed with another number of jobs.
    * ``base``: the defaults the step was written over (``"paper"`` or ``"demo"``).
    * ``name``: a label for logs and the report.
    """

    step: StepConfig
    seeds: tuple[int, ...]
    bonds: tuple[float, ...]
    until: float | str | None = None
    until_T: float | None = None
    max_until_T: float = 2.0
    r_th: float = 0.2
    band: float = 0.1
    jobs: int | None = None
    base: str = "paper"
    name: str = "sweep"

    def __post_init__(self) -> None:
        if not isinstance(self.step, StepConfig):
            raise ValueError(f"step: expected a StepConfig, got {type(self.step).__name__}")
        object.__setattr__(self, "seeds", _seeds(self.seeds))
        object.__setattr__(self, "bonds", _bonds(self.bonds))
        if (self.until is None) == (self.until_T is None):
            raise ValueError("until: give exactly one of `until` (s) and `until_T` (units of T)")
        if isinstance(self.until, str) and self.until != AUTO:
            raise ValueError(
                f"invalid value for `until`: {self.until!r} (a number of seconds > 0 or 'auto')"
            )
        for key in ("until", "until_T", "max_until_T", "r_th", "band"):
            value = getattr(self, key)
            if value is None or value == AUTO:
                continue
            if not (is_number(value) and value > 0):
                raise ValueError(f"invalid value for `{key}`: {value!r} (a number > 0)")
            object.__setattr__(self, key, float(value))
        if self.jobs is not None and not is_integer(self.jobs, minimum=1):
            raise ValueError(f"invalid value for `jobs`: {self.jobs!r} (an integer >= 1)")
        if self.base not in BASES:
            raise ValueError(f"invalid value for `step.base`: {self.base!r} (one of {BASES})")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"invalid value for `name`: {self.name!r} (a non-empty string)")

    # -- construction -------------------------------------------------------

    @classmethod
    def reference(cls) -> Sweep:
        """The reference study: the paper step, 11 seeds, B = 0..50; each collapse
        ends once its failure is characterised, at 2 T at the latest."""
        return cls(
            step=StepConfig.paper(),
            seeds=tuple(range(11)),
            bonds=(0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0),
            until=AUTO,
            max_until_T=2.0,
            base="paper",
            name="reference",
        )

    @classmethod
    def quick(cls) -> Sweep:
        """The reduced study of ``granstep reproduce --quick`` (demo step, see docs/sweeps.md)."""
        return cls(
            step=StepConfig.demo(),
            seeds=(0, 1),
            bonds=(0.0, 5.0, 10.0, 20.0),
            until=0.25,
            base="demo",
            name="quick",
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Sweep:
        """A sweep from plain data (the TOML layout of docs/sweeps.md).

        Unknown keys and bad values raise ValueError naming them.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"sweep: expected a table, got {type(data).__name__}")
        unknown = sorted(set(data) - set(SWEEP_KEYS))
        if unknown:
            raise ValueError(f"sweep: unknown key(s) {unknown} (known: {list(SWEEP_KEYS)})")
        for key in ("seeds", "bonds"):
            if key not in data:
                raise ValueError(f"sweep: missing key `{key}`")
        step_table = data.get("step", {})
        if not isinstance(step_table, Mapping):
            raise ValueError("invalid value for `step`: expected a table")
        step_data = dict(step_table)
        base = step_data.pop("base", "paper")
        if base not in BASES:
            raise ValueError(f"invalid value for `step.base`: {base!r} (one of {BASES})")
        try:
            step = StepConfig.from_dict(step_data, base=base)
        except ValueError as e:
            # The step's fields are `step.X` in a sweep file (the config's
            # own message says `X`).
            text = str(e)
            named = re.sub(r"`([^`]+)`", r"`step.\1`", text, count=1)
            raise ValueError(named if named != text else f"step: {text}") from None
        return cls(
            step=step,
            seeds=data["seeds"],
            bonds=data["bonds"],
            until=data.get("until"),
            until_T=data.get("until_T"),
            max_until_T=data.get("max_until_T", 2.0),
            r_th=data.get("r_th", 0.2),
            band=data.get("band", 0.1),
            jobs=data.get("jobs"),
            base=base,
            name=data.get("name", "sweep"),
        )

    @classmethod
    def from_toml(cls, source: PathLike) -> Sweep:
        """A sweep from a TOML file."""
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"no sweep file {path}")
        try:
            data = tomllib.loads(read_toml_text(path, "sweep"))
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"sweep: {path}: {e}") from None
        return cls.from_dict(data)

    def replace(self, **changes: Any) -> Sweep:
        """A copy with some fields changed."""
        fields = {k: getattr(self, k) for k in SWEEP_KEYS}
        fields.update(base=self.base)
        if "until" in changes and "until_T" not in changes:
            fields["until_T"] = None
        if "until_T" in changes and "until" not in changes:
            fields["until"] = None
        fields.update(changes)
        return Sweep(**fields)

    # -- plain data -----------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The resolved sweep as plain data (the full step config, not only overrides)."""
        out: dict[str, Any] = {"name": self.name, "seeds": list(self.seeds)}
        out["bonds"] = list(self.bonds)
        if self.until is not None:
            out["until"] = self.until
        else:
            out["until_T"] = self.until_T
        if self.until == AUTO:
            out["max_until_T"] = self.max_until_T
        out.update(r_th=self.r_th, band=self.band)
        if self.jobs is not None:
            out["jobs"] = self.jobs
        out["step"] = {"base": self.base, **self.step.to_dict()}
        return out

    def identity(self) -> dict[str, Any]:
        """What makes two sweeps the same: everything but ``jobs``, ``name``
        and the solver settings that change the speed only (the broad
        phase's kind and Verlet margin: the contacts are the same bits)."""
        d = self.to_dict()
        d.pop("jobs", None)
        d.pop("name", None)
        solver = d["step"].get("solver")
        if isinstance(solver, dict):
            d["step"]["solver"] = {k: v for k, v in solver.items() if k not in SPEED_ONLY}
        return d

    def to_toml(self) -> str:
        """The resolved sweep as TOML (readable by :meth:`from_toml`)."""
        header = "# granstep sweep (resolved: the full step config)\n"
        return header + toml_dumps(self.to_dict())

    # -- the plan -------------------------------------------------------------

    @property
    def auto(self) -> bool:
        """Whether collapses end by themselves (``until = "auto"``)."""
        return self.until == AUTO

    def until_for(self, T: float) -> float:
        """Collapse end in seconds for a deposit of time scale ``T`` (s): the
        fixed end, or with ``until = "auto"`` the latest end ``max_until_T`` T."""
        if self.until == AUTO:
            return self.max_until_T * T
        return self.until if self.until is not None else float(self.until_T) * T  # type: ignore[arg-type,return-value]

    @property
    def n_runs(self) -> int:
        """Deposits plus collapses."""
        return len(self.seeds) * (1 + len(self.bonds))


def _seeds(values: Any) -> tuple[int, ...]:
    if isinstance(values, str | bytes) or not isinstance(values, Sequence) or not values:
        raise ValueError(f"invalid value for `seeds`: {values!r} (a non-empty list of integers)")
    out = []
    for s in values:
        # The catalog's seed column is a 64-bit signed integer: a seed past it
        # (the kernel takes up to 2**64 - 1) stopped the sweep at its first write.
        if not is_seed(s, maximum=MAX_SWEEP_SEED):
            raise ValueError(
                f"invalid value in `seeds`: {s!r} (an integer from 0 to 2**63 - 1, "
                "the catalog's 64-bit seed column)"
            )
        out.append(int(s))
    if len(set(out)) != len(out):
        raise ValueError(f"invalid value for `seeds`: {list(values)!r} (seeds repeat)")
    return tuple(out)


def _bonds(values: Any) -> tuple[float, ...]:
    if isinstance(values, str | bytes) or not isinstance(values, Sequence) or not values:
        raise ValueError(f"invalid value for `bonds`: {values!r} (a non-empty list of numbers)")
    out = []
    for b in values:
        if not is_number(b) or b < 0:
            raise ValueError(f"invalid value in `bonds`: {b!r} (a finite number >= 0)")
        out.append(float(b))
    if len(set(out)) != len(out):
        raise ValueError(f"invalid value for `bonds`: {list(values)!r} (Bond numbers repeat)")
    return tuple(out)


# ---------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------


def _bond_text(bond: float) -> str:
    # {bond:g} keeps 6 significant digits: 0.1234567 and 0.1234568 were both
    # "0.123457", two runs in one directory. Where it does not read back as
    # the same number, the shortest text that does (repr), so names stay unique.
    text = f"{bond:g}"
    return text if float(text) == bond else repr(bond)


def run_name(bond: float | None, seed: int) -> str:
    """``s{seed}`` for a deposit (bond None), ``b{bond}-s{seed}`` for a collapse."""
    return f"s{seed}" if bond is None else f"b{_bond_text(bond)}-s{seed}"


def deposit_dir(out: PathLike, seed: int) -> Path:
    return Path(out) / "deposits" / run_name(None, seed)


def run_dir(out: PathLike, bond: float, seed: int) -> Path:
    return Path(out) / "runs" / run_name(bond, seed)


def claim_dir(sweep: Sweep, out: PathLike) -> Path:
    """Write ``out/sweep.toml`` (atomically), or check that it holds the same sweep.

    Raises SweepMismatchError if ``out`` holds a different sweep.
    """
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    target = root / SWEEP_FILE
    if target.is_file():
        try:
            existing = Sweep.from_toml(target)
        except ValueError as e:
            raise SweepMismatchError(
                f"out: {root} holds an unreadable {SWEEP_FILE} ({e})"
            ) from None
        if existing.identity() != sweep.identity():
            diff = _differences(existing.identity(), sweep.identity())
            raise SweepMismatchError(
                f"out: {root} already holds a different sweep (differs in {', '.join(diff)}); "
                f"rerun the same sweep to resume it, or choose another --out"
            )
        return target
    write_text_atomic(target, sweep.to_toml())
    return target


#: Solver settings that change how fast a run goes but not one bit of its answer.
SPEED_ONLY = ("broad_phase", "verlet_margin")


def _differences(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out += _differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}")
    return out


@contextlib.contextmanager
def exclusive(root: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``root`` (one sweep driver per directory; a
    reproduction holds it too while it draws and writes the report)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(root / LOCK_FILE, "w") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepMismatchError(
                f"out: another granstep sweep is running in {root} (lock {LOCK_FILE})"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


# ---------------------------------------------------------------------------
# Tasks (run in worker processes, locally or on a dask cluster)
# ---------------------------------------------------------------------------


def _read_status(path: Path) -> str | None:
    """The run.json status of ``path`` (None without a readable run.json)."""
    meta = run_meta_or_none(path)
    return None if meta is None else str(meta.get("status"))


def _ensure_run(path: Path, start: Callable[[], Any]) -> tuple[Any, str]:
    """Bring the run directory ``path`` to completion; returns (Run, action).

    Complete: left alone ("skipped"). With run.json but unfinished (running,
    interrupted, failed): resumed exactly from its checkpoint, or restarted by
    the kernel if it has none ("resumed"). A directory without run.json was
    killed while being created: removed and started again ("started"). A
    run.json that cannot be read (damaged outside granstep: the kernel writes
    it atomically) is a ValueError naming it; the directory is kept, as for
    a damaged checkpoint, and the error says to delete it to start again.
    """
    from granstep import runs

    meta_path = path / "run.json"
    status = None
    if meta_path.exists() or meta_path.is_symlink():
        try:
            status = str(read_run_meta(path).get("status"))
        except ValueError as e:
            raise ValueError(f"{e} (delete {path} to start the run again)") from e
    if status == "complete":
        return runs.open_run(path), "skipped"
    if status is not None:
        try:
            return runs.resume(path), "resumed"
        except ValueError as e:
            # A damaged checkpoint is the user's to delete (it may be wanted);
            # the line says how to start the run over.
            raise ValueError(f"{e} (delete {path} to start the run again)") from e
    if path.exists():
        shutil.rmtree(path)
    return start(), "started"


def _result(kind: str, seed: int, bond: float | None, path: Path) -> dict[str, Any]:
    return {
        "kind": kind,
        "name": run_name(bond, seed),
        "seed": seed,
        "bond": bond,
        "path": str(path),
        "status": "failed",
        "action": None,
        "wall_time_s": None,
        "analysis_s": None,
        "d": None,
        "H": None,
        "T": None,
        "until": None,
        "end_time": None,
        "stop_reason": None,
        "metrics": None,
        "error": None,
    }


def _fill_from_meta(res: dict[str, Any], meta: Mapping[str, Any]) -> None:
    res["status"] = str(meta.get("status"))
    res["wall_time_s"] = meta.get("wall_time_s")
    res["d"] = meta.get("d")
    res["H"] = meta.get("H")
    res["T"] = meta.get("T")
    res["until"] = meta.get("until")
    res["end_time"] = meta.get("end_time")
    res["stop_reason"] = meta.get("stop_reason")
    if meta.get("error"):
        res["error"] = str(meta["error"])


def deposit_task(cfg_json: str, seed: int, out: str) -> dict[str, Any]:
    """Make (or finish, or reuse) the deposit of ``seed`` in ``out``; returns its record."""
    from granstep import runs

    path = Path(out)
    res = _result("deposit", seed, None, path)
    cfg = StepConfig(**json.loads(cfg_json))
    try:
        run, res["action"] = _ensure_run(path, lambda: runs.deposit(cfg, seed=seed, out=path))
        _fill_from_meta(res, run.meta)
    except Exception as e:  # the run's own failure: recorded, the sweep goes on
        res["error"] = f"{type(e).__name__}: {e}"
        res["status"] = _read_status(path) or "failed"
    return res


def collapse_task(
    dep: str,
    bond: float,
    until: float,
    out: str,
    r_th: float,
    band: float,
    auto: bool = False,
) -> dict[str, Any]:
    """Make (or finish, or reuse) the collapse of deposit ``dep`` at Bond number
    ``bond`` until ``until`` s in ``out`` (with ``auto``: ending by itself once
    the failure at ``r_th`` is characterised, ``until`` at the latest), then
    analyse it (threshold ``r_th`` in d, relative band width ``band``); returns
    its record with the metrics row."""
    from granstep import analysis, runs

    path = Path(out)
    seed = int(read_run_meta(Path(dep))["seed"])
    res = _result("collapse", seed, bond, path)
    try:

        def start() -> Any:
            if auto:
                return runs.collapse(
                    dep, bond=bond, until=AUTO, max_time=until, stop_r_th=r_th, out=path
                )
            return runs.collapse(dep, bond=bond, until=until, out=path)

        run, res["action"] = _ensure_run(path, start)
        _fill_from_meta(res, run.meta)
    except Exception as e:
        res["error"] = f"{type(e).__name__}: {e}"
        res["status"] = _read_status(path) or "failed"
        return res
    if res["status"] != "complete":
        return res
    t = time.perf_counter()
    try:
        res["metrics"] = analysis.failure(run, r_th=r_th, band=band).as_row()
    except Exception as e:  # a run the analysis cannot read is reported, not fatal
        res["error"] = f"analysis: {type(e).__name__}: {e}"
    res["analysis_s"] = time.perf_counter() - t
    return res


# ---------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------


def _die_with_parent() -> None:
    """Worker initializer: on Linux, be killed when the parent process dies, so that a
    SIGKILLed sweep leaves no orphan still writing into a run directory."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except OSError:  # pragma: no cover - best effort
            pass


class LocalExecutor:
    """One process per run, ``jobs`` at a time ("forkserver" where available, else "spawn")."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        methods = mp.get_all_start_methods()
        self._ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
        self._pool = self._new_pool()
        self.restarts = 0

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            max_workers=self.jobs, mp_context=self._ctx, initializer=_die_with_parent
        )

    def submit(self, key: str, fn: Callable[..., Any], *args: Any) -> Any:
        return self._pool.submit(fn, *args)

    def wait(self, futures: Sequence[Any]) -> set[Any]:
        done, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
        return set(done)

    def is_lost_worker(self, err: BaseException) -> bool:
        return isinstance(err, cf.process.BrokenProcessPool)

    def restart(self) -> bool:
        """Replace a broken pool (a worker was killed); False once restarts run out.

        Waits for the old pool's workers to be gone (the broken pool terminates
        them), so that no run directory ever has two writers."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.restarts += 1
        if self.restarts > MAX_POOL_RESTARTS:
            return False
        self._pool = self._new_pool()
        return True

    def close(self, cancel: bool = False) -> None:
        self._pool.shutdown(wait=True, cancel_futures=cancel)

    def describe(self) -> str:
        return f"local processes ({self.jobs}, {self._ctx.get_start_method()})"


class DaskExecutor:
    """The same tasks on a dask.distributed cluster: an existing scheduler
    (``tcp://HOST:PORT``) or a LocalCluster (``"local"``: processes, one thread each)."""

    def __init__(self, scheduler: str, jobs: int) -> None:
        try:
            import distributed
        except ImportError:
            raise ValueError(
                "scheduler: dask.distributed is not installed (pip install 'granstep[cluster]')"
            ) from None
        self._distributed = distributed
        self._cluster = None
        if scheduler == "local":
            self._cluster = distributed.LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            )
            self.client = distributed.Client(self._cluster)
        else:
            try:
                self.client = distributed.Client(scheduler, timeout="30s")
            except OSError as e:
                raise ValueError(f"scheduler: cannot connect to {scheduler} ({e})") from None
        self.scheduler = scheduler

    def submit(self, key: str, fn: Callable[..., Any], *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False, key=f"{key}-{os.urandom(4).hex()}")

    def wait(self, futures: Sequence[Any]) -> set[Any]:
        done, _ = self._distributed.wait(list(futures), return_when="FIRST_COMPLETED")
        return set(done)

    def is_lost_worker(self, err: BaseException) -> bool:
        return False  # dask reschedules tasks of lost workers itself

    def restart(self) -> bool:
        return False

    def close(self, cancel: bool = False) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def describe(self) -> str:
        return f"dask ({self.scheduler}, {self.client.scheduler.address})"


def check_scheduler(scheduler: object) -> None:
    """A ``scheduler`` :func:`make_executor` can use: None, ``"local"`` or a
    scheduler address; else a ValueError naming it. Cheap, so that a sweep
    checks it before it writes anything (a bad one left sweep.toml, the
    catalog and the lock behind)."""
    if scheduler is None:
        return
    if not isinstance(scheduler, str) or (
        scheduler != "local" and not scheduler.startswith(("tcp://", "tls://", "inproc://"))
    ):
        raise ValueError(
            f"invalid value for `--scheduler`: {scheduler!r} (tcp://HOST:PORT or 'local')"
        )


def make_executor(jobs: int, scheduler: str | None) -> LocalExecutor | DaskExecutor:
    """The local process pool (``scheduler`` None) or a dask client."""
    check_scheduler(scheduler)
    if scheduler is None:
        return LocalExecutor(jobs)
    return DaskExecutor(scheduler, jobs)


# ---------------------------------------------------------------------------
# The driver
# ---------------------------------------------------------------------------


@dataclass
class _Task:
    kind: str
    seed: int
    bond: float | None
    path: Path
    result: dict[str, Any] | None = None

    @property
    def name(self) -> str:
        return run_name(self.bond, self.seed)


@dataclass
class SweepState:
    """Every run of a sweep and what is known of it (the catalog's source)."""

    sweep: Sweep
    root: Path
    deposits: dict[int, _Task]
    collapses: dict[tuple[int, float], _Task]

    @classmethod
    def plan(cls, sweep: Sweep, root: Path) -> SweepState:
        deps = {s: _Task("deposit", s, None, deposit_dir(root, s)) for s in sweep.seeds}
        cols = {
            (s, b): _Task("collapse", s, b, run_dir(root, b, s))
            for s in sweep.seeds
            for b in sweep.bonds
        }
        return cls(sweep, root, deps, cols)

    def tasks(self) -> list[_Task]:
        return list(self.deposits.values()) + [
            self.collapses[(s, b)] for s in self.sweep.seeds for b in self.sweep.bonds
        ]

    def catalog(self) -> pl.DataFrame:
        """One row per planned run; status "pending" for runs not yet started."""
        rows = [self._row(t) for t in self.tasks()]
        return pl.DataFrame(rows, schema=CATALOG_SCHEMA, orient="row")

    def _row(self, task: _Task) -> dict[str, Any]:
        res = task.result
        row: dict[str, Any] = dict.fromkeys(CATALOG_SCHEMA)
        row.update(
            kind=task.kind,
            name=task.name,
            seed=task.seed,
            bond=task.bond,
            path=str(task.path.relative_to(self.root)),
        )
        if res is None:
            row["status"] = _read_status(task.path) or "pending"
            return row
        for key in (
            "status",
            "wall_time_s",
            "analysis_s",
            "d",
            "H",
            "T",
            "until",
            "end_time",
            "stop_reason",
            "error",
        ):
            row[key] = res.get(key)
        metrics = res.get("metrics") or {}
        for key in METRIC_COLUMNS:
            row[key] = metrics.get(key)
        for key in ("wall_time_s", "analysis_s", "d", "H", "T", "until", "end_time"):
            row[key] = None if row[key] is None else float(row[key])
        return row

    def metrics(self) -> pl.DataFrame | None:
        """The full metrics rows of the analysed collapses (paths relative to the sweep)."""
        rows = []
        for t in self.tasks():
            m = (t.result or {}).get("metrics")
            if m:
                rel = str(t.path.relative_to(self.root))
                rows.append({**m, "run": t.name, "path": rel})
        return pl.DataFrame(rows, infer_schema_length=None) if rows else None

    def write(self) -> None:
        """Rewrite catalog.parquet (and metrics.parquet) atomically."""
        write_parquet_atomic(self.catalog(), self.root / CATALOG_FILE)
        m = self.metrics()
        if m is not None:
            write_parquet_atomic(m, self.root / METRICS_FILE)


def _finished_line(res: dict[str, Any]) -> str:
    wall = res.get("wall_time_s")
    wall_s = "-" if wall is None else f"{wall:.1f} s"
    head = f"{res['kind']:<8} seed {res['seed']:>3}"
    bond = "" if res["bond"] is None else f"B = {res['bond']:g}"
    text = f"{head}  {bond:<9} {res['status']:<11} {wall_s:>9}"
    if res.get("action") == "skipped":
        text += " (already complete)"
    m = res.get("metrics")
    if m is not None:
        a = m.get("alpha_deg")
        text += "  alpha = " + ("-" if a is None else f"{a:.1f} deg")
        if a is None:
            text += f" ({_why_no_angle(m)})"
        text += block_note(m)
    elif res["kind"] == "deposit" and res.get("H") and res["status"] == "complete":
        text += f"  T = {res['T']:.4f} s"
    if res.get("error"):
        text += f"  [{res['error']}]"
    return text


_REASON_SPLIT = re.compile(r"; (?=\w+: )")


def _why_no_angle(metrics: dict[str, Any]) -> str:
    """A run line's reason for a missing angle: standing, or why the fit is missing."""
    if metrics.get("failed") is False:
        return "standing: no failure"
    # The row keeps the reasons as FailureMetrics.missing_text, "name: reason;
    # ...": split only before a "name: " so that a reason may hold "; ".
    text = metrics.get("missing") or ""
    reasons = dict(part.split(": ", 1) for part in _REASON_SPLIT.split(text) if ": " in part)
    return reasons.get("fit") or reasons.get("failure") or "no band fit"


class _Progress:
    """The overall progress bar (tqdm, ETA) and one line per finished run.

    The bar is drawn on a terminal only: on a file or a pipe (a log) its
    carriage returns would tangle the lines, so there the lines alone are
    printed, one per run (tqdm's ``disable=None`` tests the stream's isatty).
    """

    def __init__(self, total: int, enabled: bool, log: Callable[[str], None] | None) -> None:
        self._bar = None
        self._log = log
        self._enabled = enabled
        if enabled:
            from tqdm import tqdm

            bar = tqdm(total=total, desc="sweep", unit="run", dynamic_ncols=True, disable=None)
            self._bar = None if bar.disable else bar

    def line(self, text: str) -> None:
        if self._log is not None:
            self._log(text)
        elif self._bar is not None:
            self._bar.write(text)
        elif self._enabled:
            print(text, flush=True)

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def run_sweep(
    sweep: Sweep,
    out: PathLike,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> pl.DataFrame:
    """Run (or resume) ``sweep`` into ``out``; returns the catalog.

    # Arguments
    * ``jobs``: parallel runs (default: ``sweep.jobs``, else ``os.cpu_count()``).
    * ``scheduler``: None for the local process pool, ``"tcp://HOST:PORT"`` for an
      existing dask.distributed scheduler, ``"local"`` for a dask LocalCluster.
    * ``progress``: show the overall progress bar; ``log``: called with one line
      per finished run (default: printed under the bar, or nothing without it).

    Each seed's deposit is made once; its collapses are submitted as soon as it
    completes. The catalog is rewritten atomically after every finished run.
    Raises SweepMismatchError if ``out`` holds another sweep.
    """
    # Checked before anything is written; 0 is an error, not "the default".
    if jobs is not None and not is_integer(jobs, minimum=1):
        raise ValueError(f"invalid value for `jobs`: {jobs!r} (an integer >= 1)")
    check_scheduler(scheduler)
    root = Path(out).resolve()
    root.mkdir(parents=True, exist_ok=True)
    n_jobs = jobs or sweep.jobs or os.cpu_count() or 1
    oversubscribed = _oversubscription(sweep, n_jobs, scheduler)
    if oversubscribed:
        (log or (lambda m: print(m, file=sys.stderr)))(oversubscribed)
    state = SweepState.plan(sweep, root)
    with exclusive(root):
        # A driver killed while it rewrote the catalog left a temp file.
        remove_stale_temps(root, [SWEEP_FILE, CATALOG_FILE])
        claim_dir(sweep, root)
        state.write()
        executor = make_executor(n_jobs, scheduler)
        bar = _Progress(sweep.n_runs, progress, log)
        interrupted = False
        try:
            _drive(state, executor, bar)
        except BaseException:
            interrupted = True
            raise
        finally:
            executor.close(cancel=interrupted)
            bar.close()
            state.write()
    return state.catalog()


def _oversubscription(sweep: Sweep, n_jobs: int, scheduler: str | None) -> str | None:
    """A warning when local runs would ask for more threads than there are cores.

    The parallel NLGS's threads wait for each other at barriers: a run whose
    threads share cores with other runs' takes about twice as long per step
    as one thread alone would (docs/performance.md), so a sweep should run
    ``threads = 1`` per run and one run per core. ``GRANSTEP_MAX_THREADS``
    caps the threads each run uses (the kernel's own cap, same bits)."""
    threads = int(sweep.step.solver.get("threads", 1) or 1)
    cap = os.environ.get("GRANSTEP_MAX_THREADS", "").strip()
    if cap.isdigit() and int(cap) >= 1:  # the kernel rejects any other value itself
        threads = min(threads, int(cap))
    cores = os.cpu_count() or 1
    if scheduler is not None or threads <= 1 or n_jobs * threads <= cores:
        return None
    return (
        f"warning: {n_jobs} jobs x solver threads = {threads} asks for {n_jobs * threads} "
        f"threads on {cores} cores; the runs' threads will wait for each other "
        "(use threads = 1 in sweeps, or jobs = cores / threads)"
    )


def _drive(state: SweepState, executor: Any, bar: _Progress) -> None:
    """Submit deposits, then each seed's collapses when its deposit completes."""
    sweep = state.sweep
    inflight: dict[Any, _Task] = {}
    cfg_json = sweep.step.to_json()

    def submit(task: _Task) -> None:
        if task.kind == "deposit":
            fut = executor.submit(task.name, deposit_task, cfg_json, task.seed, str(task.path))
        else:
            dep = state.deposits[task.seed].result or {}
            until = sweep.until_for(float(dep.get("T") or 0.0))
            fut = executor.submit(
                task.name,
                collapse_task,
                dep["path"],
                task.bond,
                until,
                str(task.path),
                sweep.r_th,
                sweep.band,
                sweep.auto,
            )
        inflight[fut] = task

    for task in state.deposits.values():
        submit(task)
    while inflight:
        for fut in executor.wait(list(inflight)):
            task = inflight.pop(fut)
            try:
                res = fut.result()
            except Exception as err:
                if executor.is_lost_worker(err):
                    _recover(executor, inflight, submit, task, bar)
                    break
                res = _result(task.kind, task.seed, task.bond, task.path)
                res["error"] = f"{type(err).__name__}: {err}"
                res["status"] = _read_status(task.path) or "failed"
            task.result = res
            state.write()
            bar.line(_finished_line(res))
            bar.advance()
            if task.kind == "deposit":
                for b in sweep.bonds:
                    col = state.collapses[(task.seed, b)]
                    if res["status"] == "complete":
                        submit(col)
                    else:
                        col.result = {
                            **_result("collapse", task.seed, b, col.path),
                            "status": _read_status(col.path) or "pending",
                            "error": f"deposit {task.name} is {res['status']}",
                        }
                        bar.advance()
                state.write()


def _recover(
    executor: Any,
    inflight: dict[Any, _Task],
    submit: Callable[[_Task], None],
    lost: _Task,
    bar: _Progress,
) -> None:
    """A worker died: start a new pool and resubmit every unfinished task (their run
    directories are resumed from their checkpoints)."""
    tasks = [lost, *inflight.values()]
    inflight.clear()
    if not executor.restart():
        raise RuntimeError("workers keep dying; rerun the same command to resume the sweep")
    bar.line(f"a worker was lost; resubmitting {len(tasks)} run(s)")
    for t in tasks:
        submit(t)


def load_catalog(
    out: PathLike, require: Sequence[str] = ("kind", "name", "seed", "bond", "status", "path")
) -> pl.DataFrame:
    """Read ``out/catalog.parquet``; one without a ``require`` column (every
    release's catalog has the default ones) is a ValueError naming it."""
    path = Path(out) / CATALOG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{out} is not a sweep directory (no {CATALOG_FILE})")
    return read_parquet(path, require=require, what="not a granstep sweep catalog")


def complete_collapses(out: PathLike, on_damaged: Callable[[str], None] | None = None) -> list[Any]:
    """The complete collapse runs of a sweep directory, as :class:`granstep.runs.Run`,
    in catalog order (or sorted by directory name without a catalog).

    A run directory without run.json (not started, or killed while being
    made) is left out. One whose run.json cannot be read (damaged outside
    granstep: its status is unknown) is left out too, but not silently:
    ``on_damaged`` is called with a line naming the file and the damage
    (default: a ``UserWarning``)."""
    from granstep import runs

    root = Path(out)
    if (root / CATALOG_FILE).is_file():
        cat = load_catalog(root).filter(pl.col("kind") == "collapse")
        paths = [root / p for p in cat["path"].to_list()]
    else:
        paths = sorted(p for p in (root / "runs").glob("*") if p.is_dir())
    found = []
    for p in paths:
        meta = run_meta_or_report(p, on_damaged)
        if meta is not None and meta.get("status") == "complete":
            found.append(runs.open_run(p))
    return found
