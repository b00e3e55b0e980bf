"""The displacement-threshold analysis of a failing step (SPEC.md section 3).

Everything works on plain polars tables of grain positions, one row per grain
per recorded frame, with at least the columns ``t`` (s), ``id``, ``x``, ``y``
(m), and optionally ``vx``, ``vy`` (m/s), ``frame``, ``run``, ``fixed``. A *run
object* is anything with ``.frames`` (a polars LazyFrame or DataFrame), ``.meta``
(a dict with at least ``d`` and ``T``, maybe ``H``, ``R``, ``bond``, ``seed``) and
optionally ``.grains`` (a DataFrame with ``id``, ``radius``, ``fixed``).

Conventions (see docs/analysis.md):

* the rate ``dN_th(t_k) = N_th(t_{k+1}) - N_th(t_k)`` is attached to the earlier
  frame t_k (it counts the grains passing during [t_k, t_{k+1}]); the last frame
  has no rate;
* the mean speed at t_k is taken from vx, vy when present, else from the forward
  difference ``|r(t_{k+1}) - r(t_k)| / dt`` (the same interval as the rate);
* fixed (glued) grains are excluded everywhere.

Runs are processed one at a time: a LazyFrame is scanned for the needed
columns, reduced to a :class:`FailureMetrics` (a few thousand rows at most) and
dropped, so a 77-run ensemble never has to sit in memory.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from granstep._run_files import read_parquet, read_run_meta, scan_parquet_parts
from granstep._validate import is_integer

G = 9.81
DISPLACEMENTS = ("path", "net")
REQUIRED_COLUMNS = ("t", "id", "x", "y")
DEFAULT_Z = (50, 80, 90)
#: The default failure criterion: a peak rate of 0.2 % of the free grains per
#: frame, and at least 3 grains.
MIN_PEAK_FRACTION = 0.002
MIN_PEAK_FLOOR = 3
#: A failure band is line-like when the SPEC's y-on-x line and the band's
#: principal axis (orthogonal fit) agree within this many degrees: along a
#: line the two differ by the thickness's attenuation alone (0.5-9 deg in
#: the reference study), where the grains at t_80 form a block (at high B a
#: cohesive slab moving as one) they differ by 24-90 deg, the y-on-x fit
#: reading 0-45 deg where the block stands steep (docs/analysis.md,
#: "Line-like bands").
LINE_AGREEMENT_DEG = 15.0
#: The instants t_z at which a run's failure line is looked for, in turn: the
#: first line-like band among them is the run's failure line. Where the band
#: at t_80 is a block, the cohesive wedge's upper part has moved about r_th as
#: one while the grains along its base have not yet passed r_th; by t_90 they
#: have, and the band lies on the base (in the reference study every band at
#: t_90 is line-like; docs/analysis.md, "The failure line").
LINE_AT = (80, 90)

__all__ = [
    "FailureMetrics",
    "LineFit",
    "RunData",
    "ThresholdCounts",
    "add_analyze_parser",
    "analyze_main",
    "as_run",
    "block_note",
    "bond_summary",
    "displacement_field",
    "ensemble_counts",
    "failed_runs",
    "in_run_order",
    "line_like_runs",
    "failure",
    "fit_line",
    "LINE_AGREEMENT_DEG",
    "LINE_AT",
    "is_line_like",
    "line_reading_differs",
    "metrics_table",
    "open_run_dir",
    "propagation",
    "propagation_ensemble",
    "run_line",
    "threshold_counts",
]


# ---------------------------------------------------------------------------
# Run objects
# ---------------------------------------------------------------------------


@dataclass
class RunData:
    """A minimal run object: frames (lazy or eager), meta dict, optional grains table."""

    frames: pl.LazyFrame | pl.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)
    grains: pl.DataFrame | None = None


def _is_frames(obj: Any) -> bool:
    return isinstance(obj, pl.DataFrame | pl.LazyFrame)


def as_run(obj: Any, d: float | None = None, T: float | None = None) -> RunData:
    """Normalise a run object, a ``(meta, frames)`` / ``(frames, meta[, grains])`` tuple,
    or a bare frames table (then ``d`` and ``T`` are required) into a :class:`RunData`.

    Explicit ``d`` and ``T`` override the meta values.
    """
    if _is_frames(obj):
        run = RunData(frames=obj, meta={})
    elif isinstance(obj, tuple | list):
        frames = next((o for o in obj if _is_frames(o)), None)
        metas = [o for o in obj if isinstance(o, Mapping)]
        if frames is None or not metas:
            raise ValueError("frames: a tuple run must hold a frames table and a meta dict")
        grains = [o for o in obj if _is_frames(o) and o is not frames]
        meta = dict(metas[0])
        g = grains[0] if grains else meta.get("grains")
        run = RunData(frames=frames, meta=meta, grains=_eager(g) if g is not None else None)
    elif hasattr(obj, "frames") and hasattr(obj, "meta"):
        frames = _attr(obj, "frames")
        grains = _attr(obj, "grains")
        meta = dict(_attr(obj, "meta"))
        if "path" not in meta and getattr(obj, "path", None) is not None:
            meta["path"] = str(obj.path)
        run = RunData(
            frames=frames, meta=meta, grains=_eager(grains) if grains is not None else None
        )
    else:
        raise ValueError(
            f"frames: expected a DataFrame, LazyFrame or run object, got {type(obj)!r}"
        )
    if d is not None:
        run.meta["d"] = d
    if T is not None:
        run.meta["T"] = T
    if run.meta.get("T") is None and run.meta.get("H"):
        if not float(run.meta["H"]) > 0:  # a hand edit: "math domain error" before
            where = f"{run.meta['path']}: " if run.meta.get("path") else ""
            raise ValueError(
                f"{where}H must be > 0 (T = sqrt(H / g) is not given), got {run.meta['H']!r}"
            )
        run.meta["T"] = math.sqrt(float(run.meta["H"]) / G)  # SPEC: T = sqrt(H / g)
    for key in ("d", "T"):
        if key not in run.meta or run.meta[key] is None:
            raise ValueError(f"{key}: not given and not in the run's meta")
        value = float(run.meta[key])
        if not value > 0:
            raise ValueError(f"{key} must be > 0, got {value!r}")
        run.meta[key] = value
    return run


def _attr(obj: Any, name: str) -> Any:
    """``obj.name``, called if it is a method (e.g. ``run.frames()``)."""
    value = getattr(obj, name, None)
    if callable(value) and not _is_frames(value):
        value = value()
    return value


def _eager(table: pl.DataFrame | pl.LazyFrame) -> pl.DataFrame:
    return table.collect() if isinstance(table, pl.LazyFrame) else table


def open_run_dir(path: str | os.PathLike[str]) -> RunData:
    """Read a run directory directly with polars (fallback for ``granstep.runs.open_run``).

    Layout: ``run.json`` (meta: d, T, H, R, bond, seed, ...), ``grains.parquet``
    (id, radius, mass, fixed) and ``frames/part-*.parquet`` (frame, t, id, x, y,
    theta, vx, vy, omega). Frames are scanned lazily.
    """
    root = Path(path)
    meta_file = root / "run.json"
    if not meta_file.is_file():
        raise ValueError(f"path: {str(root)!r} has no run.json")
    meta = read_run_meta(root)
    meta.setdefault("path", str(root))
    parts = sorted((root / "frames").glob("part-*.parquet"))
    if not parts:
        raise ValueError(f"path: {str(root)!r} has no frames/part-*.parquet")
    frames = scan_parquet_parts(parts)
    grains_file = root / "grains.parquet"
    grains = read_parquet(grains_file) if grains_file.is_file() else None
    return RunData(frames=frames, meta=meta, grains=grains)


def _open_any(path: str) -> Any:
    """Open a run dir with ``granstep.runs.open_run`` if available, else :func:`open_run_dir`."""
    try:
        from granstep.runs import open_run  # type: ignore[import-not-found]
    except ImportError:
        return open_run_dir(path)
    return open_run(path)


# ---------------------------------------------------------------------------
# Per-grain displacement
# ---------------------------------------------------------------------------


def _check_args(r_th: float | Sequence[float], displacement: str) -> None:
    values = [r_th] if np.isscalar(r_th) else list(r_th)  # type: ignore[arg-type]
    for r in values:
        if not (
            isinstance(r, int | float | np.floating | np.integer) and math.isfinite(r) and r > 0
        ):
            raise ValueError(f"r_th must be a finite number > 0 (in units of d), got {r_th!r}")
    if displacement not in DISPLACEMENTS:
        raise ValueError(f"displacement must be 'path' or 'net', got {displacement!r}")


def _free_grains(run: RunData, with_velocity: bool = True) -> pl.LazyFrame:
    """The needed columns of the free grains, in the frames' own order."""
    lf = run.frames.lazy()
    names = lf.collect_schema().names()
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise ValueError(f"frames: missing columns {missing} (have {names})")
    cols = list(REQUIRED_COLUMNS)
    if with_velocity and "vx" in names and "vy" in names:
        cols += ["vx", "vy"]
    if "fixed" in names:
        lf = lf.filter(~pl.col("fixed"))
    if run.grains is not None and "fixed" in run.grains.columns:
        fixed_ids = run.grains.filter(pl.col("fixed"))["id"]
        if fixed_ids.len() > 0:
            lf = lf.filter(~pl.col("id").is_in(fixed_ids.implode()))
    return lf.select(cols)


