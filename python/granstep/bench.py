"""``granstep bench``: granstep against pymunk, Siconos (when installed) and itself, in one session.

Everything is measured in one process session on one machine and reported as
ratios, because the machines granstep runs on are shared and noisy: absolute
times from different runs are not comparable, ratios within a run mostly are.

* **pymunk** (Chipmunk2D): the disks of a granstep deposit (sizes, masses
  0.1 pi r^2, friction 0.2, gravity, dt = 2e-4 s; walls as static segments,
  glued floor disks as static circles), settled in both engines, then the same
  number of steps in each: time per step at equal iteration counts, and each
  engine at its default (granstep converged to its tolerance, pymunk at 10
  iterations) with the largest overlap each leaves, in units of d.
* **Siconos** (``fc2d_nsgs``, Debian's ``python3-siconos``, run by the
  system ``python3`` in a subprocess; not a dependency: without it the
  section is skipped with a note): the frictional contact problem
  (W, q, mu) of one granstep step, rebuilt from the step's contacts, solved by
  Siconos' 2D NSGS and by granstep's NLGS at the same tolerance.
* **granstep itself**: a reduced deposit, a collapse of it to 2T; with
  ``--full`` the reference deposit and its collapse to 2T; ``granstep
  reproduce --quick`` when that command exists.
* **sweep orders, relaxation and Anderson mixing**: mean NLGS iterations per
  collapse step.
* **threads**: collapse steps of one run at 1 and 2 threads from one state,
  and whole collapses to 2T at 1 and 2 threads in turn.

With ``--full`` the comparisons are made on the reference (5572-grain)
deposit, the size of the calibration figures of docs/performance.md.

Results go to ``<out>/bench.json``; a table of ratios is printed.

Usage: ``granstep bench [--quick] [--full] [--out bench-output]`` or
``python -m granstep.bench``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from granstep.atomic import write_text_atomic

__all__ = ["main", "run_benchmarks"]

SWEEP_ORDERS = ("natural", "interleaved", "random", "forward_backward", "banded")
RELAXATIONS = (0.9, 1.0, 1.2, 1.4)
#: (anderson_depth, anderson_interval) of the sweeps table; depth 0 is the plain NLGS.
ANDERSON = ((0, 2), (1, 2), (2, 2), (2, 4), (3, 6))
#: energy_interval of the sweeps table's energy-step rows.
ENERGY = (4, 5)


# --------------------------------------------------------------------------- machine


def _machine() -> dict[str, Any]:
    model = platform.processor() or "unknown"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
                break
    except (OSError, subprocess.SubprocessError):
        pass
    from granstep import _core

    return {
        "nproc": os.cpu_count(),
        "cpu_model": model,
        "platform": platform.platform(),
        # The NLGS updates four contacts per register where the processor has
        # AVX: same results, other timings.
        "four_row_updates": bool(_core.four_row_updates()),
        # What a barrier and a body shared by two band threads cost (30-520
        # ns on a host where two threads gave 1.1-1.6x): None on one core.
        "core_round_trip_ns": _core.core_round_trip_ns(),
    }


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


# --------------------------------------------------------------------------- set-up


def _configs(quick: bool) -> Any:
    from granstep import StepConfig

    if quick:
        # About 120 grains, 12 d wide: deposits in a second or two.
        return StepConfig.demo().replace(grains=120, width=0.06)
    return StepConfig.demo()


def _scene_params(scene: Any) -> dict[str, Any]:
    params = dict(scene.params)
    return params


def _single_thread(scene: Any) -> None:
    """Pins the kernel to one thread when it has a ``threads`` parameter."""
    if "threads" in scene.params:
        scene.set_params(threads=1)


def _deposit(cfg: Any, out: Path, seed: int = 1) -> tuple[Any, float]:
    import granstep

    if out.exists():
        shutil.rmtree(out)
    t = time.perf_counter()
    run = granstep.deposit(cfg, seed=seed, out=out)
    return run, time.perf_counter() - t


def _load_scene(run: Any) -> Any:
    from granstep import Scene

    scene = Scene.load(run.path / "checkpoint.bin")
    _single_thread(scene)
    return scene


def _right_wall(run: Any) -> int:
    """Index of the temporary right wall (the deposit adds floor, left, right)."""
    return 2


def _overlap_d(pos: np.ndarray, radius: np.ndarray, width: float | None, d: float) -> float:
    """Largest overlap, over d, of disks with each other and with the walls."""
    from scipy.spatial import cKDTree

    worst = 0.0
    pairs = cKDTree(pos).query_pairs(r=2.0 * float(radius.max()), output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        dist = np.hypot(*(pos[i] - pos[j]).T)
        worst = max(worst, float(np.max(radius[i] + radius[j] - dist)))
    worst = max(worst, float(np.max(radius - pos[:, 1])))  # floor y = 0
    worst = max(worst, float(np.max(radius - pos[:, 0])))  # left wall x = 0
    if width is not None:
        worst = max(worst, float(np.max(pos[:, 0] + radius - width)))
    return max(worst, 0.0) / d


# --------------------------------------------------------------------------- pymunk


def _pymunk_space(scene: Any, width: float, floor_end: float, height: float) -> Any:
    import pymunk

    space = pymunk.Space()
    space.gravity = tuple(scene.params["gravity"])
    # Chipmunk's defaults are in pixels: a slop of 0.1 would be 20 grain
    # diameters here. Allow 1e-3 d of resting overlap instead.
    space.collision_slop = 1e-3 * scene.mean_diameter
    # Chipmunk multiplies the two shapes' friction: sqrt(0.2) each gives mu = 0.2.
    mu = math.sqrt(scene.params["friction"])
    pos, radius, mass, fixed = scene.positions, scene.radii, scene.masses, scene.fixed
    static = space.static_body
    shapes = []
    top = 10.0 * height
    for a, b in (((-width, 0.0), (floor_end, 0.0)), ((0.0, 0.0), (0.0, top))):
        shapes.append(pymunk.Segment(static, a, b, 0.0))
    shapes.append(pymunk.Segment(static, (width, 0.0), (width, top), 0.0))
    bodies = []
    for k in range(len(radius)):
        r = float(radius[k])
        if fixed[k]:
            shapes.append(pymunk.Circle(static, r, offset=(float(pos[k, 0]), float(pos[k, 1]))))
            continue
        m = float(mass[k])
        body = pymunk.Body(m, pymunk.moment_for_circle(m, 0.0, r))
        body.position = (float(pos[k, 0]), float(pos[k, 1]))
        shape = pymunk.Circle(body, r)
        bodies.append(body)
        shapes.append(shape)
        space.add(body)
    for s in shapes:
        s.friction = mu
        s.elasticity = 0.0
    space.add(*shapes)
    space._granstep_bodies = bodies  # type: ignore[attr-defined]
    space._granstep_radii = np.array([float(radius[k]) for k in range(len(radius)) if not fixed[k]])  # type: ignore[attr-defined]
    return space


def _pymunk_positions(space: Any) -> np.ndarray:
    return np.array([tuple(b.position) for b in space._granstep_bodies])


def _time_granstep(scene: Any, steps: int) -> tuple[float, float, float]:
    """Seconds per step, mean iterations, largest kernel overlap (d) over `steps` steps."""
    its = 0
    worst = 0.0
    t = time.perf_counter()
    for _ in range(steps):
        scene.step()
        last = scene.last_step
        its += last["iterations"]
        worst = max(worst, last["max_overlap_d"])
    return (time.perf_counter() - t) / steps, its / steps, worst


def _time_pymunk(space: Any, steps: int, dt: float) -> float:
    t = time.perf_counter()
    for _ in range(steps):
        space.step(dt)
    return (time.perf_counter() - t) / steps


def bench_pymunk(dep: Any, quick: bool) -> dict[str, Any]:
    try:
        import pymunk
    except ImportError:
        return {"available": False, "note": "pymunk is not installed (pip install pymunk)"}
    base = _load_scene(dep)
    cfg = dep.config
    d = base.mean_diameter
    dt = base.dt
    width = float(dep.meta["R"])
    height = float(dep.meta["H"])
    floor_end = float(cfg.floor_length) * width
    settle, steps, rounds = (100, 10, 1) if quick else (1000, 50, 3)
    moving = ~base.fixed

    space = _pymunk_space(base, width, floor_end, height)
    space.iterations = 10
    _time_pymunk(space, settle, dt)  # pymunk finds its own equilibrium
    gs = base.copy()
    _single_thread(gs)
    gs.step(settle)

    fixed_rows = []
    for k in (10, 50, 100):
        gs_k = gs.copy()
        _single_thread(gs_k)
        gs_k.set_params(tolerance=1e-30, max_iterations=k)
        space.iterations = k
        g_times, p_times = [], []
        for _ in range(rounds):
            g_times.append(_time_granstep(gs_k, steps)[0])
            p_times.append(_time_pymunk(space, steps, dt))
        g, p = statistics.median(g_times), statistics.median(p_times)
        fixed_rows.append(
            {
                "iterations": k,
                "granstep_ms": 1e3 * g,
                "pymunk_ms": 1e3 * p,
                "pymunk_over_granstep": p / g,
            }
        )

    # Each engine at its default: granstep converged, pymunk at 10 iterations.
    space.iterations = 10
    g_times, p_times, g_its, g_over = [], [], [], 0.0
    for _ in range(rounds):
        t, it, ov = _time_granstep(gs, steps)
        g_times.append(t)
        g_its.append(it)
        g_over = max(g_over, ov)
        p_times.append(_time_pymunk(space, steps, dt))
    g, p = statistics.median(g_times), statistics.median(p_times)
    gs_pos = gs.positions[moving]
    default = {
        "granstep_ms": 1e3 * g,
        "granstep_mean_iterations": statistics.fmean(g_its),
        "granstep_tolerance": gs.params["tolerance"],
        "pymunk_ms": 1e3 * p,
        "pymunk_iterations": 10,
        "pymunk_over_granstep": p / g,
        "granstep_max_overlap_d": _overlap_d(gs_pos, gs.radii[moving], width, d),
        "granstep_kernel_max_overlap_d": g_over,
        "pymunk_max_overlap_d": _overlap_d(
            _pymunk_positions(space), space._granstep_radii, width, d
        ),
    }
    return {
        "available": True,
        "version": pymunk.version,
        "chipmunk_version": pymunk.chipmunk_version,
        "grains": int(moving.sum()),
        "settle_steps": settle,
        "timed_steps": steps,
        "rounds": rounds,
        "collision_slop_d": 1e-3,
        "fixed_iterations": fixed_rows,
        "default": default,
        "note": "time per step, median over rounds of alternating blocks; "
        "granstep with tolerance = 1e-30 and max_iterations = k for the fixed rows",
    }


# --------------------------------------------------------------------------- Siconos

_SICONOS_PROBE = "import siconos, siconos.numerics, scipy.sparse; print(siconos.__version__)"

_SICONOS_SOLVE = r"""
import json, sys, time, warnings
import numpy as np, scipy.sparse as sp
import siconos.numerics as sn
warnings.simplefilter("ignore")
with np.load(sys.argv[1]) as npz:
    data = {key: npz[key] for key in npz.files}
