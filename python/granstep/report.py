"""The one-command reproduction: sweep, analysis, model fits, figures, report.

:func:`reproduce` runs a :class:`granstep.sweep.Sweep` (the reference study
``Sweep.reference()`` or the reduced ``Sweep.quick()``) with
:func:`granstep.sweep.run_sweep`, then, on the complete collapses:

1. the failure analysis (per run :func:`granstep.analysis.failure`, done by the
   sweep's workers and gathered in ``metrics.parquet``) and the per-Bond summary
   (:func:`granstep.analysis.bond_summary`);
2. the wedge-model fits (:mod:`granstep.model`): mu from the B = 0 runs, n at
   that constant mu (full root and small-B expansion), mu_0, a and n with
   mu = mu_0 - a B, and B_c;
3. every figure :func:`granstep.figures.make_all_figures` can draw, into
   ``DIR/figures/`` (PNG and PDF);
4. ``DIR/report.md`` and a self-contained ``DIR/report.html`` (figures inline).

The quick and the full study share this code path; only the sweep differs.
"""

from __future__ import annotations

import base64
import contextlib
import html
import logging
import math
import os
import platform
import re
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from granstep import analysis, model
from granstep._format import value_pm
from granstep._run_files import read_parquet
from granstep._validate import is_integer
from granstep.atomic import remove_stale_temps
from granstep.sweep import (
    CATALOG_FILE,
    METRICS_FILE,
    SWEEP_FILE,
    Sweep,
    complete_collapses,
    exclusive,
    run_sweep,
    write_text_atomic,
)

__all__ = ["CAPTIONS", "Fits", "reproduce", "fit_models", "write_report"]

PathLike = str | os.PathLike[str]
FIGURE_DIR = "figures"

CAPTIONS: dict[str, str] = {
    "fig01_snapshots": "Snapshots of the step at several t/T, grains shaded by their "
    "cumulative displacement between r_th (white) and 1.4 r_th (black).",
    "fig02_threshold_counts": "Threshold count N_th(t) for r_th = 0.05, 0.20, 0.50 d: "
    "ensemble mean with standard-deviation bars.",
    "fig03_rate": "Rate ΔN_th(t) with the instants t_0, t_m, t_50, t_80, t_90 marked.",
    "fig04_rate_and_speed": "ΔN_th / N_m beside the mean grain speed V / sqrt(g d).",
    "fig05_band": "The failure band at t_80 in (x/R, y/H) at true angles, its fitted line "
    "and angle alpha (dotted: the band's principal axis, where the band is not line-like; "
    "dashed: the failure line found at t_90 then).",
    "fig06_band_snapshots": "Snapshots at t_m, t_50 and t_80 with only the band's grains shaded.",
    "fig07_band_centre": "Centre of mass of the grains passing the threshold, from t_m to t_90.",
    "fig08_rate_by_bond": "ΔN_th(t) for several Bond numbers, one run each.",
    "fig09_instants_vs_bond": "t_0, t_m, t_80 against B, and the durations t_80 − t_m, "
    "t_80 − t_0 (ensemble mean ± std).",
    "fig10_propagation_by_bond": "X_g − X_g(t_m) against (t − t_m)/T for several Bond numbers.",
    "fig11_bands_by_bond": "Failure bands and fitted lines for several Bond numbers, at true "
    "angles (dotted: principal axes of bands that are not line-like; dashed: their failure "
    "lines at t_90).",
    "fig12_alpha_vs_bond": "Failure angle alpha against B: mean ± std over the failed runs, "
    "and over the line-like bands (t_80, else t_90); bars clipped to [0, 90]°, open points "
    "from one run.",
    "fig13_model": "The wedge model beside the measured alpha(B): small-B expansion and full "
    "root at constant mu, full root with mu = mu_0 − a B, the full root fitted on the "
    "line-like bands, and the critical plane alpha = 45° + phi/2 read on the failure lines "
    "at B > 0 (dotted); bars clipped to [0, 90]°, open points from one run.",
    "fig14_block_to_line": "A block and its failure line (the first run, by Bond number then "
    "seed, whose band at t_80 is a block): the band's grains at t_80 with its y-on-x line "
    "and principal axis, which disagree, and at t_90 on the wedge's base with the failure "
    "line the line-like summaries read.",
}


# ---------------------------------------------------------------------------
# Model fits
# ---------------------------------------------------------------------------


@dataclass
class Fits:
    """The wedge-model fits of a metrics table; a fit that could not be made is None
    with its reason in ``errors``."""

    H_over_d: float
    constant: model.ConstantFrictionFit | None = None
    n_full: model.NFit | None = None
    n_small: model.NFit | None = None
    weakening: model.WeakeningFrictionFit | None = None
    critical_bond: float | None = None
    critical_bond_stderr: float | None = None
    #: The full root at constant mu fitted to the per-Bond medians instead
    #: (robust where single runs flip between failure surfaces), and its B_c.
    n_full_median: model.NFit | None = None
    critical_bond_median: float | None = None
    critical_bond_median_stderr: float | None = None
    #: The full root at constant mu fitted to the per-Bond means of the
    #: line-like bands alone (:func:`analysis.line_like_runs`), and its B_c;
    #: None when every band is line-like (it would be ``n_full``).
    n_full_line: model.NFit | None = None
    critical_bond_line: float | None = None
    critical_bond_line_stderr: float | None = None
    #: mu from the line-like bands at B = 0 (the line-like fit's mu: a block
    #: at B = 0 misreads alpha there too), and their bootstrap.
    constant_line: model.ConstantFrictionFit | None = None
    bootstrap_line: Bootstrap | None = None
    #: mu = mu_0 - a B fitted to the line-like bands' means (None as
    #: ``n_full_line``).
    weakening_line: model.WeakeningFrictionFit | None = None
    #: The failure lines of the cohesive runs read as the critical plane,
    #: alpha = 45 deg + phi/2 at every B > 0 (:func:`model.fit_critical_plane`).
    critical_plane: model.CriticalPlaneFit | None = None
    #: mu, n (full root, constant mu) and B_c refitted on deposits drawn
    #: with replacement (:func:`bootstrap_fits`); None unless asked for.
    bootstrap: Bootstrap | None = None
    errors: dict[str, str] = field(default_factory=dict)