def _load(run: RunData, with_velocity: bool = True) -> pl.DataFrame:
    """Collect the needed columns of the free grains, sorted by (id, t)."""
    df = _free_grains(run, with_velocity).collect()
    t, ids = df["t"].to_numpy(), df["id"].to_numpy()
    frames = _frame_major_grains(t, ids)
    if frames is not None:
        # Every frame lists the same grains in increasing id: (id, t) order
        # is the frames' table transposed (what the sort below gives).
        order = np.arange(t.size).reshape(frames, -1).T.ravel()
    else:
        # numpy's lexsort then a gather is several times faster than polars' two-key sort here
        order = np.lexsort((t, ids))
    return df.select(pl.all().gather(order))


def _frame_major_grains(t: np.ndarray, ids: np.ndarray) -> int | None:
    """The number of frames when rows come frame by frame (t non-decreasing)
    and every frame lists the same grains in increasing id, as runs record
    them; None otherwise."""
    if t.size == 0 or np.any(t[1:] < t[:-1]):
        return None
    frames = 1 + int(np.count_nonzero(t[1:] != t[:-1]))
    if t.size % frames:
        return None
    per = t.size // frames
    first = ids[:per]
    if np.any(first[1:] <= first[:-1]) or not np.array_equal(
        ids.reshape(frames, per), np.broadcast_to(first, (frames, per))
    ):
        return None
    # One time per frame (a frame's rows share its t).
    tt = t.reshape(frames, per)
    return frames if np.all(tt == tt[:, :1]) else None


_FIRST_OF_GRAIN = pl.col("id") != pl.col("id").shift(1)
_LAST_OF_GRAIN = pl.col("id") != pl.col("id").shift(-1)


def _rows_per_grain(ids: np.ndarray) -> int | None:
    """The rows of each grain when ``ids`` (sorted) gives every grain as many; else None."""
    if ids.size == 0:
        return None
    starts = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    per = int(starts[0]) if starts.size else ids.size
    if ids.size % per or not np.array_equal(starts, np.arange(per, ids.size, per)):
        return None
    return per


def _add_displacement(df: pl.DataFrame, displacement: str) -> pl.DataFrame:
    """Add ``dr`` (m): path length since the first frame, or net distance from it.

    ``df`` must be sorted by (id, t); the per-grain differences mask the first row
    of each grain instead of grouping (cheaper than ``diff().over("id")``).
    """
    first = _FIRST_OF_GRAIN.fill_null(True)
    if displacement == "path":
        dx = pl.when(first).then(0.0).otherwise(pl.col("x").diff())
        dy = pl.when(first).then(0.0).otherwise(pl.col("y").diff())
        step = (dx * dx + dy * dy).sqrt()
        per = _rows_per_grain(df["id"].to_numpy())
        if per is not None:
            # Every grain has as many rows: the sums along the rows of a
            # (grains, frames) table are the per-grain sums, added in the
            # same order (20 ms against 70 for the window below, 635,000 rows).
            steps = df.select(step.alias("s"))["s"].to_numpy()
            dr = np.cumsum(steps.reshape(-1, per), axis=1).ravel()
            return df.with_columns(pl.Series("dr", dr))
        return df.with_columns(step.cum_sum().over("id").alias("dr"))
    ex = pl.col("x") - pl.when(first).then(pl.col("x")).forward_fill()
    ey = pl.col("y") - pl.when(first).then(pl.col("y")).forward_fill()
    return df.with_columns((ex * ex + ey * ey).sqrt().alias("dr"))


def displacement_field(
    frames: Any,
    times: Sequence[float] | None = None,
    d: float | None = None,
    T: float | None = None,
    displacement: str = "path",
) -> pl.DataFrame:
    """Per-grain cumulative displacement at the recorded frames nearest to ``times`` (s).

    Returns columns t, id, x, y, dr (m) and dr_d (= dr/d); all frames if ``times`` is None.
    """
    _check_args(1.0, displacement)
    run = as_run(frames, d, T)
    df = _add_displacement(_load(run, with_velocity=False), displacement)
    if times is not None:
        recorded = np.unique(df["t"].to_numpy())
        picked = sorted({float(recorded[np.argmin(np.abs(recorded - t))]) for t in times})
        df = df.filter(pl.col("t").is_in(picked))
    return df.with_columns((pl.col("dr") / run.meta["d"]).alias("dr_d")).sort("t", "id")


