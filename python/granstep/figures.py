"""The 13 figures of the study (SPEC.md section 5), and a 14th, a block at t80
beside its failure line at t90 (docs/analysis.md), drawn with matplotlib (Agg).

Each ``fig_*`` function takes runs, frames or analysis results and returns a
:class:`matplotlib.figure.Figure` on an Agg canvas (built without pyplot, so no
global state, no backend switch and no display needed); :func:`save_figure`
writes it as PNG and PDF atomically; :func:`make_all_figures` draws every figure
it has the data for.

Grains are drawn as true-size disks (radii from the run's grains table, else
d/2), lengths in units of d or as x/R, y/H, times as t/T.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import polars as pl
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from granstep import analysis, model
from granstep._format import value_pm
from granstep._validate import is_integer
from granstep.analysis import FailureMetrics, RunData
from granstep.atomic import write_atomic

log = logging.getLogger(__name__)

# Colour, dashes and width of each instant's line. Two instants can fall on
# the same frame (t_50 = t_80 in a fast failure): each has its own dashes and
# a later one is drawn narrower on top, so both stay visible.
INSTANT_STYLE: dict[str, tuple[str, Any, float]] = {
    "t0": ("tab:blue", ":", 1.8),
    "tm": ("tab:red", "-", 1.6),
    "t50": ("tab:orange", "--", 1.4),
    "t80": ("tab:green", "-.", 1.2),
    "t90": ("tab:purple", (0, (1, 1.5, 1, 1.5, 5, 1.5)), 1.0),
}
INSTANT_LABEL = {
    "t0": "$t_0$",
    "tm": "$t_m$",
    "t50": "$t_{50}$",
    "t80": "$t_{80}$",
    "t90": "$t_{90}$",
}
LABEL_T = "$t\\,/\\,T$"
#: The mean speed's colour in figure 4: none of the instants' colours.
SPEED_COLOR = "tab:brown"

__all__ = [
    "FIGURES",
    "fig_alpha_vs_bond",
    "fig_band",
    "fig_band_centre",
    "fig_band_snapshots",
    "fig_block_to_line",
    "is_block_run",
    "fig_bands_by_bond",
    "fig_instants_vs_bond",
    "fig_model",
    "fig_propagation_by_bond",
    "fig_rate",
    "fig_rate_and_speed",
    "fig_rate_by_bond",
    "fig_snapshots",
    "fig_threshold_counts",
    "make_all_figures",
    "save_figure",
]


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------


def _figure(width: float, height: float) -> Figure:
    """A Figure on its own Agg canvas: no pyplot, no global backend, no display needed."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _radii(run: RunData, ids: np.ndarray) -> np.ndarray:
    """Grain radii (m) for ``ids``, from the grains table or d/2."""
    d = float(run.meta["d"])
    if run.grains is None or "radius" not in run.grains.columns:
        return np.full(ids.size, 0.5 * d)
    table = pl.DataFrame({"id": ids}).join(
        run.grains.select(pl.col("id").cast(pl.Int64), "radius"), on="id", how="left"
    )
    return table["radius"].fill_null(0.5 * d).to_numpy()


def _fixed_grains(run: RunData, t: float) -> pl.DataFrame | None:
    """Positions of the fixed grains at time t (for drawing the rough floor)."""
    if run.grains is None or "fixed" not in run.grains.columns:
        return None
    fixed = run.grains.filter(pl.col("fixed"))
    if fixed.height == 0:
        return None
    return (
        run.frames.lazy()
        .filter(pl.col("t") == t)
        .join(fixed.lazy().select(pl.col("id").cast(pl.Int64), "radius"), on="id", how="inner")
        .select("x", "y", "radius")
        .collect()
    )


def _disks(
    ax: Axes,
    x: np.ndarray,
    y: np.ndarray,
    r: np.ndarray,
    **kwargs: Any,
) -> EllipseCollection:
    """True-size disks at (x, y) with radii r, all in data units."""
    coll = EllipseCollection(
        widths=2 * r,
        heights=2 * r,
        angles=np.zeros_like(r),
        units="xy",
        offsets=np.column_stack([x, y]),
        offset_transform=ax.transData,
        rasterized=True,  # thousands of disks: a bitmap inside the PDF, not thousands of paths
        **kwargs,
    )
    ax.add_collection(coll, autolim=False)
    return coll


