"""The yield height H_y(B): the tallest step that stands at a given Bond number.

Procedure (docs/beyond.md):

1. one tall deposit per seed (same width and material as the study's step);
2. for a trial height H: build a :class:`granstep.Scene` from the deposit's last
   frame, *trim* it (free grains whose top ``y + r`` exceeds H are removed) and
   relax it with the right wall in place, without cohesion, until the largest
   grain speed stays below ``1e-3 sqrt(g d)`` for ``rest_frames`` frames (or
   ``max_relax`` seconds);
3. collapse it: right wall removed, cohesion on at B, positions recorded every
   ``frame_interval`` steps for ``by_T`` T (T = sqrt(H/g) of the trial height);
4. the step *fails* if more than ``fraction`` of the free grains within one
   step height of its free face (their x at the collapse's start at least
   the face's, the rightmost grain's, less H) have moved further than
   ``r_th`` d (path length) by then, else it *stands*. The region holds any
   wedge steeper than 45 deg, so the fraction a failure moves does not
   depend on the step's width: a wedge at 60 deg is 29 % of it, and
   grains rolling off the face a fraction that falls as 1/H;
5. :func:`bisect_height` on H between ``lo`` and ``hi`` to ``tol``.

Over seeds: H_y is the mean of the per-seed values, its uncertainty the bracket
half-width (resolution) and the seed spread (sample std), reported separately.
The wedge model then reads phi = 2 (alpha - 45 deg) from the failure angle of the
lowest failing trial, and tau_c / (rho g) from H_y by inverting
``model.yield_height`` at alpha = 45 + phi/2.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from granstep import analysis, model
from granstep._validate import OUT_DIR_HELP, why_not_a_dir
from granstep.analysis import RunData, write_parquet_atomic
from granstep.views import scene_from_frame

__all__ = [
    "Trial",
    "add_yield_height_parser",
    "bisect_height",
    "face_moved_fraction",
    "fig_yield_height",
    "model_reading",
    "run_trial",
    "seed_yield_height",
    "tall_deposit",
]

G = 9.81
#: The failure criterion's default: a tenth of the grains within one step
#: height of the face moved past r_th (a wedge at 60 deg is 29 % of them).
FRACTION = 0.10
PathLike = str | os.PathLike[str]
RIGHT_WALL = 2  # scene_from_frame adds floor, left, right in this order


def bisect_height(
    stands: Callable[[float], bool], lo: float, hi: float, tol: float
) -> tuple[float, tuple[float, float]]:
    """Bisection for the height below which a step stands.

    ``stands(lo)`` is assumed True and ``stands(hi)`` False (not evaluated).
    Halves ``[lo, hi]`` until ``hi - lo <= tol``, keeping ``stands(lo)`` and
    ``not stands(hi)``. Returns the bracket's midpoint and the bracket (same unit
    as ``lo``, ``hi``): H_y lies in it, the midpoint within ``tol / 2``.
    """
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"lo, hi must be finite with hi > lo, got {lo!r}, {hi!r}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if stands(mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi), (lo, hi)


@dataclass
class Trial:
    """One trimmed step collapsed at a Bond number. Heights in m, times in s."""

    seed: int
    bond: float
    height: float
    n_free: int
    #: Of the ``n_face`` free grains within one step height of the free
    #: face, the fraction moved past r_th (the failure criterion).
    moved_fraction: float
    stands: bool
    relax_time: float
    alpha_deg: float | None
    #: The failure line's angle (:attr:`analysis.FailureMetrics.alpha_line_deg`:
    #: the band at t80 if line-like, else at t90), None without one.
    alpha_line_deg: float | None = None
    n_face: int = 0


def tall_deposit(cfg: Any, seed: int, out: PathLike, height: float) -> Any:
    """A deposit of ``cfg``'s width tall enough for trims up to ``height`` (m)."""
    from granstep.runs import deposit, open_run

    d = cfg.mean_diameter
    grains = int(math.ceil(1.15 * cfg.width * height / d**2)) + 10
    path = Path(out)
    if (path / "run.json").is_file() and open_run(path).status == "complete":
        return open_run(path)
    return deposit(cfg.replace(grains=grains), seed=seed, out=path)


def _max_speed(scene: Any, free: np.ndarray) -> float:
    v = scene.velocities[free]
    return float(np.sqrt((v * v).sum(axis=1)).max()) if v.size else 0.0