# ---------------------------------------------------------------------------
# Line fit
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class LineFit:
    """Least-squares line ``y = slope x + intercept`` with asymptotic standard errors.

    ``s^2 = SSR / (n - 2)``, ``var(slope) = s^2 / sum((x - xbar)^2)``,
    ``var(intercept) = s^2 (1/n + xbar^2 / sum((x - xbar)^2))``.
    """

    slope: float
    intercept: float
    slope_stderr: float
    intercept_stderr: float
    n: int
    ssr: float
    #: The principal axis of the points (total least squares, orthogonal
    #: distances): its angle with the horizontal in [0, 90] degrees. It does
    #: not depend on which coordinate is "x", so it stays meaningful for a
    #: short steep band where y on x is ill-conditioned (docs/analysis.md).
    alpha_orthogonal_deg: float = math.nan
    #: sqrt(l1 / l2), the principal standard deviations' ratio: how much
    #: longer than wide the points lie (1: a round cloud, no line at all).
    elongation: float = math.nan

    @property
    def alpha_deg(self) -> float:
        """Angle of the line with the horizontal, degrees: ``atan(|slope|)``."""
        return math.degrees(math.atan(abs(self.slope)))

    @property
    def slope_stderr_pct(self) -> float:
        """Standard error of the slope as a percentage of ``|slope|`` (NaN if slope = 0)."""
        return 100.0 * self.slope_stderr / abs(self.slope) if self.slope != 0 else math.nan


def fit_line(x: np.ndarray, y: np.ndarray) -> LineFit:
    """Affine least-squares fit; raises ValueError with fewer than 3 points or constant x."""
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    n = xa.size
    if n != ya.size:
        raise ValueError(f"x and y must have the same length, got {n} and {ya.size}")
    if n < 3:
        raise ValueError(f"x: need at least 3 points for a line with an error, got {n}")
    xbar, ybar = xa.mean(), ya.mean()
    sxx = float(np.sum((xa - xbar) ** 2))
    if not sxx > 0:
        raise ValueError("x: all points at the same x, the slope is undefined")
    slope = float(np.sum((xa - xbar) * (ya - ybar)) / sxx)
    intercept = float(ybar - slope * xbar)
    ssr = float(np.sum((ya - (slope * xa + intercept)) ** 2))
    s2 = ssr / (n - 2)
    alpha_orthogonal, elongation = _principal_axis(xa - xbar, ya - ybar)
    return LineFit(
        slope=slope,
        intercept=intercept,
        slope_stderr=math.sqrt(s2 / sxx),
        intercept_stderr=math.sqrt(s2 * (1.0 / n + xbar * xbar / sxx)),
        n=n,
        ssr=ssr,
        alpha_orthogonal_deg=alpha_orthogonal,
        elongation=elongation,
    )


def _principal_axis(dx: np.ndarray, dy: np.ndarray) -> tuple[float, float]:
    """The major axis of centred points: its angle with the horizontal in
    [0, 90] degrees, and sqrt(l1 / l2) (inf for collinear points)."""
    sxx, syy, sxy = float(dx @ dx), float(dy @ dy), float(dx @ dy)
    # The major axis is at 0.5 atan2(2 sxy, sxx - syy), in (-90, 90] degrees.
    angle = abs(math.degrees(0.5 * math.atan2(2.0 * sxy, sxx - syy)))
    mean, half_gap = 0.5 * (sxx + syy), math.hypot(0.5 * (sxx - syy), sxy)
    minor = max(mean - half_gap, 0.0)
    elongation = math.sqrt((mean + half_gap) / minor) if minor > 0 else math.inf
    return angle, elongation


# ---------------------------------------------------------------------------
# Failure metrics of one run
# ---------------------------------------------------------------------------


@dataclass
class FailureMetrics:
    """What the threshold analysis reads from one run. Times in s; ``*_T`` over T.

    Missing instants are None and have a reason in ``missing``.
    """

    d: float
    T: float
    r_th: float
    band_width: float
    displacement: str
    dt_frame: float
    n_grains: int
    t0: float | None
    t_on: float | None
    tm: float | None
    tz: dict[int, float | None]
    n_peak: int
    slope: float | None
    intercept: float | None
    slope_stderr: float | None
    slope_stderr_pct: float | None
    alpha_deg: float | None
    band: pl.DataFrame
    counts: pl.DataFrame
    passing: pl.DataFrame
    missing: dict[str, str]
    meta: dict[str, Any] = field(default_factory=dict)
    #: The band and its fit are taken at t_{band_at} (80: SPEC's t_80).
    band_at: int = 80
    #: A run fails when its peak rate N_m reaches this many grains per frame.
    min_peak: int = 3
    #: The band's principal axis angle and elongation (:class:`LineFit`).
    alpha_orthogonal_deg: float | None = None
    band_elongation: float | None = None
    #: The failure line: the first line-like band at t_z, z in ``line_at``
    #: (:data:`LINE_AT`), its z, its grains and its fit; None where no band
    #: there is line-like (the reason in ``missing["line"]``).
    line_at: int | None = None
    line_band: pl.DataFrame | None = None
    line_fit: LineFit | None = None

    @property
    def alpha_line_deg(self) -> float | None:
        """The failure line's angle (the y-on-x fit of its band), None without one."""
        return None if self.line_fit is None else self.line_fit.alpha_deg

    @property
    def line_stderr_pct(self) -> float | None:
        """The failure line's slope standard error, as a percentage of |slope|."""
        return None if self.line_fit is None else self.line_fit.slope_stderr_pct

    @property
    def failed(self) -> bool:
        """Whether the step failed: its peak rate reached ``min_peak`` grains per
        frame. A standing step (a few surface grains rolling off) has instants
        and even a band, but they describe no failure."""
        return self.n_peak >= self.min_peak

    @property
    def band_is_line(self) -> bool | None:
        """Whether the failure band is line-like (:data:`LINE_AGREEMENT_DEG`);
        None without a fit."""
        if self.alpha_deg is None or self.alpha_orthogonal_deg is None:
            return None
        return _lines_agree(self.alpha_deg, self.alpha_orthogonal_deg)

    def _over_T(self, t: float | None) -> float | None:
        return None if t is None else t / self.T

    def t_z(self, z: int) -> float | None:
        """``t_z`` in s (None if missing or not computed)."""
        return self.tz.get(int(z))

    @property
    def t50(self) -> float | None:
        return self.t_z(50)

    @property
    def t80(self) -> float | None:
        return self.t_z(80)

    @property
    def t90(self) -> float | None:
        return self.t_z(90)

    @property
    def t0_T(self) -> float | None:
        return self._over_T(self.t0)

    @property
    def t_on_T(self) -> float | None:
        return self._over_T(self.t_on)

    @property
    def tm_T(self) -> float | None:
        return self._over_T(self.tm)

    @property
    def t50_T(self) -> float | None:
        return self._over_T(self.t50)

    @property
    def t80_T(self) -> float | None:
        return self._over_T(self.t80)

    @property
    def t90_T(self) -> float | None:
        return self._over_T(self.t90)

    @property
    def tz_T(self) -> dict[int, float | None]:
        return {z: self._over_T(t) for z, t in self.tz.items()}

    @property
    def missing_text(self) -> str:
        """The missing reasons as one string ``name: reason; ...`` (empty if none)."""
        return "; ".join(f"{k}: {v}" for k, v in self.missing.items())

    def __repr__(self) -> str:
        """A summary to read in a notebook; the tables stay in ``band``,
        ``counts`` and ``passing``, everything in :meth:`as_row`."""

        def t(name: str, value: float | None) -> str:
            return f"{name}=-" if value is None else f"{name}={value / self.T:.3g} T"

        parts = [
            f"run={str(self.meta.get('run', self.meta.get('path', '')))!r}",
            f"bond={_maybe_float(self.meta.get('bond'))}",
            f"r_th={self.r_th:g} d",
            "failed" if self.failed else "standing",
            t("t0", self.t0),
            t("t_on", self.t_on),
            t("tm", self.tm),
            *(t(f"t{z}", v) for z, v in sorted(self.tz.items())),
        ]
        if self.alpha_deg is None:
            parts.append("alpha=-")
        else:
            err = (
                "" if self.slope_stderr_pct is None else f" (slope ±{self.slope_stderr_pct:.0f} %)"
            )
            parts.append(f"alpha={self.alpha_deg:.1f} deg{err} on {self.band.height} grains")
            if self.band_is_line is False:
                parts.append(f"not line-like: principal axis {self.alpha_orthogonal_deg:.1f} deg")
        if self.line_at is not None and self.line_at != self.band_at:
            parts.append(f"failure line at t{self.line_at}: {self.alpha_line_deg:.1f} deg")
        if self.missing:
            parts.append(f"missing: {self.missing_text}")
        return f"FailureMetrics({', '.join(parts)})"

    def as_row(self) -> dict[str, Any]:
        """One flat row for :func:`metrics_table` (None where missing)."""
        row: dict[str, Any] = {
            "run": str(self.meta.get("run", self.meta.get("path", ""))),
            "path": str(self.meta.get("path", "")),
            "seed": _maybe_int(self.meta.get("seed")),
            "bond": _maybe_float(self.meta.get("bond")),
            "d": self.d,
            "T": self.T,
            "r_th": self.r_th,
            "displacement": self.displacement,
            "n_grains": self.n_grains,
        }
        instants = {"t0": self.t0, "t_on": self.t_on, "tm": self.tm}
        instants.update({f"t{z}": t for z, t in sorted(self.tz.items())})
        for name, t in instants.items():
            row[name] = t
            row[f"{name}_T"] = self._over_T(t)
        row.update(
            n_peak=self.n_peak,
            n_band=self.band.height,
            band_at=self.band_at,
            failed=self.failed,
            alpha_deg=self.alpha_deg,
            slope=self.slope,
            intercept=self.intercept,
            slope_stderr=self.slope_stderr,
            slope_stderr_pct=self.slope_stderr_pct,
            alpha_orthogonal_deg=self.alpha_orthogonal_deg,
            band_elongation=self.band_elongation,
            band_line=self.band_is_line,
            line_at=self.line_at,
            alpha_line_deg=self.alpha_line_deg,
            line_stderr_pct=self.line_stderr_pct,
            missing=self.missing_text,
        )
        return row


