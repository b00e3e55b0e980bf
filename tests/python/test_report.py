"""The report's tables: B_c never printed from an n at its bound, values with
their errors to two significant digits, medians over too few runs marked."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import polars as pl
import pytest

from granstep import analysis, model, report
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


# --- mutation audit of the report, session 18 ---------------------------------------------


def _hand_metrics() -> pl.DataFrame:
    """Seven runs whose every printed number is worked out by hand below.

    B = 0: three failed runs (one without an alpha: its fit is missing) and a
    standing step (alpha 20, far off, which no mean, count or median takes).
    B = 5: three failed runs, the third a block (not line-like)."""
    cols = ["bond", "seed", "failed", "t0_T", "tm_T", "t80_T", "alpha_deg", "band_line"]
    data = [
        (0.0, 0, True, 0.1, 0.2, 0.5, 50.0, True),
        (0.0, 1, True, 0.2, 0.4, 0.6, 54.0, True),
        (0.0, 2, True, 0.3, 0.6, 0.7, None, None),
        (0.0, 3, False, 0.9, 0.9, 0.9, 20.0, False),
        (5.0, 0, True, 0.1, 0.3, 0.6, 60.0, True),
        (5.0, 1, True, 0.2, 0.3, 0.9, 62.0, True),
        (5.0, 2, True, 0.3, 0.3, 0.9, 70.0, False),
    ]
    table = pl.DataFrame(data, schema=cols, orient="row")
    return table.with_columns(
        run=pl.format("b{}-s{}", pl.col("bond"), pl.col("seed")),
        slope_stderr_pct=pl.Series([4.0, 6.0, None, 50.0, 3.0, 3.0, 3.0]),
        missing=pl.Series(["", "", "fit", "failure", "", "", ""]),
    )


def test_the_summary_table_prints_the_hand_computed_numbers() -> None:
    """Failed runs only in every mean, std and count; counts of all runs, the
    failed ones and those with an alpha; each instant's own mean and std;
    the median's dagger from the runs with an alpha; the line-like column
    with its own std and count."""
    headers, rows, text = _summary_table(_hand_metrics())
    assert headers[1] == "runs: failed (alpha measured)" and headers[3] == "t0/T"
    assert rows == [
        [
            "0",
            "4: 3 (2)",
            "2",
            "0.200 ± 0.100",
            "0.400 ± 0.200",
            "0.600 ± 0.100",
            "0.200 ± 0.100",
            "0.400 ± 0.000",
            "52.0 ± 2.8",
            "52.0 †",
            "52.0 ± 2.8 (2)",
            "5.0",
        ],
        [
            "5",
            "3: 3 (3)",
            "0",
            "0.200 ± 0.100",
            "0.300 ± 0.000",
            "0.800 ± 0.173",
            "0.500 ± 0.173",
            "0.600 ± 0.100",
            "64.0 ± 5.3",
            "62.0",
            "61.0 ± 1.4 (2)",
            "3.0",
        ],
    ]
    assert report.FEW_RUNS_NOTE in text
    assert (
        "missing values (2 runs)" in text and "b0.0-s2: fit" in text and "b0.0-s3: failure" in text
    )


def test_interval_is_the_median_and_the_central_95_percent() -> None:
    """The docs' [2.5 %, 97.5 %]: on 0, 1, ..., 1000 exactly 25 and 975; NaN dropped."""
    iv = Interval.of([*range(1001), float("nan")])
    assert iv == Interval(500.0, 25.0, 975.0)
    assert Interval.of([float("nan")]) is None


def _bootstrap(at_bound: int, not_fitted: int, seeds: int = 11) -> Bootstrap:
    iv = Interval(2.0, 1.0, 3.0)
    return Bootstrap(1000, seeds, iv, iv, iv, n_at_bound=at_bound, not_fitted=not_fitted)


