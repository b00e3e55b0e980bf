"""Shared synthetic data for the analysis, model and figure tests."""

from __future__ import annotations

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