def _maybe_int(v: Any) -> int | None:
    try:
        return None if v is None else int(v)
    except (TypeError, ValueError):
        return None


def _maybe_float(v: Any) -> float | None:
    return None if v is None else float(v)


def _first_index(mask: np.ndarray, start: int = 0) -> int | None:
    hits = np.flatnonzero(mask[start:])
    return None if hits.size == 0 else int(hits[0]) + start


def _speed_expr(has_velocity: bool) -> pl.Expr:
    if has_velocity:
        return (pl.col("vx") ** 2 + pl.col("vy") ** 2).sqrt()
    last = _LAST_OF_GRAIN.fill_null(True)
    dt = pl.col("t").shift(-1) - pl.col("t")
    dx = pl.col("x").shift(-1) - pl.col("x")
    dy = pl.col("y").shift(-1) - pl.col("y")
    return pl.when(last).then(None).otherwise((dx * dx + dy * dy).sqrt() / dt)


def failure(
    frames: Any,
    d: float | None = None,
    T: float | None = None,
    r_th: float = 0.2,
    band: float = 0.10,
    z: Sequence[int] = DEFAULT_Z,
    displacement: str = "path",
    onset_count: int = 20,
    g: float = G,
    at: int = 80,
    min_peak: int | None = None,
    line_at: Sequence[int] = LINE_AT,
) -> FailureMetrics:
    """Failure instants, rate, mean speed and failure band of one run.

    # Arguments
    * ``frames``: frames table (DataFrame/LazyFrame, then ``d`` and ``T`` required)
      or a run object / tuple (see :func:`as_run`).
    * ``d``: mean grain diameter (m); ``T``: time scale sqrt(H/g) (s).
    * ``r_th``: displacement threshold in units of d (> 0).
    * ``band``: relative width of the failure band, grains with
      ``dr`` in ``[r_th d, r_th d (1 + band)]`` at t80.
    * ``z``: the percentages for t_z (t50, t80, t90 are always computed).
    * ``displacement``: ``"path"`` (path length) or ``"net"`` (``|r(t) - r(0)|``).
    * ``onset_count``: N_th reached at the robust onset t_on.
    * ``g``: gravity (m/s^2) for V / sqrt(g d).
    * ``at``: the band and its fit are taken at t_at (default 80, SPEC's t_80;
      any percentage in (0, 100], added to ``z``).
    * ``line_at``: the instants t_z tried in turn for the failure line (the
      first line-like band among them; default :data:`LINE_AT`, t_80 then
      t_90; added to ``z``).
    * ``min_peak``: the step *failed* when its peak rate N_m reaches this many
      grains per frame; default 0.2 % of the free grains, at least 3 (12 for
      the reference step, whose failures peak at 40 to 300 grains per frame
      and whose standing steps at 2 to 5). ``failed`` is False otherwise, with
      the reason in ``missing["failure"]``; ensemble summaries and fits use
      failed runs only.

    # Returns
    A :class:`FailureMetrics`; instants that cannot be found are None with a reason
    in ``missing``.
    """
    _check_args(r_th, displacement)
    if not (math.isfinite(band) and band > 0):
        raise ValueError(f"band must be a finite number > 0, got {band!r}")
    if not is_integer(at) or not 0 < at <= 100:
        raise ValueError(f"at must be a percentage in (0, 100], got {at!r}")
    for v in line_at:
        if not is_integer(v) or not 0 < v <= 100:
            raise ValueError(f"line_at must hold percentages in (0, 100], got {tuple(line_at)!r}")
    line_at = tuple(dict.fromkeys(int(v) for v in line_at))
    zs = sorted({int(v) for v in z} | set(DEFAULT_Z) | {at} | set(line_at))
    for v in zs:
        if not 0 < v <= 100:
            raise ValueError(f"z must hold percentages in (0, 100], got {tuple(z)!r}")
    if int(onset_count) < 1:
        raise ValueError(f"onset_count must be >= 1, got {onset_count!r}")
    if min_peak is not None and not is_integer(min_peak, minimum=1):
        raise ValueError(f"min_peak must be an integer >= 1, got {min_peak!r}")
    run = as_run(frames, d, T)
    dd, TT = run.meta["d"], run.meta["T"]
    df = _load(run)
    if df.height == 0:
        raise ValueError("frames: no free grain in the table")
    has_v = "vx" in df.columns
    n_free = int(df["id"].n_unique())
    thr = r_th * dd
    df = _add_displacement(df, displacement).with_columns(_speed_expr(has_v).alias("speed"))
    counts = (
        df.group_by("t")
        .agg(
            (pl.col("dr") > thr).sum().cast(pl.Int64).alias("N_th"),
            (pl.col("speed").mean() / math.sqrt(g * dd)).alias("V_over_sqrt_gd"),
        )
        .sort("t")
        .with_columns(
            (pl.col("N_th").shift(-1) - pl.col("N_th")).alias("dN_th"),
            (pl.col("t") / TT).alias("t_T"),
        )
        .select("t", "t_T", "N_th", "dN_th", "V_over_sqrt_gd")
    )
    t = counts["t"].to_numpy()
    n_th = counts["N_th"].to_numpy()
    rate = counts["dN_th"].fill_null(0).to_numpy()[:-1]  # rate[k] for t[k], k < last
    dt_frame = float(np.median(np.diff(t))) if t.size > 1 else math.nan
    missing: dict[str, str] = {}

    def when(k: int | None) -> float | None:
        return None if k is None else float(t[k])

    k_on = _first_index(n_th >= onset_count)
    if k_on is None:
        missing["t_on"] = f"N_th never reached onset_count = {onset_count} (max {int(n_th.max())})"
    k0 = _first_index(rate > 0)
    tz: dict[int, float | None] = {}
    n_peak = 0
    km: int | None = None
    if k0 is None:
        reason = f"no grain passed r_th = {r_th:g} d"
        for name in ("t0", "tm", *(f"t{v}" for v in zs)):
            missing[name] = reason
        tz = {v: None for v in zs}
    else:
        km = int(np.argmax(rate))  # first occurrence of the peak
        n_peak = int(rate[km])
        for v in zs:
            level = n_peak * (1.0 - v / 100.0)
            kz = _first_index(rate <= level, km + 1)
            tz[v] = when(kz)
            if kz is None:
                missing[f"t{v}"] = (
                    f"dN_th never fell to N_m (1 - {v}/100) = {level:g} after tm "
                    f"within the recorded time (last rate at t = {t[-2]:.6g} s)"
                )
    passing = (
        df.filter(pl.col("dr") > thr)
        .group_by("id")
        .agg(pl.col("t").min().alias("t_pass"))
        .sort("id")
    )

    bands = {v: _band_and_fit(df, tz.get(v), v, thr, band) for v in {at, *line_at}}
    band_df, fit, why = bands[at]
    if why is not None:
        missing["fit"] = why
    line_z = next((v for v in line_at if is_line_like(bands[v][1])), None)
    line_band, line_fit, _ = bands[line_z] if line_z is not None else (None, None, None)
    if line_z is None and fit is not None and line_at:
        # ", " and " or " only: a sweep's log splits the reasons at "; name: ".
        first_at: dict[float, int] = {}  # a frame's first t_z (t80 and t90 may share one)
        why = []
        for v in line_at:
            t_v = tz.get(v)
            if t_v is not None and t_v in first_at:
                why.append(f"t{v} (the frame of t{first_at[t_v]})")
            else:
                why.append(_why_not_a_line(v, *bands[v][1:]))
                if t_v is not None:
                    first_at[t_v] = v
        missing["line"] = "no line-like band at " + " or ".join(why)
    if min_peak is None:
        min_peak = max(MIN_PEAK_FLOOR, math.ceil(MIN_PEAK_FRACTION * n_free))
    if n_peak < min_peak:
        missing["failure"] = (
            f"no failure: peak rate N_m = {n_peak} < min_peak = {min_peak} grains per frame"
        )
    requested = {int(v) for v in z} | {at}
    return FailureMetrics(
        d=dd,
        T=TT,
        r_th=float(r_th),
        band_width=float(band),
        displacement=displacement,
        dt_frame=dt_frame,
        n_grains=n_free,
        t0=when(k0),
        t_on=when(k_on),
        tm=when(km),
        tz={v: tz[v] for v in zs if v in requested or v in DEFAULT_Z},
        n_peak=n_peak,
        slope=None if fit is None else fit.slope,
        intercept=None if fit is None else fit.intercept,
        slope_stderr=None if fit is None else fit.slope_stderr,
        slope_stderr_pct=None if fit is None else fit.slope_stderr_pct,
        alpha_deg=None if fit is None else fit.alpha_deg,
        band=band_df,
        counts=counts,
        passing=passing,
        missing=missing,
        meta={k: v for k, v in run.meta.items() if _is_scalar_meta(v)},
        band_at=at,
        min_peak=int(min_peak),
        alpha_orthogonal_deg=None if fit is None else fit.alpha_orthogonal_deg,
        band_elongation=None if fit is None else fit.elongation,
        line_at=line_z,
        line_band=line_band,
        line_fit=line_fit,
    )