def _frame_limits(
    x: np.ndarray, y: np.ndarray, pad: float = 1.0
) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits around the grains (in d), the floor y = 0 included."""
    return (
        (float(np.min(x)) - pad, float(np.max(x)) + pad),
        (min(float(np.min(y)) - pad, -pad), float(np.max(y)) + pad),
    )


def _snapshot_axes(
    field: pl.DataFrame, d: float, n_rows: int, side: float = 0.0
) -> tuple[Figure, np.ndarray, tuple[float, float], tuple[float, float]]:
    """A column of ``n_rows`` snapshot axes sized to the grains' extent: the
    rows are drawn at equal aspect, so a figure taller than the packing needs
    only narrows them, leaving empty margins beside. ``side``: inches taken
    at the right (a colour bar)."""
    xlim, ylim = _frame_limits(field["x"].to_numpy() / d, field["y"].to_numpy() / d)
    width = 7.0
    axes_width = width - 0.8 - side  # the y label and ticks, the colour bar
    # + the row's title; at most 3.6 in (a tall, narrow packing: margins then,
    # which the tight save crops)
    row = min(axes_width * (ylim[1] - ylim[0]) / (xlim[1] - xlim[0]), 3.6) + 0.35
    fig = _figure(width, n_rows * row + 0.8)  # + the x label and the title
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes, xlim, ylim


def _frame_axes(ax: Axes, xlim: tuple[float, float], ylim: tuple[float, float]) -> None:
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")


def _instants(metrics: FailureMetrics) -> dict[str, float | None]:
    return {
        "t0": metrics.t0_T,
        "tm": metrics.tm_T,
        "t50": metrics.t50_T,
        "t80": metrics.t80_T,
        "t90": metrics.t90_T,
    }


def _mark_instants(ax: Axes, metrics: FailureMetrics) -> None:
    for name, t in _instants(metrics).items():
        if t is None:
            continue
        color, style, width = INSTANT_STYLE[name]
        ax.axvline(t, color=color, ls=style, lw=width, label=f"{INSTANT_LABEL[name]} = {t:.3f} T")


def _bond_label(bond: Any) -> str:
    return "B = ?" if bond is None else f"B = {float(bond):g}"


def _run_label(meta: dict[str, Any]) -> str:
    """Which run a single-run figure shows: 'B = 0, seed 0'."""
    seed = meta.get("seed")
    return _bond_label(meta.get("bond")) + ("" if seed is None else f", seed {seed}")


def _seeds_label(seeds: Sequence[Any]) -> str:
    """'seed 0' or 'seeds 0, 1': the runs of a one-run-each figure."""
    known = sorted({int(s) for s in seeds if s is not None})
    if not known:
        return "seed ?"
    return ("seed " if len(known) == 1 else "seeds ") + ", ".join(str(s) for s in known)


def _time_window(metrics: FailureMetrics, margin: float = 0.5) -> tuple[float, float] | None:
    """A t/T window around the failure, from t0 to past t90, or None."""
    t0, t_end = metrics.t0_T, metrics.t90_T or metrics.t80_T
    if t0 is None or t_end is None:
        return None
    span = max(t_end - t0, 1e-9)
    return max(0.0, t0 - margin * span), t_end + margin * span


def _plot_rate(ax: Axes, metrics: FailureMetrics, **kwargs: Any) -> None:
    c = metrics.counts.drop_nulls("dN_th")
    ax.step(c["t_T"].to_numpy(), c["dN_th"].to_numpy(), where="post", **kwargs)


# ---------------------------------------------------------------------------
# Single-run figures (1-7)
# ---------------------------------------------------------------------------


def fig_snapshots(
    run: Any,
    metrics: FailureMetrics | None = None,
    times_T: Sequence[float] | None = None,
    r_th: float = 0.2,
    displacement: str = "path",
) -> Figure:
    """Figure 1: snapshots at several t/T, grains grey from r_th (white) to 1.4 r_th (black).

    ``times_T`` defaults to (t_on, t_m, t_80, t_90) of ``metrics`` when known,
    else to four times evenly spread over the recording.
    """
    run = analysis.as_run(run)
    d, T = run.meta["d"], run.meta["T"]
    if times_T is None:
        wanted = []
        if metrics is not None:
            candidates = (metrics.t_on_T, metrics.tm_T, metrics.t80_T, metrics.t90_T)
            wanted = [t for t in candidates if t is not None]
        if len(wanted) < 2:
            t_all = run.frames.lazy().select(pl.col("t").unique()).collect()["t"]
            wanted = list(np.linspace(float(t_all.min()), float(t_all.max()), 4) / T)
        times_T = wanted
    field = analysis.displacement_field(run, [t * T for t in times_T], displacement=displacement)
    times = field["t"].unique().sort().to_list()
    fig, axes, xlim, ylim = _snapshot_axes(field, d, len(times), side=1.0)
    norm = Normalize(vmin=r_th, vmax=1.4 * r_th, clip=True)
    coll = None
    for ax, t in zip(axes, times, strict=True):
        snap = field.filter(pl.col("t") == t)
        ids = snap["id"].to_numpy()
        x, y = snap["x"].to_numpy() / d, snap["y"].to_numpy() / d
        coll = _disks(
            ax,
            x,
            y,
            _radii(run, ids) / d,
            array=snap["dr_d"].to_numpy(),
            cmap="Greys",
            norm=norm,
            edgecolors="0.6",
            linewidths=0.2,
        )
        floor = _fixed_grains(run, t)
        if floor is not None:
            _disks(
                ax,
                floor["x"].to_numpy() / d,
                floor["y"].to_numpy() / d,
                floor["radius"].to_numpy() / d,
                facecolors="0.45",
                edgecolors="none",
            )
        _frame_axes(ax, xlim, ylim)
        ax.set_ylabel("$y\\,/\\,d$")
        ax.set_title(f"$t/T$ = {t / T:.3f}", fontsize=9, loc="left")
    axes[-1].set_xlabel("$x\\,/\\,d$")
    if coll is not None:
        cb = fig.colorbar(coll, ax=list(axes), shrink=0.8, extend="both")
        cb.set_label(f"$\\Delta r_i\\,/\\,d$ ({displacement})")
    fig.suptitle(
        f"Cumulative displacement, $r_{{th}}$ = {r_th:g} d ({_run_label(run.meta)})", fontsize=10
    )
    return fig


def fig_threshold_counts(
    runs: Any,
    r_th: Sequence[float] = (0.05, 0.2, 0.5),
    counts: analysis.ThresholdCounts | None = None,
) -> Figure:
    """Figure 2: N_th(t) for several thresholds, ensemble mean with std bars.

    The title names the Bond number(s) and the number of runs averaged."""
    tc = counts if counts is not None else analysis.threshold_counts(runs, r_th=r_th)
    ens = tc.ensemble
    n = tc.per_run["run"].n_unique()
    bonds = ", ".join(_bond_label(b) for b in tc.per_run["bond"].unique().sort().to_list())
    which = f"{bonds}, {_n_runs(n)}"
    fig = _figure(6.0, 4.0)
    ax = fig.subplots()
    for r in ens["r_th"].unique().sort().to_list():
        e = ens.filter(pl.col("r_th") == r)
        n_runs = int(e["n_runs"].max())
        # Runs that end by themselves (until = "auto") differ in length: draw
        # the mean only where every run is still recorded.
        e = e.filter(pl.col("n_runs") == n_runs)
        std = e["std"].fill_null(0.0).fill_nan(0.0).to_numpy()
        ax.errorbar(
            e["t_T"].to_numpy(),
            e["mean"].to_numpy(),
            yerr=std,
            errorevery=max(1, e.height // 40),
            capsize=2,
            lw=1.2,
            label=f"$r_{{th}}$ = {r:g} d ({n_runs} runs)",
        )
    ax.set_xlabel(LABEL_T)
    ax.set_ylabel("$N_{th}$ (grains)")
    ax.set_title(f"Grains past the displacement threshold (mean $\\pm$ std), {which}", fontsize=10)
    ax.legend(fontsize=8)
    return fig


def fig_rate(metrics: FailureMetrics) -> Figure:
    """Figure 3: dN_th(t) with t0, tm, t50, t80, t90 marked."""
    fig = _figure(6.0, 4.0)
    ax = fig.subplots()
    _plot_rate(ax, metrics, color="k", lw=1.0, label="$\\Delta N_{th}$")
    _mark_instants(ax, metrics)
    window = _time_window(metrics)
    if window is not None:
        ax.set_xlim(*window)
    ax.set_xlabel(LABEL_T)
    ax.set_ylabel("$\\Delta N_{th}$ (grains per frame)")
    ax.set_title(
        f"Rate of grains passing $r_{{th}}$ = {metrics.r_th:g} d, $N_m$ = {metrics.n_peak}"
        f" ({_run_label(metrics.meta)})",
        fontsize=10,
    )
    ax.legend(fontsize=8)
    return fig


def fig_rate_and_speed(metrics: FailureMetrics) -> Figure:
    """Figure 4: dN_th / N_m and V / sqrt(g d) on the same time axis."""
    fig = _figure(6.0, 4.0)
    ax = fig.subplots()
    c = metrics.counts
    if metrics.n_peak > 0:
        rate = c.drop_nulls("dN_th")
        ax.step(
            rate["t_T"].to_numpy(),
            rate["dN_th"].to_numpy() / metrics.n_peak,
            where="post",
            color="k",
            lw=1.0,
            label="$\\Delta N_{th} / N_m$",
        )
    ax.set_xlabel(LABEL_T)
    ax.set_ylabel("$\\Delta N_{th}\\,/\\,N_m$")
    ax2 = ax.twinx()
    v = c.drop_nulls("V_over_sqrt_gd")
    ax2.plot(
        v["t_T"].to_numpy(),
        v["V_over_sqrt_gd"].to_numpy(),
        color=SPEED_COLOR,
        lw=1.2,
        label="$V / \\sqrt{g d}$",
    )
    ax2.set_ylabel("$V\\,/\\,\\sqrt{g d}$ (mean grain speed)", color=SPEED_COLOR)
    ax2.tick_params(axis="y", colors=SPEED_COLOR)
    _mark_instants(ax, metrics)
    window = _time_window(metrics)
    if window is not None:
        ax.set_xlim(*window)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="upper right")
    ax.set_title(f"Passing rate and mean speed ({_run_label(metrics.meta)})", fontsize=10)
    return fig


def _band_xy(metrics: FailureMetrics) -> tuple[np.ndarray, np.ndarray, float, float]:
    R = float(metrics.meta.get("R") or 1.0)
    H = float(metrics.meta.get("H") or 1.0)
    return metrics.band["x"].to_numpy() / R, metrics.band["y"].to_numpy() / H, R, H


def _draw_band(ax: Axes, metrics: FailureMetrics, color: str = "k", label: str = "") -> None:
    x, y, R, H = _band_xy(metrics)
    ax.plot(x, y, "o", ms=3, color=color, alpha=0.7, mec="none")
    if metrics.slope is not None and x.size:
        ends_x, ends_y = _fit_line_ends(metrics.band, metrics.slope, metrics.intercept)
        err = metrics.slope_stderr_pct or 0.0
        ax.plot(
            ends_x / R,
            ends_y / H,
            "-",
            color=color,
            lw=1.5,
            label=f"{label}$\\alpha$ = {metrics.alpha_deg:.1f}° (±{err:.1f} %)",
        )
    if metrics.alpha_orthogonal_deg is not None and metrics.band_is_line is False and x.size:
        # Not line-like: the band's principal axis beside the SPEC's line,
        # through the band's centre, as long as the band.
        ends_x, ends_y = _principal_axis_ends(metrics)
        ax.plot(
            ends_x / R,
            ends_y / H,
            ":",
            color=color,
            lw=1.5,
            label=f"{label}not line-like: principal axis {metrics.alpha_orthogonal_deg:.1f}°",
        )
    line, fit = metrics.line_band, metrics.line_fit
    if metrics.line_at not in (None, metrics.band_at) and line is not None and fit is not None:
        # The failure line found later (t90 where the band at t80 is a
        # block), dashed over its own grains' extent; its grains are not drawn.
        ends_x, ends_y = _fit_line_ends(line, fit.slope, fit.intercept)
        ax.plot(
            ends_x / R,
            ends_y / H,
            "--",
            color=color,
            lw=1.5,
            label=f"{label}failure line at $t_{{{metrics.line_at}}}$: {fit.alpha_deg:.1f}°",
        )


def _fit_line_ends(
    grains: pl.DataFrame, slope: float, intercept: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """A fitted line y = slope x + intercept over its grains' x extent: its two
    end points' x and y (m)."""
    gx = grains["x"].to_numpy()
    xs = np.array([gx.min(), gx.max()])
    return xs, slope * xs + (intercept or 0.0)