def _record(scene: Any, free: np.ndarray, t: float) -> pl.DataFrame:
    p, v = scene.positions[free], scene.velocities[free]
    return pl.DataFrame(
        {
            "t": np.full(p.shape[0], t),
            "id": np.arange(p.shape[0], dtype=np.int64),
            "x": p[:, 0],
            "y": p[:, 1],
            "vx": v[:, 0],
            "vy": v[:, 1],
        }
    )


def run_trial(
    dep: Any,
    height: float,
    bond: float,
    *,
    r_th: float = 0.2,
    fraction: float = FRACTION,
    by_T: float = 0.5,
    max_relax: float = 0.5,
) -> tuple[Trial, RunData]:
    """Trim ``dep`` at ``height`` (m), relax, collapse at ``bond``; returns the trial and
    its recorded frames (a :class:`analysis.RunData`, T = sqrt(height/g))."""
    _check_fraction(fraction)
    meta = dep.meta
    cfg = meta["config"]
    d = float(meta["d"])
    grains = dep.grains.sort("id")
    last = dep.frame(-1)
    top = last.join(grains.select("id", "radius"), on="id").select(
        "id", (pl.col("y") + pl.col("radius")).alias("top")
    )
    keep = grains["fixed"].to_numpy().copy()
    kept_ids = top.filter(pl.col("top") <= height)["id"].to_numpy()
    keep[kept_ids] = True
    scene, _ = scene_from_frame(meta, grains, last, bond=0.0, right_wall=True, keep=keep)
    free = ~scene.fixed
    interval = int(cfg["frame_interval"])
    rest = 1e-3 * math.sqrt(G * d)
    calm, t_relax = 0, 0.0
    while t_relax < max_relax and calm < int(cfg.get("rest_frames", 10)):
        scene.step(interval)
        t_relax += interval * scene.dt
        calm = calm + 1 if _max_speed(scene, free) < rest else 0
    scene.remove_wall(RIGHT_WALL)
    scene.bond = float(bond)
    scene.time = 0.0
    T = math.sqrt(height / G)
    n_frames = max(2, int(math.ceil(by_T * T / (interval * scene.dt))))
    rows = [_record(scene, free, 0.0)]
    for k in range(1, n_frames + 1):
        scene.step(interval)
        rows.append(_record(scene, free, k * interval * scene.dt))
    frames = pl.concat(rows)
    run = RunData(
        frames=frames,
        meta={"d": d, "T": T, "H": height, "R": cfg["width"], "bond": bond, "seed": meta["seed"]},
    )
    n_free = int(free.sum())
    moved, n_face = face_moved_fraction(run, height, r_th)
    stands = moved <= fraction
    m = None if stands else analysis.failure(run, r_th=r_th)
    trial = Trial(
        seed=int(meta["seed"]),
        bond=float(bond),
        height=float(height),
        n_free=n_free,
        moved_fraction=moved,
        stands=stands,
        relax_time=t_relax,
        alpha_deg=None if m is None else m.alpha_deg,
        alpha_line_deg=None if m is None else m.alpha_line_deg,
        n_face=n_face,
    )
    return trial, run


def _check_fraction(fraction: float) -> None:
    if not (isinstance(fraction, (int, float)) and 0.0 < fraction < 1.0):
        raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")


def face_moved_fraction(run: RunData, height: float, r_th: float) -> tuple[float, int]:
    """Of the grains within ``height`` (m) of the free face at the first frame
    (x at least the rightmost grain's less ``height``), the fraction whose
    path length at the last frame exceeds ``r_th`` d (as
    :func:`analysis.threshold_counts` counts), and how many there are."""
    field = analysis.displacement_field(run)
    t0, t1 = field["t"].min(), field["t"].max()
    first = field.filter(pl.col("t") == t0)
    face = first.filter(pl.col("x") >= first["x"].max() - height)["id"]
    last = field.filter((pl.col("t") == t1) & pl.col("id").is_in(face.implode()))
    moved = int((last["dr"] > r_th * run.meta["d"]).sum())
    return moved / max(face.len(), 1), int(face.len())


def seed_yield_height(
    dep: Any,
    bond: float,
    lo: float,
    hi: float,
    tol: float,
    log: Callable[[str], None] = print,
    **trial_kw: Any,
) -> tuple[float, tuple[float, float], list[Trial]]:
    """H_y (m) of one deposit at ``bond`` by bisection; also the bracket and every trial."""
    trials: list[Trial] = []

    def stands(h: float) -> bool:
        trial, _ = run_trial(dep, h, bond, **trial_kw)
        trials.append(trial)
        log(
            f"  seed {trial.seed} B={bond:g} H={h / dep.meta['d']:.2f} d: "
            f"{'stands' if trial.stands else 'fails'} ({100 * trial.moved_fraction:.1f} % of "
            f"the {trial.n_face} grains near the face moved)"
        )
        return trial.stands

    h_y, bracket = bisect_height(stands, lo, hi, tol)
    return h_y, bracket, trials