_EMPTY_BAND = {"id": pl.Int64, "x": pl.Float64, "y": pl.Float64, "dr": pl.Float64}


def _band_and_fit(
    df: pl.DataFrame, t_band: float | None, z: int, thr: float, band: float
) -> tuple[pl.DataFrame, LineFit | None, str | None]:
    """The band at ``t_band`` (t_z): the grains with r_th d <= dr <= r_th d
    (1 + band), its line fit, and why there is no fit (None with one)."""
    if t_band is None:
        return pl.DataFrame(schema=_EMPTY_BAND), None, f"t{z} missing, no failure band"
    band_df = df.filter(
        (pl.col("t") == t_band) & (pl.col("dr") >= thr) & (pl.col("dr") <= thr * (1.0 + band))
    ).select(pl.col("id").cast(pl.Int64), "x", "y", "dr")
    if band_df.height < 3:
        return band_df, None, f"only {band_df.height} band grains at t{z} (need 3)"
    try:
        return band_df, fit_line(band_df["x"].to_numpy(), band_df["y"].to_numpy()), None
    except ValueError as err:
        return band_df, None, str(err)


def _why_not_a_line(z: int, fit: LineFit | None, reason: str | None) -> str:
    if fit is None:
        return f"t{z} ({reason})"
    return f"t{z} (line {fit.alpha_deg:.1f} deg, principal axis {fit.alpha_orthogonal_deg:.1f} deg)"