def _principal_axis_ends(metrics: FailureMetrics) -> tuple[np.ndarray, np.ndarray]:
    """The band's principal axis through its centre, as long as the band: its
    two end points' x and y (m), leaning as the y-on-x line does."""
    assert metrics.alpha_orthogonal_deg is not None
    px, py = metrics.band["x"].to_numpy(), metrics.band["y"].to_numpy()
    th = math.radians(metrics.alpha_orthogonal_deg) * (1.0 if (metrics.slope or 0) >= 0 else -1)
    half = 0.5 * float(np.hypot(np.ptp(px), np.ptp(py)))
    t = np.array([-half, half])
    return px.mean() + t * math.cos(th), py.mean() + t * math.sin(th)


def _band_figure(metrics_list: Sequence[FailureMetrics], extra: float = 0.0) -> tuple[Figure, Axes]:
    """A Figure and axes for (x/R, y/H) on [0, 1.05]^2 where angles are true:
    a unit of y/H is drawn H/R times as long as a unit of x/R (aspect H/R, the
    mean over the runs drawn), else a 55 deg line looks like 75 deg. The
    figure's height follows the axes' (plus ``extra`` inches)."""
    aspects = [_band_xy(m)[3] / _band_xy(m)[2] for m in metrics_list]
    aspect = float(np.mean(aspects)) if aspects else 1.0
    width = 7.0
    fig = _figure(width, min(max(aspect * (width - 0.9) + 1.0 + extra, 2.6), 8.0))
    ax = fig.subplots()
    ax.set_xlim(0, 1.05)
    ax.set_ylim(0, 1.05)
    ax.set_aspect(aspect)
    ax.set_xlabel("$x\\,/\\,R$")
    ax.set_ylabel("$y\\,/\\,H$")
    return fig, ax


def fig_band(metrics: FailureMetrics) -> Figure:
    """Figure 5: the failure band at t80 in (x/R, y/H) with its fitted line and
    alpha, at the aspect H/R where its angle is true."""
    fig, ax = _band_figure([metrics])
    _draw_band(ax, metrics)
    title = f"Failure band at $t_{{80}}$: {metrics.band.height} grains"
    if metrics.t80_T is not None:
        title += f", $t_{{80}}/T$ = {metrics.t80_T:.3f}"
    ax.set_title(f"{title} ({_run_label(metrics.meta)})", fontsize=10)
    if metrics.slope is not None:
        # Upper left: the band runs down from the free face at x = R.
        ax.legend(fontsize=9, loc="upper left")
    else:
        ax.text(0.5, 0.5, metrics.missing.get("fit", "no fit"), ha="center", transform=ax.transAxes)
    return fig


def fig_band_snapshots(
    run: Any, metrics: FailureMetrics, instants: Sequence[str] = ("tm", "t50", "t80")
) -> Figure:
    """Figure 6: snapshots at tm, t50, t80 (``instants``) with only the band's
    grains shaded.

    At each time the band is the grains with dr in [r_th d, r_th d (1 + band)].
    """
    run = analysis.as_run(run)
    names = [n for n in instants if getattr(metrics, n) is not None]
    if not names:
        raise ValueError(f"metrics: {', '.join(instants)} all missing, nothing to draw")
    fig, _ = _band_grain_panels(run, metrics, names)
    return fig