m = 2 * len(data["mu"])
W = sp.coo_matrix((data["vals"], (data["rows"], data["cols"])), shape=(m, m)).tocsc()
W.indices = W.indices.astype(np.int64)
W.indptr = W.indptr.astype(np.int64)
rc, sbm = sn.SBM_from_csparse(2, sn.NM_csc(sn.NumericsMatrix(W)))
M = sn.NM_new_SBM(m, m, sbm)
q, mu = np.ascontiguousarray(data["q"]), np.ascontiguousarray(data["mu"])
problem = sn.FrictionContactProblem(2, M, q, mu)
tol = float(data["tol"])


def nsgs(r0, max_iter, stop=None):
    # A solve under a second is timed three times, the median kept (the same
    # rule as granstep's side: one short timing is at the mercy of the host).
    run = nsgs_once(r0, max_iter, stop)
    if run["seconds"] < 1.0:
        times = [run["seconds"]] + [nsgs_once(r0, max_iter, stop)["seconds"] for _ in range(2)]
        run["seconds"] = sorted(times)[1]
    return run


def nsgs_once(r0, max_iter, stop=None):
    return nsgs_run(r0, max_iter, stop)[1]


def nsgs_run(r0, max_iter, stop=None):
    # The iterate and what the run reports; `stop` replaces the tolerance.
    opts = sn.SolverOptions(sn.SICONOS_FRICTION_2D_NSGS)
    opts.dparam[sn.SICONOS_DPARAM_TOL] = tol if stop is None else stop
    opts.iparam[sn.SICONOS_IPARAM_MAX_ITER] = int(max_iter)
    r = np.array(r0, dtype=float)
    v = np.zeros(m)
    t = time.perf_counter()
    info = sn.fc2d_driver(problem, r, v, opts)
    seconds = time.perf_counter() - t
    return r, {
        "info": int(info),
        "seconds": seconds,
        "iterations": int(opts.iparam[sn.SICONOS_IPARAM_ITER_DONE]),
        "error": float(opts.dparam[sn.SICONOS_DPARAM_RESIDU]),
    }


def error_trace(r0, lowest, cap):
    # Siconos' error after k iterations, every k up to 100 then every 10th, up
    # to `cap` or the first within `lowest`: short runs, each continued from
    # the last one's iterate (NSGS keeps no other state, so this is one run,
    # bit for bit: each count found is run again from r0 and compared).
    r, k, points = np.array(r0, dtype=float), 0, []
    while k < cap:
        n = 1 if k < 100 else 10
        r, run = nsgs_run(r, n, stop=0.0)
        k += n
        points.append((k, run["error"]))
        if run["error"] <= lowest:
            break
    return points


def accuracy(r0, tols, cap):
    # For each tolerance: the fewest iterations within it and their time.
    points = error_trace(r0, min(tols), cap)
    rows = []
    for t in tols:
        k = next((k for k, e in points if e <= t), None)
        if k is None:
            rows.append({"tol": t, "siconos": None})
            continue
        # Exactly k iterations (a tolerance of 0 never stops a run early):
        # its error must be the traced one, bit for bit.
        run = nsgs(r0, k, stop=0.0)
        run["traced_error"] = dict(points)[k]
        rows.append({"tol": t, "siconos": run})
    return {"trace": points, "rows": rows}


def fewest_iterations(r0, cap=100000):
    # The smallest k whose k-th NSGS iterate has error <= tol in Siconos'
    # own measure (doubling, then bisection; each run starts again from r0);
    # the search runs once each, the answer is timed as nsgs times.
    k, run = 1, nsgs_once(r0, 1)
    while run["error"] > tol and k < cap:
        lo, k = k, min(2 * k, cap)
        run = nsgs_once(r0, k)
    if run["error"] > tol:
        return None
    lo = k // 2 if k > 1 else 0
    while k - lo > 1:
        mid = (lo + k) // 2
        trial = nsgs_once(r0, mid)
        if trial["error"] <= tol:
            k, run = mid, trial
        else:
            lo = mid
    return nsgs(r0, k)


out = {}
# "from_granstep" starts from granstep's impulses: a cross-check of the rebuilt
# problem (it should stop at once if granstep's solution is one in Siconos' measure).
starts = (("cold", np.zeros(m)), ("warm", data["r_warm"]), ("from_granstep", data["r_granstep"]))
for name, r0 in starts:
    out[name] = nsgs(r0, int(data["max_iter"]))
# One measure for both solvers: Siconos' fc2d error (max_iter = 0 evaluates
# the given impulses without iterating), of granstep's iterates after k sweeps
# and of Siconos' own after k iterations.
out["common"] = {}
for name, r0 in starts[:2]:
    errors = [nsgs_once(z, 0)["error"] for z in data[f"gs_{name}_iterates"]]
    out["common"][name] = {"siconos": fewest_iterations(r0), "granstep_errors": errors}