#: Resamples of the deposits in the report's bootstrap (a few seconds).
BOOTSTRAP_RESAMPLES = 1000


@dataclass(frozen=True)
class Interval:
    """A bootstrap distribution's median and central 95 % interval."""

    median: float
    low: float
    high: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Interval | None:
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return None
        low, median, high = np.percentile(v, [2.5, 50.0, 97.5])
        return cls(float(median), float(low), float(high))


@dataclass(frozen=True)
class Bootstrap:
    """The fits of mu, n and B_c again on resampled deposits.

    Each resample draws as many deposits (seeds) as the study has, with
    replacement, keeps all their runs and refits exactly as
    :func:`fit_models` does (mu from its B = 0 runs, n at that mu on its
    per-Bond means weighted by their std). The runs of one deposit are
    correlated (the same grains at every Bond number), so the deposit is
    the unit drawn. Where single runs flip between failure surfaces, this
    spread is the honest one: the asymptotic errors of one fit assume
    Gaussian scatter about the model.
    """

    resamples: int
    seeds: int
    mu: Interval | None
    n_full: Interval | None
    critical_bond: Interval | None
    #: Resamples whose n ended at its bound (alpha not rising with B), and
    #: those that could not be fitted at all.
    n_at_bound: int
    not_fitted: int
    #: (mu, n) of each fitted resample, in drawing order (figure 13's band).
    samples: tuple[tuple[float, float], ...] = ()
    #: phi of the critical plane (:func:`model.fit_critical_plane`) over the
    #: resamples where it could be read.
    phi: Interval | None = None