def _band_grain_panels(
    run: RunData, metrics: FailureMetrics, names: Sequence[str]
) -> tuple[Figure, dict[str, Axes]]:
    """One snapshot per instant name, the band's grains at that instant shaded."""
    d = run.meta["d"]
    times = [getattr(metrics, n) for n in names]
    field = analysis.displacement_field(run, times, displacement=metrics.displacement)
    lo, hi = metrics.r_th, metrics.r_th * (1 + metrics.band_width)
    fig, axes, xlim, ylim = _snapshot_axes(field, d, len(times))
    for ax, name, t in zip(axes, names, times, strict=True):
        snap = field.filter(pl.col("t") == t)
        ids = snap["id"].to_numpy()
        x, y = snap["x"].to_numpy() / d, snap["y"].to_numpy() / d
        dr = snap["dr_d"].to_numpy()
        in_band = (dr >= lo) & (dr <= hi)
        colors = np.where(in_band[:, None], [0.15, 0.15, 0.15, 1.0], [1.0, 1.0, 1.0, 1.0])
        _disks(ax, x, y, _radii(run, ids) / d, facecolors=colors, edgecolors="0.6", linewidths=0.2)
        _frame_axes(ax, xlim, ylim)
        ax.set_ylabel("$y\\,/\\,d$")
        ax.set_title(
            f"{INSTANT_LABEL[name]}: $t/T$ = {t / metrics.T:.3f}, {int(in_band.sum())} band grains",
            fontsize=9,
            loc="left",
        )
    axes[-1].set_xlabel("$x\\,/\\,d$")
    fig.suptitle(
        f"Band grains, $\\Delta r_i \\in$ [{lo:g}, {hi:.3g}] d ({_run_label(run.meta)})",
        fontsize=10,
    )
    return fig, dict(zip(names, axes, strict=True))


def is_block_run(metrics: FailureMetrics) -> bool:
    """A failed run whose band at t80 is a block (fitted, not line-like) and
    whose failure line was read later (its band at t90): the run figure 14
    draws. A band at t80 too small to fit is no block, though its line is
    read later too."""
    return (
        metrics.failed
        and metrics.band_is_line is False
        and metrics.line_fit is not None
        and metrics.line_at not in (None, metrics.band_at)
    )


def fig_block_to_line(run: Any, metrics: FailureMetrics) -> Figure:
    """Figure 14: a block at t80 and the failure line a few frames later.

    Two snapshots with the band's grains shaded: at t80 the band, its y-on-x
    line (solid) and principal axis (dotted), which disagree (a block); at the
    failure line's instant (t90) the band on the wedge's base and its line
    (dashed), the angle the line-like summaries read. Coordinates in d, at
    true angles."""
    if not is_block_run(metrics):
        raise ValueError(
            f"metrics: no block read later as a line (band at t{metrics.band_at}, "
            f"failure line at {metrics.line_at and f't{metrics.line_at}'})"
        )
    run = analysis.as_run(run)
    d = run.meta["d"]
    block, line = f"t{metrics.band_at}", f"t{metrics.line_at}"
    fig, axes = _band_grain_panels(run, metrics, (block, line))
    ax = axes[block]
    if metrics.slope is not None and metrics.band.height:
        ends_x, ends_y = _fit_line_ends(metrics.band, metrics.slope, metrics.intercept)
        ax.plot(
            ends_x / d,
            ends_y / d,
            "-",
            color="tab:red",
            lw=1.5,
            label=f"y-on-x line: $\\alpha$ = {metrics.alpha_deg:.1f}°",
        )
    if metrics.alpha_orthogonal_deg is not None and metrics.band.height:
        ends_x, ends_y = _principal_axis_ends(metrics)
        ax.plot(
            ends_x / d,
            ends_y / d,
            ":",
            color="tab:red",
            lw=1.8,
            label=f"principal axis: {metrics.alpha_orthogonal_deg:.1f}° (a block)",
        )
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower left")
    fit, grains = metrics.line_fit, metrics.line_band
    assert fit is not None and grains is not None  # is_block_run
    ends_x, ends_y = _fit_line_ends(grains, fit.slope, fit.intercept)
    axes[line].plot(
        ends_x / d,
        ends_y / d,
        "--",
        color="tab:red",
        lw=1.5,
        label=f"failure line: $\\alpha$ = {fit.alpha_deg:.1f}° (±{fit.slope_stderr_pct:.1f} %)",
    )
    axes[line].legend(fontsize=8, loc="lower left")
    return fig


def fig_band_centre(run: Any, metrics: FailureMetrics, prop: pl.DataFrame | None = None) -> Figure:
    """Figure 7: centre of mass of the grains passed in [tm, t], from tm to t90."""
    table = prop if prop is not None else analysis.propagation(run, metrics)
    d = metrics.d
    fig = _figure(9.0, 3.8)
    ax1, ax2 = fig.subplots(1, 2)
    tr = table.drop_nulls("X_g")
    x, y = tr["X_g"].to_numpy() / d, tr["Y_g"].to_numpy() / d
    t_rel = tr["t_rel_T"].to_numpy()
    sc = ax1.scatter(x, y, c=t_rel, cmap="viridis", s=14)
    ax1.plot(x, y, "-", color="0.6", lw=0.8, zorder=0)
    fig.colorbar(sc, ax=ax1, label="$(t - t_m)\\,/\\,T$")
    ax1.set_xlabel("$X_g\\,/\\,d$")
    ax1.set_ylabel("$Y_g\\,/\\,d$")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.set_title("Centre of mass of the grains passed since $t_m$", fontsize=9)
    ax2.plot(t_rel, tr["dX_g_d"].to_numpy(), "o-", ms=3, label="$X_g - X_g(t_m)$")
    ax2.plot(t_rel, y - y[0] if y.size else y, "s-", ms=3, label="$Y_g - Y_g(t_m)$")
    for row in tr.drop_nulls("z").iter_rows(named=True):
        ax2.axvline(row["t_rel_T"], color="0.7", ls="--", lw=0.8)
        ax2.annotate(
            f"$t_{{{row['z']}}}$",
            (row["t_rel_T"], 0),
            fontsize=8,
            xytext=(2, 2),
            textcoords="offset points",
        )
    ax2.set_xlabel("$(t - t_m)\\,/\\,T$")
    ax2.set_ylabel("displacement of the centre / $d$")
    ax2.legend(fontsize=8)
    fig.suptitle(f"Propagation of the failure ({_run_label(metrics.meta)})", fontsize=10)
    return fig


# ---------------------------------------------------------------------------
# Across Bond numbers (8-13)
# ---------------------------------------------------------------------------