def test_the_bootstrap_text_counts_its_resamples() -> None:
    (_, text), _ = report._bootstrap_blocks(_bootstrap(12, 7), _bootstrap(3, 5))
    assert "12 of the 993 fitted resamples put n at its bound" in text
    assert "7 could not be fitted" in text
    assert "(3 of 995 at the bound, 5 not fitted)" in text
    # The few-deposits caveat: 5 seeds (126 draws) and fewer, not 6 (462).
    assert report._few_seeds(6) == ""
    assert "one of only 126 distinct draws" in report._few_seeds(5)


def _nfit(n: float, err: float, mu: float) -> model.NFit:
    return model.NFit(n=n, n_stderr=err, mu=mu, model="full", bonds_used=(0.0, 5.0, 10.0))


def test_the_wedge_table_rounds_mu_to_its_error_and_counts_the_line_like_runs() -> None:
    c = model.ConstantFrictionFit(mu=1.48261, mu_stderr=0.1234, n_runs=11)
    cl = model.ConstantFrictionFit(mu=1.41234, mu_stderr=0.0567, n_runs=9)
    fits = report.Fits(
        H_over_d=46.0,
        constant=c,
        n_full=_nfit(3.21, 0.456, c.mu),
        constant_line=cl,
        n_full_line=_nfit(13.8, 2.7, cl.mu),
        critical_bond_line=64.3,
        critical_bond_line_stderr=13.2,
        weakening=model.WeakeningFrictionFit(
            mu0=1.4567,
            mu0_stderr=0.0321,
            a=0.01234,
            a_stderr=0.00456,
            n=7.89,
            n_stderr=1.23,
            bonds_used=(0.0, 5.0, 10.0),
        ),
    )
    blocks = report._fit_blocks(fits)
    assert _row(blocks, "mu_0 (mu = mu_0 − a B)") == "1.457 ± 0.032"
    assert _row(blocks, "a") == "0.0123 ± 0.0046"
    assert _row(blocks, "n (with mu = mu_0 − a B)") == "7.9 ± 1.2"
    assert _row(blocks, "mu (constant, from B = 0)") == "1.48 ± 0.12"
    assert _row(blocks, "mu (from B = 0), on the line-like bands") == "1.412 ± 0.057"
    rows = [r for b in blocks if b[0] == "table" for r in b[2]]
    assert ["mu (from B = 0), on the line-like bands", "1.412 ± 0.057", "0 (9 runs)"] in rows
    assert _row(blocks, "B_c (mu, n on the line-like bands)") == "64 ± 13"
    # The same B = 0 runs read the same way: the same mu, not printed twice.
    same = dataclasses.replace(fits, constant_line=dataclasses.replace(c))

    def mu_rows(f: report.Fits) -> str:
        return str(
            [r for b in report._fit_blocks(f) if b[0] == "table" for r in b[2] if "mu (" in r[0]]
        )

    assert "on the line-like bands" not in mu_rows(same)
    # As many runs, one read at t90: another mu, printed.
    later = dataclasses.replace(fits, constant_line=dataclasses.replace(cl, n_runs=11))
    assert "'mu (from B = 0), on the line-like bands', '1.412 ± 0.057', '0 (11 runs)'" in (
        mu_rows(later)
    )