def _per_bond_alpha(
    table: pl.DataFrame, median: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Bond numbers, alpha's mean and std, or (``median``) its median and robust
    spread 1.4826 x the median absolute deviation; the spread is None unless it
    is finite and > 0 at every Bond number."""
    runs = table.select("bond", "alpha_deg").drop_nulls()
    if median:
        med = pl.col("alpha_deg").median()
        centre, spread = med, 1.4826 * (pl.col("alpha_deg") - med).abs().median()
    else:
        centre, spread = pl.col("alpha_deg").mean(), pl.col("alpha_deg").std()
    summary = runs.group_by("bond").agg(centre.alias("centre"), spread.alias("spread")).sort("bond")
    b = summary["bond"].to_numpy()
    a = summary["centre"].to_numpy()
    s = summary["spread"].fill_null(math.nan).to_numpy()
    return b, a, (s if np.all(np.isfinite(s) & (s > 0)) else None)


def fit_models(table: pl.DataFrame, H_over_d: float, bootstrap: int = 0) -> Fits:
    """The fits of figure 13 on a metrics table (one row per run; bond, alpha_deg).

    mu from the B = 0 runs (:func:`model.fit_constant_friction`); n at that mu,
    full root and small-B expansion, on the per-Bond means weighted by their std
    (:func:`model.fit_n_constant_friction`); mu_0, a, n (:func:`model.fit_weakening_friction`);
    B_c = :func:`model.critical_bond` (mu, n of the full root), its error propagated
    from those of mu and n (taken independent). The full root and its B_c again on
    the per-Bond medians, weighted by 1.4826 x their median absolute deviation
    (``n_full_median``): where they disagree with the means', single runs that
    flipped between failure surfaces decide the fit. ``bootstrap`` > 0 adds
    :func:`bootstrap_fits` with that many resamples.
    """
    if not is_integer(bootstrap, 0):
        raise ValueError(f"bootstrap must be an integer >= 0 (resamples), got {bootstrap!r}")
    fits = Fits(H_over_d=H_over_d)
    table = analysis.failed_runs(table)
    # Each run's failure line, read once for the line-like fits, the
    # critical plane and their bootstrap.
    lines = analysis.line_like_runs(table)
    runs = table.select("bond", "alpha_deg").drop_nulls()
    b, a, s = _per_bond_alpha(table)
    try:
        fits.constant = model.fit_constant_friction(
            runs["alpha_deg"].to_numpy(), runs["bond"].to_numpy()
        )
    except ValueError as e:
        fits.errors["mu"] = str(e)
    if fits.constant is not None:
        mu = fits.constant.mu
        for key, kind in (("n_full", "full"), ("n_small", "small_bond")):
            try:
                setattr(fits, key, model.fit_n_constant_friction(b, a, mu, s, H_over_d, model=kind))
            except ValueError as e:
                fits.errors[key] = str(e)
        bm, am, sm = _per_bond_alpha(table, median=True)
        try:
            fits.n_full_median = model.fit_n_constant_friction(
                bm, am, mu, sm, H_over_d, model="full"
            )
        except ValueError as e:
            fits.errors["n_full_median"] = str(e)
        # Only where some run's failure line is not its band at t80: else
        # it is the fit above.
        line_runs = lines.select("bond", "alpha_deg").drop_nulls()
        if line_runs.height and analysis.line_reading_differs(table):
            bl, al, sl = _per_bond_alpha(lines)
            try:
                fits.weakening_line = model.fit_weakening_friction(bl, al, sl, H_over_d=H_over_d)
            except ValueError as e:
                fits.errors["weakening_line"] = str(e)
            try:
                fits.constant_line = model.fit_constant_friction(
                    line_runs["alpha_deg"].to_numpy(), line_runs["bond"].to_numpy()
                )
                fits.n_full_line = model.fit_n_constant_friction(
                    bl, al, fits.constant_line.mu, sl, H_over_d, model="full"
                )
            except ValueError as e:
                fits.errors["n_full_line"] = str(e)
    try:
        fits.weakening = model.fit_weakening_friction(b, a, s, H_over_d=H_over_d)
    except ValueError as e:
        fits.errors["weakening"] = str(e)
    if fits.constant is not None and fits.n_full is not None:
        fits.critical_bond, fits.critical_bond_stderr = _critical_bond_with_error(
            fits.constant.mu, fits.constant.mu_stderr, fits.n_full.n, fits.n_full.n_stderr, H_over_d
        )
    if fits.constant is not None and fits.n_full_median is not None:
        f = fits.n_full_median
        fits.critical_bond_median, fits.critical_bond_median_stderr = _critical_bond_with_error(
            fits.constant.mu, fits.constant.mu_stderr, f.n, f.n_stderr, H_over_d
        )
    if fits.constant_line is not None and fits.n_full_line is not None:
        f, c = fits.n_full_line, fits.constant_line
        fits.critical_bond_line, fits.critical_bond_line_stderr = _critical_bond_with_error(
            c.mu, c.mu_stderr, f.n, f.n_stderr, H_over_d
        )
    seeds = "seed" in lines.columns
    line_runs = lines.select("bond", "alpha_deg", *(["seed"] if seeds else [])).drop_nulls()
    try:
        fits.critical_plane = model.fit_critical_plane(
            line_runs["alpha_deg"].to_numpy(),
            line_runs["bond"].to_numpy(),
            line_runs["seed"].to_numpy() if seeds else None,
        )
    except ValueError as e:
        fits.errors["critical_plane"] = str(e)
    if bootstrap > 0:
        fits.bootstrap = bootstrap_fits(table, H_over_d, bootstrap)
        if fits.n_full_line is not None:
            fits.bootstrap_line = bootstrap_fits(lines, H_over_d, bootstrap)
    return fits


def bootstrap_fits(
    table: pl.DataFrame, H_over_d: float, resamples: int = BOOTSTRAP_RESAMPLES, rng_seed: int = 0
) -> Bootstrap | None:
    """mu, n (full root at constant mu) and B_c on ``resamples`` resamples of
    the deposits (see :class:`Bootstrap`); None without a ``seed`` column or
    with fewer than two seeds. The same table and ``rng_seed`` give the same
    result."""
    if not is_integer(resamples, 1):
        raise ValueError(f"resamples must be an integer >= 1, got {resamples!r}")
    if "seed" not in table.columns:
        return None
    runs = analysis.failed_runs(table).select("seed", "bond", "alpha_deg").drop_nulls()
    seeds = sorted(set(runs["seed"].to_list()))
    if len(seeds) < 2:
        return None
    by_seed = {
        k: (g["bond"].to_numpy(), g["alpha_deg"].to_numpy())
        for k, g in ((k, runs.filter(pl.col("seed") == k)) for k in seeds)
    }
    rng = np.random.default_rng(rng_seed)
    mus, ns, bcs, phis = [], [], [], []
    at_bound = not_fitted = 0
    for _ in range(resamples):
        drawn = rng.integers(0, len(seeds), len(seeds))
        b = np.concatenate([by_seed[seeds[i]][0] for i in drawn])
        a = np.concatenate([by_seed[seeds[i]][1] for i in drawn])
        # The critical plane needs no B = 0 run: read apart from the rest.
        with contextlib.suppress(ValueError):
            phis.append(model.fit_critical_plane(a, b).phi_deg)
        try:
            mu = model.fit_constant_friction(a, b).mu
            # _per_bond_alpha's means and weights, in numpy (1000 times).
            bonds = np.unique(b)
            groups = [a[b == x] for x in bonds]
            mean = np.array([g.mean() for g in groups])
            std = np.array([g.std(ddof=1) if g.size > 1 else math.nan for g in groups])
            weights = std if np.all(np.isfinite(std) & (std > 0)) else None
            fit = model.fit_n_constant_friction(bonds, mean, mu, weights, H_over_d, model="full")
        except ValueError:
            not_fitted += 1
            continue
        mus.append(float(mu))
        ns.append(float(fit.n))
        at_bound += int(fit.at_bound)
        bcs.append(float(model.critical_bond(mu, fit.n, H_over_d)))
    return Bootstrap(
        resamples=resamples,
        seeds=len(seeds),
        mu=Interval.of(mus),
        n_full=Interval.of(ns),
        critical_bond=Interval.of(bcs),
        n_at_bound=at_bound,
        not_fitted=not_fitted,
        samples=tuple(zip(mus, ns, strict=True)),
        phi=Interval.of(phis),
    )


def _critical_bond_with_error(
    mu: float, mu_err: float, n: float, n_err: float, H_over_d: float
) -> tuple[float, float]:
    bc = float(model.critical_bond(mu, n, H_over_d))
    dmu = 1e-6 * max(abs(mu), 1.0)
    d_mu = (
        float(model.critical_bond(mu + dmu, n, H_over_d))
        - float(model.critical_bond(mu - dmu, n, H_over_d))
    ) / (2 * dmu)
    d_n = bc / n  # B_c is proportional to n
    var = (d_mu * mu_err) ** 2 + (d_n * n_err) ** 2
    return bc, float(math.sqrt(var)) if math.isfinite(var) else math.nan


# ---------------------------------------------------------------------------
# The pipeline
# ---------------------------------------------------------------------------


@dataclass
class Reproduction:
    """What :func:`reproduce` made: paths, tables, fits and stage times (s)."""

    out: Path
    sweep: Sweep
    catalog: pl.DataFrame
    metrics: pl.DataFrame | None
    summary: pl.DataFrame | None
    fits: Fits | None
    figures: list[Path]
    skipped_figures: dict[str, str]
    stages: dict[str, float]
    report_md: Path
    report_html: Path


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _draw_figures(
    runs: Sequence[Any],
    out: Path,
    metrics: pl.DataFrame,
    r_th: float,
    H_over_d: float,
    band: float = 0.10,
    fits: Fits | None = None,
) -> tuple[list[Path], dict[str, str]]:
    """All figures the runs allow into ``out`` (stale ``fig*`` files removed first);
    figure 13 draws ``fits`` when given."""
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("fig*.*"):
        if old.suffix in (".png", ".pdf"):
            old.unlink()
    from granstep import figures

    # What a killed run's figure writers left (the sweep's lock is held).
    remove_stale_temps(out, [f"{n}.{fmt}" for n in figures.FIGURES for fmt in ("png", "pdf")])

    handler = _Collect()
    logger = logging.getLogger("granstep.figures")
    logger.addHandler(handler)
    try:
        written = figures.make_all_figures(
            runs, out, metrics=metrics, r_th=r_th, H_over_d=H_over_d, band=band, fits=fits
        )
    finally:
        logger.removeHandler(handler)
    drawn = {p.stem for p in written}
    skipped: dict[str, str] = {}
    for msg in handler.messages:
        m = re.match(r"skipping (fig\w+): (.*)", msg)
        if m:
            skipped[m.group(1)] = m.group(2)
    for name in figures.FIGURES:
        if name not in drawn:
            skipped.setdefault(name, "not enough data in this sweep (see docs/analysis.md)")
    return written, skipped


def reproduce(
    sweep: Sweep,
    out: PathLike,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> Reproduction:
    """Run ``sweep`` into ``out`` (resuming it if interrupted), analyse it, fit the
    model, draw every figure and write ``report.md`` and ``report.html``."""
    say = log or print
    root = Path(out).resolve()
    stages: dict[str, float] = {}
    t_all = time.perf_counter()

    t = time.perf_counter()
    catalog = run_sweep(sweep, root, jobs=jobs, scheduler=scheduler, progress=progress, log=log)
    stages["sweep (wall)"] = time.perf_counter() - t
    deps = catalog.filter(pl.col("kind") == "deposit")
    cols = catalog.filter(pl.col("kind") == "collapse")
    stages["deposits (sum of run wall times)"] = float(deps["wall_time_s"].fill_null(0).sum())
    stages["collapses (sum of run wall times)"] = float(cols["wall_time_s"].fill_null(0).sum())

    t = time.perf_counter()
    metrics_path = root / METRICS_FILE
    metrics = analysis.in_run_order(read_parquet(metrics_path)) if metrics_path.is_file() else None
    summary = analysis.bond_summary(metrics) if metrics is not None else None
    H_over_d = _height_in_d(deps)
    fits = (
        fit_models(metrics, H_over_d, bootstrap=BOOTSTRAP_RESAMPLES)
        if metrics is not None
        else None
    )
    stages["analysis: per run, in the workers (sum)"] = float(cols["analysis_s"].fill_null(0).sum())
    stages["analysis: summary and fits"] = time.perf_counter() - t

    # The sweep's lock again, so that no other driver writes beside the
    # figures and the report while a killed run's temporary files go.
    with exclusive(root):
        t = time.perf_counter()
        figs: list[Path] = []
        skipped: dict[str, str] = {}
        if metrics is not None:
            say("drawing figures ...")
            runs = complete_collapses(root, on_damaged=lambda line: say(f"warning: {line}"))
            figs, skipped = _draw_figures(
                runs, root / FIGURE_DIR, metrics, sweep.r_th, H_over_d, sweep.band, fits
            )
        stages["figures"] = time.perf_counter() - t
        stages["total (wall)"] = time.perf_counter() - t_all
        rep = Reproduction(
            out=root,
            sweep=sweep,
            catalog=catalog,
            metrics=metrics,
            summary=summary,
            fits=fits,
            figures=figs,
            skipped_figures=skipped,
            stages=stages,
            report_md=root / "report.md",
            report_html=root / "report.html",
        )
        write_report(rep)
    say(f"report: {rep.report_md} and {rep.report_html}")
    return rep


def _heights_in_d(deposits: pl.DataFrame) -> pl.Series:
    """H/d of each complete deposit (d: the deposit's measured mean diameter)."""
    done = deposits.filter(pl.col("status") == "complete")
    return (done["H"] / done["d"]).drop_nulls()


def _height_in_d(deposits: pl.DataFrame) -> float:
    """Mean H/d over the complete deposits (45, the paper's, without any)."""
    h = _heights_in_d(deposits)
    return float(h.mean()) if h.len() else 45.0  # type: ignore[arg-type]


def sweep_height_in_d(root: PathLike) -> float | None:
    """The step height in d that the report of the sweep in ``root`` uses for
    the model (the mean over its complete deposits), or None without a
    catalog: ``granstep figures`` draws figure 13 with it, so that its figure
    is the report's bit for bit."""
    path = Path(root) / CATALOG_FILE
    if not path.is_file():
        return None
    catalog = read_parquet(path)
    return _height_in_d(catalog.filter(pl.col("kind") == "deposit"))


# ---------------------------------------------------------------------------
# The report: a list of blocks rendered as Markdown and as HTML
# ---------------------------------------------------------------------------

Block = tuple[Any, ...]


def _num(v: Any, fmt: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, fmt)


def _pm(mean: Any, std: Any, fmt: str = ".3f") -> str:
    if mean is None or (isinstance(mean, float) and not math.isfinite(mean)):
        return "–"
    if std is None or (isinstance(std, float) and not math.isfinite(std)):
        return _num(mean, fmt)
    return f"{format(mean, fmt)} ± {format(std, fmt)}"


def _bonds_text(bonds: Sequence[float]) -> str:
    return ", ".join(f"{b:g}" for b in bonds) if bonds else "none"


def _software() -> tuple[str, str]:
    """The version, and the commit of what made the report: the kernel's
    build stamp, and beside it the checkout's commit where the Python layer
    runs from a checkout that moved or was edited since the kernel was built
    (``.venv/bin/granstep`` after an edit, without ``make develop``)."""
    from granstep import _core

    version, built = (str(v) for v in _core.software())
    live = _checkout_commit()
    if live is None or live == built:
        return version, f"commit `{built}`"
    return version, f"commit `{live}` (the kernel built at `{built}`)"


def _checkout_commit() -> str | None:
    """``<commit>`` or ``<commit>-dirty`` (tracked files edited) of the
    checkout this package runs from, as the kernel's build script stamps it;
    None for an installed package or without git."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists() or not (root / "crates" / "cdsolver").is_dir():
        return None

    def git(*args: str) -> str:
        out = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30
        )
        if out.returncode != 0:
            raise OSError(out.stderr.strip())
        return out.stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{commit}-dirty" if dirty else commit


def _config_blocks(rep: Reproduction) -> list[Block]:
    sw = rep.sweep
    cfg = sw.step
    s = cfg.solver
    d = cfg.mean_diameter
    deps = rep.catalog.filter((pl.col("kind") == "deposit") & (pl.col("status") == "complete"))
    h = _heights_in_d(deps)
    T = deps["T"].drop_nulls()
    rows = [
        ["grains", f"{cfg.grains}"],
        ["diameters", f"uniform in [{cfg.diameter_min:g}, {cfg.diameter_max:g}] m, d = {d:g} m"],
        ["box width R", f"{cfg.width:g} m = {cfg.width / d:.1f} d"],
        ["rough floor length", f"{cfg.floor_length:g} R = {cfg.floor_length * cfg.width:g} m"],
        ["time step h", f"{s.get('dt')} s; frame every {cfg.frame_interval} steps"],
        ["micro friction mu", f"{s.get('friction')}"],
        ["restitution e_n", f"{s.get('restitution')}"],
        ["cohesion / cone", f"{s.get('cohesion')} / {s.get('cone')}"],
        ["keep distance", f"{s.get('keep_distance')} m"],
        ["NLGS tolerance", f"{s.get('tolerance')} (cap {s.get('max_iterations')} iterations)"],
        [
            "measured H",
            f"{_pm(h.mean(), h.std(), '.2f')} d over {h.len()} deposits" if h.len() else "–",
        ],
        [
            "T = sqrt(H/g)",
            _pm(T.mean() if T.len() else None, T.std() if T.len() > 1 else None, ".4f") + " s",
        ],
    ]
    if sw.auto:
        until = f"the failure is characterised (auto; {sw.max_until_T:g} T at most)"
    elif sw.until is not None:
        until = f"{sw.until:g} s"
    else:
        until = f"{sw.until_T:g} T"
    version, commit = _software()
    toml = (rep.out / SWEEP_FILE).read_text()
    return [
        ("h", 2, "Study"),
        (
            "list",
            [
                f"sweep `{sw.name}` on the `{sw.base}` step defaults",
                f"seeds ({len(sw.seeds)}): {', '.join(str(x) for x in sw.seeds)}",
                f"Bond numbers ({len(sw.bonds)}): {_bonds_text(sw.bonds)}",
                f"collapses until {until}; threshold r_th = {sw.r_th:g} d, band {sw.band:g}",
                f"granstep {version}, {commit}; Python {platform.python_version()}",
            ],
        ),
        ("h", 3, "Configuration"),
        ("table", ["field", "value"], rows),
        ("details", f"the resolved sweep ({SWEEP_FILE})", toml),
    ]


def _run_blocks(rep: Reproduction) -> list[Block]:
    cat = rep.catalog
    counts = cat.group_by("kind", "status").len().sort("kind", "status")
    text = ", ".join(f"{r['kind']} {r['status']}: {r['len']}" for r in counts.iter_rows(named=True))
    blocks: list[Block] = [("h", 2, "Runs"), ("p", f"{cat.height} runs: {text}.")]
    bad = cat.filter(pl.col("status") != "complete")
    if bad.height:
        blocks.append(
            (
                "table",
                ["run", "status", "error"],
                [[r["path"], r["status"], r["error"] or ""] for r in bad.iter_rows(named=True)],
            )
        )
    return blocks


def _summary_blocks(rep: Reproduction) -> list[Block]:
    if rep.summary is None or rep.metrics is None:
        return [("h", 2, "Failure across cohesion"), ("p", "No complete collapse to analyse.")]
    alpha_n = (
        analysis.failed_runs(rep.metrics)
        .group_by("bond")
        .agg(pl.col("alpha_deg").is_not_null().sum().alias("n_alpha"))
        .sort("bond")
    )
    n_alpha = dict(zip(alpha_n["bond"].to_list(), alpha_n["n_alpha"].to_list(), strict=True))
    headers = [
        "B",
        "runs: failed (alpha measured)",
        "with missing",
        "t0/T",
        "tm/T",
        "t80/T",
        "(t80−tm)/T",
        "(t80−t0)/T",
        "alpha (°)",
        "alpha, median (°)",
        "alpha, line-like bands (°)",
        "fit error (%)",
    ]
    rows = []
    for r in rep.summary.iter_rows(named=True):
        rows.append(
            [
                f"{r['bond']:g}",
                f"{r['n_runs']}: {r.get('n_failed', r['n_runs'])} ({n_alpha.get(r['bond'], 0)})",
                f"{r['n_missing']}",
                _pm(r["t0_T_mean"], r["t0_T_std"]),
                _pm(r["tm_T_mean"], r["tm_T_std"]),
                _pm(r["t80_T_mean"], r["t80_T_std"]),
                _pm(r["dur_m80_T_mean"], r["dur_m80_T_std"]),
                _pm(r["dur_080_T_mean"], r["dur_080_T_std"]),
                _pm(r["alpha_deg_mean"], r["alpha_deg_std"], ".1f"),
                _median_cell(r.get("alpha_deg_median"), n_alpha.get(r["bond"], 0)),
                _line_alpha(r),
                _num(r["stderr_pct_mean"], ".1f"),
            ]
        )
    missing = rep.metrics.filter(pl.col("missing").fill_null("") != "").sort("bond", "seed")
    blocks: list[Block] = [
        ("h", 2, "Failure across cohesion"),
        (
            "p",
            f"Per Bond number, mean ± sample std over the runs that failed (r_th = "
            f"{rep.sweep.r_th:g} d): a step fails when its peak rate N_m reaches "
            "0.2 % of the grains per frame (11 for the reference step, at least 3); a "
            "standing step (a few grains rolling off the face) is "
            "counted but left out of the means and the fits. Means skip missing values; "
            "the median of alpha is the robust estimate where single runs flip between "
            "two failure surfaces or read a block (a mean far from its median says so); "
            "fit error is the mean slope standard error of the band's line fit. "
            "'Line-like bands' reads each run's failure line: its band at t80 where the "
            "band's line fit and its principal axis (an orthogonal fit) agree within "
            f"{analysis.LINE_AGREEMENT_DEG:g}°, else its band at t90 where they agree there, "
            "with the count of runs that have one: where the band at t80 is a block (the "
            "upper part of a cohesive wedge moving as one at about r_th, its base not yet "
            "past it), "
            "its y-on-x fit reads a low angle where the block stands steep; "
            "metrics.parquet gives each run's alpha_deg, "
            "alpha_orthogonal_deg (the band's principal axis), band_elongation, and "
            "alpha_line_deg with line_at, the instant of its failure line "
            "(docs/analysis.md).",
        ),
        ("table", headers, rows),
    ]
    if any(_few_for_a_median(n_alpha.get(r["bond"], 0)) for r in rep.summary.iter_rows(named=True)):
        blocks.append(("p", FEW_RUNS_NOTE))
    if missing.height:
        lines = "\n".join(f"{r['run']}: {r['missing']}" for r in missing.iter_rows(named=True))
        blocks.append(("details", f"missing values ({missing.height} runs)", lines))
    return blocks


def _line_alpha(r: dict[str, object]) -> str:
    """alpha over the failure lines, mean ± std (their count, and of those how
    many were read after t80), or - without any."""
    n = r.get("n_line") or 0
    if not n:
        return "–"
    late = r.get("n_line_late") or 0
    count = f"{n}, {late} later" if late else f"{n}"
    return f"{_pm(r['alpha_line_deg_mean'], r['alpha_line_deg_std'], '.1f')} ({count})"


#: A per-Bond median over fewer runs than this is marked: of two it is their
#: mean, of one the value itself, robust to nothing.
MEDIAN_MIN_RUNS = 3
FEW_RUNS_MARK = "†"
FEW_RUNS_NOTE = (
    f"{FEW_RUNS_MARK} median over fewer than {MEDIAN_MIN_RUNS} runs: over two it is "
    "their mean, over one the value itself; not a robust estimate."
)


def _few_for_a_median(n_runs: int) -> bool:
    return 0 < n_runs < MEDIAN_MIN_RUNS


def _median_cell(median: Any, n_runs: int) -> str:
    """The per-Bond median of alpha, marked when it is over too few runs."""
    text = _num(median, ".1f")
    return f"{text} {FEW_RUNS_MARK}" if text != "–" and _few_for_a_median(n_runs) else text


def _n_value(n: float, err: float) -> str:
    """A fitted n, or what its fit says when it ended at the bound."""
    if model.n_at_bound(n):
        return f"at the fit's bound {model.N_MAX:g}: alpha does not rise with B as the model needs"
    return value_pm(n, err)


def _fit_blocks(fits: Fits | None) -> list[Block]:
    blocks: list[Block] = [("h", 2, "Wedge model")]
    if fits is None:
        return blocks + [("p", "No measured failure angle to fit.")]
    rows: list[list[str]] = []
    c = fits.constant
    if c is not None:
        rows.append(
            ["mu (constant, from B = 0)", value_pm(c.mu, c.mu_stderr), f"0 ({c.n_runs} runs)"]
        )
    for label, f in (("n (full root, constant mu)", fits.n_full), ("n (small-B)", fits.n_small)):
        if f is not None:
            rows.append([label, _n_value(f.n, f.n_stderr), _used(f.bonds_used, f.bonds_excluded)])
    w = fits.weakening
    if w is not None:
        used = _used(w.bonds_used, w.bonds_excluded)
        rows += [
            ["mu_0 (mu = mu_0 − a B)", value_pm(w.mu0, w.mu0_stderr), used],
            ["a", value_pm(w.a, w.a_stderr), used],
            ["n (with mu = mu_0 − a B)", _n_value(w.n, w.n_stderr), used],
        ]
    if fits.critical_bond is not None:
        rows.append(
            _bc_row(
                "B_c (mu, n of the full root)",
                fits.n_full,
                fits.critical_bond,
                fits.critical_bond_stderr,
            )
        )
    rows += _other_root_rows(
        "the medians",
        fits.n_full_median,
        fits.critical_bond_median,
        fits.critical_bond_median_stderr,
    )
    fl, cl = fits.n_full_line, fits.constant_line
    if (
        fl is not None
        and cl is not None
        and c is not None
        and (cl.n_runs, cl.mu) != (c.n_runs, c.mu)
    ):
        rows.append(
            [
                "mu (from B = 0), on the line-like bands",
                value_pm(cl.mu, cl.mu_stderr),
                f"0 ({cl.n_runs} runs)",
            ]
        )
    rows += _other_root_rows(
        "the line-like bands", fl, fits.critical_bond_line, fits.critical_bond_line_stderr
    )
    wl = fits.weakening_line
    if wl is not None:
        used = _used(wl.bonds_used, wl.bonds_excluded)
        rows += [
            [
                "mu_0 (mu = mu_0 − a B), on the line-like bands",
                value_pm(wl.mu0, wl.mu0_stderr),
                used,
            ],
            ["a, on the line-like bands", value_pm(wl.a, wl.a_stderr), used],
            ["n (with mu = mu_0 − a B), on the line-like bands", _n_value(wl.n, wl.n_stderr), used],
        ]
    cp = fits.critical_plane
    if cp is not None:
        rows.append(
            [
                "phi on the critical plane, alpha = 45° + phi/2 (failure lines, B > 0)",
                f"{value_pm(cp.phi_deg, cp.phi_stderr)}° (mu = tan phi = "
                f"{value_pm(cp.mu, cp.mu_stderr)}; alpha = "
                f"{value_pm(cp.alpha_deg, cp.alpha_stderr)}° "
                + (
                    f"at every B: chi² = {cp.chi2:.2f} on {cp.dof} dof, p = {cp.p_value:.2f}"
                    if cp.dof > 0
                    else "at one Bond number: no test of one alpha"
                )
                + (
                    f"; d alpha / dB over the deposits "
                    f"{value_pm(cp.trend_deg_per_B, cp.trend_stderr)}° per unit B, "
                    f"t-test over {cp.trend_deposits} deposits p = {cp.trend_p_value:.2f}"
                    if cp.trend_deposits
                    else ""
                )
                + (
                    f"; alpha against B of any shape, the deposits as blocks: permutation "
                    f"p = {cp.blocks_p_value:.3f} over {cp.blocks_deposits} deposits)"
                    if cp.blocks_deposits
                    else ")"
                ),
                f"{', '.join(f'{x:g}' for x in cp.bonds_used)} ({cp.n_runs} runs)",
            ]
        )
    blocks.append(
        (
            "p",
            f"H = {fits.H_over_d:.2f} d (mean over the deposits). n is fitted to the per-Bond "
            "mean alpha, weighted by its std when every Bond number has one; errors are "
            "asymptotic standard errors. A full-root fit at constant mu keeps every Bond "
            "number it can put below its fitted B_c: the largest Bond numbers are left out "
            "only when no fit that includes them keeps them all below it. The rows 'on the "
            "medians' fit the per-Bond medians "
            "instead (weighted by 1.4826 x their median absolute deviation): where they "
            "disagree with the means', a few runs that flipped between failure surfaces "
            "decide the fit."
            + (
                " The rows 'on the line-like bands' fit the means of the runs' failure "
                "lines (their band at t80, else at t90, where it is line-like; the section "
                "above)."
                if fl is not None
                else ""
            )
            + (
                " The critical-plane row reads the failure lines at B > 0 as the plane "
                "of a vertical cut that needs the most cohesion to stand, at 45° + phi/2 "
                "whatever the cohesion (SPEC section 4, the yield height's minimum): one "
                "alpha for every Bond number, the per-Bond means weighted by their "
                "standard errors, and the chi² of that one alpha against them. The runs "
                "of one deposit are alike at every B, so the chi² flatters the constant; "
                "the trend over the deposits (each deposit's slope of alpha on B, and the "
                "t-test of their mean) is the test of flatness that holds, and the "
                "bootstrap over the deposits gives the honest spread of phi."
                if cp is not None
                else ""
            ),
        )
    )
    if rows:
        blocks.append(("table", ["quantity", "value ± stderr", "Bond numbers used"], rows))
    for key, why in fits.errors.items():
        blocks.append(("p", f"Not fitted ({key}): {why}"))
    if fits.bootstrap is not None:
        blocks += _bootstrap_blocks(fits.bootstrap, fits.bootstrap_line)
    return blocks


def _few_seeds(seeds: int) -> str:
    """The caveat of a bootstrap over few deposits: its resamples can take
    only C(2k - 1, k) distinct draws of k seeds (3 of 2, 126 of 5)."""
    if seeds >= 6:
        return ""
    draws = math.comb(2 * seeds - 1, seeds)
    return (
        f" With {seeds} deposits a resample is one of only {draws} distinct draws: "
        "read these intervals as a sketch, not a measure."
    )


def _bootstrap_rows(boot: Bootstrap, suffix: str = "", phi: bool = True) -> list[list[str]]:
    # n at its bound reads "no rise of alpha with B" (model.n_at_bound, as
    # the wedge table decides it): a B_c from such an n is not measured.
    # Its upper end only at the bound: B_c has no upper end worth printing;
    # its median there: B_c is not defined, as in the wedge table.
    n = boot.n_full
    unbounded = n is not None and model.n_at_bound(n.high)
    median_at_bound = n is not None and model.n_at_bound(n.median)
    bound = f"the bound {model.N_MAX:g}"

    def interval(iv: Interval | None, high_text: str | None = None) -> str:
        if iv is None:
            return "–"
        high = high_text if high_text is not None else f"{iv.high:.3g}"
        return f"{iv.median:.3g} [{iv.low:.3g}, {high}]"

    if n is not None and model.n_at_bound(n.low):
        n_text = f"at {bound} in at least 97.5 % of the resamples"
    elif n is not None and median_at_bound:
        n_text = f"at {bound} in the median [{n.low:.3g}, {bound}]"
    else:
        n_text = interval(n, bound if unbounded else None)
    if median_at_bound:
        bc_text = "not defined (n at its bound)"
    else:
        bc_text = interval(boot.critical_bond, "unbounded" if unbounded else None)
    rows = [
        [f"mu (from B = 0){suffix}", interval(boot.mu)],
        [f"n (full root, constant mu){suffix}", n_text],
        [f"B_c (mu, n){suffix}", bc_text],
    ]
    if phi and boot.phi is not None:
        rows.append([f"phi on the critical plane (°){suffix}", interval(boot.phi)])
    return rows


def _bootstrap_blocks(boot: Bootstrap, line: Bootstrap | None = None) -> list[Block]:
    fitted = boot.resamples - boot.not_fitted
    # phi is read on the failure lines (Fits.critical_plane): from the
    # line-like resamples where they differ from the bands at t80.
    rows = _bootstrap_rows(boot, phi=line is None)
    text = (
        f"Bootstrap over the deposits: {boot.resamples} resamples of the {boot.seeds} "
        "seeds drawn with replacement, each refitted as above (mu from its B = 0 runs, "
        "n on its per-Bond means). Median and central 95 % interval; "
        f"{boot.n_at_bound} of the {fitted} fitted resamples put n at its bound "
        f"(alpha not rising with B), {boot.not_fitted} could not be fitted. Where this "
        "interval is far wider than the table's standard errors, the fit rests on a few "
        "deposits." + _few_seeds(boot.seeds)
    )
    if line is not None:
        rows += _bootstrap_rows(line, ", line-like bands")
        text += (
            " The rows 'line-like bands' draw the same way from the runs' failure lines "
            f"({line.n_at_bound} of {line.resamples - line.not_fitted} at the bound, "
            f"{line.not_fitted} not fitted)."
        )
    return [("p", text), ("table", ["quantity", "median [2.5 %, 97.5 %]"], rows)]


def _other_root_rows(
    on: str, fit: model.NFit | None, bc: float | None, bc_err: float | None
) -> list[list[str]]:
    """The wedge table's rows of the full root refitted on ``on`` (the
    medians, the line-like bands): its n and, when it has one, its B_c."""
    if fit is None:
        return []
    rows = [
        [
            f"n (full root, constant mu), on {on}",
            _n_value(fit.n, fit.n_stderr),
            _used(fit.bonds_used, fit.bonds_excluded),
        ]
    ]
    if bc is not None:
        rows.append(_bc_row(f"B_c (mu, n on {on})", fit, bc, bc_err))
    return rows


def _bc_row(label: str, n_fit: model.NFit | None, bc: float, err: float | None) -> list[str]:
    """A B_c row of the wedge table: not defined when its n ended at the bound."""
    value = "not defined (n at its bound)" if n_fit is not None and n_fit.at_bound else None
    return [label, value or value_pm(bc, err), "from mu and n above"]


def _used(used: Sequence[float], excluded: dict[float, str]) -> str:
    text = _bonds_text(used)
    if excluded:
        text += "; excluded " + "; ".join(f"{b:g} ({why})" for b, why in excluded.items())
    return text


def _stage_blocks(rep: Reproduction) -> list[Block]:
    rows = [[name, f"{sec:.1f}"] for name, sec in rep.stages.items()]
    return [
        ("h", 2, "Time taken"),
        (
            "p",
            "Run wall times are those recorded in run.json (cumulative over resumes, and "
            "from the session that made them if a run was reused).",
        ),
        ("table", ["stage", "seconds"], rows),
    ]


def _figure_blocks(rep: Reproduction) -> list[Block]:
    blocks: list[Block] = [("h", 2, "Figures")]
    pngs = sorted(p for p in rep.figures if p.suffix == ".png")
    for p in pngs:
        rel = p.relative_to(rep.out).as_posix()
        blocks.append(("figure", p.stem, rel, CAPTIONS.get(p.stem, p.stem)))
    if rep.skipped_figures:
        blocks.append(
            (
                "list",
                [f"{name} not drawn: {why}" for name, why in sorted(rep.skipped_figures.items())],
            )
        )
    return blocks


def _reduced_note(rep: Reproduction) -> list[Block]:
    """A warning for steps far smaller than the paper's (whose numbers are noisy)."""
    cfg = rep.sweep.step
    if cfg.grains >= 2000 and len(rep.sweep.seeds) >= 5:
        return []
    return [
        (
            "p",
            f"Note: a reduced study ({cfg.grains} grains, {len(rep.sweep.seeds)} seeds). The "
            "rate of a small step peaks at a few grains per frame and its failure band holds a "
            "handful of grains, so the angles and the fits below are noisy: this checks the "
            "pipeline, it does not measure the paper's numbers (`granstep reproduce` does).",
        )
    ]


def report_blocks(rep: Reproduction) -> list[Block]:
    """The report's content, in order."""
    return [
        ("h", 1, f"granstep reproduction: {rep.sweep.name}"),
        (
            "p",
            "The gravity-driven failure of cohesive granular steps (SPEC.md): deposits, "
            "collapses at several Bond numbers, the displacement-threshold analysis and the "
            "Mohr–Coulomb wedge model. The same command gives the same numbers.",
        ),
        *_config_blocks(rep),
        *_reduced_note(rep),
        *_run_blocks(rep),
        *_summary_blocks(rep),
        *_fit_blocks(rep.fits),
        *_stage_blocks(rep),
        *_figure_blocks(rep),
    ]


def render_markdown(blocks: Sequence[Block]) -> str:
    """The blocks as GitHub-flavoured Markdown (figures as relative image links)."""
    out: list[str] = []
    for b in blocks:
        kind = b[0]
        if kind == "h":
            out.append("#" * b[1] + " " + b[2])
        elif kind == "p":
            out.append(b[1])
        elif kind == "list":
            out.append("\n".join(f"- {item}" for item in b[1]))
        elif kind == "table":
            head, rows = b[1], b[2]
            lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
            out.append("\n".join(lines))
        elif kind == "details":
            out.append(
                f"<details><summary>{html.escape(b[1])}</summary>\n\n```\n{b[2].rstrip()}\n```\n\n"
                "</details>"
            )
        elif kind == "figure":
            name, rel, caption = b[1], b[2], b[3]
            pdf = rel[: -len(".png")] + ".pdf"
            out.append(f"![{name}]({rel})\n\n**{name}.** {caption} ([PDF]({pdf}))")
    return "\n\n".join(out) + "\n"


def _inline(text: str) -> str:
    """Escape for HTML, with `code` spans."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;"
    "line-height:1.45}table{border-collapse:collapse;margin:1rem 0;font-size:.9rem}"
    "td,th{border:1px solid #ccc;padding:.25rem .5rem;text-align:left}"
    "figure{margin:1.5rem 0}img{max-width:100%}pre{background:#f6f6f6;padding:.75rem;"
    "overflow:auto;font-size:.8rem}figcaption{font-size:.9rem}"
)


def render_html(blocks: Sequence[Block], root: Path) -> str:
    """The blocks as one self-contained HTML page (figures inline as base64 PNG)."""
    title = next((b[2] for b in blocks if b[0] == "h"), "granstep report")
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
    ]
    for b in blocks:
        kind = b[0]
        if kind == "h":
            out.append(f"<h{b[1]}>{_inline(b[2])}</h{b[1]}>")
        elif kind == "p":
            out.append(f"<p>{_inline(b[1])}</p>")
        elif kind == "list":
            out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b[1]) + "</ul>")
        elif kind == "table":
            head = "".join(f"<th>{_inline(h)}</th>" for h in b[1])
            body = "".join(
                "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in b[2]
            )
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "details":
            out.append(
                f"<details><summary>{html.escape(b[1])}</summary>"
                f"<pre>{html.escape(b[2])}</pre></details>"
            )
        elif kind == "figure":
            name, rel, caption = b[1], b[2], b[3]
            data = base64.b64encode((root / rel).read_bytes()).decode("ascii")
            out.append(
                f'<figure id="{html.escape(name)}"><img alt="{html.escape(name)}" '
                f'src="data:image/png;base64,{data}"><figcaption><b>{html.escape(name)}.</b> '
                f"{_inline(caption)}</figcaption></figure>"
            )
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_report(rep: Reproduction) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` atomically."""
    blocks = report_blocks(rep)
    for report in (rep.report_md, rep.report_html):
        remove_stale_temps(report.parent, [report.name])  # of a killed run
    write_text_atomic(rep.report_md, render_markdown(blocks))
    write_text_atomic(rep.report_html, render_html(blocks, rep.out))
    return rep.report_md, rep.report_html