def _by_bond(metrics_list: Sequence[FailureMetrics]) -> dict[float, FailureMetrics]:
    """One run of each Bond number, sorted by B: the first that failed (a
    standing step has no failure to show), else the first."""
    out: dict[float, FailureMetrics] = {}
    for m in metrics_list:
        b = m.meta.get("bond")
        if b is None:
            continue
        kept = out.get(float(b))
        if kept is None or (m.failed and not kept.failed):
            out[float(b)] = m
    return dict(sorted(out.items()))


def _bond_colors(bonds: Sequence[float]) -> list[Any]:
    cmap = matplotlib.colormaps["viridis"]
    n = max(len(bonds) - 1, 1)
    return [cmap(0.85 * i / n) for i in range(len(bonds))]


def fig_rate_by_bond(metrics_list: Sequence[FailureMetrics]) -> Figure:
    """Figure 8: dN_th(t) for several Bond numbers, one run each (the seed in the title)."""
    runs = _by_bond(metrics_list)
    fig = _figure(6.5, 4.2)
    ax = fig.subplots()
    for (bond, m), color in zip(runs.items(), _bond_colors(list(runs)), strict=True):
        _plot_rate(ax, m, color=color, lw=1.1, label=_bond_label(bond))
    ax.set_xlabel(LABEL_T)
    ax.set_ylabel("$\\Delta N_{th}$ (grains per frame)")
    seeds = _seeds_label([m.meta.get("seed") for m in runs.values()])
    ax.set_title(f"Passing rate across Bond numbers (one run each, {seeds})", fontsize=10)
    ax.legend(fontsize=8)
    return fig


def fig_instants_vs_bond(summary: pl.DataFrame) -> Figure:
    """Figure 9: t0, tm, t80 against B; durations t80 - tm and t80 - t0 against B.

    Means over the failed runs with std bars, clipped at 0 (instants and
    durations are >= 0); a point from one run (no std) is drawn open, no bar.
    """
    fig = _figure(9.0, 3.8)
    ax1, ax2 = fig.subplots(1, 2)
    b = summary["bond"].to_numpy()
    panels = (
        (
            ax1,
            LABEL_T,
            "Instants",
            (("t0_T", "$t_0$", "o"), ("tm_T", "$t_m$", "s"), ("t80_T", "$t_{80}$", "^")),
        ),
        (
            ax2,
            "duration / $T$",
            "Durations",
            (("dur_m80_T", "$t_{80} - t_m$", "o"), ("dur_080_T", "$t_{80} - t_0$", "s")),
        ),
    )
    for ax, ylabel, title, series in panels:
        single = False
        for col, label, mk in series:
            single |= _mean_std(
                ax,
                b,
                _np(summary[f"{col}_mean"]),
                _np(summary[f"{col}_std"]),
                lo=0.0,
                marker=mk,
                capsize=3,
                label=label,
            )
        if single:
            _one_run_entry(ax)
        ax.set_xlabel("Bond number $B$")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        _legend_one_run_last(ax, fontsize=8)
    return fig


def _n_runs(n: int) -> str:
    return f"{n} run" if n == 1 else f"{n} runs"


def _np(series: pl.Series, fill: float = math.nan) -> np.ndarray:
    return series.cast(pl.Float64).fill_null(fill).fill_nan(fill).to_numpy()


#: The legend entry of the points that have no bar (a single run, no std).
ONE_RUN = "one run, no bar"


def _mean_std(
    ax: Axes,
    x: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray,
    lo: float | None = None,
    hi: float | None = None,
    **kwargs: Any,
) -> bool:
    """Means with std bars clipped to [lo, hi], the range the quantity lives in
    (alpha in [0, 90] deg: 30.6 +- 38.2 deg is drawn from 0); a point without a
    std (one run) is drawn open, with no bar. Returns whether there was one."""
    x, mean, std = (np.asarray(v, dtype=float) for v in (x, mean, std))
    low = np.maximum(mean - std, -np.inf if lo is None else lo)
    high = np.minimum(mean + std, np.inf if hi is None else hi)
    # NaN where there is no std: errorbar then draws neither bar nor caps.
    yerr = np.vstack([mean - low, high - mean])
    bars = ax.errorbar(x, mean, yerr=yerr, **kwargs)
    single = np.isfinite(mean) & ~np.isfinite(std)
    if single.any():
        line = bars.lines[0]
        ax.plot(
            x[single],
            mean[single],
            ls="none",
            marker=line.get_marker(),
            ms=line.get_markersize(),
            color=line.get_color(),  # its own, not the next of the colour cycle
            mfc="white",
            zorder=line.get_zorder() + 0.1,
        )
    return bool(single.any())


def _one_run_entry(ax: Axes) -> None:
    """A legend entry for the open points of :func:`_mean_std`."""
    ax.plot([], [], "o", ls="none", color="0.3", mfc="white", label=ONE_RUN)


def _legend_one_run_last(ax: Axes, **kwargs: Any) -> None:
    """The legend with the data series first and :data:`ONE_RUN` last (a
    legend lists lines before error bars, which put the entry first)."""
    handles, labels = ax.get_legend_handles_labels()
    order = sorted(range(len(labels)), key=lambda i: labels[i] == ONE_RUN)
    ax.legend([handles[i] for i in order], [labels[i] for i in order], **kwargs)


def fig_propagation_by_bond(prop_by_bond: dict[float, pl.DataFrame]) -> Figure:
    """Figure 10: X_g - X_g(tm) against (t - tm)/T for several Bond numbers.

    :func:`make_all_figures` averages the runs that failed only
    (:func:`analysis.failed_runs`, as the report's tables).

    ``prop_by_bond`` maps B to a :func:`analysis.propagation_ensemble` table (or a
    single-run :func:`analysis.propagation` table).
    """
    fig = _figure(6.5, 4.2)
    ax = fig.subplots()
    bonds = sorted(prop_by_bond)
    for bond, color in zip(bonds, _bond_colors(bonds), strict=True):
        tab = prop_by_bond[bond]
        if "dX_g_d_mean" in tab.columns:
            ax.errorbar(
                tab["t_rel_T"].to_numpy(),
                tab["dX_g_d_mean"].to_numpy(),
                yerr=_np(tab["dX_g_d_std"], 0.0),
                color=color,
                marker="o",
                ms=3,
                capsize=2,
                label=f"{_bond_label(bond)} ({_n_runs(int(tab['n_runs'].max()))})",
            )
        else:
            ax.plot(
                tab["t_rel_T"].to_numpy(),
                tab["dX_g_d"].to_numpy(),
                "o-",
                color=color,
                ms=3,
                label=_bond_label(bond),
            )
    ax.axhline(0.0, color="0.7", lw=0.8)
    ax.set_xlabel("$(t - t_m)\\,/\\,T$")
    ax.set_ylabel("$(X_g - X_g(t_m))\\,/\\,d$")
    ax.set_title("Propagation of the failure", fontsize=10)
    ax.legend(fontsize=8)
    return fig


