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
import json
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from granstep import analysis, model
from granstep._validate import OUT_DIR_HELP, SEED_RANGE, is_seed, why_not_a_dir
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
    #: The first recorded instant, in T, at which more than ``fraction`` of
    #: the grains near the face had moved past r_th; None if the step stood
    #: to the end. Path lengths only grow, so the trial fails in any window
    #: of at least this many T and stands in any shorter one: one run at a
    #: long ``by_T`` gives every trial's verdict at every shorter window.
    t_fail_T: float | None = None


def tall_deposit(cfg: Any, seed: int, out: PathLike, height: float) -> Any:
    """A deposit of ``cfg``'s width tall enough for trims up to ``height`` (m).

    A complete one already in ``out`` is reused, an interrupted one resumed;
    one of another size (made for another ``--hi``) is an error, not reused."""
    from granstep.runs import deposit, open_run, resume

    d = cfg.mean_diameter
    grains = int(math.ceil(1.15 * cfg.width * height / d**2)) + 10
    path = Path(out)
    if not (path / "run.json").is_file():
        return deposit(cfg.replace(grains=grains), seed=seed, out=path)
    run = open_run(path)
    theirs = run.meta.get("config", {}).get("grains")
    if theirs != grains:
        raise ValueError(
            f"{path} holds a deposit of {theirs!r} grains where this height needs {grains} "
            "(made for another --hi or width); use another --out, or remove it"
        )
    return run if run.status == "complete" else resume(run)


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
    if not (isinstance(by_T, (int, float)) and math.isfinite(by_T) and by_T > 0):
        raise ValueError(f"invalid value for `by_T`: {by_T!r} (a number of T > 0)")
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
    history, n_face = face_moved_history(run, height, r_th)
    moved = float(history["moved_fraction"][-1])
    stands = moved <= fraction
    failed = history.filter(pl.col("moved_fraction") > fraction)
    t_fail = None if failed.is_empty() else float(failed["t"][0]) / T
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
        t_fail_T=t_fail,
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
    history, n_face = face_moved_history(run, height, r_th)
    return float(history["moved_fraction"][-1]), n_face


def face_moved_history(run: RunData, height: float, r_th: float) -> tuple[pl.DataFrame, int]:
    """:func:`face_moved_fraction` at every recorded frame: columns t (s) and
    moved_fraction, in time order (non-decreasing: path lengths only grow),
    and how many grains are near the face."""
    field = analysis.displacement_field(run)
    t0 = field["t"].min()
    first = field.filter(pl.col("t") == t0)
    face = first.filter(pl.col("x") >= first["x"].max() - height)["id"]
    n_face = int(face.len())
    history = (
        field.filter(pl.col("id").is_in(face.implode()))
        .group_by("t")
        .agg((pl.col("dr") > r_th * run.meta["d"]).sum().alias("moved"))
        .sort("t")
        .select("t", (pl.col("moved") / max(n_face, 1)).alias("moved_fraction"))
    )
    return history, n_face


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
    p.add_argument(
        "--by-T",
        type=float,
        default=0.5,
        help="detection time, in T (some marginal steps fail later: at the paper's width "
        "H_y is 0.4-1.9 d lower at 2 T, docs/beyond.md)",
    )
    p.add_argument(
        "--jobs", type=int, default=None, help="parallel processes (default: one per core)"
    )
    p.add_argument("--metrics", default=None, help="a reference sweep's metrics.parquet")
    p.set_defaults(func=_handler)
    return p