# The same at other tolerances, and at the error of granstep's converged
# solution (the accuracy its own test gives a run's step).
solution_error = nsgs_once(data["r_granstep"], 0)["error"]
tols = sorted({*map(float, data["accuracy_tols"]), solution_error}, reverse=True)
out["accuracy"] = {
    name: {"granstep_solution_error": solution_error,
           **accuracy(r0, tols, int(data["accuracy_cap"]))}
    for name, r0 in starts[:2]
}
print(json.dumps(out))
"""


def _format_common(c: dict[str, Any]) -> str:
    gs, si = c["granstep"], c["siconos"]
    if gs is None or si is None:
        return "not reached " + ("by granstep" if gs is None else "by Siconos")
    text = (
        f"siconos {1e3 * si['seconds']:.2f} ms / {si['iterations']} it, "
        f"granstep {1e3 * gs['seconds']:.2f} ms / {gs['iterations']} it, "
        f"ratio {c['time_ratio']:.1f}"
    )
    any_sweep = c.get("granstep_any_sweep")
    if any_sweep is not None and any_sweep["iterations"] != gs["iterations"]:
        text += (
            f" (at any sweep: {1e3 * any_sweep['seconds']:.2f} ms / "
            f"{any_sweep['iterations']} it, ratio {c['time_ratio_any_sweep']:.1f})"
        )
    return text


def _format_accuracy(start: str, acc: dict[str, Any]) -> str:
    """The accuracy curve of one start as table lines."""
    text = (
        f"\n    {start}, time to each tolerance in Siconos' error (granstep's converged "
        f"solution: {acc['granstep_solution_error']:.2e}; Siconos traced to "
        f"{acc['siconos_traced_to']} it):"
        f"\n      {'tol':>9} {'Siconos':>16} {'granstep':>16} {'ratio':>7}"
        f"   at any sweep"
    )
    for row in acc["rows"]:
        si, gs, gsa = row["siconos"], row["granstep"], row["granstep_any_sweep"]

        def cell(run: dict[str, Any] | None) -> str:
            if run is None:
                return f"{'not reached':>16}"
            return f"{run['iterations']:>5} it {1e3 * run['seconds']:>7.2f} ms"

        def num(x: float | None) -> str:
            return f"{x:>7.1f}" if x is not None else f"{'-':>7}"

        text += f"\n      {row['tol']:>9.2e} {cell(si)} {cell(gs)} {num(row['time_ratio'])}"
        if gsa is not None and (gs is None or gsa["iterations"] != gs["iterations"]):
            text += f"   {cell(gsa).strip()}, {num(row['time_ratio_any_sweep']).strip()}"
    return text


def _siconos_python() -> tuple[str | None, str]:
    """The interpreter that has Siconos (the venv's or the system's), and a note."""
    why: dict[str, str] = {}
    for exe in (sys.executable, "/usr/bin/python3", shutil.which("python3") or ""):
        if not exe or not Path(exe).exists() or exe in why:
            continue
        try:
            p = subprocess.run(
                [exe, "-c", _SICONOS_PROBE], capture_output=True, text=True, timeout=60
            )
        except (OSError, subprocess.SubprocessError) as e:
            why[exe] = str(e)
            continue
        if p.returncode == 0:
            return exe, p.stdout.strip()
        # Which import failed: Siconos itself, or scipy beside it.
        lines = p.stderr.strip().splitlines()
        why[exe] = lines[-1] if lines else f"exit {p.returncode}"
    tried = "; ".join(f"{exe}: {reason}" for exe, reason in why.items())
    return None, (
        "Siconos is not importable (apt-get install python3-siconos python3-scipy)"
        + (f"; {tried}" if tried else "")
    )


def _contact_problem(scene: Any, before: Any) -> dict[str, np.ndarray]:
    """The fc2d problem (W, q, mu) granstep solved in its last step.

    ``before`` is a copy of the scene taken before that step (velocities at
    the beginning of the step, last step's impulses for the warm start).
    Local velocities: u = W r + q with W = H M^-1 H^T and
    q = H V_free + (max(0, g_p) / h, 0) per contact (SPEC.md section 2).
    """
    c = scene.contacts()
    h = scene.dt
    n = len(scene)
    g = np.asarray(scene.params["gravity"])
    fixed = before.fixed
    inv_m = np.where(fixed, 0.0, 1.0 / before.masses)
    r = before.radii
    inv_i = np.where(fixed, 0.0, 2.0 / (before.masses * r * r))
    v = np.zeros((n, 3))
    v[:, :2] = before.velocities
    v[:, 2] = before.angular_velocities
    v[~fixed, :2] += h * g
    i = c["i"].to_numpy()
    j = c["j"].to_numpy()
    wall = c["wall"].to_numpy()
    nx, ny = c["nx"].to_numpy(), c["ny"].to_numpy()
    gap = c["gap"].to_numpy()
    k = len(i)
    # H as triplets: rows 2a (normal), 2a+1 (tangent); columns 3 body + (x, y, spin).
    rows, cols, vals = [], [], []

    def put(row: np.ndarray, body: np.ndarray, comp: int, val: np.ndarray) -> None:
        rows.append(row)
        cols.append(3 * body + comp)
        vals.append(val)

    a = np.arange(k)
    put(2 * a, i, 0, nx)
    put(2 * a, i, 1, ny)
    put(2 * a + 1, i, 0, -ny)
    put(2 * a + 1, i, 1, nx)
    put(2 * a + 1, i, 2, -r[i])
    d = ~wall
    ad, jd = a[d], j[d]
    put(2 * ad, jd, 0, -nx[d])
    put(2 * ad, jd, 1, -ny[d])
    put(2 * ad + 1, jd, 0, ny[d])
    put(2 * ad + 1, jd, 1, -nx[d])
    put(2 * ad + 1, jd, 2, -r[jd])
    import scipy.sparse as sp

    H = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * k, 3 * n)
    )
    minv = np.repeat(inv_m, 3)
    minv[2::3] = inv_i
    W = (H @ sp.diags(minv) @ H.T).tocoo()
    q = H @ v.reshape(-1)
    q[0::2] += np.maximum(0.0, gap) / h
    # Warm start: last step's impulses of the pairs that persist.
    prev = before.contacts()
    key = {
        (int(a_), int(b_), bool(w_)): (fn, ft)
        for a_, b_, w_, fn, ft in zip(
            prev["i"].to_list(),
            prev["j"].to_list(),
            prev["wall"].to_list(),
            prev["fn"].to_list(),
            prev["ft"].to_list(),
            strict=True,
        )
    }
    r_warm = np.zeros(2 * k)
    for a_, (ii, jj, ww) in enumerate(zip(i.tolist(), j.tolist(), wall.tolist(), strict=True)):
        fn_ft = key.get((ii, jj, bool(ww)))
        if fn_ft is not None:
            r_warm[2 * a_] = max(0.0, fn_ft[0] * h)
            r_warm[2 * a_ + 1] = fn_ft[1] * h
    r_gs = np.empty(2 * k)
    r_gs[0::2] = c["fn"].to_numpy() * h
    r_gs[1::2] = c["ft"].to_numpy() * h
    return {
        "rows": W.row.astype(np.int64),
        "cols": W.col.astype(np.int64),
        "vals": W.data,
        "q": q,
        "mu": np.full(k, scene.params["friction"]),
        "r_warm": r_warm,
        "r_granstep": r_gs,
    }


#: Each timed solve of the Siconos comparison is run this many times (granstep
#: from a fresh copy of the scene each time, Siconos when it takes under a
#: second) and its median time kept: the results are the same each time, the
#: clock is not, and one timing of a few milliseconds is at the mercy of the
#: host (session 9: 6.8 ms in one bench for a solve that took 12.1 in another).
TIMED_REPEATS = 3


def _granstep_solve(scene: Any, warm: bool, threads: int = 1) -> dict[str, Any]:
    solves, walls = [], []
    for _ in range(TIMED_REPEATS):
        s = scene.copy()
        _single_thread(s)
        if threads > 1 and "threads" in s.params:
            s.set_params(threads=threads)
        if not warm:
            s.set_params(warm_start=False)
        t = time.perf_counter()
        s.step()
        walls.append(time.perf_counter() - t)
        solves.append(s.last_step["solve_seconds"])
    last, solve = s.last_step, float(np.median(solves))
    return {
        "seconds": solve,
        "seconds_each": solves,
        "step_seconds": float(np.median(walls)),
        "iterations": last["iterations"],
        "converged": last["converged"],
        "residual": last["residual"],
        "updates_per_s": last["iterations"] * last["contacts"] / max(solve, 1e-12),
    }


#: Sweep counts at which granstep's iterates are measured in Siconos' error:
#: every count up to 100 (the resolution of Siconos' own count, found by
#: bisection), then coarser. granstep checks its own convergence every
#: ``check_interval`` sweeps (10) and after the first: its check points.
COMMON_SWEEPS = (
    *range(1, 101),
    *range(110, 200, 10),
    *range(200, 1000, 50),
    *range(1000, 5001, 250),
)


def _granstep_iterates(before: Any, warm: bool) -> tuple[list[int], np.ndarray, list[float]]:
    """granstep's impulses (fc2d order) after k sweeps, for each k of COMMON_SWEEPS.

    Each is one step from ``before`` with ``tolerance = 1e-30`` and
    ``max_iterations = k``; also the solve time of each.
    """
    iterates, seconds = [], []
    for k in COMMON_SWEEPS:
        s = _fixed_sweeps_step(before, warm, k)
        c = s.contacts()
        z = np.empty(2 * c.height)
        z[0::2] = c["fn"].to_numpy() * s.dt
        z[1::2] = c["ft"].to_numpy() * s.dt
        iterates.append(z)
        seconds.append(s.last_step["solve_seconds"])
    return list(COMMON_SWEEPS), np.array(iterates), seconds


def _fixed_sweeps_step(before: Any, warm: bool, k: int) -> Any:
    """One step from a copy of ``before`` with exactly ``k`` sweeps, one thread."""
    s = before.copy()
    _single_thread(s)
    s.set_params(tolerance=1e-30, max_iterations=k, warm_start=warm)
    s.step()
    return s


def _retimer(before: Any, warm: bool) -> Callable[[int, float], float]:
    """The median solve time of ``k`` sweeps over the first timing and
    ``TIMED_REPEATS - 1`` more, each count timed once (several tolerances
    may ask for the same count: they get the same time)."""
    timed: dict[int, float] = {}

    def retime(k: int, first: float) -> float:
        if k not in timed:
            more = [
                _fixed_sweeps_step(before, warm, k).last_step["solve_seconds"]
                for _ in range(TIMED_REPEATS - 1)
            ]
            timed[k] = float(np.median([first, *more]))
        return timed[k]

    return retime


def _common_measure(
    errors: list[float],
    si: dict[str, Any] | None,
    sweeps: list[int],
    seconds: list[float],
    tol: float,
    check_interval: int,
    retime: Callable[[int, float], float] | None = None,
) -> dict[str, Any]:
    """Both solvers' fewest iterations to reach ``tol`` in Siconos' error measure.

    ``errors`` are Siconos' errors of granstep's iterates after each of
    ``sweeps``, ``si`` Siconos' own fewest iterations (None: not reached).
    granstep's is given twice: at its check points (where a solve can stop:
    the time a run would take if its test were Siconos'), and at any sweep
    (the same resolution as Siconos' count: the two algorithms compared).
    """

    def first(at: Any) -> dict[str, Any] | None:
        k = next((i for i, e in enumerate(errors) if e <= tol and at(sweeps[i])), None)
        if k is None:
            return None
        t = seconds[k] if retime is None else retime(sweeps[k], seconds[k])
        return {"iterations": sweeps[k], "seconds": t, "error": errors[k]}

    def ratio(gs: dict[str, Any] | None) -> float | None:
        return None if gs is None or si is None else si["seconds"] / max(gs["seconds"], 1e-12)

    gs = first(lambda k: k == 1 or k % check_interval == 0)
    any_sweep = first(lambda k: True)
    return {
        "granstep": gs,
        "siconos": si,
        "time_ratio": ratio(gs),
        "granstep_any_sweep": any_sweep,
        "time_ratio_any_sweep": ratio(any_sweep),
    }


#: The tolerances of the accuracy curve (Siconos' error measure), besides the
#: error of granstep's own converged solution, which the script adds.
ACCURACY_TOLERANCES = (1e-3, 3e-4, 1.666e-4, 1e-4, 5e-5, 2e-5, 1e-5)

#: Siconos' iterations traced for the accuracy curve at most.
ACCURACY_CAP = 2000


def _accuracy_curve(
    acc: dict[str, Any],
    errors: list[float],
    sweeps: list[int],
    seconds: list[float],
    check_interval: int,
    retime: Callable[[int, float], float] | None = None,
) -> dict[str, Any]:
    """The common measure at each tolerance of Siconos' accuracy trace."""
    rows = [
        {
            "tol": row["tol"],
            **_common_measure(
                errors, row["siconos"], sweeps, seconds, row["tol"], check_interval, retime
            ),
        }
        for row in acc["rows"]
    ]
    return {
        "granstep_solution_error": acc["granstep_solution_error"],
        "siconos_traced_to": acc["trace"][-1][0] if acc["trace"] else 0,
        "rows": rows,
    }


def bench_siconos(dep: Any, quick: bool, workdir: Path) -> dict[str, Any]:
    exe, note = _siconos_python()
    if exe is None:
        return {"available": False, "note": note}
    base = _load_scene(dep)
    tol = base.params["tolerance"]
    check = int(base.params["check_interval"])
    states = [("settled", base.copy())]
    flowing = base.copy()
    _single_thread(flowing)
    flowing.remove_wall(_right_wall(dep))
    flowing.step(20 if quick else 150)
    states.append(("collapse", flowing))
    problems = []
    for name, scene in states:
        before = scene.copy()
        _single_thread(before)
        gs_warm = _granstep_solve(scene, warm=True)
        gs_cold = _granstep_solve(scene, warm=False)
        gs_warm_2t = _granstep_solve(scene, warm=True, threads=2)
        stepped = scene.copy()
        _single_thread(stepped)
        stepped.step()
        prob = _contact_problem(stepped, before)
        sweeps, cold_iterates, cold_seconds = _granstep_iterates(before, warm=False)
        _, warm_iterates, warm_seconds = _granstep_iterates(before, warm=True)
        path = workdir / f"fc2d-{name}.npz"
        np.savez(
            path,
            tol=tol,
            max_iter=100000,
            accuracy_tols=np.array(ACCURACY_TOLERANCES),
            accuracy_cap=ACCURACY_CAP,
            gs_cold_iterates=cold_iterates,
            gs_warm_iterates=warm_iterates,
            **prob,
        )
        try:
            p = subprocess.run(
                [exe, "-c", _SICONOS_SOLVE, str(path)],
                capture_output=True,
                text=True,
                timeout=3600,
            )
        except subprocess.TimeoutExpired:
            problems.append({"name": name, "error": "Siconos timed out (1 h)"})
            continue
        if p.returncode != 0:
            problems.append({"name": name, "error": p.stderr.strip()[-2000:]})
            continue
        sic = json.loads(p.stdout.strip().splitlines()[-1])
        contacts = len(prob["mu"])
        for run in ("cold", "warm", "from_granstep"):
            s = sic[run]
            s["updates_per_s"] = s["iterations"] * contacts / max(s["seconds"], 1e-12)
        common, accuracy = {}, {}
        for start, secs in (("cold", cold_seconds), ("warm", warm_seconds)):
            retime = _retimer(before, start == "warm")
            errors = sic["common"][start]["granstep_errors"]
            common[start] = _common_measure(
                errors, sic["common"][start]["siconos"], sweeps, secs, tol, check, retime
            )
            common[start]["granstep_errors"] = [
                {"sweeps": n, "error": e} for n, e in zip(sweeps, errors, strict=True)
            ]
            accuracy[start] = _accuracy_curve(
                sic["accuracy"][start], errors, sweeps, secs, check, retime
            )
            accuracy[start]["siconos_trace"] = sic["accuracy"][start]["trace"]
        del sic["common"], sic["accuracy"]
        problems.append(
            {
                "name": name,
                "contacts": contacts,
                "tolerance": tol,
                "granstep_warm": gs_warm,
                "granstep_cold": gs_cold,
                "granstep_warm_2_threads": gs_warm_2t,
                "siconos": sic,
                "time_ratio_cold": sic["cold"]["seconds"] / max(gs_cold["seconds"], 1e-12),
                "time_ratio_warm": sic["warm"]["seconds"] / max(gs_warm["seconds"], 1e-12),
                "time_ratio_warm_2_threads": sic["warm"]["seconds"]
                / max(gs_warm_2t["seconds"], 1e-12),
                "common_measure": common,
                "accuracy": accuracy,
            }
        )
    return {
        "available": True,
        "version": note,
        "python": exe,
        "solver": "fc2d_nsgs (SICONOS_FRICTION_2D_NSGS), sparse-block W",
        "note": "Siconos' tolerance is on its own error measure (fc2d_compute_error), "
        "granstep's on the QM/16 test: same number, different measures; "
        "'from_granstep' is Siconos started from granstep's impulses; "
        "'common_measure': each solver's fewest iterations (granstep: at its check "
        "points, and at any sweep) whose iterate has Siconos' error <= tolerance, "
        "and their time; 'accuracy': the same at each of ACCURACY_TOLERANCES and at "
        "the error of granstep's converged solution (Siconos traced every iteration "
        "to 100, then every 10th, up to ACCURACY_CAP); every timed solve is the "
        "median of TIMED_REPEATS runs (Siconos' when under a second)",
        "timed_repeats": TIMED_REPEATS,
        "problems": problems,
    }


# --------------------------------------------------------------------------- granstep itself


def _collapse(
    dep: Any, out: Path, bond: float = 0.0, solver: dict[str, Any] | None = None
) -> dict[str, Any]:
    """A collapse of ``dep`` to 2T into ``out``, timed: its wall time split
    as the kernel times its steps (the NLGS, the rest of the steps) and
    what the run adds between them (frames, log, checkpoints)."""
    import granstep

    if out.exists():
        shutil.rmtree(out)
    until = 2.0 * float(dep.meta["T"])
    t = time.perf_counter()
    run = granstep.collapse(dep, bond=bond, until=until, out=out, solver=solver)
    wall = time.perf_counter() - t
    steps = run.steps
    nlgs, rest = float(steps["solve_s"].sum()), float(steps["detect_s"].sum())
    return {
        "bond": bond,
        "until_s": until,
        "wall_s": wall,
        "steps": steps.height,
        "ms_per_step": 1e3 * wall / max(steps.height, 1),
        "mean_iterations": float(steps["iterations"].mean()),
        "max_iterations": int(steps["iterations"].max()),
        "max_overlap_d": float(steps["max_overlap_d"].max()),
        "nlgs_s": nlgs,
        "rest_s": rest,
        "between_steps_s": wall - nlgs - rest,
    }


def _deposit_summary(run: Any, wall: float) -> dict[str, Any]:
    steps = run.steps
    return {
        "grains": int(run.meta["grains"]),
        "wall_s": wall,
        "steps": steps.height,
        "ms_per_step": 1e3 * wall / max(steps.height, 1),
        "time_to_rest_s": float(run.meta["time_to_rest"]),
        "mean_iterations": float(steps["iterations"].mean()),
    }


def _reproduce_quick(workdir: Path) -> dict[str, Any]:
    exe = shutil.which("granstep") or str(Path(sys.executable).with_name("granstep"))
    try:
        help_ = subprocess.run(
            [exe, "reproduce", "--help"], capture_output=True, text=True, timeout=120
        )
    except (OSError, subprocess.SubprocessError):
        help_ = None
    if help_ is None or help_.returncode != 0:
        return {"available": False, "note": "`granstep reproduce` does not exist yet: skipped"}
    out = workdir / "reproduce-quick"
    t = time.perf_counter()
    p = subprocess.run(
        [exe, "reproduce", "--quick", "--out", str(out)], capture_output=True, text=True
    )
    return {
        "available": True,
        "returncode": p.returncode,
        "wall_s": time.perf_counter() - t,
        "command": f"granstep reproduce --quick --out {out}",
    }


def bench_self(
    dep: Any,
    dep_wall: float,
    quick: bool,
    work: Path,
    paper: tuple[Any, float] | None = None,
) -> dict[str, Any]:
    res: dict[str, Any] = {
        "deposit_reduced": _deposit_summary(dep, dep_wall),
        "collapse_reduced_2T": _collapse(dep, work / "collapse-reduced"),
    }
    if paper is not None:
        ref, wall = paper
        res["deposit_paper"] = _deposit_summary(ref, wall)
        res["collapse_paper_2T"] = _collapse(ref, work / "collapse-paper")
    if quick:
        res["reproduce_quick"] = {"available": False, "note": "not run with --quick"}
    else:
        res["reproduce_quick"] = _reproduce_quick(work)
    return res


# --------------------------------------------------------------------------- sweep orders


def _iterations_over(s: Any, steps: int) -> dict[str, float]:
    """Steps `s` `steps` times: iterations per step, converged fraction, wall time."""
    its, conv = [], 0
    t = time.perf_counter()
    for _ in range(steps):
        s.step()
        last = s.last_step
        its.append(last["iterations"])
        conv += bool(last["converged"])
    wall = time.perf_counter() - t
    return {
        "mean_iterations": statistics.fmean(its),
        "max_iterations": max(its),
        "converged_fraction": conv / steps,
        "ms_per_step": 1e3 * wall / steps,
    }


def bench_sweep_orders(dep: Any, quick: bool) -> dict[str, Any]:
    """Mean iterations per collapse step, per sweep order and relaxation factor,
    and with the warm start on (the default) and off."""
    base = _load_scene(dep)
    base.remove_wall(_right_wall(dep))
    lead, steps = (10, 10) if quick else (100, 50)
    base.step(lead)  # into the flow: the first steps after the wall goes are quasi-static
    rows = []
    for order in SWEEP_ORDERS:
        for w in RELAXATIONS:
            s = base.copy()
            _single_thread(s)
            # The orders of the plain NLGS (Anderson mixing has its own rows).
            s.set_params(sweep_order=order, relaxation=w, anderson_depth=0, energy_interval=0)
            rows.append({"sweep_order": order, "relaxation": w, **_iterations_over(s, steps)})
    anderson_rows = []
    for depth, interval in ANDERSON:
        s = base.copy()
        _single_thread(s)
        s.set_params(anderson_depth=depth, anderson_interval=interval, energy_interval=0)
        anderson_rows.append(
            {
                "anderson_depth": depth,
                "anderson_interval": interval,
                "energy_interval": 0,
                **_iterations_over(s, steps),
            }
        )
    for every in ENERGY:
        s = base.copy()
        _single_thread(s)
        s.set_params(anderson_depth=0, energy_interval=every)
        anderson_rows.append(
            {
                "anderson_depth": 0,
                "anderson_interval": s.params["anderson_interval"],
                "energy_interval": every,
                **_iterations_over(s, steps),
            }
        )
    warm_rows = []
    for warm in (True, False):
        s = base.copy()
        _single_thread(s)
        s.set_params(warm_start=warm)
        warm_rows.append({"warm_start": warm, **_iterations_over(s, steps)})
    return {
        "steps": steps,
        "lead_steps": lead,
        "bond": 0.0,
        "tolerance": base.params["tolerance"],
        "rows": rows,
        "anderson_rows": anderson_rows,
        "warm_start_rows": warm_rows,
    }


# --------------------------------------------------------------------------- threads


# Below this many grains a run's steps are too short for two threads: the
# bands are a few grains wide and the stages around the sweeps stay on one
# thread (parts of at least 1000 elements, cdsolver's fork.rs).
THREADS_PAY_FROM_GRAINS = 2000


def _whole_runs(dep: Any, work: Path, pairs: int) -> dict[str, Any]:
    """Whole collapses of ``dep`` to 2T at B = 0, frames recorded, through
    :func:`granstep.collapse` at 1 and 2 threads in turn (``pairs`` of each):
    the speed-up a user gets on one run, its recording included, where the
    blocks above time steps alone. Each run's wall time is split as the
    kernel times its steps: the NLGS, the rest of the steps (detection,
    set-up, store) and what the run adds between steps (frames, log,
    checkpoints)."""
    import polars as pl

    import granstep

    runs: list[dict[str, Any]] = []
    last_frames: dict[int, list[Any]] = {1: [], 2: []}
    for p in range(pairs):
        for k in (1, 2):
            out = work / f"whole-{k}-{p}"
            runs.append({"threads": k, "pair": p, **_collapse(dep, out, solver={"threads": k})})
            run = granstep.open_run(out)
            n_frames = int(run.frames.select(pl.col("frame").max()).collect().item())
            last_frames[k].append(run.frame(n_frames).select("x", "y").to_numpy())
            shutil.rmtree(out)
    wall = {k: [r["wall_s"] for r in runs if r["threads"] == k] for k in (1, 2)}
    ratios = [a / b for a, b in zip(wall[1], wall[2], strict=True)]
    return {
        "until_s": runs[0]["until_s"],
        "pairs": pairs,
        "runs": runs,
        "speedups": ratios,
        "speedup": statistics.median(ratios),
        # The same thread count gives the same bits, run after run.
        "repeatable": all(np.array_equal(f, fs[0]) for fs in last_frames.values() for f in fs[1:]),
    }


def bench_threads(dep: Any, quick: bool, work: Path | None = None) -> dict[str, Any]:
    """Collapse steps at 1 and 2 threads from the same state, alternating blocks:
    ms per step (medians of the blocks) and the speed-up (the median of the
    rounds' block ratios).

    Between them, one thread on the banded order: the 2-thread arithmetic
    swept band after band, the same bits as 2 threads (checked on each
    round's final positions). Two threads over it is the threading alone;
    over the default order, what a user gets (the bands take a few more
    sweeps). With ``work``, also whole collapses at 1 and 2 threads
    (:func:`_whole_runs`, two pairs)."""
    base = _load_scene(dep)
    if "threads" not in base.params:
        return {"available": False, "note": "this kernel has no threads parameter"}
    base.remove_wall(_right_wall(dep))
    _single_thread(base)
    lead, block, rounds = (10, 5, 2) if quick else (100, 20, 5)
    # Each copy's first steps untimed: at two threads they are the world's
    # trial of its stages in parts and on one thread (16 steps, cdsolver's
    # fork::StagePlan), which a run makes once in thousands of steps.
    settle = 2 if quick else 20
    base.step(lead)
    # (threads, sweep order): None keeps the run's own order.
    runs: tuple[tuple[int, str | None], ...] = ((1, None), (1, "banded"), (2, None))
    times: dict[int, list[float]] = {i: [] for i in range(len(runs))}
    iters: dict[int, list[int]] = {i: [] for i in range(len(runs))}
    # Each step's NLGS and the rest (detection, set-up, store), as the
    # kernel times them: what scales with threads and what does not.
    solve: dict[int, list[float]] = {i: [] for i in range(len(runs))}
    rest: dict[int, list[float]] = {i: [] for i in range(len(runs))}
    # Timed steps whose stages ran on one thread (the world's choice).
    serial: dict[int, int] = {i: 0 for i in range(len(runs))}
    in_turn: dict[int, int] = {i: 0 for i in range(len(runs))}
    # The cores' distance is measured at every round: on a virtual machine
    # it can change within seconds (30-520 ns in session 9), and with it
    # what a second thread gives.
    from granstep import _core

    round_trips: list[float | None] = []
    same_bits: list[bool] = []
    for _ in range(rounds):
        round_trips.append(_core.core_round_trip_ns(5_000))
        finals = []
        for i, (k, order) in enumerate(runs):
            s = base.copy()
            s.set_params(threads=k)
            if order is not None:
                s.set_params(sweep_order=order)
            s.step(settle)
            t = time.perf_counter()
            for _ in range(block):
                s.step()
                iters[i].append(int(s.last_step["iterations"]))
                solve[i].append(float(s.last_step["solve_seconds"]))
                rest[i].append(float(s.last_step["detect_seconds"]))
                serial[i] += bool(s.last_step.get("stages_on_one_thread", False))
                in_turn[i] += bool(s.last_step.get("sweeps_on_one_thread", False))
            times[i].append((time.perf_counter() - t) / block)
            finals.append(s.positions.copy())
        same_bits.append(bool(np.array_equal(finals[1], finals[2])))
    ms = {i: 1e3 * statistics.median(v) for i, v in times.items()}

    # The speed-ups are medians over the rounds of two blocks' ratio (blocks
    # a few tens of milliseconds apart), which a burst of another tenant's
    # load distorts less than a ratio of medians.
    def over(a: int, b: int) -> list[float]:
        return [x / y for x, y in zip(times[a], times[b], strict=True)]

    whole = None if work is None else _whole_runs(dep, work, 2)
    return {
        "available": True,
        "grains": int(dep.meta["grains"]),
        "whole_runs": whole,
        "lead_steps": lead,
        "settle_steps": settle,
        "block_steps": block,
        "rounds": rounds,
        "nproc": os.cpu_count(),
        "core_round_trip_ns": round_trips,
        # What each fork of a 2-thread step pays (its stages in parts, the
        # banded solve): with the pool's thread asleep, and kept awake as
        # the kernel keeps it (33-40 and 1.3 us on session 24's machine).
        "fork_join_us": _core.fork_join_us(20 if quick else 200),
        # Each round's ratio (2 threads over 1) beside the round trip
        # measured just before it.
        "round_speedups": over(0, 2),
        # 2 threads over 1 on the banded order: the threading alone.
        "speedup_same_arithmetic": statistics.median(over(1, 2)),
        "same_bits": all(same_bits),
        "rows": [
            {
                "threads": k,
                "sweep_order": order or str(base.params.get("sweep_order", "")),
                "ms_per_step": ms[i],
                # Medians over the steps: the NLGS, and the rest of a step.
                "nlgs_ms": 1e3 * statistics.median(solve[i]),
                "rest_ms": 1e3 * statistics.median(rest[i]),
                "mean_iterations": statistics.fmean(iters[i]),
                "stages_on_one_thread": serial[i] / len(iters[i]),
                "sweeps_on_one_thread": in_turn[i] / len(iters[i]),
                "speedup": statistics.median(over(0, i)),
            }
            for i, (k, order) in enumerate(runs)
        ],
    }


# --------------------------------------------------------------------------- driver


#: The sections of a bench, in the order they run and print.
SECTIONS = ("pymunk", "siconos", "self", "sweep_orders", "threads")


def run_benchmarks(
    out: Path, quick: bool, full: bool = False, only: Sequence[str] | None = None
) -> dict[str, Any]:
    """Runs every benchmark in this process session and writes ``out/bench.json``.

    ``quick``: tiny sizes (a 120-grain step), a few seconds in all, for tests.
    ``full``: also the reference 5572-grain deposit and its collapse to 2T,
    and the comparisons (pymunk, Siconos, sweep orders, threads) are made on
    the reference deposit instead of the reduced one.
    ``only``: these of :data:`SECTIONS` alone (the deposits they need are
    made all the same).
    Returns the results (the contents of bench.json).
    """
    import granstep

    wanted = SECTIONS if only is None else tuple(only)
    unknown = [name for name in wanted if name not in SECTIONS]
    if unknown or not wanted:
        raise ValueError(f"invalid value for `only`: {list(wanted)!r} (some of {SECTIONS})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "runs"
    work.mkdir(exist_ok=True)
    cfg = _configs(quick)
    dep, dep_wall = _deposit(cfg, work / "deposit-reduced")
    paper = None
    if full:
        paper = _deposit(granstep.StepConfig.paper(), work / "deposit-paper")
    compared = dep if paper is None else paper[0]
    scene = _load_scene(compared)
    results: dict[str, Any] = {
        "meta": {
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "machine": _machine(),
            "granstep_version": granstep.__version__,
            "git_commit": _git_commit(),
            "python": sys.version.split()[0],
            "quick": quick,
            "full": full,
            "kernel_threads": scene.params.get("threads", "no threads parameter (serial NLGS)"),
        },
        "setup": {
            "grains": int(compared.meta["grains"]),
            "glued": int(compared.meta["glued"]),
            "d": float(compared.meta["d"]),
            "H": float(compared.meta["H"]),
            "T": float(compared.meta["T"]),
            "dt": float(compared.meta["dt"]),
            "settled_contacts": int(scene.contacts().height),
        },
    }
    results["meta"]["sections"] = list(wanted)
    if "pymunk" in wanted:
        results["pymunk"] = bench_pymunk(compared, quick)
    if "siconos" in wanted:
        with tempfile.TemporaryDirectory(prefix="granstep-bench-") as tmp:
            results["siconos"] = bench_siconos(compared, quick, Path(tmp))
    if "self" in wanted:
        results["self"] = bench_self(dep, dep_wall, quick, work, paper)
    if "sweep_orders" in wanted:
        results["sweep_orders"] = bench_sweep_orders(compared, quick)
    if "threads" in wanted:
        results["threads"] = bench_threads(compared, quick, work)
    results["targets"] = targets(results)
    write_text_atomic(out / "bench.json", json.dumps(results, indent=2, default=float) + "\n")
    return results


class Target(NamedTuple):
    """A target of issue 6 that the bench measures: ``key`` names it in
    :func:`targets`' rows; a measurement meets it at or above ``bound``
    (``at_least``) or at or below it (not ``at_least``). ``section`` is the
    bench section that measures it."""

    key: str
    name: str
    bound: float
    at_least: bool
    section: str


#: The targets the bench measures. They hold for the reference deposit
#: (``--full``); the whole-study target is ``granstep reproduce``'s.
TARGETS = (
    Target(
        "nlgs_updates",
        "NLGS contact updates/s per thread (the least over the long solves)",
        1.2e8,
        True,
        "siconos",
    ),
    Target(
        "siconos_own_tests",
        "Siconos / granstep, warm collapse step, each to its own test",
        100.0,
        True,
        "siconos",
    ),
    Target(
        "siconos_at_granstep_accuracy",
        "Siconos / granstep, warm collapse step, at granstep's accuracy",
        100.0,
        True,
        "siconos",
    ),
    Target(
        "siconos_at_tolerance",
        "Siconos / granstep, warm collapse step, at the tolerance in Siconos' error",
        100.0,
        True,
        "siconos",
    ),
    Target(
        "pymunk_equal_iterations",
        "pymunk / granstep at equal iterations (the least)",
        2.5,
        True,
        "pymunk",
    ),
    Target(
        "outside_nlgs_ms",
        "outside the NLGS, ms per collapse step, 1 thread",
        1.0,
        False,
        "threads",
    ),
    Target("quasi_static_ms", "quasi-static step, ms", 5.0, False, "pymunk"),
    Target("two_threads", "two threads over one, a whole collapse", 1.7, True, "threads"),
)


def _target_values(res: dict[str, Any]) -> dict[str, float | None]:
    """Each target's measurement in a bench.json, by key (None: not measured)."""
    found: dict[str, Any] = {}
    sic = res.get("siconos") or {}
    problems = {p["name"]: p for p in sic.get("problems", []) if "error" not in p}
    # Solves of 100 sweeps or more (a one-sweep solve is mostly its set-up),
    # the energy steps' passes counted as time and not as updates.
    found["nlgs_updates"] = min(
        (
            p[run]["updates_per_s"]
            for p in problems.values()
            for run in ("granstep_cold", "granstep_warm")
            if p.get(run, {}).get("iterations", 0) >= 100
        ),
        default=None,
    )
    collapse = problems.get("collapse")
    if collapse is not None:
        found["siconos_own_tests"] = collapse.get("time_ratio_warm")
        warm = (collapse.get("accuracy") or {}).get("warm") or {}
        at_solution = next(
            (r for r in warm.get("rows", []) if r["tol"] == warm.get("granstep_solution_error")),
            {},
        )
        found["siconos_at_granstep_accuracy"] = at_solution.get("time_ratio")
        common = (collapse.get("common_measure") or {}).get("warm") or {}
        found["siconos_at_tolerance"] = common.get("time_ratio")
    pm = res.get("pymunk") or {}
    if pm.get("available"):
        ratios = [r["pymunk_over_granstep"] for r in pm["fixed_iterations"]]
        found["pymunk_equal_iterations"] = min(ratios, default=None)
        found["quasi_static_ms"] = pm["default"]["granstep_ms"]
    th = res.get("threads") or {}
    one = next((r for r in th.get("rows", []) if r["threads"] == 1), {})
    found["outside_nlgs_ms"] = one.get("rest_ms")
    found["two_threads"] = (th.get("whole_runs") or {}).get("speedup")
    return {t.key: None if found.get(t.key) is None else float(found[t.key]) for t in TARGETS}


def targets(res: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets of issue 6 against a bench.json, those of the sections it
    ran: key, name, bound, the measurement (None when the section could not
    make it, pymunk or Siconos missing) and whether it is met."""
    values = _target_values(res)
    rows = []
    for t in TARGETS:
        if t.section not in res:
            continue
        v = values[t.key]
        met = None if v is None else (v >= t.bound if t.at_least else v <= t.bound)
        rows.append(
            {
                "key": t.key,
                "target": t.name,
                "bound": t.bound,
                "at_least": t.at_least,
                "measured": v,
                "met": met,
            }
        )
    return rows


def _format_targets(res: dict[str, Any]) -> list[str]:
    rows = targets(res)
    if not rows:
        return []
    lines = ["\nagainst the targets of issue 6 (BENCHMARKS.md has the history)"]
    if not res["meta"].get("full"):
        lines.append("  (the targets are for the reference deposit: run with --full)")
    for row in rows:
        v, bound = row["measured"], row["bound"]
        sign = ">=" if row["at_least"] else "<="
        text = "not measured" if v is None else f"{v:.4g}"
        verdict = "" if row["met"] is None else ("met" if row["met"] else "MISSED")
        lines.append(f"  {row['target']:<75} {text:>10} ({sign} {bound:g}) {verdict}")
    lines.append(
        "  (the whole reference study in 30 min is `granstep reproduce`'s, not the bench's)"
    )
    return lines


def format_table(res: dict[str, Any]) -> str:
    """The ratios of a bench.json, as plain-text tables."""
    lines = []
    m, s = res["meta"], res["setup"]
    lines.append(
        f"granstep bench — {m['date']} — {m['machine']['cpu_model']}, "
        f"{m['machine']['nproc']} cores"
        + (", four-row updates (AVX)" if m["machine"].get("four_row_updates") else "")
        + (
            f", core-to-core round trip {m['machine']['core_round_trip_ns']:.0f} ns"
            if m["machine"].get("core_round_trip_ns")
            else ""
        )
        + f" — {s['grains']} grains, "
        f"{s['settled_contacts']} contacts settled"
    )
    if "pymunk" in res:
        pm = res["pymunk"]
        lines.append("\npymunk (Chipmunk2D) vs granstep, ms per step, same disks")
        if not pm["available"]:
            lines.append(f"  skipped: {pm['note']}")
        else:
            lines.append(f"  {'iterations':>12} {'granstep':>10} {'pymunk':>10} {'pymunk/gs':>10}")
            for r in pm["fixed_iterations"]:
                lines.append(
                    f"  {r['iterations']:>12} {r['granstep_ms']:>10.3f} {r['pymunk_ms']:>10.3f} "
                    f"{r['pymunk_over_granstep']:>10.2f}"
                )
            dft = pm["default"]
            lines.append(
                f"  {'defaults':>12} {dft['granstep_ms']:>10.3f} {dft['pymunk_ms']:>10.3f} "
                f"{dft['pymunk_over_granstep']:>10.2f}   (granstep converged, "
                f"{dft['granstep_mean_iterations']:.1f} it/step; pymunk 10 it)"
            )
            lines.append(
                f"  largest overlap / d: granstep {dft['granstep_max_overlap_d']:.2e}, "
                f"pymunk {dft['pymunk_max_overlap_d']:.2e}"
            )
    if "siconos" in res:
        sc = res["siconos"]
        lines.append("\nSiconos fc2d_nsgs vs granstep NLGS, one step's contact problem")
        if not sc["available"]:
            lines.append(f"  skipped: {sc['note']}")
        else:
            for p in sc["problems"]:
                if "error" in p:
                    lines.append(f"  {p['name']}: failed: {p['error'][:300]}")
                    continue
                si, gw, gc = p["siconos"], p["granstep_warm"], p["granstep_cold"]
                g2, r2 = p["granstep_warm_2_threads"], p["time_ratio_warm_2_threads"]
                lines.append(
                    f"  {p['name']} ({p['contacts']} contacts, tol {p['tolerance']:.3g}):"
                    f"\n    cold: siconos {1e3 * si['cold']['seconds']:.2f} ms / "
                    f"{si['cold']['iterations']} it, granstep {1e3 * gc['seconds']:.2f} ms / "
                    f"{gc['iterations']} it, ratio {p['time_ratio_cold']:.1f}"
                    f"\n    warm: siconos {1e3 * si['warm']['seconds']:.2f} ms / "
                    f"{si['warm']['iterations']} it, granstep {1e3 * gw['seconds']:.2f} ms / "
                    f"{gw['iterations']} it, ratio {p['time_ratio_warm']:.1f}"
                    f"\n    warm, granstep at 2 threads: "
                    f"{1e3 * g2['seconds']:.2f} ms, ratio {r2:.1f} (Siconos is serial)"
                    + "".join(
                        f"\n    {start}, both to Siconos' error <= tol: "
                        + _format_common(p["common_measure"][start])
                        for start in ("cold", "warm")
                    )
                    + "".join(
                        _format_accuracy(start, p["accuracy"][start])
                        for start in ("cold", "warm")
                        if "accuracy" in p
                    )
                    + f"\n    updates/s: siconos {si['cold']['updates_per_s']:.3g}, "
                    f"granstep {gc['updates_per_s']:.3g}; Siconos from granstep's solution: "
                    f"{si['from_granstep']['iterations']} it, "
                    f"error {si['from_granstep']['error']:.2e}"
                )
    if "self" in res:
        lines.append("\ngranstep itself")
        for name, r in res["self"].items():
            if "wall_s" in r and "grains" in r:
                lines.append(
                    f"  {name}: {r['wall_s']:.2f} s, {r['steps']} steps, "
                    f"{r['ms_per_step']:.3f} ms/step, {r['mean_iterations']:.1f} it/step"
                )
            elif "wall_s" in r and "steps" in r:
                lines.append(
                    f"  {name} (B = {r['bond']}): {r['wall_s']:.2f} s, {r['steps']} steps, "
                    f"{r['ms_per_step']:.3f} ms/step, {r['mean_iterations']:.1f} it/step "
                    f"(max {r['max_iterations']})"
                )
            elif r.get("available"):
                lines.append(f"  {name}: {r['wall_s']:.2f} s (rc {r['returncode']})")
            else:
                lines.append(f"  {name}: {r.get('note')}")
    if "sweep_orders" in res:
        so = res["sweep_orders"]
        lines.append(
            f"\nmean NLGS iterations per collapse step, plain NLGS ({so['steps']} steps after "
            f"{so['lead_steps']}, tolerance {so['tolerance']:.4g})"
        )
        lines.append(f"  {'order':>18} " + " ".join(f"{'w=' + str(w):>8}" for w in RELAXATIONS))
        for order in SWEEP_ORDERS:
            cells = []
            for w in RELAXATIONS:
                r = next(
                    r for r in so["rows"] if r["sweep_order"] == order and r["relaxation"] == w
                )
                flag = "" if r["converged_fraction"] == 1.0 else "*"
                cells.append(f"{r['mean_iterations']:>7.1f}{flag or ' '}")
            lines.append(f"  {order:>18} " + " ".join(cells))
        lines.append("  (* some steps hit the iteration cap)")
        for r in so.get("anderson_rows", []):
            flag = "" if r["converged_fraction"] == 1.0 else " *"
            if r.get("energy_interval", 0) > 0:
                what = f"energy step every {r['energy_interval']} sweeps"
            elif r["anderson_depth"] == 0:
                what = "plain NLGS"
            else:
                what = (
                    f"Anderson depth {r['anderson_depth']}, every {r['anderson_interval']} sweeps"
                )
            lines.append(
                f"  {what:>34} (interleaved, w=1): {r['mean_iterations']:.1f} sweeps, "
                f"{r['ms_per_step']:.2f} ms per step{flag}"
            )
        for r in so.get("warm_start_rows", []):
            flag = "" if r["converged_fraction"] == 1.0 else " *"
            lines.append(
                f"  warm start {'on ' if r['warm_start'] else 'off'} (interleaved, w=1): "
                f"{r['mean_iterations']:.1f} iterations per step{flag}"
            )
    if "threads" in res:
        th = res["threads"]
        lines.append("\nparallel NLGS: one run, collapse steps from the same state")
        if not th.get("available"):
            lines.append(f"  skipped: {th.get('note')}")
        else:
            rounds = th.get("round_speedups") or []
            for r in th["rows"]:
                banded = r["threads"] == 1 and r.get("sweep_order") == "banded"
                what = f"threads = {r['threads']}" + (", banded order" if banded else "")
                line = (
                    f"  {what}: {r['ms_per_step']:.2f} ms/step, "
                    f"{r['mean_iterations']:.1f} it/step, speed-up {r['speedup']:.2f}"
                )
                if banded:
                    line += " (the 2-thread arithmetic on one thread)"
                # The rounds' spread: on a shared host the speed of a core
                # changes within seconds, and the median hides by how much.
                # It is a median of ratios, so it need not be the ratio of
                # the rows' median ms/step.
                if r["threads"] == 2 and len(rounds) > 1:
                    line += f" (the median of rounds {min(rounds):.2f}-{max(rounds):.2f})"
                lines.append(line)
            if "speedup_same_arithmetic" in th:
                bits = "the same bits" if th.get("same_bits") else "NOT the same bits"
                lines.append(
                    f"  threads = 2 over 1 on the banded order: {th['speedup_same_arithmetic']:.2f}"
                    f" ({bits})"
                )
            # Where the threading gains: the NLGS and the rest of a step
            # (detection, set-up, store), banded at 1 thread against 2.
            one = next((r for r in th["rows"] if r.get("sweep_order") == "banded"), None)
            two = next((r for r in th["rows"] if r["threads"] == 2), None)
            if one and two and "nlgs_ms" in one and "nlgs_ms" in two:

                def ratio(a: float, b: float) -> str:
                    return f"{a / b:.2f}x" if b > 0 else "-"

                lines.append(
                    f"  of a step, 1 thread (banded) / 2: the NLGS {one['nlgs_ms']:.2f} / "
                    f"{two['nlgs_ms']:.2f} ms ({ratio(one['nlgs_ms'], two['nlgs_ms'])}), the rest "
                    f"{one['rest_ms']:.2f} / {two['rest_ms']:.2f} ms "
                    f"({ratio(one['rest_ms'], two['rest_ms'])})"
                )
                if "stages_on_one_thread" in two:
                    # The world's timed choices (fork::StagePlan, the same bits).
                    lines.append(
                        "  at 2 threads, of the timed steps: the stages around the NLGS on one "
                        f"thread in {100 * two['stages_on_one_thread']:.0f} %, the bands swept "
                        f"in turn in {100 * two.get('sweeps_on_one_thread', 0.0):.0f} % "
                        "(timed trials' choices, the same bits)"
                    )
            whole = th.get("whole_runs")
            if whole:
                one_t = [r for r in whole["runs"] if r["threads"] == 1]
                two_t = [r for r in whole["runs"] if r["threads"] == 2]

                def spans(rows: list[dict[str, Any]], key: str) -> str:
                    lo, hi = (f"{f(r[key] for r in rows):.2f}" for f in (min, max))
                    return lo if lo == hi else f"{lo}-{hi}"

                sp = whole["speedups"]
                lines.append(
                    f"  a whole collapse to 2T, frames recorded ({whole['pairs']} pair(s) in "
                    f"turn): 1 thread {spans(one_t, 'wall_s')} s, 2 threads "
                    f"{spans(two_t, 'wall_s')} s, speed-up {whole['speedup']:.2f}"
                    + (f" (pairs {min(sp):.2f}-{max(sp):.2f})" if len(sp) > 1 else "")
                    + ("" if whole["repeatable"] else ", NOT repeatable")
                )
                lines.append(
                    f"    of which the NLGS {spans(one_t, 'nlgs_s')} / {spans(two_t, 'nlgs_s')} s,"
                    f" the rest of the steps {spans(one_t, 'rest_s')} / "
                    f"{spans(two_t, 'rest_s')} s, between steps (frames, log) "
                    f"{spans(one_t, 'between_steps_s')} / {spans(two_t, 'between_steps_s')} s"
                )
            trips = [t for t in th.get("core_round_trip_ns") or [] if t is not None]
            if trips:
                lines.append(
                    f"  core-to-core round trip {min(trips):.0f}-{max(trips):.0f} ns over the "
                    f"{len(th['core_round_trip_ns'])} rounds (a far second core pays less)"
                )
            fork = th.get("fork_join_us")
            if fork:
                lines.append(
                    f"  a fork-join of nothing: {fork['asleep_us']:.1f} us with the pool's "
                    f"thread asleep, {fork['warm_us']:.1f} us kept awake (as the step's "
                    "forks keep it)"
                )
            grains = th.get("grains")
            if grains is not None and grains < THREADS_PAY_FROM_GRAINS:
                lines.append(
                    f"  ({grains} grains: too few for a second thread to pay; it does at the "
                    "reference size, see --full and docs/performance.md)"
                )
    lines.extend(_format_targets(res))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``granstep bench``: runs the benchmarks, prints the ratios, writes bench.json."""
    parser = argparse.ArgumentParser(
        prog="granstep bench",
        description=__doc__.splitlines()[0],
        epilog=(
            "Siconos is not a dependency of granstep: its section runs when Siconos and "
            "scipy import in this Python or in the system python3 (Debian: apt-get install "
            "python3-siconos python3-scipy). Otherwise the section is skipped: the table "
            "says 'skipped: Siconos is not importable', bench.json records it as "
            '"available": false with that note, and the other sections run. pymunk '
            "likewise (pip install pymunk)."
        ),
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("bench-output"),
        help="output directory for bench.json (created with its missing parents, "
        "like mkdir -p; default: bench-output)",
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes, a few seconds")
    parser.add_argument(
        "--full", action="store_true", help="also the 5572-grain deposit and collapse"
    )
    parser.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        metavar="SECTION",
        help=f"run these sections alone ({', '.join(SECTIONS)})",
    )
    args = parser.parse_args(argv)
    from granstep._validate import check_out_path

    check_out_path(args.out)
    res = run_benchmarks(args.out, quick=args.quick, full=args.full, only=args.only)
    print(format_table(res))
    print(f"\nwrote {args.out / 'bench.json'}")
    return 0


if __name__ == "__main__":
    # Through the CLI, so that bad input is one line and an exit status too.
    from granstep.cli import main as cli_main

    sys.exit(cli_main(["bench", *sys.argv[1:]]))