def is_line_like(fit: LineFit | None) -> bool:
    """Whether a band's fit is line-like: its y-on-x line and its principal
    axis agree within :data:`LINE_AGREEMENT_DEG`; False without a fit."""
    return fit is not None and _lines_agree(fit.alpha_deg, fit.alpha_orthogonal_deg)


def _lines_agree(alpha_deg: float, alpha_orthogonal_deg: float) -> bool:
    return abs(alpha_orthogonal_deg - alpha_deg) <= LINE_AGREEMENT_DEG


def _is_scalar_meta(v: Any) -> bool:
    return v is None or isinstance(v, str | int | float | bool)


# ---------------------------------------------------------------------------
# Ensembles
# ---------------------------------------------------------------------------


def _iter_runs(frames_or_runs: Any, d: float | None, T: float | None) -> Iterable[RunData]:
    if _is_frames(frames_or_runs) or hasattr(frames_or_runs, "frames"):
        yield as_run(frames_or_runs, d, T)
        return
    if isinstance(frames_or_runs, tuple) and any(isinstance(o, Mapping) for o in frames_or_runs):
        yield as_run(frames_or_runs, d, T)
        return
    for item in frames_or_runs:
        yield as_run(item, d, T)


def _run_label(run: RunData, index: int) -> str:
    return str(run.meta.get("run", run.meta.get("path", f"run{index}")))


@dataclass
class ThresholdCounts:
    """N_th(t) per run (long table) and its ensemble mean/std at each time."""

    per_run: pl.DataFrame  # run, bond, r_th, t, t_T, N_th
    ensemble: pl.DataFrame  # r_th, t, t_T, mean, std, n_runs


def threshold_counts(
    frames_or_runs: Any,
    d: float | None = None,
    T: float | None = None,
    r_th: Sequence[float] = (0.05, 0.2, 0.5),
    displacement: str = "path",
) -> ThresholdCounts:
    """N_th(t; r_th) for each run and each threshold, and the ensemble statistics.

    Runs are read one at a time. Times are matched across runs after rounding to
    1 ns. ``t_T`` in the per-run table is over each run's own T; in the ensemble
    table it is the mean over runs.
    """
    thresholds = [float(r) for r in (r_th if not np.isscalar(r_th) else [r_th])]  # type: ignore[union-attr]
    _check_args(thresholds, displacement)
    tables = []
    for i, run in enumerate(_iter_runs(frames_or_runs, d, T)):
        dd, TT = run.meta["d"], run.meta["T"]
        df = _add_displacement(_load(run, with_velocity=False), displacement)
        wide = df.group_by("t").agg(
            [
                (pl.col("dr") > r * dd).sum().cast(pl.Int64).alias(f"{j}")
                for j, r in enumerate(thresholds)
            ]
        )
        long = wide.unpivot(index="t", variable_name="j", value_name="N_th").with_columns(
            pl.col("j").cast(pl.Int64).replace_strict(dict(enumerate(thresholds))).alias("r_th"),
            pl.lit(_run_label(run, i)).alias("run"),
            pl.lit(_maybe_float(run.meta.get("bond")), dtype=pl.Float64).alias("bond"),
            pl.col("t").round(9),
            (pl.col("t") / TT).alias("t_T"),
        )
        tables.append(long.select("run", "bond", "r_th", "t", "t_T", "N_th"))
        del df, wide
    if not tables:
        raise ValueError("frames_or_runs: no run given")
    per_run = pl.concat(tables).sort("run", "r_th", "t")
    return ThresholdCounts(per_run=per_run, ensemble=ensemble_counts(per_run))


def ensemble_counts(per_run: pl.DataFrame) -> pl.DataFrame:
    """Mean and (sample, ddof = 1) standard deviation of N_th over runs at each (r_th, t)."""
    return (
        per_run.group_by("r_th", "t")
        .agg(
            pl.col("N_th").mean().alias("mean"),
            pl.col("N_th").std().alias("std"),
            pl.col("t_T").mean().alias("t_T"),
            pl.len().alias("n_runs"),
        )
        .sort("r_th", "t")
        .select("r_th", "t", "t_T", "mean", "std", "n_runs")
    )


def metrics_table(
    runs: Iterable[Any],
    r_th: float = 0.2,
    band: float = 0.10,
    z: Sequence[int] = DEFAULT_Z,
    displacement: str = "path",
    onset_count: int = 20,
    g: float = G,
) -> pl.DataFrame:
    """One row per run (see :meth:`FailureMetrics.as_row`), runs analysed one at a time."""
    rows = [
        failure(
            run,
            r_th=r_th,
            band=band,
            z=z,
            displacement=displacement,
            onset_count=onset_count,
            g=g,
        ).as_row()
        for run in runs
    ]
    if not rows:
        raise ValueError("runs: no run given")
    return pl.DataFrame(rows, infer_schema_length=None)


def propagation(
    frames: Any,
    metrics: FailureMetrics,
    d: float | None = None,
    T: float | None = None,
) -> pl.DataFrame:
    """Centre of mass of the grains that passed the threshold in [tm, t], for t from tm to t90.

    A grain's passing time is the first recorded frame at which its ``dr`` exceeds
    ``r_th d``. The centre of mass at t uses the grains' positions at t. Returns
    columns ``k`` (frames after tm), t, t_rel_T = (t - tm)/T, n (grains in the set),
    X_g, Y_g, dX_g = X_g - X_g(tm) (m), dX_g_d (= dX_g/d), and ``z`` (the
    percentage when t is a named t_z, else null). The reference X_g(tm) is at the
    first frame >= tm where the set is not empty. Empty if tm or t90 is missing.
    """
    schema = {
        "k": pl.Int64,
        "t": pl.Float64,
        "t_rel_T": pl.Float64,
        "n": pl.Int64,
        "X_g": pl.Float64,
        "Y_g": pl.Float64,
        "dX_g": pl.Float64,
        "dX_g_d": pl.Float64,
        "z": pl.Int64,
    }
    tm = metrics.tm
    t_end = (
        metrics.t90
        if metrics.t90 is not None
        else max((v for v in metrics.tz.values() if v is not None), default=None)
    )
    if tm is None or t_end is None:
        return pl.DataFrame(schema=schema)
    run = as_run(frames, d if d is not None else metrics.d, T if T is not None else metrics.T)
    window = _passed_centre(run, metrics.passing, tm, t_end)
    recorded = metrics.counts.filter((pl.col("t") >= tm) & (pl.col("t") <= t_end)).select("t")
    named = {t: z for z, t in metrics.tz.items() if t is not None}
    out = (
        recorded.join(window, on="t", how="left")
        .sort("t")
        .with_columns(
            pl.int_range(pl.len(), dtype=pl.Int64).alias("k"),
            ((pl.col("t") - tm) / metrics.T).alias("t_rel_T"),
            pl.col("n").fill_null(0),
        )
    )
    ref = out.filter(pl.col("n") > 0)["X_g"]
    x_ref = ref[0] if ref.len() > 0 else None
    out = out.with_columns(
        (pl.col("X_g") - x_ref).alias("dX_g")
        if x_ref is not None
        else pl.lit(None, pl.Float64).alias("dX_g"),
        pl.col("t").replace_strict(named, default=None, return_dtype=pl.Int64).alias("z"),
    ).with_columns((pl.col("dX_g") / metrics.d).alias("dX_g_d"))
    return out.select(list(schema)).cast(schema)  # type: ignore[arg-type]