def test_each_critical_bond_is_made_from_its_own_mu_and_n() -> None:
    """B_c of the medians from the medians' n, of the line-like bands from
    their own mu; its error from dB_c/dn = B_c / n and dB_c/dmu by hand."""
    rng = np.random.default_rng(3)
    mu, h = float(np.tan(np.radians(56.0))), 46.0
    bonds = np.repeat([0.0, 5.0, 10.0, 20.0], 6)
    alpha = model.failure_angle(bonds, mu, 8.0, h) + rng.normal(0, 1.5, bonds.size)
    block = np.zeros(bonds.size, dtype=bool)
    block[[0, 7, 13]] = True  # one block at each of B = 0, 5, 10: read 20 deg low
    alpha = np.where(block, alpha - 20.0, alpha)
    table = pl.DataFrame(
        {"bond": bonds, "alpha_deg": alpha, "failed": True, "band_line": ~block}
    ).with_columns(seed=pl.int_range(pl.len()).over("bond"))
    fits = report.fit_models(table, h, bootstrap=30)
    # The line-like bootstrap draws the line-like runs alone.
    assert fits.bootstrap_line is not None and fits.bootstrap_line != fits.bootstrap
    assert fits.bootstrap_line == report.bootstrap_fits(
        analysis.line_like_runs(table), h, resamples=30
    )
    c, cl, fm, fl = fits.constant, fits.constant_line, fits.n_full_median, fits.n_full_line
    assert c is not None and cl is not None and fm is not None and fl is not None
    assert abs(c.mu - cl.mu) > 0.01 and abs(fm.n - fits.n_full.n) > 0.1
    assert fits.critical_bond_median == model.critical_bond(c.mu, fm.n, h)
    assert fits.critical_bond_line == model.critical_bond(cl.mu, fl.n, h)
    # The error: B_c = n H (sqrt(mu^2 + 1) - mu) / pi, so dB_c/dn = B_c / n and
    # dB_c/dmu = n H (mu / sqrt(mu^2 + 1) - 1) / pi.
    bc, err = report._critical_bond_with_error(1.2, 0.0, 10.0, 2.0, 45.0)
    assert bc == pytest.approx(10 * 45 * (np.hypot(1.2, 1) - 1.2) / np.pi, rel=1e-12)
    assert err == pytest.approx(bc * 2.0 / 10.0, rel=1e-12)
    _, err = report._critical_bond_with_error(1.2, 0.1, 10.0, 0.0, 45.0)
    assert err == pytest.approx(0.1 * 10 * 45 * (1 - 1.2 / np.hypot(1.2, 1)) / np.pi, rel=1e-6)


def test_the_medians_fit_is_weighted_by_the_scaled_mad() -> None:
    """Three runs a Bond number: medians and median absolute deviations by
    hand; the fit weighted by 1.4826 x MAD (its error scales with them)."""
    h = 46.0
    table = pl.DataFrame(
        {
            "bond": [0.0] * 3 + [5.0] * 3 + [10.0] * 3,
            "alpha_deg": [55.0, 56.0, 58.0, 57.0, 59.0, 60.0, 60.0, 63.0, 64.0],
            "failed": True,
        }
    )
    fits = report.fit_models(table, h)
    medians, mads = [56.0, 59.0, 63.0], [1.0, 1.0, 1.0]
    want = model.fit_n_constant_friction(
        [0.0, 5.0, 10.0], medians, fits.constant.mu, 1.4826 * np.array(mads), h, model="full"
    )
    assert fits.n_full_median is not None
    assert fits.n_full_median.n == pytest.approx(want.n, rel=1e-9)
    assert fits.n_full_median.n_stderr == pytest.approx(want.n_stderr, rel=1e-9)


def test_the_bootstrap_weights_are_sample_stds() -> None:
    """A resample that draws each of three deposits once is the study itself:
    its n is the main fit's. One deposit has no alpha at B = 10, so groups
    differ in size and ddof matters; such resamples are those whose mu is
    the main mu (the B = 0 angles 50, 55, 62 give no other multiset that mean)."""
    rng = np.random.default_rng(5)
    h, mu = 46.0, float(np.tan(np.radians(56.0)))
    seed = np.repeat([0, 1, 2], 4)
    bonds = np.tile([0.0, 5.0, 10.0, 20.0], 3)
    alpha = model.failure_angle(bonds, mu, 6.0, h) + rng.normal(0, 2.0, bonds.size)
    alpha[bonds == 0.0] = [50.0, 55.0, 62.0]
    table = pl.DataFrame(
        {"seed": seed, "bond": bonds, "alpha_deg": alpha, "failed": True}
    ).with_columns(
        alpha_deg=pl.when((pl.col("seed") == 2) & (pl.col("bond") == 10.0))
        .then(None)
        .otherwise(pl.col("alpha_deg"))
    )
    fits = report.fit_models(table, h)
    boot = report.bootstrap_fits(table, h, resamples=200)
    assert boot is not None and fits.n_full is not None and not fits.n_full.at_bound
    whole = [n for m, n in boot.samples if m == pytest.approx(fits.constant.mu, rel=1e-12)]
    assert len(whole) > 10
    assert whole == pytest.approx([fits.n_full.n] * len(whole), rel=1e-6)


