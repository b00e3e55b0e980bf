"""How much the failure metrics depend on the analysis' free choices.

For every run: the threshold r_th (0.05 d to 0.5 d), the relative band width
(5 % to 25 %) and the instant of characterisation t_z (z = 50 ... 90; the paper
uses t_80). The instants come from :func:`granstep.analysis.failure` at each
r_th (they do not depend on the band); the band at t_z is then selected with the
same definition as ``analysis.failure`` uses at t_80 — grains with
``r_th d <= dr <= r_th d (1 + band)`` at t_z, ``dr`` from
:func:`analysis.displacement_field` — and fitted with :func:`analysis.fit_line`.
At (r_th, band, z) = (r, 0.10, 80) the row reproduces ``analysis.failure`` exactly.

The robustness criterion (docs/beyond.md): at a threshold r_th the *shape* of
alpha(B) agrees with the reference r_th = 0.2 d (band 10 %, t_80) when
(1) the least-squares slope d alpha / dB of the ensemble means has the same sign,
and (2) the Spearman rank correlation of the ensemble means over the Bond
numbers is at least 0.8. The robust range is the contiguous interval of tested
thresholds around 0.2 d where both hold.

The ranks suit a rising alpha(B); on a flat one they are half noise. The
second criterion reads the *values*: each run's angle at r_th less its angle at
the reference (paired, over the runs that failed at both), averaged per Bond
number. The values agree with the reference when every such mean shift is
within the reference's spread between runs at that Bond number (its sample
std): changing r_th then moves alpha(B) less than another deposit does. The
agreeing range is the contiguous interval around 0.2 d where that holds.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from granstep import analysis
from granstep._run_files import run_meta_or_report
from granstep._validate import OUT_DIR_HELP
from granstep.analysis import write_parquet_atomic

__all__ = [
    "BANDS",
    "R_TH",
    "ZS",
    "add_sensitivity_parser",
    "agreeing_range",
    "fig_alpha_line_vs_threshold",
    "fig_alpha_vs_threshold",
    "fig_duration_vs_threshold",
    "find_runs",
    "robust_range",
    "robustness",
    "sensitivity_table",
    "shifts",
]

#: Thresholds tested, in units of d.
R_TH = (0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
#: Relative band widths tested.
BANDS = (0.05, 0.10, 0.15, 0.20, 0.25)
#: Instants of characterisation t_z tested.
ZS = (50, 60, 70, 80, 90)
REFERENCE = {"r_th": 0.2, "band": 0.10, "z": 80}
SPEARMAN_MIN = 0.8

PathLike = str | os.PathLike[str]


def run_rows(
    run: Any,
    r_th: Sequence[float] = R_TH,
    bands: Sequence[float] = BANDS,
    zs: Sequence[int] = ZS,
    displacement: str = "path",
) -> list[dict[str, Any]]:
    """The rows of :func:`sensitivity_table` for one run (one per r_th x band x z)."""
    data = analysis.as_run(run)
    field = analysis.displacement_field(data, displacement=displacement)
    d = data.meta["d"]
    rows = []
    for r in r_th:
        m = analysis.failure(data, r_th=r, band=0.10, z=zs, displacement=displacement)
        thr = r * d
        for z in zs:
            t = m.t_z(z)
            snap = field.filter(pl.col("t") == t) if t is not None else field.clear()
            for b in bands:
                row = _base_row(m, data.meta, r, b, z)
                if t is None:
                    row["missing"] = m.missing.get(f"t{z}", f"t{z} missing")
                    rows.append(row)
                    continue
                sel = snap.filter((pl.col("dr") >= thr) & (pl.col("dr") <= thr * (1.0 + b)))
                row["n_band"] = sel.height
                try:
                    fit = analysis.fit_line(sel["x"].to_numpy(), sel["y"].to_numpy())
                except ValueError as err:
                    row["missing"] = f"fit: {err}"
                else:
                    row.update(
                        alpha_deg=fit.alpha_deg,
                        slope=fit.slope,
                        slope_stderr_pct=fit.slope_stderr_pct,
                        alpha_orthogonal_deg=fit.alpha_orthogonal_deg,
                        band_line=analysis.is_line_like(fit),
                    )
                rows.append(row)
        _add_failure_lines(rows, r)
        del m
    return rows


def _add_failure_lines(rows: list[dict[str, Any]], r: float) -> None:
    """Each (r_th, band)'s failure line, on all its rows: the first line-like
    band among its readings at t_z, z in :data:`analysis.LINE_AT` (the same
    rule as :func:`analysis.failure`); null where none is, or where those
    instants were not read."""
    mine = [row for row in rows if row["r_th"] == float(r)]
    for b in {row["band"] for row in mine}:
        at_b = {row["z"]: row for row in mine if row["band"] == b}
        line = next((at_b[z] for z in analysis.LINE_AT if z in at_b and at_b[z]["band_line"]), None)
        for row in at_b.values():
            row["line_at"] = None if line is None else line["z"]
            row["alpha_line_deg"] = None if line is None else line["alpha_deg"]


def _base_row(
    m: analysis.FailureMetrics, meta: dict[str, Any], r: float, b: float, z: int
) -> dict[str, Any]:
    tz = m.t_z(z)
    return {
        "run": str(meta.get("run", meta.get("path", ""))),
        "seed": None if meta.get("seed") is None else int(meta["seed"]),
        "bond": None if meta.get("bond") is None else float(meta["bond"]),
        "H_over_d": float(meta["H"]) / m.d if meta.get("H") else None,
        "r_th": float(r),
        "band": float(b),
        "z": int(z),
        "failed": m.failed,
        "t0_T": m.t0_T,
        "tm_T": m.tm_T,
        "t80_T": m.t80_T,
        "tz_T": None if tz is None else tz / m.T,
        "dur_m80_T": None if m.t80 is None or m.tm is None else (m.t80 - m.tm) / m.T,
        "dur_mz_T": None if tz is None or m.tm is None else (tz - m.tm) / m.T,
        "n_band": 0,
        "alpha_deg": None,
        "slope": None,
        "slope_stderr_pct": None,
        "alpha_orthogonal_deg": None,
        "band_line": None,
        "line_at": None,
        "alpha_line_deg": None,
        "missing": "",
    }


_SCHEMA = {
    "run": pl.String,
    "seed": pl.Int64,
    "bond": pl.Float64,
    "H_over_d": pl.Float64,
    "r_th": pl.Float64,
    "band": pl.Float64,
    "z": pl.Int64,
    "failed": pl.Boolean,
    "t0_T": pl.Float64,
    "tm_T": pl.Float64,
    "t80_T": pl.Float64,
    "tz_T": pl.Float64,
    "dur_m80_T": pl.Float64,
    "dur_mz_T": pl.Float64,
    "n_band": pl.Int64,
    "alpha_deg": pl.Float64,
    "slope": pl.Float64,
    "slope_stderr_pct": pl.Float64,
    "alpha_orthogonal_deg": pl.Float64,
    "band_line": pl.Boolean,
    "line_at": pl.Int64,
    "alpha_line_deg": pl.Float64,
    "missing": pl.String,
}


def sensitivity_table(
    runs: Iterable[Any],
    r_th: Sequence[float] = R_TH,
    bands: Sequence[float] = BANDS,
    zs: Sequence[int] = ZS,
    displacement: str = "path",
) -> pl.DataFrame:
    """One row per run x r_th x band x z: instants over T, durations, band size, alpha.

    Columns: run, seed, bond, H_over_d, r_th (d), band, z, failed (at that r_th), t0_T, tm_T, t80_T,
    tz_T, dur_m80_T = (t80 - tm)/T, dur_mz_T = (tz - tm)/T, n_band, alpha_deg,
    slope, slope_stderr_pct, alpha_orthogonal_deg and band_line (the band's
    principal axis, and whether it is line-like: :func:`analysis.is_line_like`),
    line_at and alpha_line_deg (the failure line of that r_th and band, the
    same on its rows at every z), missing (reason, empty when complete). Runs are
    analysed one at a time.
    """
    rows: list[dict[str, Any]] = []
    for run in runs:
        rows += run_rows(run, r_th, bands, zs, displacement)
    if not rows:
        raise ValueError("runs: no run given")
    return pl.DataFrame(rows, schema=_SCHEMA)


def _ensemble(table: pl.DataFrame, value: str) -> pl.DataFrame:
    """Mean, std and count of ``value`` per (bond, r_th, band, z) over the
    runs that failed at that r_th (as the report's means: a standing step's
    few rolling grains give a band, not a failure)."""
    return (
        _failed_only(table)
        .drop_nulls(value)
        .group_by("bond", "r_th", "band", "z")
        .agg(
            pl.col(value).mean().alias("mean"),
            pl.col(value).std().alias("std"),
            pl.len().alias("n_runs"),
        )
        .sort("bond", "r_th", "band", "z")
    )


def _failed_only(table: pl.DataFrame) -> pl.DataFrame:
    # A table from before the column: every run, as then.
    if "failed" in table.columns:
        return table.filter(pl.col("failed").fill_null(False))
    return table


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    if ra.std() == 0 or rb.std() == 0:
        return math.nan
    return float(np.corrcoef(ra, rb)[0, 1])


ANGLES = ("alpha_deg", "alpha_line_deg")


def _check_angle(value: str) -> None:
    if value not in ANGLES:
        raise ValueError(f"value must be 'alpha_deg' or 'alpha_line_deg', got {value!r}")


def _readings(table: pl.DataFrame, value: str, band: float, z: int) -> pl.DataFrame:
    """The rows of (band, t_z) that read ``value``, over the runs that failed."""
    return _failed_only(table.filter((pl.col("band") == band) & (pl.col("z") == z))).drop_nulls(
        value
    )


def shifts(
    table: pl.DataFrame,
    band: float = 0.10,
    z: int = 80,
    ref_r_th: float = 0.2,
    value: str = "alpha_deg",
) -> pl.DataFrame:
    """Per (r_th, bond): how far the angle moves from ``ref_r_th``, run by run.

    Each run that failed and read ``value`` at both r_th and the reference
    gives its difference; columns: r_th, bond, n_runs (the pairs), shift_deg
    (their mean), shift_stderr_deg (its standard error, null with one pair),
    ref_std_deg (the reference angles' sample std over the same runs: the
    spread between runs, null with one run)."""
    _check_angle(value)
    read = _readings(table, value, band, z).select("run", "bond", "r_th", value)
    ref = read.filter(pl.col("r_th") == ref_r_th).select("run", pl.col(value).alias("ref"))
    shift = pl.col(value) - pl.col("ref")
    return (
        read.join(ref, on="run", how="inner")
        .group_by("r_th", "bond")
        .agg(
            pl.len().alias("n_runs"),
            shift.mean().alias("shift_deg"),
            (shift.std() / pl.len().sqrt()).alias("shift_stderr_deg"),
            pl.col("ref").std().alias("ref_std_deg"),
        )
        .sort("r_th", "bond")
    )


def robustness(
    table: pl.DataFrame,
    band: float = 0.10,
    z: int = 80,
    ref_r_th: float = 0.2,
    value: str = "alpha_deg",
) -> pl.DataFrame:
    """Per r_th, the two criteria against ``ref_r_th`` (module docstring).

    The shape: slope d alpha/dB (deg per unit B) of the ensemble means, its sign
    agreement with ``ref_r_th``, the Spearman rank correlation of alpha(B) with the
    reference's, and ``robust`` (same sign and Spearman >= 0.8). Needs >= 2 Bond numbers
    (>= 3 for a rank correlation; with 2, only the sign is compared).

    The values (:func:`shifts`): ``max_shift_deg``, the largest |mean shift| over
    the Bond numbers, ``max_shift_z``, the largest |mean shift| over its standard
    error (null where no Bond number has two pairs), and ``within_spread``:
    every Bond number's |mean shift| at most the reference's std between runs
    there (false where a Bond number has fewer than two runs, or no pair).

    ``value`` is the angle read: the SPEC's ``alpha_deg`` at t_z, or
    ``alpha_line_deg``, the failure line (the same at every z)."""
    _check_angle(value)
    ens = _ensemble(table.filter((pl.col("band") == band) & (pl.col("z") == z)), value)
    ref = ens.filter(pl.col("r_th") == ref_r_th).select("bond", pl.col("mean").alias("ref"))
    moved = shifts(table, band, z, ref_r_th, value)
    ref_bonds = set(ref["bond"].to_list())
    out = []
    ref_slope = _slope(ref["bond"].to_numpy(), ref["ref"].to_numpy())
    for r in sorted(ens["r_th"].unique().to_list()):
        joined = ens.filter(pl.col("r_th") == r).join(ref, on="bond", how="inner").sort("bond")
        b, a, ar = (joined[c].to_numpy() for c in ("bond", "mean", "ref"))
        slope = _slope(b, a)
        rho = _spearman(a, ar) if b.size >= 3 else math.nan
        same = bool(np.sign(slope) == np.sign(ref_slope)) if math.isfinite(slope) else False
        ok = same and (b.size < 3 or (math.isfinite(rho) and rho >= SPEARMAN_MIN))
        out.append(
            {
                "r_th": r,
                "n_bonds": int(b.size),
                "slope_deg_per_B": slope,
                "ref_slope_deg_per_B": ref_slope,
                "same_sign": same,
                "spearman": rho,
                "robust": ok and b.size >= 2,
                **_value_agreement(moved.filter(pl.col("r_th") == r), ref_bonds),
            }
        )
    # No run failed (a sweep of standing steps): no row, but its columns.
    return pl.DataFrame(out, schema=ROBUSTNESS_SCHEMA)


#: The columns of :func:`robustness` (also those of an empty table).
ROBUSTNESS_SCHEMA: dict[str, Any] = {
    "r_th": pl.Float64,
    "n_bonds": pl.Int64,
    "slope_deg_per_B": pl.Float64,
    "ref_slope_deg_per_B": pl.Float64,
    "same_sign": pl.Boolean,
    "spearman": pl.Float64,
    "robust": pl.Boolean,
    "max_shift_deg": pl.Float64,
    "max_shift_z": pl.Float64,
    "within_spread": pl.Boolean,
}


def _value_agreement(moved: pl.DataFrame, ref_bonds: set[float]) -> dict[str, Any]:
    """The values criterion of one r_th from its rows of :func:`shifts`."""
    if moved.is_empty():
        return {"max_shift_deg": None, "max_shift_z": None, "within_spread": False}
    size = moved["shift_deg"].abs()
    z = (size / moved["shift_stderr_deg"]).filter(moved["shift_stderr_deg"] > 0)
    spread = moved["ref_std_deg"]
    within = (
        set(moved["bond"].to_list()) == ref_bonds
        and spread.null_count() == 0
        and bool((size <= spread).all())
    )
    return {
        "max_shift_deg": float(size.max()),  # type: ignore[arg-type]
        "max_shift_z": float(z.max()) if z.len() else None,  # type: ignore[arg-type]
        "within_spread": within,
    }


def _slope(b: np.ndarray, a: np.ndarray) -> float:
    if b.size < 2 or np.ptp(b) == 0:
        return math.nan
    return float(np.polyfit(b, a, 1)[0])


def robust_range(rob: pl.DataFrame, ref_r_th: float = 0.2) -> tuple[float, float] | None:
    """The contiguous interval of tested r_th around ``ref_r_th`` where ``robust`` holds."""
    return _range_where(rob, "robust", ref_r_th)


def agreeing_range(rob: pl.DataFrame, ref_r_th: float = 0.2) -> tuple[float, float] | None:
    """The contiguous interval of tested r_th around ``ref_r_th`` where
    ``within_spread`` holds (the values criterion)."""
    return _range_where(rob, "within_spread", ref_r_th)


def _range_where(rob: pl.DataFrame, column: str, ref_r_th: float) -> tuple[float, float] | None:
    r = rob.sort("r_th")
    values, ok = r["r_th"].to_list(), r[column].to_list()
    if ref_r_th not in values or not ok[values.index(ref_r_th)]:
        return None
    k = values.index(ref_r_th)
    lo = hi = k
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < len(values) - 1 and ok[hi + 1]:
        hi += 1
    return values[lo], values[hi]


# ---------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------


def _vs_threshold(
    table: pl.DataFrame, value: str, ylabel: str, band: float, z: int, at: str = ""
) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ens = _ensemble(table.filter((pl.col("band") == band) & (pl.col("z") == z)), value)
    fig = Figure(figsize=(6.0, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    bonds = sorted(ens["bond"].drop_nulls().unique().to_list())
    colors = _colors(len(bonds))
    for bond, color in zip(bonds, colors, strict=True):
        e = ens.filter(pl.col("bond") == bond).sort("r_th")
        ax.errorbar(
            e["r_th"].to_numpy(),
            e["mean"].to_numpy(),
            yerr=e["std"].fill_null(0.0).to_numpy(),
            marker="o",
            ms=4,
            capsize=3,
            color=color,
            label=f"B = {bond:g}",
        )
    ax.axvline(REFERENCE["r_th"], color="0.6", ls=":", lw=1)
    ax.set_xlabel("$r_{th}\\,/\\,d$")
    ax.set_ylabel(ylabel)
    at = at or f"at $t_{{{z}}}$"
    ax.set_title(f"band {100 * band:g} %, {at}; mean ± std over the runs that failed", fontsize=9)
    if bonds:
        ax.legend(fontsize=8)
    else:  # no run failed: an empty plot that says why
        ax.text(0.5, 0.5, "no run failed", transform=ax.transAxes, ha="center", va="center")
    return fig


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.0, 0.9, max(n, 1))][:n]


def fig_alpha_vs_threshold(table: pl.DataFrame, band: float = 0.10, z: int = 80) -> Any:
    """alpha (degrees) against r_th, one curve per Bond number, ensemble error bars."""
    return _vs_threshold(table, "alpha_deg", "$\\alpha$ (deg)", band, z)


def fig_alpha_line_vs_threshold(table: pl.DataFrame, band: float = 0.10) -> Any:
    """The failure lines' alpha (t80, else t90; the same at every z) against
    r_th, one curve per Bond number, ensemble error bars."""
    return _vs_threshold(
        table, "alpha_line_deg", "$\\alpha$, failure line (deg)", band, 80, "failure lines"
    )


def fig_duration_vs_threshold(table: pl.DataFrame, band: float = 0.10, z: int = 80) -> Any:
    """(t80 - tm)/T against r_th, one curve per Bond number, ensemble error bars."""
    return _vs_threshold(table, "dur_m80_T", "$(t_{80} - t_m)\\,/\\,T$", band, z)


# ---------------------------------------------------------------------------
# Inputs and CLI: granstep sensitivity SWEEP_DIR|RUN_DIR... --out DIR
# ---------------------------------------------------------------------------


def find_runs(
    paths: Sequence[PathLike], on_damaged: Callable[[str], None] | None = None
) -> list[Path]:
    """Complete collapse run dirs, from run dirs or sweep dirs (``runs/*/run.json``).

    A run named itself must have a readable run.json (else a ValueError
    naming it); a sweep's run whose run.json cannot be read is left out with
    a line naming the file, given to ``on_damaged`` (default: a warning), as
    :func:`granstep.sweep.complete_collapses` does."""
    from granstep._validate import why_not_a_dir
    from granstep.runs import Run

    found: list[Path] = []
    for p in map(Path, paths):
        why = why_not_a_dir(p)
        if why is None and not (p / "run.json").is_file() and not (p / "runs").is_dir():
            why = "no run.json, no runs/"
        if why is not None:
            raise FileNotFoundError(f"{p} is not a run or sweep directory ({why})")
        if (p / "run.json").is_file():
            # A run named on the command line: its run.json must be readable.
            metas = [(p, Run(p).meta)]
        else:
            # A sweep's runs: those without run.json were never finished; a
            # damaged one is named (as granstep.sweep.complete_collapses does).
            metas = [(c, run_meta_or_report(c, on_damaged)) for c in sorted(p.glob("runs/*"))]
        for c, meta in metas:
            if (
                isinstance(meta, dict)
                and meta.get("status") == "complete"
                and meta.get("kind", "collapse") == "collapse"
            ):
                found.append(c)
    return found


def statement(rob: pl.DataFrame, ref_r_th: float = 0.2, what: str = "at t_80") -> str:
    """A one-paragraph statement of the threshold range over which alpha(B)
    keeps its shape; ``what`` says which angle (the band at t_80, or the
    failure line). Where no run failed with an angle (every step standing),
    it says so: there is no alpha(B) to assess."""
    if rob.is_empty():
        return (
            f"No run failed with a measurable alpha ({what}) at any r_th tested: "
            "there is no alpha(B) whose shape could be assessed."
        )
    rng = robust_range(rob, ref_r_th)
    n_bonds = int(rob["n_bonds"].max())
    if n_bonds < 2:
        return "Fewer than two Bond numbers: the shape of alpha(B) cannot be assessed."
    if rng is None:
        shape = f"The reference r_th = {ref_r_th:g} d has no measurable alpha(B) shape ({what})."
    else:
        shape = (
            f"Over {n_bonds} Bond numbers, the shape of alpha(B) (sign of d alpha/dB and "
            f"Spearman rank correlation >= {SPEARMAN_MIN:g} with r_th = {ref_r_th:g} d, "
            f"band 10 %, {what}) is robust for r_th from {rng[0]:g} d to {rng[1]:g} d."
        )
    if "within_spread" not in rob.columns:
        return shape
    return f"{shape} {_values_statement(rob, ref_r_th)}"


def _values_statement(rob: pl.DataFrame, ref_r_th: float) -> str:
    crit = (
        "each run's angle less its own at r_th = "
        f"{ref_r_th:g} d, the mean per Bond number within the reference's std between runs"
    )
    rng = agreeing_range(rob, ref_r_th)
    if rng is None:
        return f"Its values ({crit}) cannot be compared: a Bond number has fewer than two runs."
    inside = rob.filter(pl.col("r_th").is_between(*rng))
    most = inside["max_shift_deg"].max()
    everywhere = rob["max_shift_deg"].max()
    return (
        f"Its values ({crit}) agree for r_th from {rng[0]:g} d to {rng[1]:g} d, "
        f"moved at most {most:.1f} deg there and {everywhere:.1f} deg over every r_th tested."
    )


def add_sensitivity_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sensitivity`` (handler in ``func``)."""
    p = subparsers.add_parser(
        "sensitivity", help="failure metrics against r_th, band width and t_z"
    )
    p.add_argument("paths", nargs="+", metavar="SWEEP_DIR|RUN_DIR")
    p.add_argument(
        "--out",
        required=True,
        help=OUT_DIR_HELP,
    )
    p.add_argument("--displacement", choices=analysis.DISPLACEMENTS, default="path")
    p.set_defaults(func=_handler)
    return p


def _handler(args: argparse.Namespace) -> int:
    """``granstep sensitivity``: every output is written even where no run
    failed (the durations and figures still read the runs); the statements
    then say that no run failed, and the command exits 0."""
    from granstep.figures import save_figure
    from granstep.runs import open_run
    from granstep.sweep import write_text_atomic

    dirs = find_runs(args.paths, on_damaged=lambda line: print(f"warning: {line}", file=sys.stderr))
    if not dirs:
        raise ValueError(f"no complete collapse run in {', '.join(map(str, args.paths))}")
    out = Path(args.out)
    table = sensitivity_table((open_run(p) for p in dirs), displacement=args.displacement)
    write_parquet_atomic(table, out / "sensitivity.parquet")
    rob = robustness(table)
    write_parquet_atomic(rob, out / "robustness.parquet")
    # The same criterion on the failure lines (a block at t80 read at t90).
    rob_line = robustness(table, value="alpha_line_deg")
    write_parquet_atomic(rob_line, out / "robustness_line.parquet")
    save_figure(fig_alpha_vs_threshold(table), out, "alpha_vs_r_th")
    save_figure(fig_alpha_line_vs_threshold(table), out, "alpha_line_vs_r_th")
    save_figure(fig_duration_vs_threshold(table), out, "duration_vs_r_th")
    text = statement(rob)
    text_line = statement(rob_line, what="on the failure lines, t_80 else t_90")
    # Every column of the criteria, in a width that keeps them on one line.
    with pl.Config(tbl_cols=-1, tbl_width_chars=160, tbl_hide_dataframe_shape=True):
        tables = (str(rob), str(rob_line))
    write_text_atomic(
        out / "robustness.md",
        f"{text}\n\n{tables[0]}\n\n{text_line}\n\n{tables[1]}\n",
    )
    print(f"{table.height} rows from {len(dirs)} run(s) -> {out}\n{text}\n{text_line}")
    return 0