def _passed_centre(run: RunData, passing: pl.DataFrame, tm: float, t_end: float) -> pl.DataFrame:
    """Per frame t in [tm, t_end]: the grains that passed in [tm, t], their
    count and mean position. Only these frames are read, and the sums run
    over each frame's grains in increasing id (np.bincount adds in row
    order), so the result does not depend on how the rows were stored."""
    df = (
        _free_grains(run, with_velocity=False)
        .filter((pl.col("t") >= tm) & (pl.col("t") <= t_end))
        .collect()
    )
    t, ids = df["t"].to_numpy(), df["id"].to_numpy().astype(np.int64)
    order = np.lexsort((ids, t))
    t, ids = t[order], ids[order]
    x, y = df["x"].to_numpy()[order], df["y"].to_numpy()[order]
    pid = passing["id"].to_numpy().astype(np.int64)
    t_pass = np.full(max(int(ids.max(initial=-1)), int(pid.max(initial=-1))) + 1, np.nan)
    t_pass[pid] = passing["t_pass"].to_numpy()
    tp = t_pass[ids]
    keep = (tp >= tm) & (tp <= t)  # NaN (never passed) compares false
    times, frame = np.unique(t[keep], return_inverse=True)
    n = np.bincount(frame, minlength=times.size)
    return pl.DataFrame(
        {
            "t": times,
            "n": n.astype(np.int64),
            "X_g": np.bincount(frame, weights=x[keep], minlength=times.size) / n,
            "Y_g": np.bincount(frame, weights=y[keep], minlength=times.size) / n,
        },
        schema={"t": pl.Float64, "n": pl.Int64, "X_g": pl.Float64, "Y_g": pl.Float64},
    )


def propagation_ensemble(tables: Sequence[pl.DataFrame]) -> pl.DataFrame:
    """Average :func:`propagation` tables over runs, frame by frame after tm.

    Columns: k, t_rel_T (mean), dX_g_d mean and std (sample), n_runs.
    """
    frames = [tab.select("k", "t_rel_T", "dX_g_d") for tab in tables if tab.height > 0]
    if not frames:
        return pl.DataFrame(
            schema={
                "k": pl.Int64,
                "t_rel_T": pl.Float64,
                "dX_g_d_mean": pl.Float64,
                "dX_g_d_std": pl.Float64,
                "n_runs": pl.Int64,
            }
        )
    return (
        pl.concat(frames)
        .drop_nulls("dX_g_d")
        .group_by("k")
        .agg(
            pl.col("t_rel_T").mean(),
            pl.col("dX_g_d").mean().alias("dX_g_d_mean"),
            pl.col("dX_g_d").std().alias("dX_g_d_std"),
            pl.len().cast(pl.Int64).alias("n_runs"),
        )
        .sort("k")
    )


def in_run_order(table: pl.DataFrame) -> pl.DataFrame:
    """A metrics table sorted by Bond number, seed and run (those present).

    Means and fits over a table add its rows in their order, so two tables
    with the same rows in another order differ in the last bits, and a fit
    that ends at a bound can move visibly; sorted first, the figures and
    fits of a sweep are the same however its rows were gathered.
    """
    keys = [c for c in ("bond", "seed", "run") if c in table.columns]
    return table.sort(keys, maintain_order=True) if keys else table


def failed_runs(table: pl.DataFrame) -> pl.DataFrame:
    """The rows of a metrics table whose step failed (all rows of a table made
    before ``failed`` existed)."""
    if "failed" not in table.columns:
        return table
    return table.filter(pl.col("failed").fill_null(False))


def line_like_runs(table: pl.DataFrame) -> pl.DataFrame:
    """The failed runs with a failure line (the first line-like band at t_z,
    z in :data:`LINE_AT`: t_80, else t_90), with ``alpha_deg`` and
    ``slope_stderr_pct`` replaced by the line's (``alpha_line_deg``,
    ``line_stderr_pct``), so that the fits read it as they read the SPEC's.

    A metrics table made before ``alpha_line_deg`` existed gives the runs whose
    band at t_80 is line-like (``band_line``), as then; one made before
    ``band_line``, none."""
    table = failed_runs(table)
    read = {"alpha_deg": _line_alpha_expr(table.columns)}
    if "line_stderr_pct" in table.columns:
        read["slope_stderr_pct"] = pl.col("line_stderr_pct")
    return table.with_columns(**read).filter(pl.col("alpha_deg").is_not_null())


def line_reading_differs(table: pl.DataFrame) -> bool:
    """Whether the failure lines (:func:`line_like_runs`) read some failed
    run otherwise than the SPEC's band at t_80: a run with a line and no
    angle, an angle and no line, or its line read at a later t_z. Where
    they do not, the line-like summaries and fits would repeat the main ones;
    a table made before ``band_line`` has no lines, and nothing to repeat."""
    runs = failed_runs(table)
    if "alpha_deg" not in runs.columns or "band_line" not in runs.columns:
        return False
    row = runs.select(
        pl.col("alpha_deg").is_not_null().alias("angle"),
        _line_alpha_expr(runs.columns).is_not_null().alias("line"),
        _line_late_expr(runs.columns).alias("late"),
    )
    differs = (pl.col("angle") != pl.col("line")) | (pl.col("line") & pl.col("late"))
    return bool(row.filter(pl.col("line")).height and row.filter(differs).height)


