"""The report's tables: B_c never printed from an n at its bound, values with
their errors to two significant digits, medians over too few runs marked."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import polars as pl

from granstep import model, report
from granstep.report import Bootstrap, Interval


def _boot(n: Interval, bc: Interval) -> Bootstrap:
    return Bootstrap(
        resamples=1000,
        seeds=2,
        mu=Interval(1.44, 1.43, 1.44),
        n_full=n,
        critical_bond=bc,
        n_at_bound=1000,
        not_fitted=0,
    )


def _row(blocks: list[tuple], label: str) -> str:
    rows = [r for b in blocks if b[0] == "table" for r in b[2] if r[0] == label]
    assert len(rows) == 1, (label, blocks)
    return rows[0][1]


def test_a_bootstrap_whose_median_n_is_at_its_bound_has_no_critical_bond() -> None:
    """The reviewer's case: every resample at the bound printed
    "B_c 1.56e+04 [1.56e+04, unbounded]", a number made from the bound."""
    bound = model.N_MAX
    blocks = report._bootstrap_blocks(
        _boot(Interval(bound, bound, bound), Interval(1.56e4, 1.56e4, 1.56e4))
    )
    assert _row(blocks, "B_c (mu, n)") == "not defined (n at its bound)"
    assert _row(blocks, "n (full root, constant mu)") == (
        "at the bound 10000 in at least 97.5 % of the resamples"
    )
    assert "e+04" not in str(blocks)
    # The median at the bound, not the low end: the low end is a measured n.
    blocks = report._bootstrap_blocks(
        _boot(Interval(bound, 40.0, bound), Interval(1.56e4, 62.0, 1.56e4))
    )
    assert _row(blocks, "B_c (mu, n)") == "not defined (n at its bound)"
    assert _row(blocks, "n (full root, constant mu)") == (
        "at the bound 10000 in the median [40, the bound 10000]"
    )
    # Only the upper end at the bound: the median and low end are measured.
    blocks = report._bootstrap_blocks(_boot(Interval(12.0, 8.0, bound), Interval(19.0, 13.0, 1e4)))
    assert _row(blocks, "B_c (mu, n)") == "19 [13, unbounded]"
    assert _row(blocks, "n (full root, constant mu)") == "12 [8, the bound 10000]"
    # Inside the bound: plain intervals.
    blocks = report._bootstrap_blocks(_boot(Interval(12.0, 8.0, 20.0), Interval(19.0, 13.0, 31.0)))
    assert _row(blocks, "B_c (mu, n)") == "19 [13, 31]"


def test_the_wedge_and_bootstrap_tables_agree_when_alpha_does_not_rise() -> None:
    """Two deposits with alpha flat in B (the demo's case): n at its bound in
    the fit and in every resample; both tables say B_c is not defined."""
    rng = np.random.default_rng(1)
    bonds = np.tile([0.0, 5, 10, 20], 2)
    seeds = np.repeat([0, 1], 4)
    table = pl.DataFrame(
        {
            "seed": seeds,
            "bond": bonds,
            "alpha_deg": 56.0 + rng.normal(0, 1, bonds.size),
            "failed": True,
        }
    )
    fits = report.fit_models(table, 15.7, bootstrap=50)
    assert fits.n_full is not None and fits.n_full.at_bound
    assert fits.bootstrap is not None and model.n_at_bound(fits.bootstrap.n_full.median)
    blocks = report._fit_blocks(fits)
    assert _row(blocks, "B_c (mu, n of the full root)") == "not defined (n at its bound)"
    assert _row(blocks, "B_c (mu, n)") == "not defined (n at its bound)"


def test_a_value_small_against_its_error_keeps_two_digits_in_the_report() -> None:
    rng = np.random.default_rng(2)
    bonds = np.repeat([0.0, 5, 10, 20], 3)
    table = pl.DataFrame(
        {"bond": bonds, "alpha_deg": 56.0 + rng.normal(0, 2, bonds.size), "failed": True}
    )
    fits = report.fit_models(table, 15.7)
    assert fits.weakening is not None
    fits = dataclasses.replace(
        fits, weakening=dataclasses.replace(fits.weakening, a=0.0123, a_stderr=2.8)
    )
    assert _row(report._fit_blocks(fits), "a") == "0.012 ± 2.8"


def _metrics(runs_per_bond: dict[float, int]) -> pl.DataFrame:
    rows = []
    for bond, k in runs_per_bond.items():
        for seed in range(k):
            rows.append(
                {
                    "run": f"b{bond:g}-s{seed}",
                    "seed": seed,
                    "bond": bond,
                    "t0_T": 0.1,
                    "tm_T": 0.2,
                    "t80_T": 0.3,
                    "alpha_deg": 50.0 + seed,
                    "slope_stderr_pct": 5.0,
                    "missing": "",
                    "failed": True,
                }
            )
    return pl.DataFrame(rows)


def _summary_table(metrics: pl.DataFrame) -> tuple[list[str], list[list[str]], str]:
    from granstep import analysis

    rep = SimpleNamespace(
        metrics=metrics, summary=analysis.bond_summary(metrics), sweep=SimpleNamespace(r_th=0.2)
    )
    blocks = report._summary_blocks(rep)  # type: ignore[arg-type]
    (table,) = [b for b in blocks if b[0] == "table"]
    return table[1], table[2], str(blocks)


def test_a_median_over_fewer_than_three_runs_is_marked() -> None:
    headers, rows, text = _summary_table(_metrics({0.0: 4, 5.0: 2, 10.0: 1}))
    col = headers.index("alpha, median (°)")
    medians = {r[0]: r[col] for r in rows}
    assert medians == {"0": "51.5", "5": "50.5 †", "10": "50.0 †"}
    assert report.FEW_RUNS_NOTE in text and "not a robust estimate" in report.FEW_RUNS_NOTE
    # Three runs or more everywhere: no mark, no note.
    headers, rows, text = _summary_table(_metrics({0.0: 3, 5.0: 5}))
    assert all("†" not in r[col] for r in rows)
    assert report.FEW_RUNS_NOTE not in text