def fig_bands_by_bond(metrics_list: Sequence[FailureMetrics]) -> Figure:
    """Figure 11: failure bands at t80 and fitted lines for several Bond numbers,
    one run each (the seed in the title), at the aspect H/R where angles are true."""
    runs = _by_bond(metrics_list)
    fig, ax = _band_figure(list(runs.values()))
    for (bond, m), color in zip(runs.items(), _bond_colors(list(runs)), strict=True):
        _draw_band(ax, m, color=color, label=f"{_bond_label(bond)}: ")
    seeds = _seeds_label([m.meta.get("seed") for m in runs.values()])
    ax.set_title(
        f"Failure bands at $t_{{80}}$ across Bond numbers (one run each, {seeds})", fontsize=10
    )
    ax.legend(fontsize=8, loc="lower left")
    return fig


def fig_alpha_vs_bond(summary: pl.DataFrame) -> Figure:
    """Figure 12: alpha against B with standard-deviation bars.

    The bars are clipped to [0, 90] deg, where alpha = atan|a| lies (so they
    can be asymmetric); a point from one run (no std) is drawn open, no bar.
    """
    fig = _figure(6.0, 4.0)
    ax = fig.subplots()
    single = _mean_std(
        ax,
        summary["bond"].to_numpy(),
        _np(summary["alpha_deg_mean"]),
        _np(summary["alpha_deg_std"]),
        lo=0.0,
        hi=90.0,
        marker="o",
        color="k",
        capsize=3,
        label="measured (mean $\\pm$ std, within [0, 90]°)",
    )
    n_line = summary["n_line"] if "n_line" in summary.columns else None
    late = summary["n_line_late"] if "n_line_late" in summary.columns else None
    if (
        n_line is not None
        and n_line.sum() > 0
        and ((n_line != summary["n_alpha"]).any() or (late is not None and late.sum() > 0))
    ):
        # Beside the SPEC's mean, the failure lines where some run's differs
        # from its band at t80 (docs/analysis.md), shifted a little in B so
        # that the bars stay apart.
        shift = 0.01 * max(float(summary["bond"].max()), 1.0)
        single |= _mean_std(
            ax,
            summary["bond"].to_numpy() + shift,
            _np(summary["alpha_line_deg_mean"]),
            _np(summary["alpha_line_deg_std"]),
            lo=0.0,
            hi=90.0,
            marker="s",
            color="tab:green",
            capsize=3,
            label="line-like bands (t80, else t90)",
        )
    if single:
        _one_run_entry(ax)
    ax.set_xlabel("Bond number $B$")
    ax.set_ylabel("failure angle $\\alpha$ (°)")
    ax.set_title("Failure angle across cohesion", fontsize=10)
    _legend_one_run_last(ax, fontsize=8)
    return fig


def _alpha_by_bond(runs: pl.DataFrame) -> pl.DataFrame:
    """Per Bond number (sorted), the mean and std of the runs' measured alpha."""
    alpha = pl.col("alpha_deg")
    return (
        runs.select("bond", "alpha_deg")
        .drop_nulls()
        .group_by("bond")
        .agg(alpha.mean().alias("mean"), alpha.std().alias("std"))
        .sort("bond")
    )


def _n_text(fit: model.NFit | model.WeakeningFrictionFit) -> str:
    """n and its error, or, where the fit put n at its bound (the report's
    test), that: its error there means nothing."""
    if fit.at_bound:
        return f"n at its bound {model.N_MAX:g}: $\\alpha$ does not rise with B"
    return f"n = {value_pm(fit.n, fit.n_stderr)}"