def test_the_configuration_prints_the_deposits_height_and_time(tmp_path) -> None:
    """H/d 10, 11, 15 and T 1.0, 1.1, 1.2 s over three complete deposits
    (a failed fourth left out): means 12 (the model's H/d; the median is 11)
    and 1.1 s, sample stds sqrt(7) and 0.1."""
    (tmp_path / report.SWEEP_FILE).write_text("name = 'x'\n")
    catalog = pl.DataFrame(
        {
            "kind": ["deposit"] * 4 + ["collapse"],
            "status": ["complete"] * 3 + ["failed", "complete"],
            "H": [10.0, 11.0, 15.0, 99.0, None],
            "d": [1.0, 1.0, 1.0, 1.0, None],
            "T": [1.0, 1.1, 1.2, 9.0, None],
        }
    )
    step = SimpleNamespace(
        grains=100,
        mean_diameter=1.0,
        diameter_min=0.8,
        diameter_max=1.2,
        width=10.0,
        floor_length=2.0,
        frame_interval=10,
        solver={},
    )
    sweep = SimpleNamespace(
        step=step, auto=False, until=None, until_T=3.0, max_until_T=6.0, name="x",
        base="paper", seeds=[0, 1, 2], bonds=[0.0], r_th=0.2, band=0.1,
    )  # fmt: skip
    rep = SimpleNamespace(sweep=sweep, catalog=catalog, out=tmp_path)
    blocks = report._config_blocks(rep)  # type: ignore[arg-type]
    assert _row(blocks, "measured H") == "12.00 ± 2.65 d over 3 deposits"
    assert _row(blocks, "T = sqrt(H/g)") == "1.1000 ± 0.1000 s"
    assert report._height_in_d(catalog.filter(pl.col("kind") == "deposit")) == 12.0


def test_the_line_like_column_counts_the_lines_read_after_t80() -> None:
    cell = {"n_line": 3, "alpha_line_deg_mean": 60.04, "alpha_line_deg_std": 2.0}
    assert report._line_alpha({**cell, "n_line_late": 1}) == "60.0 ± 2.0 (3, 1 later)"
    assert report._line_alpha({**cell, "n_line_late": 0}) == "60.0 ± 2.0 (3)"
    assert report._line_alpha(cell) == "60.0 ± 2.0 (3)"  # a summary from before the column
    assert report._line_alpha({**cell, "n_line": 0}) == "–"


def test_the_report_names_the_checkout_commit_beside_a_stale_kernel(monkeypatch) -> None:
    """The kernel's build stamp is the commit, unless the Python layer runs
    from a checkout that moved or was edited since: then both."""
    from granstep import _core

    version, built = _core.software()
    monkeypatch.setattr(report, "_checkout_commit", lambda: built)
    assert report._software() == (version, f"commit `{built}`")
    monkeypatch.setattr(report, "_checkout_commit", lambda: None)
    assert report._software() == (version, f"commit `{built}`")
    monkeypatch.setattr(report, "_checkout_commit", lambda: "0123456789ab-dirty")
    assert report._software() == (
        version,
        f"commit `0123456789ab-dirty` (the kernel built at `{built}`)",
    )


def test_the_checkout_commit_is_git_s() -> None:
    import shutil
    import subprocess
    from pathlib import Path

    root = Path(report.__file__).resolve().parents[2]
    if shutil.which("git") is None or not (root / ".git").exists():
        assert report._checkout_commit() is None
        return
    head = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    commit = report._checkout_commit()
    assert commit in (head, f"{head}-dirty")
