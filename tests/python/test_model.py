"""Tests of the Mohr-Coulomb wedge model (SPEC.md section 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granstep import model


def test_critical_bond_spec_value():
    # SPEC: mu = 1, n = 1, H = 45 d -> B_c = 45 (sqrt(2) - 1) / pi = 5.93
    bc = model.critical_bond(1.0, 1, 45.0)
    assert bc == pytest.approx(45 * (math.sqrt(2) - 1) / math.pi, rel=1e-14)
    assert round(float(bc), 2) == 5.93


@settings(max_examples=80, deadline=None)
@given(
    mu=st.floats(min_value=0.05, max_value=2.0),
    n=st.floats(min_value=1.0, max_value=10.0),
    h=st.floats(min_value=10.0, max_value=100.0),
    frac=st.floats(min_value=0.0, max_value=0.999),
)
def test_finite_root_satisfies_the_quadratic(mu, n, h, frac):
    bond = frac * float(model.critical_bond(mu, n, h))
    c = math.pi * bond / (2 * n * h)
    x = math.tan(math.radians(float(model.failure_angle(bond, mu, n, h))))
    assert c * x * x - x + c + mu == pytest.approx(0.0, abs=1e-9 * (1 + x * x))
    # and it is the root that stays finite as c -> 0: the smaller one
    if c > 0:
        other = (1 + math.sqrt(max(1 - 4 * c * (c + mu), 0.0))) / (2 * c)
        assert x <= other + 1e-9


def test_zero_bond_gives_atan_mu_exactly():
    mu = np.array([0.0, 0.2, 0.5, 1.0, 1.7])
    got = model.failure_angle(0.0, mu, 5.0, 45.0)
    np.testing.assert_array_equal(got, np.degrees(np.arctan(mu)))
    np.testing.assert_array_equal(model.failure_angle_small_bond(0.0, mu, 5.0, 45.0), got)


def test_above_critical_bond_gives_nan_and_at_it_the_double_root():
    mu, n, h = 0.8, 4.0, 45.0
    bc = float(model.critical_bond(mu, n, h))
    bonds = np.array([0.5 * bc, bc * (1 - 1e-12), bc * 1.001, 2 * bc])
    alpha = model.failure_angle(bonds, mu, n, h)
    assert np.isfinite(alpha[:2]).all() and np.isnan(alpha[2:]).all()
    # the discriminant 1 - 4 c (c + mu) vanishes at B_c: double root X = 1 / (2 c)
    c = math.pi * bc / (2 * n * h)
    assert 1 - 4 * c * (c + mu) == pytest.approx(0.0, abs=1e-12)
    assert math.tan(math.radians(alpha[1])) == pytest.approx(1 / (2 * c), rel=1e-5)


def test_exactly_at_the_critical_bond_the_double_root_is_found_whatever_the_rounding():
    """The mutation audit's M03: at B = B_c the discriminant rounds to a few ulps
    either side of 0; on this grid it came out negative (NaN) for a third of the
    inputs."""
    mu, n, h = np.meshgrid(
        [0.1, 0.2, 0.35, 0.5, 0.8], [1, 2, 3.5, 5, 8, 13, 20, 30], [10, 45, 90, 150]
    )
    mu, n, h = mu.ravel(), n.ravel(), h.ravel()
    bc = model.critical_bond(mu, n, h)
    alpha = model.failure_angle(bc, mu, n, h)
    assert np.isfinite(alpha).all(), f"{np.isnan(alpha).sum()} NaN of {alpha.size}"
    c = model.cohesion_parameter(bc, n, h)
    np.testing.assert_allclose(np.tan(np.radians(alpha)), 1 / (2 * c), rtol=1e-6)
    # ... and just past B_c there is still no root.
    assert np.isnan(model.failure_angle(bc * (1 + 1e-9), mu, n, h)).all()


def test_small_bond_expansion_error_shrinks_like_bond_squared():
    mu, n, h = 0.7, 3.0, 45.0
    bonds = np.array([0.4, 0.2, 0.1, 0.05, 0.025])
    x_full = np.tan(np.radians(model.failure_angle(bonds, mu, n, h)))
    x_small = np.tan(np.radians(model.failure_angle_small_bond(bonds, mu, n, h)))
    err = np.abs(x_full - x_small) / x_full
    ratios = err[:-1] / err[1:]  # halving B should divide the error by ~4
    np.testing.assert_allclose(ratios, 4.0, rtol=0.05)


@settings(max_examples=60, deadline=None)
@given(
    mu=st.floats(min_value=0.1, max_value=1.5),
    n=st.floats(min_value=1.0, max_value=10.0),
    frac=st.floats(min_value=0.0, max_value=0.95),
)
def test_friction_from_angle_inverts_the_failure_angle(mu, n, frac):
    h = 45.0
    bond = frac * float(model.critical_bond(mu, n, h))
    alpha = model.failure_angle(bond, mu, n, h)
    assert float(model.friction_from_angle(alpha, bond, n, h)) == pytest.approx(mu, abs=1e-9)


def test_mu_may_be_an_array_one_per_bond():
    bonds = np.array([0.0, 5.0, 10.0])
    mus = np.array([1.0, 0.9, 0.8])
    got = model.failure_angle(bonds, mus, 10.0, 45.0)
    each = [float(model.failure_angle(b, m, 10.0, 45.0)) for b, m in zip(bonds, mus, strict=True)]
    np.testing.assert_allclose(got, each)


@pytest.mark.parametrize("phi", [10.0, 25.0, 35.0, 42.0])
def test_yield_height_is_minimal_at_45_plus_half_phi(phi):
    alphas = np.linspace(phi + 0.5, 89.5, 20001)
    heights = model.yield_height(0.01, phi, alphas)
    best = alphas[np.argmin(heights)]
    assert best == pytest.approx(45 + phi / 2, abs=0.01)
    assert float(model.friction_angle_at_yield(best)) == pytest.approx(phi, abs=0.02)


def test_friction_angle_at_yield():
    assert float(model.friction_angle_at_yield(60.0)) == 30.0


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: model.failure_angle(-1.0, 0.5, 1.0, 45.0), "bond"),
        (lambda: model.failure_angle(1.0, 0.5, 0.0, 45.0), "n"),
        (lambda: model.critical_bond(0.5, 1.0, -45.0), "H_over_d"),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(call, name):
    with pytest.raises(ValueError, match=name):
        call()


# --- fits -------------------------------------------------------------------------------


def test_constant_friction_from_the_cohesionless_runs():
    rng = np.random.default_rng(3)
    alpha = np.r_[45 + rng.normal(0, 0.5, 11), np.full(5, 50.0), [np.nan]]
    bond = np.r_[np.zeros(11), np.full(5, 10.0), [0.0]]
    fit = model.fit_constant_friction(alpha, bond)
    mus = np.tan(np.radians(alpha[:11]))
    assert fit.mu == pytest.approx(mus.mean())
    assert fit.mu_stderr == pytest.approx(mus.std(ddof=1) / math.sqrt(11))
    assert fit.n_runs == 11
    with pytest.raises(ValueError, match="bond"):
        model.fit_constant_friction([50.0], [10.0])


def test_weakening_fit_recovers_exact_parameters():
    mu0, a, n, h = 1.0, 0.01, 10.0, 22.0
    bonds = np.array([0.0, 5, 10, 15, 20, 25, 30])
    alpha = model.failure_angle(bonds, mu0 - a * bonds, n, h)
    fit = model.fit_weakening_friction(bonds, alpha, H_over_d=h)
    assert fit.mu0 == pytest.approx(mu0, rel=1e-6)
    assert fit.a == pytest.approx(a, rel=1e-4)
    assert fit.n == pytest.approx(n, rel=1e-4)
    assert fit.bonds_used == tuple(float(b) for b in bonds)
    assert fit.bonds_excluded == {}


def test_weakening_fit_recovers_parameters_within_their_uncertainties():
    mu0, a, n, h = 1.0, 0.01, 10.0, 22.0
    bonds = np.repeat([0.0, 5, 10, 15, 20, 25, 30], 1)
    sigma = 0.05
    hits = {"mu0": 0, "a": 0, "n": 0}
    trials = 30
    for seed in range(trials):
        rng = np.random.default_rng(seed)
        alpha = model.failure_angle(bonds, mu0 - a * bonds, n, h) + rng.normal(0, sigma, bonds.size)
        fit = model.fit_weakening_friction(bonds, alpha, np.full(bonds.size, sigma), H_over_d=h)
        hits["mu0"] += abs(fit.mu0 - mu0) < 2 * fit.mu0_stderr
        hits["a"] += abs(fit.a - a) < 2 * fit.a_stderr
        hits["n"] += abs(fit.n - n) < 2 * fit.n_stderr
    # 2-sigma intervals should cover the truth ~95 % of the time
    for name, k in hits.items():
        assert k >= 0.8 * trials, (name, k)


def test_weakening_fit_excludes_nan_and_points_above_critical_bond():
    mu0, a, n, h = 1.0, 0.01, 10.0, 22.0
    bonds = np.array([0.0, 5, 10, 15, 20, 25, 30, 40, 50])
    alpha = model.failure_angle(bonds, mu0 - a * bonds, n, h)
    assert np.isnan(alpha[-2:]).all()  # above B_c: the model has no root
    alpha_meas = alpha.copy()
    alpha_meas[-2:] = [70.0, np.nan]  # a measured angle above B_c, and a step that stood
    fit = model.fit_weakening_friction(bonds, alpha_meas, H_over_d=h)
    assert 50.0 in fit.bonds_excluded and "NaN" in fit.bonds_excluded[50.0]
    assert 40.0 in fit.bonds_excluded and "B_c" in fit.bonds_excluded[40.0]
    assert 40.0 not in fit.bonds_used
    assert fit.mu0 == pytest.approx(mu0, rel=1e-4)
    assert fit.n == pytest.approx(n, rel=1e-3)


@pytest.mark.parametrize("which", ["full", "small_bond"])
def test_n_fit_at_constant_friction_recovers_n(which):
    mu, n, h = 0.9, 6.0, 45.0
    bonds = np.array([0.0, 2, 4, 6, 8, 10])
    curve = model.failure_angle if which == "full" else model.failure_angle_small_bond
    alpha = curve(bonds, mu, n, h)
    fit = model.fit_n_constant_friction(bonds, alpha, mu, H_over_d=h, model=which)
    assert fit.n == pytest.approx(n, rel=1e-6)
    rng = np.random.default_rng(0)
    noisy = alpha + rng.normal(0, 0.1, bonds.size)
    fit = model.fit_n_constant_friction(bonds, noisy, mu, np.full(6, 0.1), h, model=which)
    assert abs(fit.n - n) < 3 * fit.n_stderr
    with pytest.raises(ValueError, match="model"):
        model.fit_n_constant_friction(bonds, alpha, mu, model="quadratic")


def test_the_full_root_fit_of_n_keeps_every_bond_number_its_b_c_allows():
    # The reference study's per-Bond means and std (session 26, 11 seeds) at
    # its mu: the residual has minima at n = 1.6 (two Bond numbers below
    # their B_c), 2.3 (three) and 25 (all seven). A fit started at n = 5,
    # as before session 27, stopped at 2.3 and declared the failures
    # measured at B = 20-50 impossible; every point fits below B_c = 119.
    bonds = np.array([0.0, 5, 10, 20, 30, 40, 50])
    alpha = np.array([54.47, 62.387, 57.755, 56.296, 57.249, 52.192, 50.6])
    std = np.array([4.404, 3.901, 19.501, 17.95, 17.557, 17.622, 19.36])
    mu = 1.4227387050907012
    fit = model.fit_n_constant_friction(bonds, alpha, mu, std, 46.29)
    assert fit.bonds_used == tuple(bonds) and not fit.bonds_excluded
    assert fit.n == pytest.approx(25.5, rel=0.01)
    assert model.critical_bond(mu, fit.n, 46.29) > bonds.max()

    # The old start and its refits, kept here as the regression: from n = 5
    # the optimiser stops at the minimum on three Bond numbers.
    def resid(p, bb, aa, ss):
        return (model.failure_angle(bb, mu, float(p[0]), 46.29) - aa) / ss

    from scipy.optimize import least_squares

    old = least_squares(resid, [5.0], args=(bonds[:3], alpha[:3], std[:3]), bounds=([1e-3], [1e4]))
    assert old.x[0] == pytest.approx(2.27, rel=0.01)
    assert model.critical_bond(mu, old.x[0], 46.29) < 20.0


def test_the_full_root_fit_of_n_leaves_out_what_lies_above_a_real_b_c():
    # Angles from the model with n = 2 (B_c = 12.76 at mu = 0.9, H = 45 d)
    # up to B = 8, weighted tightly, then runs at B = 16 and 20 with the
    # angle the model reaches at its B_c and a loose weight: no n puts
    # them below B_c and fits the rest, so they are left out, named.
    mu, n, h = 0.9, 2.0, 45.0
    below = np.array([0.0, 2, 4, 6, 8])
    bonds = np.concatenate([below, [16.0, 20.0]])
    b_c = model.critical_bond(mu, n, h)
    assert b_c == pytest.approx(12.76, abs=0.01)
    top = float(model.failure_angle(np.array([b_c]), mu, n, h)[0])
    alpha = np.concatenate([model.failure_angle(below, mu, n, h), [top, top]])
    std = np.concatenate([np.full(below.size, 0.01), [5.0, 5.0]])
    fit = model.fit_n_constant_friction(bonds, alpha, mu, std, H_over_d=h)
    assert fit.bonds_used == tuple(below)
    assert set(fit.bonds_excluded) == {16.0, 20.0}
    assert "B above the fitted B_c = 12.8" in fit.bonds_excluded[16.0]
    assert fit.n == pytest.approx(n, rel=1e-3)


def test_an_n_fit_on_angles_that_do_not_rise_with_bond_says_it_ended_at_its_bound():
    # alpha flat in B: the model's rise needs n -> infinity, the fit stops at N_MAX.
    bonds = np.array([0.0, 5, 10, 20, 30, 40, 50])
    alpha = np.full(bonds.size, 56.0) + np.array([0.0, 0.5, -0.5, 0.3, -0.3, 0.2, -0.2])
    mu = math.tan(math.radians(56.0))
    fit = model.fit_n_constant_friction(bonds, alpha, mu, np.full(bonds.size, 5.0), 46.0)
    assert fit.at_bound and fit.n >= 0.999 * model.N_MAX
    # A rising curve is fitted well inside the bound.
    rising = model.failure_angle(bonds[:4], 0.9, 6.0, 46.0)
    assert not model.fit_n_constant_friction(bonds[:4], rising, 0.9, H_over_d=46.0).at_bound


def test_the_report_says_when_the_n_fit_ended_at_its_bound():
    import polars as pl

    from granstep import report

    rng = np.random.default_rng(1)
    bonds = np.repeat([0.0, 5, 10, 20, 30, 40, 50], 3)
    table = pl.DataFrame(
        {"bond": bonds, "alpha_deg": 56.0 + rng.normal(0, 2, bonds.size), "failed": True}
    )
    fits = report.fit_models(table, 46.0)
    text = str(report._fit_blocks(fits))
    assert fits.n_full is not None and fits.n_full.at_bound
    assert "at the fit's bound" in text and "not defined (n at its bound)" in text


def _runs_with_three_low_at_high_bond(seed, mu, n_true, h, drop):
    """11 runs per Bond number (0 to 30) on the model's alpha(B) with 1 deg of
    noise, the first 3 at B = 20 and 30 read ``drop`` deg low: (bonds, alpha,
    the low runs' mask)."""
    rng = np.random.default_rng(seed)
    bonds = np.repeat([0.0, 5, 10, 20, 30], 11)
    alpha = model.failure_angle(bonds, mu, n_true, h) + rng.normal(0, 1.0, bonds.size)
    low = np.zeros(bonds.size, dtype=bool)
    for b in (20.0, 30.0):
        low[np.flatnonzero(bonds == b)[:3]] = True
    return bonds, np.where(low, alpha - drop, alpha), low


def test_the_fit_on_the_medians_is_not_moved_by_runs_that_flipped():
    """11 runs per Bond number on the model's alpha(B) (n = 10) with small noise,
    and 3 of them flipped 45 deg down at B >= 20 (another failure surface): the
    means there are 12 deg low and their spread large, so the means' fit only
    keeps n near 10 by weighting those points down, with a large error; the
    medians' fit recovers n with a far smaller one."""
    import polars as pl

    from granstep import report

    mu, n_true, h = float(np.tan(np.radians(56.0))), 10.0, 46.0
    bonds, alpha, _ = _runs_with_three_low_at_high_bond(3, mu, n_true, h, drop=45.0)
    table = pl.DataFrame({"bond": bonds, "alpha_deg": alpha, "failed": True})
    fits = report.fit_models(table, h)
    assert fits.n_full_median is not None and fits.n_full is not None
    assert abs(fits.n_full_median.n - n_true) < 0.1 * n_true
    assert fits.n_full_median.n_stderr < 0.5 * fits.n_full.n_stderr
    means = table.group_by("bond").agg(pl.col("alpha_deg").mean()).sort("bond")["alpha_deg"]
    assert means[3] < model.failure_angle(20.0, mu, n_true, h) - 10.0
    text = str(report._fit_blocks(fits))
    assert "on the medians" in text and "B_c (mu, n on the medians)" in text


def test_line_like_fit_leaves_the_blocks_out():
    """3 runs per Bond number at B >= 20 whose band is a block (not line-like)
    read 40 deg low: the line-like fit, on the others alone, recovers n and
    says which Bond numbers it used; the means' fit is pulled off."""
    import polars as pl

    from granstep import report

    mu, n_true, h = float(np.tan(np.radians(56.0))), 10.0, 46.0
    bonds, alpha, block = _runs_with_three_low_at_high_bond(4, mu, n_true, h, drop=40.0)
    table = pl.DataFrame({"bond": bonds, "alpha_deg": alpha, "failed": True, "band_line": ~block})
    fits = report.fit_models(table, h)
    assert fits.n_full_line is not None and fits.n_full is not None
    assert abs(fits.n_full_line.n - n_true) < 0.1 * n_true
    assert abs(fits.n_full_line.n - n_true) < abs(fits.n_full.n - n_true)
    assert fits.critical_bond_line is not None
    text = str(report._fit_blocks(fits))
    assert "on the line-like bands" in text and "B_c (mu, n on the line-like bands)" in text
    # without the column (an older table) there is no such fit, and no error
    older = report.fit_models(table.drop("band_line"), h)
    assert older.n_full_line is None and "n_full_line" not in older.errors
    # every band line-like: the line-like fit would be the main one, not made
    lines = report.fit_models(table.with_columns(band_line=True), h)
    assert lines.n_full_line is None and "line-like" not in str(report._fit_blocks(lines))


def test_line_like_fit_takes_mu_from_the_line_like_runs_and_is_bootstrapped():
    """A block at B = 0 (alpha read 30 deg low) pulls the main mu down; the
    line-like fit takes mu from the other B = 0 runs, says so in a row of its
    own, and the bootstrap redraws the line-like runs (rows of their own)."""
    import polars as pl

    from granstep import report

    table, h = _seeded_table(10.0)
    block = (pl.col("seed") == 0) & (pl.col("bond") == 0.0)
    table = table.with_columns(
        alpha_deg=pl.when(block).then(pl.col("alpha_deg") - 30.0).otherwise(pl.col("alpha_deg")),
        band_line=~block,
    )
    fits = report.fit_models(table, h, bootstrap=50)
    assert fits.constant is not None and fits.constant_line is not None
    assert fits.constant_line.n_runs == fits.constant.n_runs - 1
    assert abs(fits.constant_line.mu - np.tan(np.radians(56.0))) < abs(
        fits.constant.mu - np.tan(np.radians(56.0))
    )
    assert fits.bootstrap_line is not None and fits.bootstrap_line.seeds == 11
    text = str(report._fit_blocks(fits))
    assert "mu (from B = 0), on the line-like bands" in text
    assert "n (full root, constant mu), line-like bands" in text
    assert "The rows 'line-like bands' draw the same way" in text
    # without a bootstrap asked for, none for the line-like runs either
    assert report.fit_models(table, h).bootstrap_line is None


def _seeded_table(n_true, flip=0, noise=0.5, bonds=(0.0, 5.0, 10.0), seeds=11):
    """One run per seed and Bond number on the model's alpha(B) (mu = tan 56
    deg, H = 46 d, Bond numbers below B_c), with ``flip`` seeds failing 25 deg
    lower at B >= 10 (another failure surface)."""
    import polars as pl

    rng = np.random.default_rng(7)
    mu, h = float(np.tan(np.radians(56.0))), 46.0
    seed = np.repeat(np.arange(seeds), len(bonds))
    b = np.tile(bonds, seeds)
    alpha = model.failure_angle(b, mu, n_true, h) + rng.normal(0, noise, b.size)
    alpha = np.where((b >= 10.0) & (seed < flip), alpha - 25.0, alpha)
    return pl.DataFrame({"seed": seed, "bond": b, "alpha_deg": alpha, "failed": True}), h


def test_the_bootstrap_over_deposits_brackets_the_true_n_of_clean_runs():
    from granstep import report

    table, h = _seeded_table(3.0)
    boot = report.bootstrap_fits(table, h, resamples=200)
    assert boot is not None and boot.seeds == 11 and boot.not_fitted == 0
    assert boot.n_at_bound == 0
    assert boot.n_full.low < 3.0 < boot.n_full.high
    assert 2.0 < boot.n_full.low and boot.n_full.high < 4.5
    fits = report.fit_models(table, h)
    assert boot.mu.low < fits.constant.mu < boot.mu.high
    # The same table and generator seed: the same intervals.
    assert report.bootstrap_fits(table, h, resamples=200) == boot


def test_the_bootstrap_widens_when_a_few_deposits_flip():
    """Two deposits of eleven failing on another surface at B >= 10: the
    bootstrap shows how much the fit of n rests on them (6x wider here)."""
    from granstep import report

    shape = {"noise": 2.0, "bonds": (0.0, 5.0, 10.0, 20.0)}
    clean = report.bootstrap_fits(*_seeded_table(10.0, **shape), resamples=200)
    flipped = report.bootstrap_fits(*_seeded_table(10.0, flip=2, **shape), resamples=200)
    assert clean.n_full.low < 10.0 < clean.n_full.high
    width = lambda b: b.n_full.high - b.n_full.low  # noqa: E731
    assert width(flipped) > 3.0 * width(clean)


def test_the_bootstrap_needs_seeds_and_reports_itself():
    import polars as pl
    import pytest

    from granstep import report

    table, h = _seeded_table(3.0)
    assert report.bootstrap_fits(table.drop("seed"), h) is None
    assert report.bootstrap_fits(table.filter(pl.col("seed") == 0), h) is None
    with pytest.raises(ValueError, match="resamples"):
        report.bootstrap_fits(table, h, resamples=0)
    for bad in (-1, True, "x", 2.5):
        with pytest.raises(ValueError, match=f"bootstrap .* got {bad!r}"):
            report.fit_models(table, h, bootstrap=bad)
    fits = report.fit_models(table, h, bootstrap=50)
    assert fits.bootstrap is not None and fits.bootstrap.resamples == 50
    assert report.fit_models(table, h).bootstrap is None
    text = str(report._fit_blocks(fits))
    assert "Bootstrap over the deposits: 50 resamples of the 11 seeds" in text
    assert "distinct draws" not in text
    few = report.fit_models(table.filter(pl.col("seed") < 2), h, bootstrap=20)
    assert "one of only 3 distinct draws" in str(report._fit_blocks(few))


# --- mutation audit, session 18 ---------------------------------------------------------


@pytest.mark.parametrize("phi", [0.0, 20.0, 30.0, 42.0])
def test_yield_height_has_the_rankine_value_at_its_minimum(phi):
    """At alpha = 45 + phi/2, cos(alpha) sin(alpha - phi) = (1 - sin phi) / 2,
    so H_y = 4 (tau_c / rho g) cos(phi) / (1 - sin(phi)) = 4 (tau_c / rho g)
    tan(45 + phi/2): the value, not only where the minimum sits."""
    tau = 0.01
    h_y = float(model.yield_height(tau, phi, 45.0 + phi / 2))
    p = math.radians(phi)
    assert h_y == pytest.approx(4 * tau * math.cos(p) / (1 - math.sin(p)), rel=1e-12)
    assert h_y == pytest.approx(4 * tau * math.tan(math.radians(45 + phi / 2)), rel=1e-12)
    # off the minimum, the formula itself: alpha = 60 deg, phi = 0 gives 2 tau / (cos sin)
    assert float(model.yield_height(tau, 0.0, 60.0)) == pytest.approx(
        2 * tau / (0.5 * math.sqrt(3) / 2), rel=1e-12
    )


def test_fit_errors_are_absolute_with_given_stds_and_scaled_without():
    """On alpha(B) exactly on the model (zero residuals): with stds given the
    errors are the Jacobian's alone (absolute_sigma, as curve_fit), > 0 and
    proportional to the stds; without stds they are scaled by the residual
    variance, here zero."""
    mu0, a, n, h = 1.0, 0.01, 10.0, 22.0
    bonds = np.array([0.0, 5, 10, 15, 20, 25, 30])
    alpha = model.failure_angle(bonds, mu0 - a * bonds, n, h)
    one, two = np.ones(bonds.size), np.full(bonds.size, 2.0)
    w1 = model.fit_weakening_friction(bonds, alpha, one, H_over_d=h)
    w2 = model.fit_weakening_friction(bonds, alpha, two, H_over_d=h)
    w0 = model.fit_weakening_friction(bonds, alpha, H_over_d=h)
    assert w1.n_stderr > 0.1 and w1.mu0_stderr > 1e-3
    for name in ("mu0_stderr", "a_stderr", "n_stderr"):
        assert getattr(w2, name) == pytest.approx(2 * getattr(w1, name), rel=1e-4)
        assert getattr(w0, name) < 1e-6 * getattr(w1, name)
    mu = 0.9
    alpha_c = model.failure_angle(bonds[:5], mu, 6.0, 45.0)
    n1 = model.fit_n_constant_friction(bonds[:5], alpha_c, mu, one[:5], 45.0)
    n2 = model.fit_n_constant_friction(bonds[:5], alpha_c, mu, two[:5], 45.0)
    n0 = model.fit_n_constant_friction(bonds[:5], alpha_c, mu, None, 45.0)
    assert n1.n_stderr > 0.01
    assert n2.n_stderr == pytest.approx(2 * n1.n_stderr, rel=1e-4)
    assert n0.n_stderr < 1e-6 * n1.n_stderr


def test_the_fits_leave_standing_steps_out():
    """Standing steps (failed False) with an angle read far off (20 deg, at
    every Bond number) change neither mu, nor n, nor the bootstrap: the
    fits are those of the failed runs alone, on the model's alpha(B)."""
    import polars as pl

    from granstep import report

    table, h = _seeded_table(3.0, seeds=4)
    standing = pl.DataFrame(
        {"seed": [0, 1, 2, 3] * 3, "bond": [0.0] * 4 + [5.0] * 4 + [10.0] * 4, "alpha_deg": 20.0}
    ).with_columns(failed=pl.lit(False))
    both = pl.concat([table, standing.select(table.columns)], how="vertical_relaxed")
    clean, mixed = report.fit_models(table, h), report.fit_models(both, h)
    assert mixed.constant.n_runs == clean.constant.n_runs == 4
    assert mixed.constant.mu == clean.constant.mu
    assert mixed.n_full.n == clean.n_full.n
    assert abs(clean.n_full.n - 3.0) < 0.5
    assert report.bootstrap_fits(both, h, resamples=30) == report.bootstrap_fits(
        table, h, resamples=30
    )


def test_the_bootstrap_draws_every_deposit_whole():
    """Three deposits, each its own B = 0 angle: a resample that draws one
    deposit three times reads that deposit's mu exactly, so every deposit's
    mu is among the resamples' (each such draw has probability 1/27), and no
    resample reads outside the deposits' range."""
    import polars as pl

    from granstep import report

    table, h = _seeded_table(3.0, seeds=3)
    zero = table.filter(pl.col("bond") == 0.0).sort("seed")
    own = np.tan(np.radians(zero["alpha_deg"].to_numpy()))
    boot = report.bootstrap_fits(table, h, resamples=300)
    mus = np.array([mu for mu, _ in boot.samples])
    assert boot.not_fitted == 0 and mus.size == 300
    for mu_k in own:
        assert np.any(np.abs(mus - mu_k) < 1e-12), (mu_k, sorted(set(mus.round(6))))
    assert own.min() - 1e-12 <= mus.min() and mus.max() <= own.max() + 1e-12


def test_the_weakening_fit_on_the_line_like_bands_recovers_the_law_the_blocks_hide():
    """alpha(B) from mu = mu_0 - a B (known mu_0, a, n) with 1 deg of noise;
    3 runs at each of B = 20 and 30 are blocks read 40 deg low. The weakening
    fit on the line-like bands follows the law within 1 deg at every B where
    the means' fit is pulled more than 3 deg off, and the report prints its
    three rows; with every band line-like there is no such fit."""
    import polars as pl

    from granstep import report

    mu0, a, n_true, h = 1.5, 0.01, 10.0, 46.0
    rng = np.random.default_rng(7)
    bonds = np.repeat([0.0, 5, 10, 20, 30], 11)
    alpha = model.failure_angle(bonds, mu0 - a * bonds, n_true, h) + rng.normal(0, 1.0, bonds.size)
    block = np.zeros(bonds.size, dtype=bool)
    for b in (20.0, 30.0):
        block[np.flatnonzero(bonds == b)[:3]] = True
    alpha = np.where(block, alpha - 40.0, alpha)
    table = pl.DataFrame({"bond": bonds, "alpha_deg": alpha, "failed": True, "band_line": ~block})
    fits = report.fit_models(table, h)
    wl, w = fits.weakening_line, fits.weakening
    assert wl is not None and w is not None
    # a and n trade off (the data constrain the curve, not each): compare curves.
    grid = np.array([0.0, 5, 10, 20, 30])
    true = model.failure_angle(grid, mu0 - a * grid, n_true, h)

    def curve(f: model.WeakeningFrictionFit) -> np.ndarray:
        return model.failure_angle(grid, f.mu0 - f.a * grid, f.n, h)

    assert np.abs(curve(wl) - true).max() < 1.0
    assert np.abs(curve(w) - true).max() > 3.0
    assert abs(wl.mu0 - mu0) < 3 * wl.mu0_stderr and abs(wl.a - a) < 3 * wl.a_stderr
    text = str(report._fit_blocks(fits))
    for row in ("mu_0 (mu = mu_0 − a B), on the line-like bands", "a, on the line-like bands"):
        assert row in text
    assert "n (with mu = mu_0 − a B), on the line-like bands" in text
    assert report.fit_models(table.with_columns(band_line=True), h).weakening_line is None


def test_the_critical_plane_reads_phi_from_one_angle_at_every_cohesive_bond():
    """Two runs per Bond number at 60 -+ 1 deg (std sqrt 2, standard error
    1): alpha = 60 exactly, phi = 2 (60 - 45) = 30 deg, mu = tan 30 deg,
    standard errors 1 / sqrt(k) and twice that, chi2 = 0. The B = 0 runs (no
    cohesion: no critical plane) and a Bond number with one run are left out."""
    bonds = [5.0, 5.0, 10.0, 10.0, 20.0, 20.0, 0.0, 0.0, 30.0]
    alpha = [59.0, 61.0, 61.0, 59.0, 60.0 - 1, 60.0 + 1, 40.0, 41.0, 80.0]
    fit = model.fit_critical_plane(alpha, bonds)
    assert fit.bonds_used == (5.0, 10.0, 20.0) and fit.n_runs == 6
    assert fit.alpha_deg == pytest.approx(60.0, abs=1e-12)
    assert fit.alpha_stderr == pytest.approx(1 / math.sqrt(3))
    assert fit.phi_deg == pytest.approx(30.0, abs=1e-12)
    assert fit.phi_stderr == pytest.approx(2 / math.sqrt(3))
    assert fit.mu == pytest.approx(math.tan(math.radians(30.0)))
    # d tan(phi) / d phi = 1 + tan^2 phi, phi in radians
    assert fit.mu_stderr == pytest.approx((1 + fit.mu**2) * math.radians(fit.phi_stderr))
    assert fit.chi2 == pytest.approx(0.0, abs=1e-20) and fit.dof == 2
    assert fit.p_value == pytest.approx(1.0)


def test_the_critical_plane_weighs_each_bond_number_by_its_standard_error_and_tests_one_angle():
    """Means 58 and 62 with standard errors 1 and 2: the weighted alpha is
    (58 / 1 + 62 / 4) / (1 + 1/4) = 58.8, chi2 = (0.8)^2 + (3.2 / 2)^2 = 3.2
    on 1 dof, p = P(chi2_1 > 3.2); a rising alpha(B) fails the test."""
    from scipy import stats

    # std of (a - s, a + s) is s sqrt 2: s = 1 and 2 give standard errors 1, 2
    fit = model.fit_critical_plane([57.0, 59.0, 60.0, 64.0], [5.0, 5.0, 10.0, 10.0])
    assert fit.alpha_deg == pytest.approx(58.8)
    assert fit.alpha_stderr == pytest.approx(1 / math.sqrt(1.25))
    assert fit.chi2 == pytest.approx(3.2)
    assert fit.p_value == pytest.approx(stats.chi2.sf(3.2, 1))
    rising = model.fit_critical_plane(
        [54.0, 56.0, 59.0, 61.0, 64.0, 66.0], [5.0, 5.0, 10.0, 10.0, 20.0, 20.0]
    )
    assert rising.p_value < 1e-6


@pytest.mark.parametrize(
    ("alpha", "bond", "match"),
    [
        ([44.0, 46.0, 43.0, 45.0], [5.0, 5.0, 10.0, 10.0], "<= 45 deg"),
        ([60.0, 61.0, 62.0], [0.0, 0.0, 5.0], "no Bond number > 0 with two runs"),
        ([60.0, 61.0], [5.0], "same length"),
    ],
)
def test_the_critical_plane_refuses_what_it_cannot_read(alpha, bond, match):
    with pytest.raises(ValueError, match=match):
        model.fit_critical_plane(alpha, bond)


def test_the_report_reads_the_critical_plane_on_the_failure_lines_and_bootstraps_it():
    """A block at B = 10 (its band at t80 read 30 deg low, its failure line
    later at the true angle) scatters alpha but not the lines: the critical
    plane is read on the lines, its row and its bootstrap row are in the
    report, and figure 13 draws it flat at that angle over B > 0."""
    import polars as pl

    from granstep import figures, report

    rng = np.random.default_rng(5)
    bonds = np.repeat([0.0, 5.0, 10.0, 20.0], 8)
    seed = np.tile(np.arange(8), 4)
    true = np.where(bonds == 0, 54.0, 62.0) + rng.normal(0, 1.0, bonds.size)
    block = (bonds == 10.0) & (seed < 2)
    table = pl.DataFrame(
        {
            "seed": seed,
            "bond": bonds,
            "alpha_deg": np.where(block, true - 30.0, true),
            "failed": True,
            "band_line": ~block,
            "line_at": np.where(block, 90, 80),
            "alpha_line_deg": true,
        }
    )
    fits = report.fit_models(table, 46.0, bootstrap=50)
    cp = fits.critical_plane
    cohesive = true[bonds > 0]
    assert cp is not None and cp.bonds_used == (5.0, 10.0, 20.0) and cp.n_runs == cohesive.size
    assert abs(cp.alpha_deg - 62.0) < 1.0 and cp.phi_deg == pytest.approx(2 * (cp.alpha_deg - 45))
    # exactly the lines' reading, not the bands' (whose blocks scatter B = 10)
    assert cp == model.fit_critical_plane(true, bonds, seed)
    assert cp != model.fit_critical_plane(table["alpha_deg"], table["bond"], seed)
    assert cp.trend_deposits == 8 and cp.trend_p_value > 0.01  # flat on every deposit
    assert f"t-test over 8 deposits p = {cp.trend_p_value:.2f};" in str(report._fit_blocks(fits))
    assert cp.blocks_deposits == 8 and cp.blocks_p_value > 0.01
    blocks = f"the deposits as blocks: permutation p = {cp.blocks_p_value:.3f} over 8 deposits)"
    assert blocks in str(report._fit_blocks(fits))
    # One cohesive Bond number: its alpha, but no test of one alpha to print.
    one = report.fit_models(table.filter(pl.col("bond") <= 5.0), 46.0)
    assert one.critical_plane is not None and one.critical_plane.dof == 0
    text = str(report._fit_blocks(one))
    assert "at one Bond number: no test of one alpha" in text and "nan" not in text
    rows = [r for b in report._fit_blocks(fits) if b[0] == "table" for r in b[2]]
    row = next(r for r in rows if r[0].startswith("phi on the critical plane, alpha = 45°"))
    from granstep._format import value_pm

    assert row[1].startswith(f"{value_pm(cp.phi_deg, cp.phi_stderr)}° (mu = tan phi = ")
    assert row[2] == f"5, 10, 20 ({cp.n_runs} runs)"
    # The bootstrap's phi: on the lines' resamples only (the bands' would
    # carry the blocks).
    boot_rows = [r[0] for r in rows if "critical plane (°)" in r[0]]
    assert boot_rows == ["phi on the critical plane (°), line-like bands"]
    assert fits.bootstrap_line is not None and fits.bootstrap_line.phi is not None
    assert fits.bootstrap_line.phi.low < cp.phi_deg < fits.bootstrap_line.phi.high
    ax = figures.fig_model(table, 46.0, fits=fits).axes[0]
    flat = next(ln for ln in ax.get_lines() if ln.get_label().startswith("critical plane"))
    assert list(flat.get_ydata()) == pytest.approx([cp.alpha_deg] * 2)
    assert flat.get_xdata()[0] == 5.0


def test_the_critical_plane_tests_flatness_over_the_deposits():
    """Three deposits whose own angles rise by 0.1, 0.2 and 0.3 deg per unit
    B from offsets 10 deg apart (the deposits' grains): the trend is their
    mean slope 0.2 ± 0.1 / sqrt 3 with the t-test of a zero mean on 2 dof,
    where the chi2 of the per-Bond means, blind to the pairing, sees less.
    Without seeds, no trend; a deposit at one Bond number gives no slope."""
    from scipy import stats

    bonds = np.tile([5.0, 10.0, 20.0], 3)
    seed = np.repeat([0, 1, 2], 3)
    slope = np.repeat([0.1, 0.2, 0.3], 3)
    offset = np.repeat([50.0, 60.0, 70.0], 3)
    alpha = offset + slope * bonds
    fit = model.fit_critical_plane(np.append(alpha, 61.0), np.append(bonds, 5.0), [*seed, 9])
    assert fit.trend_deposits == 3
    assert fit.trend_deg_per_B == pytest.approx(0.2)
    assert fit.trend_stderr == pytest.approx(0.1 / math.sqrt(3))
    t = 0.2 / (0.1 / math.sqrt(3))
    assert fit.trend_p_value == pytest.approx(2 * stats.t.sf(t, 2))
    assert fit.trend_p_value < 0.1 < fit.p_value
    blind = model.fit_critical_plane(alpha, bonds)
    assert blind.trend_deposits == 0 and math.isnan(blind.trend_p_value)
    with pytest.raises(ValueError, match="seed must have the same length"):
        model.fit_critical_plane(alpha, bonds, seed[:-1])


def test_the_critical_plane_tests_any_shape_of_alpha_over_the_deposits_as_blocks():
    """Two deposits at B = 5 and 10, their angles 2 and 3 deg apart: of the
    four labellings within the deposits, two give the observed statistic,
    so p = 1/2 (to the permutations' 0.005); 2 deg apart in both, the
    slopes are equal and have no spread for the trend's t-test (NaN). Six deposits 10 deg
    apart whose angles bump by 2 deg at B = 20 between 10 and 30: no
    slope, and per-Bond means whose spread the deposits' levels swamp, so
    the trend test and the chi2 see nothing; the blocks see it. The same
    deposits without the bump: nothing seen. The same angles again, the
    same p (a fixed stream)."""
    two = model.fit_critical_plane([61.0, 63.0, 71.0, 74.0], [5.0, 10.0, 5.0, 10.0], [0, 0, 1, 1])
    assert two.blocks_deposits == 2
    assert two.blocks_permutations == model.FLATNESS_PERMUTATIONS
    assert two.blocks_p_value == pytest.approx(0.5, abs=0.02)
    same = model.fit_critical_plane([61.0, 63.0, 71.0, 73.0], [5.0, 10.0, 5.0, 10.0], [0, 0, 1, 1])
    assert same.trend_deg_per_B == pytest.approx(0.4) and same.trend_stderr == 0.0
    assert math.isnan(same.trend_p_value)

    bonds = np.tile([10.0, 20.0, 30.0], 6)
    seed = np.repeat(np.arange(6), 3)
    level = np.repeat(50.0 + 10.0 * np.arange(6), 3)
    jitter = np.array([0.3, -0.2, 0.1, -0.3, 0.2, 0.0, 0.1, 0.3, -0.1] * 2)
    bump = np.where(bonds == 20.0, 2.0, 0.0)
    seen = model.fit_critical_plane(level + bump + jitter, bonds, seed)
    assert seen.blocks_deposits == 6
    assert seen.blocks_p_value < 0.01
    assert seen.p_value > 0.5 and seen.trend_p_value > 0.5
    flat = model.fit_critical_plane(level + jitter, bonds, seed)
    assert flat.blocks_p_value > 0.1
    assert model.fit_critical_plane(level + bump + jitter, bonds, seed) == seen
    # One deposit with two Bond numbers is no block test; no seeds, none.
    one = model.fit_critical_plane([61.0, 63.0, 64.0], [5.0, 10.0, 5.0], [0, 0, 1])
    assert one.blocks_deposits == 0 and math.isnan(one.blocks_p_value)
    assert model.fit_critical_plane(level + bump, bonds).blocks_permutations == 0