def fig_model(table: pl.DataFrame, H_over_d: float, bootstrap: int = 0, fits: Any = None) -> Figure:
    """Figure 13: measured alpha(B) beside the wedge model.

    ``table`` is a metrics table (one row per run, columns bond, alpha_deg).
    Drawn: the small-B expansion and the full root at constant mu (mu from the
    B = 0 runs, n fitted to each), the full root with mu = mu_0 - a B (mu_0,
    a, n fitted), and the critical plane alpha = 45 deg + phi/2 over the
    cohesive Bond numbers (:func:`model.fit_critical_plane`); fitted values
    and standard errors in the legend (below the axes, where it hides no
    point; an n at its bound said so, without an error). The bars are
    clipped to [0, 90] deg; a Bond number with one run is an open point
    without a bar. A fit that cannot be made (too few Bond numbers below its
    B_c, say) is left out and the legend says why; the figure is skipped only
    when none can.
    ``bootstrap`` > 0 (the seeds' column needed) shades where 95 % of the full
    root's curves fall over that many resamples of the deposits
    (:func:`granstep.report.bootstrap_fits`); a resample past its B_c (no
    root: the step stands) counts as above every angle, so the band then
    reaches 90 deg. ``fits``: the report's fits of this table and height, if
    already made (then drawn as they are; ``bootstrap`` is theirs).
    """
    # The report's fits (one place fits the model; the figure draws them).
    from granstep.report import fit_models

    if fits is None:
        fits = fit_models(table, H_over_d, bootstrap=bootstrap)
    if fits.constant is None:
        raise ValueError(fits.errors["mu"])
    summary = _alpha_by_bond(analysis.failed_runs(table))
    b = summary["bond"].to_numpy()
    a_mean = summary["mean"].to_numpy()
    a_std = _np(summary["std"])
    mu = fits.constant.mu
    bb = np.linspace(0.0, float(b.max()) * 1.1, 200)

    def constant_mu(fit: model.NFit | None, key: str, mu: float = mu) -> tuple[np.ndarray, str]:
        if fit is None:
            raise ValueError(fits.errors[key])
        angle = model.failure_angle_small_bond if fit.model == "small_bond" else model.failure_angle
        return angle(bb, mu, fit.n, H_over_d), f"$\\mu$ = {mu:.3f}, {_n_text(fit)}"

    def weakening() -> tuple[np.ndarray, str]:
        weak = fits.weakening
        if weak is None:
            raise ValueError(fits.errors["weakening"])
        label = (
            f"$\\mu_0$ = {value_pm(weak.mu0, weak.mu0_stderr)},\n"
            f"a = {value_pm(weak.a, weak.a_stderr)}, {_n_text(weak)}"
        )
        if weak.bonds_excluded:
            label += "\n(excluded B: " + ", ".join(f"{k:g}" for k in weak.bonds_excluded) + ")"
        return model.failure_angle(bb, weak.mu0 - weak.a * bb, weak.n, H_over_d), label

    curves: list[tuple[str, str, str, Callable[[], tuple[np.ndarray, str]]]] = [
        ("small-B", "--", "tab:blue", lambda: constant_mu(fits.n_small, "n_small")),
        ("full root", "-", "tab:blue", lambda: constant_mu(fits.n_full, "n_full")),
        ("full root, $\\mu = \\mu_0 - a B$", "-", "tab:red", weakening),
    ]
    if fits.n_full_line is not None:
        curves.append(
            (
                "full root on the line-like bands",
                "-.",
                "tab:green",
                lambda: constant_mu(fits.n_full_line, "n_full_line", fits.constant_line.mu),
            )
        )
    fig = _figure(6.5, 6.2)  # the legend below the axes
    ax = fig.subplots()
    single = _mean_std(
        ax, b, a_mean, a_std, lo=0.0, hi=90.0, fmt="o", color="k", capsize=3, label="measured"
    )
    per = _alpha_by_bond(analysis.line_like_runs(table))
    if fits.n_full_line is not None and per.height:
        # The points the line-like fit is made on, a little to the right.
        single |= _mean_std(
            ax,
            per["bond"].to_numpy() + 0.01 * max(float(b.max()), 1.0),
            per["mean"].to_numpy(),
            _np(per["std"]),
            lo=0.0,
            hi=90.0,
            fmt="s",
            color="tab:green",
            capsize=3,
            label="measured, line-like bands",
        )
    if single:
        _one_run_entry(ax)
    drawn = 0
    for name, style, colour, fit in curves:
        try:
            y, values = fit()
        except ValueError as e:
            # Not fitted: said in the legend (an invisible handle), not drawn.
            ax.plot([], [], style, color=colour, alpha=0.4, label=f"{name}: not fitted ({e})")
            continue
        ax.plot(bb, y, style, color=colour, label=f"{name}, {values}")
        drawn += 1
    if drawn == 0:
        raise ValueError("bond: no wedge-model fit could be made")
    cp = fits.critical_plane
    if cp is not None:
        # One angle over the cohesive Bond numbers it was read on.
        span = np.array([min(cp.bonds_used), float(bb.max())])
        ax.plot(
            span,
            np.full(2, cp.alpha_deg),
            ":",
            color="tab:purple",
            lw=1.8,
            label=(
                "critical plane $\\alpha$ = 45° + $\\varphi$/2 (failure lines, B > 0): "
                f"$\\varphi$ = {value_pm(cp.phi_deg, cp.phi_stderr)}°, "
                f"$\\mu$ = {value_pm(cp.mu, cp.mu_stderr)}"
            ),
        )
    boot = fits.bootstrap
    if boot is not None and boot.samples:
        with np.errstate(invalid="ignore"):
            ys = np.array([model.failure_angle(bb, m, n, H_over_d) for m, n in boot.samples])
        # Past its B_c a resample predicts no failure: above any angle (the
        # band then reaches 90 deg, instead of jumping down to the resamples
        # that still have a root).
        ys = np.where(np.isnan(ys), np.inf, ys)
        with np.errstate(invalid="ignore"):  # inf - inf between two rootless resamples
            low, high = np.percentile(ys, [2.5, 97.5], axis=0)
        high = np.where(np.isnan(high), np.inf, high)
        shown = np.isfinite(low)
        ax.fill_between(
            bb,
            np.where(shown, low, np.nan),
            np.minimum(high, 90.0),
            where=shown,
            color="tab:blue",
            alpha=0.12,
            linewidth=0,
            label=f"full root, 95 % of {len(boot.samples)} resamples of the deposits",
        )
    ax.set_xlabel("Bond number $B$")
    ax.set_ylabel("failure angle $\\alpha$ (°)")
    ax.set_title(f"Mohr–Coulomb wedge model, $H$ = {H_over_d:.1f} d", fontsize=10)
    # Below the axes: inside, wherever it went, it could hide measured points.
    # The measured points first, then the model.
    handles, labels = ax.get_legend_handles_labels()
    first = {"measured": 0, "measured, line-like bands": 1, ONE_RUN: 2}
    order = sorted(range(len(labels)), key=lambda i: first.get(labels[i], 3))
    ax.legend(
        [handles[i] for i in order],
        [labels[i] for i in order],
        fontsize=7.5,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.12),
    )
    return fig


FIGURES: dict[str, Callable[..., Figure]] = {
    "fig01_snapshots": fig_snapshots,
    "fig02_threshold_counts": fig_threshold_counts,
    "fig03_rate": fig_rate,
    "fig04_rate_and_speed": fig_rate_and_speed,
    "fig05_band": fig_band,
    "fig06_band_snapshots": fig_band_snapshots,
    "fig07_band_centre": fig_band_centre,
    "fig08_rate_by_bond": fig_rate_by_bond,
    "fig09_instants_vs_bond": fig_instants_vs_bond,
    "fig10_propagation_by_bond": fig_propagation_by_bond,
    "fig11_bands_by_bond": fig_bands_by_bond,
    "fig12_alpha_vs_bond": fig_alpha_vs_bond,
    "fig13_model": fig_model,
    "fig14_block_to_line": fig_block_to_line,
}


# ---------------------------------------------------------------------------
# Saving
# ---------------------------------------------------------------------------