def _check_options(args: argparse.Namespace, hi: float, tol: float) -> None:
    """Every option a run reads, checked before the first deposit (minutes to
    hours of work): a bad value fails at once, naming the option."""

    def bad(flag: str, value: object, want: str) -> ValueError:
        return ValueError(f"invalid value for `{flag}`: {value!r} ({want})")

    _check_fraction(args.fraction)
    for flag, value in (("--lo", args.lo), ("--tol", tol), ("--r-th", args.r_th)):
        if not (math.isfinite(value) and value > 0):
            raise bad(flag, value, "a number of grain diameters > 0")
    if not (math.isfinite(hi) and hi > args.lo):
        raise bad("--hi", hi, f"a number of grain diameters > --lo = {args.lo!r}")
    if not (math.isfinite(args.by_T) and args.by_T > 0):
        raise bad("--by-T", args.by_T, "a number of T > 0")
    for bond in args.bond:
        if not (math.isfinite(bond) and bond >= 0):
            raise bad("--bond", bond, "Bond numbers >= 0")
    for seed in args.seeds:
        if not is_seed(seed):
            raise bad("--seeds", seed, SEED_RANGE)
    if args.jobs is not None and args.jobs < 1:
        raise bad("--jobs", args.jobs, "an integer >= 1")
    repeated = sorted({b for b in args.bond if args.bond.count(b) > 1}) + sorted(
        {s for s in args.seeds if args.seeds.count(s) > 1}
    )
    if repeated:
        raise ValueError(f"invalid value for `--bond`/`--seeds`: {repeated[0]!r} given twice")


#: The folder of a yield-height directory that holds one finished (seed, B)
#: each, so that an interrupted command goes on where it stopped.
PARTS = "parts"


def _part_path(out: Path, seed: int, bond: float) -> Path:
    return out / PARTS / f"s{seed}-B{bond!r}.json"


