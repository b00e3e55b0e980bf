"""Synthetic failing steps: grain tables with a known failure plane and timing.

Used by the tests, the figure tests, the benchmark and demos before (or
instead of) the simulator. Everything is deterministic given ``seed``.

The kinematics (all lengths in metres, times in seconds):

* grains on a jittered square lattice of pitch d filling a step of width
  ``R = n_x d`` and height ``H = n_y d``, the toe at ``(R, 0)``;
* the failure plane rises from the toe into the step at angle ``alpha``:
  signed distance ``s = (x - R) sin(alpha) + y cos(alpha)`` (> 0 in the wedge);
* the wedge bulk (``s > w``, w half the strip width) moves down-slope, along
  ``e = (cos(alpha), -sin(alpha))``, by ``D(t)`` once a *failure front*
  ``sigma(t)`` has passed it (``s_i + eps_i > sigma(t)``), else not at all:
  ``eps_i`` a per-grain roughness of the front (so that lattice rows do not pass
  all at once); ``D(t) = d (amplitude_d + acceleration_d k^2)`` with k the frames
  since onset (an accelerating slide). A bulk grain thus jumps past every
  threshold below ``amplitude_d`` in one frame and never sits in the band;
* the front follows ``sigma(t) = sigma_end + (sigma_0 - sigma_end) (1 + u) e^-u``,
  ``u = (t - t_on)/tau``, from above the wedge corner (``s_max = H cos(alpha)``)
  down to just above the strip, so the rate of grains passing a threshold rises
  and falls smoothly;
* the strip ``|s| <= w`` around the plane creeps: each of its grains moves
  down-slope by ``L_i (1 - exp(-(u - lag_i)/creep_factor))`` with ``L_i`` within
  2 % of ``band_level_d * d`` (default 0.21 d, inside [r_th, 1.1 r_th] d for the
  reference r_th = 0.2): these grains form the failure band, on the plane;
* every grain also takes a small Gaussian random walk (``noise`` d per frame per
  component) whose path length over the run stays well below 0.05 d.

The band at t80 is the creeping strip, centred on the plane, so the fitted angle
recovers ``alpha`` to within the lattice jitter (a few tenths of a degree).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl

from granstep import model

G = 9.81

__all__ = ["SyntheticRun", "synthetic_ensemble", "synthetic_step"]


@dataclass
class SyntheticRun:
    """A run-like object: ``frames`` (one row per grain per frame), ``meta``, ``grains``.

    It unpacks as ``frames, meta, grains = synthetic_step(...)`` and is
    accepted wherever the analysis takes a run object.
    """

    frames: pl.DataFrame
    meta: dict[str, Any]
    grains: pl.DataFrame = field(repr=False)

    def __iter__(self) -> Iterator[Any]:
        return iter((self.frames, self.meta, self.grains))


def synthetic_step(
    n_x: int = 60,
    n_y: int = 22,
    d: float = 0.005,
    alpha_deg: float = 55.0,
    frames: int = 150,
    dt_frame: float = 1e-3,
    seed: int = 0,
    bond: float = 0,
    onset_frame: int = 10,
    spread_frames: float = 8.0,
    strip_width_d: float = 1.0,
    band_level_d: float = 0.21,
    creep_factor: float = 0.3,
    creep_lag: float = 1.5,
    front_roughness_d: float = 1.0,
    amplitude_d: float = 0.6,
    acceleration_d: float = 3e-4,
    jitter_d: float = 0.05,
    noise: float = 3e-5,
    floor: bool = True,
    n_grains: int | None = None,
) -> SyntheticRun:
    """A synthetic failing step.

    # Arguments
    * ``n_x``, ``n_y``: lattice size; ``R = n_x d``, ``H = n_y d``.
    * ``d``: mean grain diameter (m); radii are uniform in [0.4 d, 0.5 d].
    * ``alpha_deg``: angle of the failure plane (degrees), through the toe (R, 0).
    * ``frames``, ``dt_frame``: number of recorded frames and their interval (s).
    * ``onset_frame``: frame at which the front starts moving (t_on).
    * ``spread_frames``: time scale tau of the front, in frames.
    * ``strip_width_d``, ``band_level_d``, ``creep_factor``, ``creep_lag``: width
      of the creeping strip on the plane (in d), its final displacement (in d),
      its creep time and the spread of its start (both in units of tau).
    * ``front_roughness_d``: spread of the per-grain front offset (in d).
    * ``amplitude_d``, ``acceleration_d``: ``D(t) = d (amplitude_d + acceleration_d
      ((t - t_on)/dt_frame)^2)`` once the front moves.
    * ``jitter_d``: lattice jitter (in d); ``noise``: random-walk step (in d per frame).
    * ``floor``: add a row of fixed (glued) grains under the step (``fixed`` True).
    * ``n_grains``: keep only the first ``n_grains`` free grains (for benchmarks).

    # Returns
    A :class:`SyntheticRun`: ``frames`` with columns frame, t, id, x, y, vx, vy
    (sorted by frame then id), ``meta`` with d, T, H, R, bond, seed, dt_frame,
    alpha_deg and the kinematic parameters, and ``grains`` with id, radius,
    mass, fixed.
    """
    if n_x < 2 or n_y < 2:
        raise ValueError(f"n_x, n_y must be >= 2, got {n_x}, {n_y}")
    if not 5.0 < alpha_deg < 85.0:
        raise ValueError(f"alpha_deg must be in (5, 85), got {alpha_deg}")
    if frames < 3:
        raise ValueError(f"frames must be >= 3, got {frames}")
    rng = np.random.default_rng(seed)
    R, H = n_x * d, n_y * d
    alpha = np.radians(alpha_deg)

    ii, jj = np.meshgrid(np.arange(n_x), np.arange(n_y), indexing="xy")
    x0 = (ii.ravel() + 0.5) * d + rng.uniform(-jitter_d, jitter_d, ii.size) * d
    y0 = (jj.ravel() + 0.5) * d + rng.uniform(-jitter_d, jitter_d, ii.size) * d
    if n_grains is not None:
        x0, y0 = x0[:n_grains], y0[:n_grains]
    n_free = x0.size
    radius = rng.uniform(0.4, 0.5, n_free) * d

    s = (x0 - R) * np.sin(alpha) + y0 * np.cos(alpha)
    w = 0.5 * strip_width_d * d
    sigma0 = H * np.cos(alpha) + d
    sigma_end = w
    t = np.arange(frames) * dt_frame
    t_on = onset_frame * dt_frame
    tau = spread_frames * dt_frame
    u = np.clip((t - t_on) / tau, 0.0, None)
    sigma = sigma_end + (sigma0 - sigma_end) * (1.0 + u) * np.exp(-u)
    k = np.clip((t - t_on) / dt_frame, 0.0, None)
    amp = np.where(t > t_on, d * (amplitude_d + acceleration_d * k * k), 0.0)
    bulk = s > w
    disp = np.zeros((frames, n_free))
    s_front = s[bulk] + rng.uniform(-0.5, 0.5, int(bulk.sum())) * front_roughness_d * d
    disp[:, bulk] = amp[:, None] * (s_front[None, :] > sigma[:, None])
    strip = np.abs(s) <= w
    level = band_level_d * d * (1.0 + rng.uniform(-0.02, 0.02, int(strip.sum())))
    lag = rng.uniform(0.0, creep_lag, int(strip.sum()))
    u_strip = np.clip(u[:, None] - lag[None, :], 0.0, None)
    disp[:, strip] = level[None, :] * (1.0 - np.exp(-u_strip / creep_factor))

    walk = rng.normal(0.0, noise * d, size=(2, frames, n_free))
    walk[:, 0, :] = 0.0
    walk = np.cumsum(walk, axis=1)
    x = x0[None, :] + disp * np.cos(alpha) + walk[0]
    y = y0[None, :] - disp * np.sin(alpha) + walk[1]
    vx = np.gradient(x, dt_frame, axis=0)
    vy = np.gradient(y, dt_frame, axis=0)

    ids = np.arange(n_free)
    fixed = np.zeros(n_free, dtype=bool)
    if floor:
        n_floor = int(np.ceil(3 * R / d))
        fx = (np.arange(n_floor) + 0.5) * d
        fy = np.full(n_floor, -0.5 * d)
        x = np.concatenate([x, np.broadcast_to(fx, (frames, n_floor))], axis=1)
        y = np.concatenate([y, np.broadcast_to(fy, (frames, n_floor))], axis=1)
        vx = np.concatenate([vx, np.zeros((frames, n_floor))], axis=1)
        vy = np.concatenate([vy, np.zeros((frames, n_floor))], axis=1)
        ids = np.arange(n_free + n_floor)
        radius = np.concatenate([radius, rng.uniform(0.4, 0.6, n_floor) * d])
        fixed = np.concatenate([fixed, np.ones(n_floor, dtype=bool)])
    n_all = ids.size
    frame_idx = np.repeat(np.arange(frames), n_all)
    table = pl.DataFrame(
        {
            "frame": frame_idx.astype(np.int64),
            "t": np.repeat(t, n_all),
            "id": np.tile(ids, frames).astype(np.int64),
            "x": x.ravel(),
            "y": y.ravel(),
            "vx": vx.ravel(),
            "vy": vy.ravel(),
        }
    )
    grains = pl.DataFrame(
        {
            "id": ids.astype(np.int64),
            "radius": radius,
            "mass": 0.1 * np.pi * radius**2,
            "fixed": fixed,
        }
    )
    meta: dict[str, Any] = {
        "d": d,
        "T": float(np.sqrt(H / G)),
        "H": H,
        "R": R,
        "bond": bond,
        "seed": seed,
        "dt_frame": dt_frame,
        "alpha_deg": alpha_deg,
        "onset_frame": onset_frame,
        "spread_frames": spread_frames,
        "run": f"synthetic-s{seed}-B{bond:g}",
        "synthetic": True,
    }
    return SyntheticRun(frames=table, meta=meta, grains=grains)


def synthetic_ensemble(
    bonds: Sequence[float] = (0, 10, 20, 30),
    seeds: Sequence[int] = (0, 1, 2),
    mu0: float = 1.0,
    a: float = 0.01,
    n: float = 10.0,
    alpha_jitter_deg: float = 0.5,
    onset_per_bond: float = 0.1,
    spread_per_bond: float = 0.05,
    **kwargs: Any,
) -> list[SyntheticRun]:
    """Several seeds at several Bond numbers, with a known alpha(B).

    The plane angle of each run is ``model.failure_angle(B, mu0 - a B, n, n_y)``
    plus a seeded Gaussian jitter of ``alpha_jitter_deg``; the onset frame and
    front time scale grow with B by ``onset_per_bond`` and ``spread_per_bond``
    frames per unit B. ``meta["alpha_true_deg"]`` records the noiseless model
    angle. Extra keyword arguments go to :func:`synthetic_step`.
    """
    n_y = int(kwargs.get("n_y", 22))
    base_onset = int(kwargs.pop("onset_frame", 10))
    base_spread = float(kwargs.pop("spread_frames", 8.0))
    runs: list[SyntheticRun] = []
    for bond in bonds:
        alpha_true = float(model.failure_angle(bond, mu0 - a * bond, n, n_y))
        if not np.isfinite(alpha_true):
            raise ValueError(f"bonds: B = {bond} is above B_c for mu0={mu0}, a={a}, n={n}")
        for seed in seeds:
            rng = np.random.default_rng([int(seed), int(round(bond * 1000))])
            alpha = alpha_true + rng.normal(0.0, alpha_jitter_deg)
            run = synthetic_step(
                alpha_deg=alpha,
                seed=int(seed),
                bond=bond,
                onset_frame=base_onset + int(round(onset_per_bond * bond)),
                spread_frames=base_spread + spread_per_bond * bond,
                **kwargs,
            )
            run.meta.update(
                seed=int(seed),
                alpha_true_deg=alpha_true,
                run=f"synthetic-s{seed}-B{bond:g}",
                model={"mu0": mu0, "a": a, "n": n, "H_over_d": n_y},
            )
            runs.append(run)
    return runs