def save_figure(
    fig: Figure,
    out_dir: str | os.PathLike[str],
    name: str,
    formats: Sequence[str] = ("png", "pdf"),
    dpi: int = 150,
) -> list[Path]:
    """Write ``fig`` as ``out_dir/name.<fmt>`` for each format, each atomically
    (temporary file in the same directory, then os.replace). Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        target = out / f"{name}.{fmt}"
        written.append(
            write_atomic(
                target,
                # tight: no empty margin where an equal-aspect axes is narrower
                # than its room
                lambda tmp, fmt=fmt: fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight"),
                suffix=f".{fmt}.tmp",
            )
        )
    return written


def _sort_key(value: Any) -> float:
    return math.inf if value is None else float(value)


def make_all_figures(
    sweep_inputs: Sequence[Any],
    out_dir: str | os.PathLike[str],
    metrics: pl.DataFrame | None = None,
    r_th: float = 0.2,
    H_over_d: float | None = None,
    formats: Sequence[str] = ("png", "pdf"),
    dpi: int = 150,
    band: float = 0.10,
    jobs: int | None = None,
    fits: Any = None,
) -> list[Path]:
    """Draw every figure the inputs allow; return the list of written files.

    # Arguments
    * ``sweep_inputs``: the runs, each a run object (``.frames`` LazyFrame or
      DataFrame, ``.meta`` dict with d, T and preferably H, R, bond, seed, run;
      optional ``.grains`` with id, radius, fixed) or a ``(meta, frames)`` pair
      (then radii are taken as d/2 unless ``meta["grains"]`` holds the table).
      Each run is analysed (:func:`analysis.failure`, then
      :func:`analysis.propagation`) and only the reduced results are kept.
    * ``metrics``: the metrics table (:func:`analysis.metrics_table`) if already
      computed; otherwise it is built from the runs. Figures 9, 12, 13 use it.
    * ``r_th``: threshold (in d) for the single-run analysis; ``band``: the
      relative width of the failure band (a sweep's own ``band``).
    * ``H_over_d``: step height in d for the model (figure 13); default: the
      mean of ``meta["H"] / meta["d"]`` over the runs.
    * ``formats``, ``dpi``: passed to :func:`save_figure`.
    * ``fits``: the :class:`granstep.report.Fits` of ``metrics`` and
      ``H_over_d`` if already made (the report's, bootstrap included), for
      figure 13; otherwise fitted here.
    * ``jobs``: threads analysing the runs (default: the cores, at most the
      runs). polars and numpy release the GIL in their kernels, so threads
      share the work without copying the runs (77 reference runs on 2 cores:
      17.3 s on one thread, 12.9 s on two); the results are the same and in
      the same order for any count.

    # What is drawn
    Figures 1, 3-7 from the first run of the smallest Bond number; figure 2
    from all runs at that Bond number; figures 8, 10, 11 when at least two Bond
    numbers are present (10 averages the failed runs only, as the report's
    tables do); 9 and 12 with any metrics; 13 when B = 0 runs and at
    least three Bond numbers with a measured alpha exist; 14 from the first
    run (smallest Bond number, then seed) whose band at t80 is a block and
    whose failure line was read at t90, when there is one. A figure whose data
    are missing (e.g. no t80) is skipped, with the reason logged.
    """
    runs = [analysis.as_run(r) for r in sweep_inputs]
    if not runs:
        raise ValueError("sweep_inputs: no run given")
    if jobs is not None and not is_integer(jobs, minimum=1):
        raise ValueError(f"jobs: a positive integer or None, got {jobs!r}")
    n_jobs = min(jobs or os.cpu_count() or 1, len(runs))

    def analyse(run: RunData) -> tuple[FailureMetrics, pl.DataFrame | None]:
        m = analysis.failure(run, r_th=r_th, band=band)
        return m, (analysis.propagation(run, m) if m.meta.get("bond") is not None else None)

    if n_jobs > 1:
        with ThreadPoolExecutor(n_jobs, thread_name_prefix="granstep-figures") as pool:
            analysed = list(pool.map(analyse, runs))
    else:
        analysed = [analyse(run) for run in runs]
    results: list[FailureMetrics] = [m for m, _ in analysed]
    rows = pl.DataFrame([m.as_row() for m in results], infer_schema_length=None)
    # Figure 10 averages the runs the report's tables average, the failed ones
    # (a standing run has a t_m and a t_90 too, but no failure to follow),
    # picked by the tables' own rule; these rows are the sweep's, made by the
    # same analysis.failure call with the same r_th and band.
    failed = set(analysis.failed_runs(rows.with_row_index("i"))["i"].to_list())
    props: dict[float, list[pl.DataFrame]] = {}
    for i, (m, prop) in enumerate(analysed):
        if prop is not None and i in failed:
            props.setdefault(float(m.meta["bond"]), []).append(prop)
    table = analysis.in_run_order(metrics if metrics is not None else rows)
    summary = analysis.bond_summary(table) if "bond" in table.columns else None
    bonds = (
        sorted({float(b) for b in table["bond"].drop_nulls().to_list()})
        if "bond" in table.columns
        else []
    )
    if H_over_d is None:
        ratios = [r.meta["H"] / r.meta["d"] for r in runs if r.meta.get("H")]
        H_over_d = float(np.mean(ratios)) if ratios else 45.0
    ref_bond = min(
        (m.meta.get("bond") for m in results if m.meta.get("bond") is not None), default=None
    )
    ref_idx = next((i for i, m in enumerate(results) if m.meta.get("bond") == ref_bond), 0)
    ref_run, ref = runs[ref_idx], results[ref_idx]
    same_bond = [r for r, m in zip(runs, results, strict=True) if m.meta.get("bond") == ref_bond]

    plans: list[tuple[str, Callable[[], Figure]]] = [
        ("fig01_snapshots", lambda: fig_snapshots(ref_run, ref, r_th=r_th)),
        ("fig02_threshold_counts", lambda: fig_threshold_counts(same_bond)),
        ("fig03_rate", lambda: fig_rate(ref)),
        ("fig04_rate_and_speed", lambda: fig_rate_and_speed(ref)),
    ]
    if ref.t80 is not None:
        plans += [
            ("fig05_band", lambda: fig_band(ref)),
            ("fig06_band_snapshots", lambda: fig_band_snapshots(ref_run, ref)),
        ]
    if ref.tm is not None and ref.t90 is not None:
        plans.append(("fig07_band_centre", lambda: fig_band_centre(ref_run, ref)))
    # Figure 14: the first block among the runs (smallest Bond number, then
    # seed), where a failure line was read after t80.
    blocks = sorted(
        (i for i, m in enumerate(results) if is_block_run(m)),
        key=lambda i: (
            _sort_key(results[i].meta.get("bond")),
            _sort_key(results[i].meta.get("seed")),
        ),
    )
    if blocks:
        block_run, block = runs[blocks[0]], results[blocks[0]]
        plans.append(("fig14_block_to_line", lambda: fig_block_to_line(block_run, block)))
    if len(bonds) >= 2:
        ens = {b: analysis.propagation_ensemble(p) for b, p in props.items()}
        ens = {b: e for b, e in ens.items() if e.height > 0}
        plans += [
            ("fig08_rate_by_bond", lambda: fig_rate_by_bond(results)),
            ("fig11_bands_by_bond", lambda: fig_bands_by_bond(results)),
        ]
        if ens:
            plans.append(("fig10_propagation_by_bond", lambda: fig_propagation_by_bond(ens)))
    if summary is not None:
        plans += [
            ("fig09_instants_vs_bond", lambda: fig_instants_vs_bond(summary)),
            ("fig12_alpha_vs_bond", lambda: fig_alpha_vs_bond(summary)),
        ]
        measured = analysis.failed_runs(table).select("bond", "alpha_deg").drop_nulls()
        if (measured["bond"] == 0).any() and measured["bond"].n_unique() >= 3:
            from granstep.report import BOOTSTRAP_RESAMPLES

            plans.append(
                (
                    "fig13_model",
                    lambda: fig_model(table, H_over_d, bootstrap=BOOTSTRAP_RESAMPLES, fits=fits),
                )
            )
    written: list[Path] = []
    for name, draw in sorted(plans):
        try:
            fig = draw()
        except ValueError as err:
            log.warning("skipping %s: %s", name, err)
            continue
        written += save_figure(fig, out_dir, name, formats, dpi=dpi)
    return written