def model_reading(H_y: float, alpha_deg: float | None, bond: float, d: float) -> dict[str, Any]:
    """The wedge model at the yield height: phi = 2 (alpha - 45) and tau_c / (rho g) (m),
    and the adhesion range n = pi d B / (4 tau_c / (rho g)) (grain diameters).

    All None without an angle, without cohesion (B <= 0: the model's H_y is
    0, and the few grains of a small step that stand say nothing of phi) and
    for alpha <= 45 deg (no positive friction angle fails there at H_y)."""
    none = {"phi_deg": None, "tau_c_over_rho_g": None, "n": None}
    if alpha_deg is None or not math.isfinite(alpha_deg) or not bond > 0:
        return none
    phi = float(model.friction_angle_at_yield(alpha_deg))
    if not phi > 0:
        return none
    unit = float(model.yield_height(1.0, phi, 45.0 + phi / 2.0))
    if not (math.isfinite(unit) and unit > 0):
        return {"phi_deg": phi, "tau_c_over_rho_g": None, "n": None}
    tau = H_y / unit
    return {
        "phi_deg": phi,
        "tau_c_over_rho_g": tau,
        "n": math.pi * d * bond / (4.0 * tau),
    }


def _model_curve(bonds: np.ndarray, mu0: float, a: float, n: float) -> np.ndarray:
    """H_y / d from the wedge model with mu = mu0 - a B and tau_c/(rho g) = pi d B/(4 n)."""
    phi = np.degrees(np.arctan(mu0 - a * bonds))
    return model.yield_height(np.pi * bonds / (4.0 * n), phi, 45.0 + phi / 2.0)


def fig_yield_height(summary: pl.DataFrame, reference: dict[str, float] | None = None) -> Any:
    """H_y / d against B (mean, bars: seed spread + bracket half-width), with the model."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    s = summary.sort("bond")
    b = s["bond"].to_numpy()
    err = np.hypot(s["H_y_std_d"].fill_null(0.0).to_numpy(), s["bracket_half_d"].to_numpy())
    ax.errorbar(b, s["H_y_d"].to_numpy(), yerr=err, fmt="o", capsize=3, color="k", label="runs")
    grid = np.linspace(0.0, max(float(b.max()), 1.0) * 1.2, 100)
    phi = s["phi_deg"].drop_nulls().to_numpy()
    n = s["n"].drop_nulls().to_numpy()
    if phi.size and n.size:
        mu = math.tan(math.radians(float(np.mean(phi))))
        ax.plot(
            grid,
            _model_curve(grid, mu, 0.0, float(np.mean(n))),
            "-",
            color="tab:blue",
            label=f"wedge, from H_y: $\\phi$ = {np.mean(phi):.1f}°, n = {np.mean(n):.2f}",
        )
    if reference:
        ax.plot(
            grid,
            _model_curve(grid, reference["mu0"], reference["a"], reference["n"]),
            "--",
            color="tab:red",
            label=f"wedge, sweep fit: $\\mu_0$ = {reference['mu0']:.2f}, "
            f"a = {reference['a']:.3g}, n = {reference['n']:.2f}",
        )
    ax.set_xlabel("Bond number B")
    ax.set_ylabel("$H_y\\,/\\,d$")
    ax.legend(fontsize=8)
    return fig


def _reference_fit(metrics_path: PathLike) -> dict[str, float] | None:
    path = Path(metrics_path)
    bad = f"invalid value for `--metrics`: {path} (a metrics.parquet of `granstep analyze`"
    if not path.is_file():
        raise FileNotFoundError(f"{bad}; {why_not_a_dir(path) or 'this is a directory'})")
    try:
        table = pl.read_parquet(path)
    except (pl.exceptions.PolarsError, OSError) as e:
        raise ValueError(f"{bad}; not readable: {str(e).splitlines()[0]})") from None
    missing = [c for c in ("bond", "alpha_deg", "d") if c not in table.columns]
    if missing:
        raise ValueError(f"{bad}; no column {', '.join(missing)})")
    summary = analysis.bond_summary(table)
    h_over_d = (
        float(table["H"].mean() / table["d"].mean())
        if "H" in table.columns
        else float((table["T"] ** 2 * G / table["d"]).mean())
    )
    fit = model.fit_weakening_friction(
        summary["bond"].to_numpy(), summary["alpha_deg_mean"].to_numpy(), H_over_d=h_over_d
    )
    return {"mu0": fit.mu0, "a": fit.a, "n": fit.n}


# ---------------------------------------------------------------------------
# CLI: granstep yield-height --bond B... --seeds ... --out DIR [--quick]
# ---------------------------------------------------------------------------


def add_yield_height_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``yield-height`` (handler in ``func``)."""
    p = subparsers.add_parser("yield-height", help="yield height H_y(B) by bisection on H")
    p.add_argument("--bond", type=float, nargs="+", required=True, help="Bond number(s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument(
        "--out",
        required=True,
        help=OUT_DIR_HELP,
    )
    p.add_argument("--quick", action="store_true", help="reduced step (16 d wide), minutes")
    p.add_argument("--lo", type=float, default=2.0, help="lowest height, in d")
    p.add_argument("--hi", type=float, default=None, help="highest height, in d")
    p.add_argument("--tol", type=float, default=None, help="bisection resolution, in d")
    p.add_argument("--r-th", type=float, default=0.2, help="threshold, in d")
    p.add_argument(
        "--fraction",
        type=float,
        default=FRACTION,
        help="failure: this fraction of the grains within one step height of the face "
        f"moved past r_th (default {FRACTION:g})",
    )
    p.add_argument("--by-T", type=float, default=0.5, help="detection time, in T")
    p.add_argument("--metrics", default=None, help="a reference sweep's metrics.parquet")
    p.set_defaults(func=_handler)
    return p


