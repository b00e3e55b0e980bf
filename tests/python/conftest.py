"""Shared synthetic data for the analysis, model and figure tests."""

from __future__ import annotations

import math
import os

import matplotlib
from hypothesis import settings

matplotlib.use("Agg")

# The property tests draw the same examples on every run, so that `make
# test` (and CI) passes or fails the same way twice; a random search is
# `HYPOTHESIS_PROFILE=explore make test` (new examples each run, failures
# kept in .hypothesis/ and replayed first: hypothesis's own default).
settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore")
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

import numpy as np  # noqa: E402
import polars as pl  # noqa: E402
import pytest  # noqa: E402

from granstep.synthetic import SyntheticRun, synthetic_ensemble, synthetic_step  # noqa: E402


@pytest.fixture(scope="session")
def step() -> SyntheticRun:
    """The default synthetic failing step (alpha = 55 degrees, seed 0)."""
    return synthetic_step()


@pytest.fixture(scope="session")
def ensemble() -> list[SyntheticRun]:
    """A small ensemble: 4 Bond numbers x 2 seeds on a small lattice."""
    return synthetic_ensemble(bonds=(0, 10, 20, 30), seeds=(0, 1), n_x=40, n_y=22, frames=110)


def free_arrays(run: SyntheticRun) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, ids, X, Y) of the free grains as (frames, grains) arrays, by plain numpy.

    Independent of granstep.analysis: used as the reference in the tests.
    """
    fixed = set(run.grains.filter(pl.col("fixed"))["id"].to_list())
    f = run.frames
    t_all = f["t"].to_numpy()
    ids_all = f["id"].to_numpy()
    keep = np.array([i not in fixed for i in ids_all])
    t_all, ids_all = t_all[keep], ids_all[keep]
    x_all, y_all = f["x"].to_numpy()[keep], f["y"].to_numpy()[keep]
    times = np.unique(t_all)
    ids = np.unique(ids_all)
    X = np.empty((times.size, ids.size))
    Y = np.empty((times.size, ids.size))
    ti = np.searchsorted(times, t_all)
    gi = np.searchsorted(ids, ids_all)
    X[ti, gi] = x_all
    Y[ti, gi] = y_all
    return times, ids, X, Y


def block_then_line_frames(D: float = 0.005) -> pl.DataFrame:
    """A hand-made run whose band at t80 is a block and at t90 a line.

    Thirty runners jump 1 d at frame 4 and two at frame 6; a block of eight
    grains (two columns 2 d apart, four rows 10 d apart, the second column
    1 mm higher) moves 0.21 d at frame 1 and 0.39 d more at frame 5; five
    grains on the line y = 0.3 m - tan(60 deg) x move 0.21 d at frame 5.
    So dN_th = [8, 0, 0, 30, 5, 2, 0, ...]: t_m = 0.03 s (N_m = 30), t_80 =
    0.04 s (first rate <= 6 after t_m), t_90 = 0.05 s (first rate <= 3); the
    band at t_80 is the block alone, at t_90 the five grains on the line.
    ``D`` is the grains' diameter d (m)."""
    slope = -math.tan(math.radians(60.0))
    rows = []
    for k in range(10):
        t = k * 0.01
        for i in range(32):
            jump = 4 if i < 30 else 6
            rows.append({"t": t, "id": i, "x": (300 + 2 * i + (k >= jump)) * D, "y": 0.0})
        for j in range(5):
            x = 0.05 + 0.02 * j
            moved = 0.21 * D if k >= 5 else 0.0
            rows.append({"t": t, "id": 100 + j, "x": x - 0.21 * D + moved, "y": 0.3 + slope * x})
        for j in range(8):
            col, row = divmod(j, 4)
            moved = (0.21 if k >= 1 else 0.0) + (0.39 if k >= 5 else 0.0)
            x = 0.30 + 2 * D * col + moved * D
            rows.append({"t": t, "id": 200 + j, "x": x, "y": 0.05 * (row + 1) + 0.001 * col})
    return pl.DataFrame(rows)