def _read_parts(out: Path, options: dict[str, Any]) -> dict[tuple[int, float], dict[str, Any]]:
    """The finished (seed, B) of an earlier command in ``out``, made with the
    same ``options``; another command's are an error (its trials would be
    mixed with these), naming the first option that differs."""
    done: dict[tuple[int, float], dict[str, Any]] = {}
    folder = out / PARTS
    if not folder.is_dir():
        return done
    for path in sorted(folder.glob("s*-B*.json")):
        try:
            part = json.loads(path.read_text())
            key = (int(part["row"]["seed"]), float(part["row"]["bond"]))
            theirs = part["options"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(
                f"{path}: not a yield-height part ({type(e).__name__}: {e}); "
                "remove it to compute that seed and Bond number again"
            ) from None
        differ = [k for k in options if theirs.get(k) != options[k]]
        if differ:
            k = differ[0]
            raise ValueError(
                f"{out} holds yield-height trials made with {k} = {theirs.get(k)!r}, "
                f"where this command has {options[k]!r} ({path.name}); "
                "use another --out, or the same options to go on with them"
            )
        done[key] = part
    return done


def _solve_part(
    dep_path: str,
    bond: float,
    bracket_d: tuple[float, float, float],
    trial_kw: dict[str, Any],
    options: dict[str, Any],
    part_path: str,
) -> dict[str, Any]:
    """One seed at one Bond number: the bisection, its reading, written to
    ``part_path`` atomically (a worker's task; picklable arguments).
    ``bracket_d``: lo, hi and tol in the deposit's mean diameters."""
    from granstep.atomic import write_text_atomic
    from granstep.runs import open_run

    dep = open_run(dep_path)
    seed, dd = int(dep.meta["seed"]), float(dep.meta["d"])
    lo, hi, tol = (x * dd for x in bracket_d)
    h_y, (lo_b, hi_b), trials = seed_yield_height(dep, bond, lo, hi, tol, **trial_kw)
    # The lowest failing trial's angles; the model reads its failure line
    # (a block's y-on-x angle is not a failure plane's).
    failing = [t for t in trials if not t.stands]
    low = min(failing, key=lambda t: t.height) if failing else None
    line = None if low is None else low.alpha_line_deg
    row = (
        {"seed": seed, "bond": bond, "d": dd, "H_y": h_y, "lo": lo_b, "hi": hi_b}
        | {"alpha_deg": None if low is None else low.alpha_deg, "alpha_line_deg": line}
        | {"t_fail_T": None if low is None else low.t_fail_T}
        | model_reading(h_y, line, bond, dd)
    )
    part = {"options": options, "row": row, "trials": [asdict(t) for t in trials]}
    write_text_atomic(part_path, json.dumps(part, indent=1))
    return part


def _make_deposit(cfg: Any, seed: int, path: str, height: float) -> str:
    tall_deposit(cfg, seed, path, height)
    return path


def _run_tasks(jobs: int, fn: Callable[..., Any], tasks: list[tuple[Any, ...]]) -> list[Any]:
    """``fn(*task)`` for each task, ``jobs`` processes at a time (in this
    process for one job); the results in the tasks' order, whatever the
    order they finish in."""
    if jobs <= 1 or len(tasks) <= 1:
        return [fn(*task) for task in tasks]
    from granstep.sweep import LocalExecutor

    # The sweep's pool: workers die with this process, none left writing.
    pool = LocalExecutor(min(jobs, len(tasks)))
    interrupted = False
    try:
        futures = [pool.submit(f"task-{k}", fn, *task) for k, task in enumerate(tasks)]
        return [f.result() for f in futures]
    except BaseException:
        interrupted = True
        raise
    finally:
        pool.close(cancel=interrupted)


def _handler(args: argparse.Namespace) -> int:
    from granstep.config import StepConfig
    from granstep.figures import save_figure

    out = Path(args.out)
    base = StepConfig.paper()
    d = base.mean_diameter
    # (`is None`, not `or`: --hi 0 or --tol 0 is an error, not the default.)
    cfg = base.replace(width=16 * d) if args.quick else base
    hi = (20.0 if args.quick else 80.0) if args.hi is None else args.hi
    tol = 1.0 if args.tol is None else args.tol
    # Checked before the runs (minutes to hours): bad input fails at once.
    _check_options(args, hi, tol)
    # Read before the runs (minutes to hours): a bad --metrics fails at once.
    reference = _reference_fit(args.metrics) if args.metrics else None
    # What a (seed, B)'s trials depend on beside the seed's deposit.
    options = {
        "width_d": cfg.width / d,
        "lo_d": args.lo,
        "hi_d": hi,
        "tol_d": tol,
        "r_th": args.r_th,
        "fraction": args.fraction,
        "by_T": args.by_T,
    }
    done = _read_parts(out, options)
    asked = [(s, b) for s in args.seeds for b in args.bond]
    todo = [key for key in asked if key not in done]
    jobs = args.jobs or os.cpu_count() or 1
    if len(todo) < len(asked):
        print(
            f"{len(asked) - len(todo)} (seed, B) already done in {out / PARTS}; {len(todo)} to go"
        )
    # The deposits first (one per seed, reused if complete), then every
    # (seed, B) as a task of its own: 7 Bond numbers of 6 seeds keep two
    # cores busy to the end, where one task per seed would not.
    seeds = sorted({s for s, _ in todo})
    deposit_dir = {s: str(out / f"deposit-s{s}") for s in args.seeds}
    _run_tasks(jobs, _make_deposit, [(cfg, s, deposit_dir[s], (hi + 2) * d) for s in seeds])
    trial_kw = {"r_th": args.r_th, "fraction": args.fraction, "by_T": args.by_T}
    tasks = []
    for s, b in todo:
        bracket_d = (args.lo, hi, tol)
        tasks.append((deposit_dir[s], b, bracket_d, trial_kw, options, str(_part_path(out, s, b))))
    for (s, b), part in zip(todo, _run_tasks(jobs, _solve_part, tasks), strict=True):
        done[(s, b)] = part
    parts = [done[key] for key in asked]
    trials = [t for part in parts for t in part["trials"]]
    per_seed = pl.DataFrame([part["row"] for part in parts], infer_schema_length=None)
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
            pl.col("t_fail_T").mean(),
            pl.len().alias("n_seeds"),
        )
        .sort("bond")
    )
    write_parquet_atomic(pl.DataFrame(trials, infer_schema_length=None), out / "trials.parquet")
    write_parquet_atomic(per_seed, out / "yield_height_per_seed.parquet")
    write_parquet_atomic(summary, out / "yield_height.parquet")
    save_figure(fig_yield_height(summary, reference), out, "yield_height")
    print(summary)
    return 0