def bond_summary(table: pl.DataFrame) -> pl.DataFrame:
    """Per Bond number: instants over T, durations, alpha and fit error, with counts.

    Means and (sample) standard deviations are over the runs that failed
    (:func:`failed_runs`) and skip missing values; so is ``alpha_deg_median``,
    the robust estimate where single runs flip between two failure surfaces
    (at high B, docs/analysis.md); ``n_runs`` counts all runs,
    ``n_failed`` those that failed and ``n_missing`` the runs with at least one
    missing value (a standing step counts as missing its failure).
    ``alpha_line_deg_mean`` / ``_std`` / ``_median`` and ``n_line`` are over the
    failed runs' failure lines (:func:`line_like_runs`; null and 0 for a table
    made before ``band_line`` existed), ``n_line_late`` counts the lines read
    at another t_z than the band's (t_90 where the band at t_80 is a block),
    ``n_alpha`` the failed runs with a measured alpha.
    """
    need = ["bond", "t0_T", "tm_T", "t80_T", "alpha_deg", "slope_stderr_pct", "missing"]
    absent = [c for c in need if c not in table.columns]
    if absent:
        raise ValueError(f"metrics_table: missing columns {absent}")
    df = table.with_columns(
        (pl.col("t80_T") - pl.col("tm_T")).alias("dur_m80_T"),
        (pl.col("t80_T") - pl.col("t0_T")).alias("dur_080_T"),
        (pl.col("failed").fill_null(False) if "failed" in table.columns else pl.lit(True)).alias(
            "_failed"
        ),
        _line_alpha_expr(table.columns).alias("_line_alpha"),
        _line_late_expr(table.columns).alias("_line_late"),
    )
    stats = []
    for col in ("t0_T", "tm_T", "t80_T", "dur_m80_T", "dur_080_T", "alpha_deg"):
        kept = pl.col(col).filter(pl.col("_failed"))
        stats += [kept.mean().alias(f"{col}_mean"), kept.std().alias(f"{col}_std")]
    stats.append(pl.col("alpha_deg").filter(pl.col("_failed")).median().alias("alpha_deg_median"))
    line = pl.col("_line_alpha").filter(pl.col("_failed"))
    stats += [
        line.mean().alias("alpha_line_deg_mean"),
        line.std().alias("alpha_line_deg_std"),
        line.median().alias("alpha_line_deg_median"),
        line.is_not_null().sum().cast(pl.Int64).alias("n_line"),
        pl.col("_line_late").filter(pl.col("_failed")).sum().cast(pl.Int64).alias("n_line_late"),
        pl.col("alpha_deg")
        .filter(pl.col("_failed"))
        .is_not_null()
        .sum()
        .cast(pl.Int64)
        .alias("n_alpha"),
    ]
    return (
        df.group_by("bond")
        .agg(
            *stats,
            pl.col("slope_stderr_pct").filter(pl.col("_failed")).mean().alias("stderr_pct_mean"),
            pl.len().cast(pl.Int64).alias("n_runs"),
            pl.col("_failed").sum().cast(pl.Int64).alias("n_failed"),
            (pl.col("missing").fill_null("") != "").sum().cast(pl.Int64).alias("n_missing"),
        )
        .sort("bond")
    )


def _line_alpha_expr(columns: Sequence[str]) -> pl.Expr:
    """Each run's failure-line angle: ``alpha_line_deg``; in a table made
    before it, alpha where the band at t_80 is line-like; before
    ``band_line``, none."""
    if "alpha_line_deg" in columns:
        return pl.col("alpha_line_deg")
    if "band_line" in columns:
        return pl.when(pl.col("band_line").fill_null(False)).then(pl.col("alpha_deg"))
    return pl.lit(None, dtype=pl.Float64)


def _line_late_expr(columns: Sequence[str]) -> pl.Expr:
    """Whether each run's failure line was read at another t_z than its band
    (later with the defaults: the band at t_80, the line at t_80 or t_90)."""
    if "line_at" not in columns:
        return pl.lit(False)
    at = pl.col("band_at") if "band_at" in columns else pl.lit(80)
    return (pl.col("line_at") != at).fill_null(False)


# ---------------------------------------------------------------------------
# CLI: granstep analyze RUN_DIR... --r-th 0.2 --out metrics.parquet
# ---------------------------------------------------------------------------


def write_parquet_atomic(table: pl.DataFrame, out: str | os.PathLike[str]) -> Path:
    """Write ``table`` to ``out`` via a temporary file in the same directory and os.replace."""
    from granstep.atomic import write_atomic

    return write_atomic(out, table.write_parquet)


def add_analyze_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``analyze`` on an argparse subparsers object (handler in ``func``)."""
    parser = subparsers.add_parser("analyze", help="failure metrics of run directories")
    _configure_parser(parser)
    parser.set_defaults(func=_analyze_handler)
    return parser


def _configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    parser.add_argument("--r-th", type=float, default=0.2, help="threshold in units of d")
    parser.add_argument("--band", type=float, default=0.10, help="relative band width")
    parser.add_argument("--displacement", choices=DISPLACEMENTS, default="path")
    parser.add_argument("--onset-count", type=int, default=20)
    parser.add_argument(
        "--out",
        default="metrics.parquet",
        help="output parquet file (missing parent directories are created)",
    )


def _analyze_handler(args: argparse.Namespace) -> int:
    runs = [_open_any(p) for p in args.run_dirs]
    # The metrics are a collapse's: a deposit (or any other kind) was
    # analysed as one. A run.json without `kind` is read as a collapse.
    for path, run in zip(args.run_dirs, runs, strict=True):
        kind = run.meta.get("kind", "collapse")
        if kind != "collapse":
            raise ValueError(
                f"{path}: a {kind} run, not a collapse (`kind` in its run.json is {kind!r}; "
                "analyze reads collapse runs)"
            )
    table = metrics_table(
        runs,
        r_th=args.r_th,
        band=args.band,
        displacement=args.displacement,
        onset_count=args.onset_count,
    )
    out = write_parquet_atomic(table, args.out)
    for path, row in zip(args.run_dirs, table.iter_rows(named=True), strict=True):
        print(f"{path}: {run_line(row)}")
    n_missing = int((table["missing"] != "").sum())
    # A run still going, interrupted or failed is analysed up to its last
    # frame: legitimate (watching a run), but the line says so.
    unfinished = [
        f"{p} ({r.meta.get('status')})"
        for p, r in zip(args.run_dirs, runs, strict=True)
        if r.meta.get("status", "complete") != "complete"
    ]
    note = f", {len(unfinished)} not complete: {', '.join(unfinished)}" if unfinished else ""
    print(f"analysed {table.height} run(s), {n_missing} with missing values{note} -> {out}")
    return 0


def run_line(row: dict[str, Any]) -> str:
    """One run's metrics row (:meth:`FailureMetrics.as_row`) in a line: its
    Bond number, whether it failed, its instants over T and its angle, with
    the band's principal axis and the failure line where the band at t_80
    is not line-like."""

    def t(name: str) -> str:
        v = row.get(f"{name}_T")
        return f"{name} = " + ("-" if v is None else f"{v:.3f} T")

    bond = row.get("bond")
    head = "" if bond is None else f"B = {bond:g}, "
    state = "failed" if row.get("failed", True) else "standing"
    alpha = row.get("alpha_deg")
    text = f"{head}{state}, {t('t0')}, {t('tm')}, {t('t80')}, alpha = " + (
        "-" if alpha is None else f"{alpha:.1f} deg"
    )
    return text + block_note(row)


def block_note(row: dict[str, Any]) -> str:
    """What a run line adds after the angle where the band at t_80 is not
    line-like: its principal axis, and the failure line if one was found."""
    if row.get("band_line") is not False:
        return ""
    text = f" (band not line-like: principal axis {row['alpha_orthogonal_deg']:.1f} deg"
    line = row.get("alpha_line_deg")
    if line is not None:
        text += f"; failure line at t{row['line_at']}: {line:.1f} deg"
    return text + ")"


def analyze_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``granstep analyze``; returns the exit code."""
    parser = argparse.ArgumentParser(prog="granstep analyze", description=__doc__.splitlines()[0])
    _configure_parser(parser)
    return _analyze_handler(parser.parse_args(argv))