def _handler(args: argparse.Namespace) -> int:
    from granstep.config import StepConfig
    from granstep.figures import save_figure

    out = Path(args.out)
    # Checked before the runs (minutes to hours): bad input fails at once.
    _check_fraction(args.fraction)
    # Read before the runs (minutes to hours): a bad --metrics fails at once.
    reference = _reference_fit(args.metrics) if args.metrics else None
    base = StepConfig.paper()
    d = base.mean_diameter
    if args.quick:
        cfg, hi, tol = base.replace(width=16 * d), args.hi or 20.0, args.tol or 1.0
    else:
        cfg, hi, tol = base, args.hi or 80.0, args.tol or 1.0
    trials: list[Trial] = []
    rows = []
    for seed in args.seeds:
        dep = tall_deposit(cfg, seed, out / f"deposit-s{seed}", (hi + 2) * d)
        dd = float(dep.meta["d"])
        for bond in args.bond:
            h_y, (lo_b, hi_b), tr = seed_yield_height(
                dep,
                bond,
                args.lo * dd,
                hi * dd,
                tol * dd,
                r_th=args.r_th,
                fraction=args.fraction,
                by_T=args.by_T,
            )
            trials += tr
            # The lowest failing trial's angles; the model reads its failure
            # line (a block's y-on-x angle is not a failure plane's).
            failing = [t for t in tr if not t.stands]
            low = min(failing, key=lambda t: t.height) if failing else None
            alpha = None if low is None else low.alpha_deg
            line = None if low is None else low.alpha_line_deg
            rows.append(
                {"seed": seed, "bond": bond, "d": dd, "H_y": h_y, "lo": lo_b, "hi": hi_b}
                | {"alpha_deg": alpha, "alpha_line_deg": line}
                | model_reading(h_y, line, bond, dd)
            )
    per_seed = pl.DataFrame(rows, infer_schema_length=None)
    summary = (
        per_seed.group_by("bond")
        .agg(
            (pl.col("H_y") / pl.col("d")).mean().alias("H_y_d"),
            (pl.col("H_y") / pl.col("d")).std().alias("H_y_std_d"),
            ((pl.col("hi") - pl.col("lo")) / (2 * pl.col("d"))).mean().alias("bracket_half_d"),
            pl.col("alpha_deg").mean(),
            pl.col("alpha_line_deg").mean(),
            pl.col("phi_deg").mean(),
            pl.col("n").mean(),
            pl.len().alias("n_seeds"),
        )
        .sort("bond")
    )
    write_parquet_atomic(pl.DataFrame([asdict(t) for t in trials]), out / "trials.parquet")
    write_parquet_atomic(per_seed, out / "yield_height_per_seed.parquet")
    write_parquet_atomic(summary, out / "yield_height.parquet")
    save_figure(fig_yield_height(summary, reference), out, "yield_height")
    print(summary)
    return 0
