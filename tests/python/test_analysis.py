"""Tests of the displacement-threshold failure analysis (SPEC.md section 3)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from conftest import block_then_line_frames, free_arrays
from hypothesis import given, settings
from hypothesis import strategies as st

from granstep import analysis
from granstep.analysis import failure, fit_line
from granstep.synthetic import synthetic_step

D = 0.005
T = 0.1


def reference_analysis(run, r_th=0.2, band=0.10, displacement="path"):
    """The analysis written out with numpy loops, independent of granstep.analysis."""
    t, ids, X, Y = free_arrays(run)
    d = run.meta["d"]
    n_frames, n_grains = X.shape
    dr = np.zeros_like(X)
    for k in range(1, n_frames):
        if displacement == "path":
            dr[k] = dr[k - 1] + np.sqrt((X[k] - X[k - 1]) ** 2 + (Y[k] - Y[k - 1]) ** 2)
        else:
            dr[k] = np.sqrt((X[k] - X[0]) ** 2 + (Y[k] - Y[0]) ** 2)
    n_th = np.array([np.sum(dr[k] > r_th * d) for k in range(n_frames)])
    rate = [n_th[k + 1] - n_th[k] for k in range(n_frames - 1)]
    out = {"t0": None, "tm": None, "t50": None, "t80": None, "t90": None}
    for k, r in enumerate(rate):
        if r > 0:
            out["t0"] = t[k]
            break
    peak = max(rate)
    km = rate.index(peak)
    out["tm"] = t[km]
    for z in (50, 80, 90):
        for k in range(km + 1, len(rate)):
            if rate[k] <= peak * (1 - z / 100):
                out[f"t{z}"] = t[k]
                break
    k80 = int(np.flatnonzero(t == out["t80"])[0])
    sel = (dr[k80] >= r_th * d) & (dr[k80] <= r_th * d * (1 + band))
    slope, intercept = np.polyfit(X[k80, sel], Y[k80, sel], 1)
    out.update(n_peak=peak, band_ids=set(ids[sel].tolist()), slope=slope, n_th=n_th, dr=dr, t=t)
    out["intercept"] = intercept
    return out


# --- the synthetic failing step -------------------------------------------------------


@pytest.mark.parametrize(("alpha", "seed"), [(55.0, 0), (45.0, 1), (62.0, 2), (50.5, 3)])
def test_synthetic_step_fit_recovers_plane_angle_within_half_degree(alpha, seed):
    m = failure(synthetic_step(alpha_deg=alpha, seed=seed))
    assert m.missing == {}
    assert m.alpha_deg == pytest.approx(alpha, abs=0.5)
    assert m.band.height >= 10


def test_synthetic_band_is_line_like_and_its_principal_axis_is_the_plane(step):
    m = failure(step)
    assert m.band_is_line is True
    assert m.band_elongation > 3.0
    # The plane's grains are not noisy in x, so both fits find its angle.
    assert m.alpha_orthogonal_deg == pytest.approx(step.meta["alpha_deg"], abs=1.0)
    row = m.as_row()
    assert row["band_line"] is True and row["alpha_orthogonal_deg"] == m.alpha_orthogonal_deg
    # The criterion is the two fits' agreement, to LINE_AGREEMENT_DEG.
    from dataclasses import replace

    tol = analysis.LINE_AGREEMENT_DEG
    # The documented value (docs/analysis.md, "Line-like bands": inside the
    # reference study's gap of 9-24 degrees between lines and blocks).
    assert tol == 15.0
    assert replace(m, alpha_deg=40.0, alpha_orthogonal_deg=40.0 + tol).band_is_line is True
    assert replace(m, alpha_deg=40.0, alpha_orthogonal_deg=40.1 + tol).band_is_line is False
    assert replace(m, alpha_deg=None, alpha_orthogonal_deg=None).band_is_line is None


@pytest.mark.parametrize("angle", [10.0, 55.0, 80.0, 89.9, 100.0, 135.0])
def test_principal_axis_of_a_strip_at_any_angle(angle):
    """A strip of points 40 widths long at ``angle``: its principal axis is the
    strip (to a degree, from the width's scatter) at any orientation, where the
    y-on-x fit of a near-vertical strip reads a small angle."""
    rng = np.random.default_rng(1)
    u, w = rng.uniform(-1.0, 1.0, 400), rng.normal(0.0, 0.05, 400)
    th = math.radians(angle)
    x, y = u * math.cos(th) - w * math.sin(th), u * math.sin(th) + w * math.cos(th)
    f = fit_line(x, y)
    expected = angle if angle <= 90 else 180.0 - angle
    assert f.alpha_orthogonal_deg == pytest.approx(expected, abs=1.0)
    # uniform on [-1, 1]: std 1/sqrt(3) along, 0.05 across
    assert f.elongation == pytest.approx((1 / math.sqrt(3)) / 0.05, rel=0.15)
    if angle == 89.9:
        assert f.alpha_deg < 45.0  # what the SPEC's y-on-x fit reads of a vertical strip


def test_points_on_a_line_have_an_infinite_elongation_and_a_round_cloud_about_one():
    x = np.array([0.0, 1.0, 2.0, 3.0])
    f = fit_line(x, 2.0 * x + 1.0)
    assert f.elongation == math.inf
    assert f.alpha_orthogonal_deg == pytest.approx(math.degrees(math.atan(2.0)))
    rng = np.random.default_rng(2)
    g = fit_line(rng.normal(size=4000), rng.normal(size=4000))
    assert g.elongation == pytest.approx(1.0, abs=0.1)


def test_a_block_band_is_not_line_like_and_summaries_keep_it_apart(ensemble):
    """A run whose band is a block at t80 and has no failure line later is left
    out of the line-like alpha, and only of it; one whose line is found at t90
    counts there with that line's angle."""
    table = analysis.metrics_table(ensemble)
    assert table["band_line"].to_list() == [True] * table.height
    # Every synthetic band is a line at t80: its failure line is that band.
    assert table["line_at"].to_list() == [80] * table.height
    assert table["alpha_line_deg"].to_list() == table["alpha_deg"].to_list()
    assert not analysis.line_reading_differs(table)
    first = table.filter(pl.col("bond") == 0)["run"][0]
    is_first = pl.col("run") == first
    blocky = table.with_columns(
        band_line=~is_first,
        alpha_line_deg=pl.when(is_first).then(None).otherwise(pl.col("alpha_line_deg")),
        line_at=pl.when(is_first).then(None).otherwise(pl.col("line_at")),
    )
    s = analysis.bond_summary(blocky)
    b0 = blocky.filter(pl.col("bond") == 0)
    kept = b0.filter(pl.col("band_line"))["alpha_deg"]
    assert s["n_line"].to_list() == [1, 2, 2, 2]
    assert s["n_line_late"].to_list() == [0, 0, 0, 0]
    assert s["alpha_line_deg_mean"][0] == pytest.approx(kept[0])
    assert s["alpha_deg_mean"][0] == pytest.approx(b0["alpha_deg"].mean())
    assert analysis.line_like_runs(blocky).height == table.height - 1
    assert analysis.line_reading_differs(blocky)
    # The same block with its failure line found at t90, at 70 deg.
    late = blocky.with_columns(
        alpha_line_deg=pl.when(is_first).then(70.0).otherwise(pl.col("alpha_line_deg")),
        line_at=pl.when(is_first).then(90).otherwise(pl.col("line_at")),
    )
    s_late = analysis.bond_summary(late)
    assert s_late["n_line"].to_list() == [2, 2, 2, 2]
    assert s_late["n_line_late"].to_list() == [1, 0, 0, 0]
    assert s_late["alpha_line_deg_mean"][0] == pytest.approx((kept[0] + 70.0) / 2)
    lines = analysis.line_like_runs(late)
    assert lines.height == table.height
    assert lines.filter(pl.col("run") == first)["alpha_deg"].to_list() == [70.0]
    assert analysis.line_reading_differs(late)
    # a table from before alpha_line_deg: the line-like runs are those at t80
    mid = blocky.drop("alpha_line_deg", "line_at", "line_stderr_pct")
    assert analysis.bond_summary(mid)["n_line"].to_list() == [1, 2, 2, 2]
    assert analysis.line_like_runs(mid).height == table.height - 1
    assert analysis.line_reading_differs(mid)
    assert not analysis.line_reading_differs(table.drop("alpha_line_deg", "line_at"))
    # a table from before band_line: no line-like runs, null line-like alpha
    old = mid.drop("band_line", "band_elongation", "alpha_orthogonal_deg")
    s_old = analysis.bond_summary(old)
    assert s_old["n_line"].to_list() == [0, 0, 0, 0]
    assert s_old["alpha_line_deg_mean"].null_count() == 4
    assert analysis.line_like_runs(old).height == 0
    assert not analysis.line_reading_differs(old)


def test_band_at_t80_lies_on_the_failure_plane(step):
    m = failure(step)
    R, alpha = step.meta["R"], math.radians(step.meta["alpha_deg"])
    # signed distance of each band grain to the plane through the toe (R, 0)
    s = (m.band["x"].to_numpy() - R) * math.sin(alpha) + m.band["y"].to_numpy() * math.cos(alpha)
    assert np.all(np.abs(s) < 1.0 * step.meta["d"])


def test_band_at_another_instant_is_the_band_of_that_frame(step):
    """failure(at=z) takes the band at t_z: the grains of that frame within
    [r_th, r_th (1 + band)], computed here independently from the field."""
    from granstep.analysis import displacement_field

    m80, m50 = failure(step), failure(step, at=50)
    assert m80.band_at == 80 and m50.band_at == 50
    assert m50.tz[50] is not None and m50.tz[50] < m80.tz[80]
    d = step.meta["d"]
    field = displacement_field(step).filter(pl.col("t") == m50.tz[50])
    thr = 0.2 * d
    expected = field.filter((pl.col("dr") >= thr) & (pl.col("dr") <= 1.1 * thr))["id"].sort()
    assert m50.band["id"].sort().to_list() == expected.to_list()
    assert m50.band["id"].sort().to_list() != m80.band["id"].sort().to_list()
    assert m50.as_row()["band_at"] == 50


@pytest.mark.parametrize("displacement", ["path", "net"])
def test_instants_equal_the_independent_numpy_reference(step, displacement):
    ref = reference_analysis(step, displacement=displacement)
    m = failure(step, displacement=displacement)
    assert m.t0 == ref["t0"]
    assert m.tm == ref["tm"]
    assert (m.t50, m.t80, m.t90) == (ref["t50"], ref["t80"], ref["t90"])
    assert m.n_peak == ref["n_peak"]
    assert m.t0 < m.tm < m.t50 <= m.t80 <= m.t90
    assert m.counts["N_th"].to_list() == ref["n_th"].tolist()
    assert set(m.band["id"].to_list()) == ref["band_ids"]
    assert m.slope == pytest.approx(ref["slope"], rel=1e-9)
    assert m.intercept == pytest.approx(ref["intercept"], rel=1e-9)
    assert m.t80_T == pytest.approx(m.t80 / step.meta["T"])


def test_rate_is_attached_to_the_earlier_frame_on_a_hand_made_table():
    # 8 grains jump by 1 d: 1 between frames 2-3, 4 between 3-4, 2 between 4-5, 1 between 5-6
    jump_frame = [3, 4, 4, 4, 4, 5, 5, 6]
    rows = []
    for k in range(10):
        for i, kj in enumerate(jump_frame):
            rows.append({"t": k * 0.01, "id": i, "x": i * D + (D if k >= kj else 0.0), "y": 0.0})
    m = failure(pl.DataFrame(rows), d=D, T=T, onset_count=5)
    assert m.counts["dN_th"].to_list() == [0, 0, 1, 4, 2, 1, 0, 0, 0, None]
    assert m.t0 == 0.02
    assert m.tm == 0.03
    assert m.n_peak == 4
    assert m.t50 == 0.04  # first rate <= 4 * 0.5 after tm
    assert m.t80 == 0.06  # first rate <= 0.8
    assert m.t90 == 0.06
    assert m.t_on == 0.04  # N_th = 1 + 4 = 5 at frame 4
    # every grain jumped straight past the band: no band grain, no fit
    assert m.alpha_deg is None and m.slope is None
    assert "only 0 band grains" in m.missing["fit"]


def test_mean_speed_uses_velocities_or_forward_differences(step):
    d = step.meta["d"]
    t, ids, X, Y = free_arrays(step)
    free = step.frames.filter(pl.col("id").is_in(ids.tolist())).sort("frame", "id")
    VX = free["vx"].to_numpy().reshape(X.shape)
    VY = free["vy"].to_numpy().reshape(X.shape)
    given = np.hypot(VX, VY).mean(axis=1) / math.sqrt(9.81 * d)
    forward = np.hypot(np.diff(X, axis=0), np.diff(Y, axis=0)).mean(axis=1) / np.diff(t)
    forward /= math.sqrt(9.81 * d)
    with_v = failure(step).counts["V_over_sqrt_gd"].to_numpy()
    no_v = analysis.RunData(step.frames.drop("vx", "vy"), step.meta, step.grains)
    without_v = failure(no_v).counts["V_over_sqrt_gd"]
    np.testing.assert_allclose(with_v, given, rtol=1e-12)
    assert without_v[-1] is None  # no forward difference at the last frame
    np.testing.assert_allclose(without_v.to_numpy()[:-1], forward, rtol=1e-9)


# --- path and net ---------------------------------------------------------------------


def test_out_and_back_grain_has_path_but_no_net_displacement():
    # grain 0 goes 0.3 d out and comes back; grain 1 stays
    xs = [0.0, 0.1, 0.2, 0.3, 0.2, 0.1, 0.0]
    rows = [{"t": k * 1e-3, "id": 0, "x": x * D, "y": 0.0} for k, x in enumerate(xs)]
    rows += [{"t": k * 1e-3, "id": 1, "x": 5 * D, "y": 0.0} for k in range(len(xs))]
    frames = pl.DataFrame(rows)
    path = analysis.displacement_field(frames, d=D, T=T, displacement="path")
    net = analysis.displacement_field(frames, d=D, T=T, displacement="net")
    last = path["t"].max()
    p_end = path.filter((pl.col("t") == last) & (pl.col("id") == 0))["dr_d"].item()
    n_end = net.filter((pl.col("t") == last) & (pl.col("id") == 0))["dr_d"].item()
    assert p_end == pytest.approx(0.6)
    assert n_end == pytest.approx(0.0, abs=1e-12)
    assert p_end > n_end
    m_path = failure(frames, d=D, T=T)
    m_net = failure(frames, d=D, T=T, displacement="net")
    assert m_path.counts["N_th"].to_list()[-1] == 1
    assert m_net.counts["N_th"].to_list()[-1] == 0
    assert m_net.counts["N_th"].max() == 1  # net passed 0.2 d while out


# --- the line fit ---------------------------------------------------------------------

finite = st.floats(min_value=-50, max_value=50, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    a=finite,
    b=finite,
    xs=st.lists(
        st.floats(min_value=-10, max_value=10, allow_nan=False),
        min_size=3,
        max_size=40,
        unique=True,
    ),
)
def test_fit_recovers_an_exact_line_exactly(a, b, xs):
    x = np.array(xs)
    if np.ptp(x) < 1e-3:
        return
    fit = fit_line(x, a * x + b)
    scale = 1.0 + abs(a) + abs(b)
    assert fit.slope == pytest.approx(a, abs=1e-9 * scale)
    assert fit.intercept == pytest.approx(b, abs=1e-8 * scale * (1 + np.max(np.abs(x))))
    assert fit.slope_stderr == pytest.approx(0.0, abs=1e-8 * scale)


@settings(max_examples=40, deadline=None)
@given(
    a=st.floats(min_value=-5, max_value=5).filter(lambda v: abs(v) > 0.05),
    b=finite,
    n=st.integers(min_value=3, max_value=60),
    noise=st.floats(min_value=1e-3, max_value=1.0),
    seed=st.integers(min_value=0, max_value=2**31),
)
def test_fit_standard_error_is_the_textbook_one_on_noisy_data(a, b, n, noise, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 10, n)
    y = a * x + b + rng.normal(0, noise, n)
    fit = fit_line(x, y)
    # textbook: s^2 = SSR/(n-2), var(a) = s^2 / sum (x - xbar)^2
    slope, intercept = np.polyfit(x, y, 1)
    ssr = np.sum((y - (slope * x + intercept)) ** 2)
    stderr = math.sqrt(ssr / (n - 2) / np.sum((x - x.mean()) ** 2))
    assert fit.slope == pytest.approx(slope, rel=1e-8, abs=1e-10)
    assert fit.slope_stderr == pytest.approx(stderr, rel=1e-6, abs=1e-12)
    if n > 4:  # numpy's own covariance estimate, (n - 2) degrees of freedom
        _, cov = np.polyfit(x, y, 1, cov=True)
        assert fit.slope_stderr == pytest.approx(math.sqrt(cov[0, 0]), rel=1e-6, abs=1e-12)
    assert fit.slope_stderr_pct == pytest.approx(100 * stderr / abs(slope), rel=1e-6)
    assert fit.alpha_deg == pytest.approx(math.degrees(math.atan(abs(slope))))


def test_fit_rejects_too_few_points_and_vertical_lines():
    with pytest.raises(ValueError, match="at least 3"):
        fit_line(np.array([0.0, 1.0]), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="same x"):
        fit_line(np.array([1.0, 1.0, 1.0]), np.array([0.0, 1.0, 2.0]))


# --- edge cases -----------------------------------------------------------------------


def test_nothing_moves_gives_missing_instants_with_a_reason(step):
    still = step.frames.with_columns(pl.col("x").first().over("id"), pl.col("y").first().over("id"))
    m = failure(still, d=step.meta["d"], T=step.meta["T"])
    for name in ("t0", "tm", "t50", "t80", "t90"):
        assert getattr(m, name) is None
        assert m.missing[name] == "no grain passed r_th = 0.2 d"
    assert m.t0_T is None and m.t80_T is None
    assert m.t_on is None and "onset_count = 20" in m.missing["t_on"]
    assert m.alpha_deg is None and "fit" in m.missing
    assert m.band.height == 0
    assert m.n_peak == 0
    row = m.as_row()
    assert row["t0"] is None and "no grain passed" in row["missing"]
    assert m.failed is False and row["failed"] is False
    assert "N_m = 0 < min_peak = 3" in m.missing["failure"]


def test_the_repr_is_a_one_line_summary_in_units_of_T(step):
    m = failure(step)
    text = repr(m)
    assert "\n" not in text and len(text) < 400, text
    assert text.startswith("FailureMetrics(") and ", failed, " in text
    assert f"t80={m.t80 / m.T:.3g} T" in text
    assert f"alpha={m.alpha_deg:.1f} deg" in text and f"on {m.band.height} grains" in text
    still = step.frames.with_columns(pl.col("x").first().over("id"), pl.col("y").first().over("id"))
    text = repr(failure(still, d=step.meta["d"], T=step.meta["T"]))
    assert ", standing, " in text and "t80=-" in text and "alpha=-" in text
    assert "missing: " in text and "t0: no grain passed" in text


def test_a_failure_needs_a_peak_of_min_peak_grains_per_frame(step):
    m = failure(step)
    assert m.failed and m.n_peak >= m.min_peak and "failure" not in m.missing
    assert m.min_peak == max(3, math.ceil(0.002 * m.n_grains))
    # The same run judged with a peak it does not reach: instants kept, no failure.
    strict = failure(step, min_peak=m.n_peak + 1)
    assert not strict.failed and strict.tm == m.tm and strict.alpha_deg == m.alpha_deg
    assert f"N_m = {m.n_peak} < min_peak = {m.n_peak + 1}" in strict.missing["failure"]
    assert failure(step, min_peak=m.n_peak).failed


def test_rate_that_never_falls_gives_missing_t90_with_a_reason():
    full = failure(synthetic_step())
    k_m = round(full.tm / 1e-3)
    cut = failure(synthetic_step(frames=k_m + 3))
    assert cut.tm is not None
    assert cut.t90 is None
    assert "t90" in cut.missing and "never fell" in cut.missing["t90"]
    assert "within the recorded time" in cut.missing["t90"]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"r_th": -0.2}, "r_th"),
        ({"r_th": 0.0}, "r_th"),
        ({"r_th": float("nan")}, "r_th"),
        ({"displacement": "euclid"}, "displacement"),
        ({"band": -0.1}, "band"),
        ({"z": (50, 180)}, "z"),
        ({"onset_count": 0}, "onset_count"),
        ({"at": 0}, "at"),
        ({"min_peak": 0}, "min_peak"),
        ({"at": 120}, "at"),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(step, kwargs, name):
    with pytest.raises(ValueError, match=name) as err:
        failure(step, **kwargs)
    value = next(iter(kwargs.values()))
    assert str(value)[:4] in str(err.value)


def test_missing_columns_and_scales_raise_value_error(step):
    with pytest.raises(ValueError, match=r"frames: missing columns \['y'\]"):
        failure(step.frames.drop("y"), d=D, T=T)
    with pytest.raises(ValueError, match="d: not given"):
        failure(step.frames, T=T)
    with pytest.raises(ValueError, match="T must be > 0"):
        failure(step.frames, d=D, T=-1.0)


def test_fixed_grains_are_excluded(step):
    n_free = step.grains.filter(~pl.col("fixed")).height
    assert failure(step).n_grains == n_free
    tagged = step.frames.join(step.grains.select("id", "fixed"), on="id")
    m = failure(tagged, d=step.meta["d"], T=step.meta["T"])
    assert m.n_grains == n_free
    with_floor = failure(step.frames, d=step.meta["d"], T=step.meta["T"])
    assert with_floor.n_grains > n_free
    # the glued grains never move: counting them lowers the mean speed
    assert with_floor.counts["V_over_sqrt_gd"][50] < m.counts["V_over_sqrt_gd"][50]


def _general_displacement(df: pl.DataFrame, displacement: str) -> pl.DataFrame:
    """``dr`` by a per-grain window over (id, t)-sorted rows: the general path."""
    first = (pl.col("id") != pl.col("id").shift(1)).fill_null(True)
    if displacement == "path":
        dx = pl.when(first).then(0.0).otherwise(pl.col("x").diff())
        dy = pl.when(first).then(0.0).otherwise(pl.col("y").diff())
        return df.with_columns((dx * dx + dy * dy).sqrt().cum_sum().over("id").alias("dr"))
    ex = pl.col("x") - pl.when(first).then(pl.col("x")).forward_fill()
    ey = pl.col("y") - pl.when(first).then(pl.col("y")).forward_fill()
    return df.with_columns((ex * ex + ey * ey).sqrt().alias("dr"))


def test_frames_as_runs_record_them_take_the_fast_paths_with_the_same_bits(step):
    # A run's frames come frame by frame, every frame the same grains in
    # increasing id: the (id, t) order is a transpose and the path sums run
    # along the rows of a (grains, frames) table. Shuffled rows take the
    # sort; both must give the same table, bit for bit.
    run = analysis.as_run(step)
    frames = step.frames
    t, ids = frames["t"].to_numpy(), frames["id"].to_numpy()
    assert analysis._frame_major_grains(t, ids) == frames["t"].n_unique()
    shuffled = frames.sample(fraction=1.0, shuffle=True, seed=3)
    assert analysis._frame_major_grains(shuffled["t"].to_numpy(), shuffled["id"].to_numpy()) is None
    fast = analysis._load(run)
    sorted_ = analysis._load(analysis.RunData(shuffled, run.meta, run.grains))
    assert fast.equals(sorted_)
    per = analysis._rows_per_grain(fast["id"].to_numpy())
    assert per == frames["t"].n_unique()
    for displacement in ("path", "net"):
        got = analysis._add_displacement(fast, displacement)["dr"].to_numpy()
        want = _general_displacement(fast, displacement)["dr"].to_numpy()
        assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_frames_missing_a_grain_or_out_of_order_take_the_general_paths(step):
    frames = step.frames
    last_t = frames["t"].max()
    # One grain missing from the last frame: neither fast path applies.
    gone = frames["id"].min()
    holed = frames.filter(~((pl.col("t") == last_t) & (pl.col("id") == gone)))
    t, ids = holed["t"].to_numpy(), holed["id"].to_numpy()
    assert analysis._frame_major_grains(t, ids) is None
    run = analysis.RunData(holed, step.meta, step.grains)
    df = analysis._load(run)
    assert analysis._rows_per_grain(df["id"].to_numpy()) is None
    got = analysis._add_displacement(df, "path")["dr"].to_numpy()
    assert np.array_equal(got, _general_displacement(df, "path")["dr"].to_numpy())
    # Grains in decreasing id within each frame: the sort, not the transpose.
    backwards = frames.sort("t", "id", descending=[False, True])
    t, ids = backwards["t"].to_numpy(), backwards["id"].to_numpy()
    assert analysis._frame_major_grains(t, ids) is None
    assert analysis._load(analysis.RunData(backwards, step.meta, step.grains)).equals(
        analysis._load(analysis.as_run(step))
    )
    assert failure(run).n_grains == failure(step).n_grains


def test_lazy_and_eager_frames_give_the_same_metrics(step):
    eager = failure(step)
    lazy = failure(analysis.RunData(step.frames.lazy(), step.meta, step.grains))
    assert eager.as_row() == lazy.as_row()


# --- ensembles ------------------------------------------------------------------------


def test_threshold_counts_ensemble_mean_and_std_match_numpy(ensemble):
    runs = ensemble[:2]
    tc = analysis.threshold_counts(runs, r_th=(0.05, 0.2))
    per = []
    for run in runs:
        t, _, X, Y = free_arrays(run)
        steps = np.sqrt(np.diff(X, axis=0) ** 2 + np.diff(Y, axis=0) ** 2)
        dr = np.vstack([np.zeros(X.shape[1]), np.cumsum(steps, axis=0)])
        per.append((dr > 0.2 * run.meta["d"]).sum(axis=1))
    per = np.array(per)
    e = tc.ensemble.filter(pl.col("r_th") == 0.2).sort("t")
    np.testing.assert_allclose(e["mean"].to_numpy(), per.mean(axis=0))
    np.testing.assert_allclose(e["std"].to_numpy(), per.std(axis=0, ddof=1))
    assert set(tc.per_run["run"].unique().to_list()) == {r.meta["run"] for r in runs}
    assert e["n_runs"].min() == 2


def test_metrics_table_and_bond_summary(ensemble):
    table = analysis.metrics_table(ensemble)
    assert table.height == len(ensemble)
    for col in ("run", "seed", "bond", "t0", "t0_T", "tm_T", "t80_T", "alpha_deg", "slope"):
        assert col in table.columns
    assert table["missing"].to_list() == [""] * len(ensemble)
    summary = analysis.bond_summary(table)
    assert summary["bond"].to_list() == [0.0, 10.0, 20.0, 30.0]
    assert summary["n_runs"].to_list() == [2, 2, 2, 2]
    b0 = table.filter(pl.col("bond") == 0)
    assert summary["alpha_deg_mean"][0] == pytest.approx(b0["alpha_deg"].mean())
    assert summary["alpha_deg_median"][0] == pytest.approx(b0["alpha_deg"].median())
    dur = (b0["t80_T"] - b0["tm_T"]).to_numpy()
    assert summary["dur_m80_T_mean"][0] == pytest.approx(dur.mean())
    assert summary["dur_m80_T_std"][0] == pytest.approx(dur.std(ddof=1))
    assert summary["n_failed"].to_list() == [2, 2, 2, 2]
    # A standing step is counted but left out of the means.
    standing = table.with_columns(
        failed=pl.when((pl.col("bond") == 0) & (pl.col("seed") == b0["seed"][0]))
        .then(False)
        .otherwise(True)
    )
    s2 = analysis.bond_summary(standing)
    assert s2["n_runs"][0] == 2 and s2["n_failed"][0] == 1
    assert s2["alpha_deg_mean"][0] == pytest.approx(b0["alpha_deg"][1])
    assert s2["alpha_deg_std"][0] is None
    assert s2["alpha_deg_median"][0] == pytest.approx(b0["alpha_deg"][1])
    assert analysis.failed_runs(standing).height == table.height - 1
    # alpha follows the model angle the ensemble was built with
    true = [r.meta["alpha_true_deg"] for r in ensemble]
    np.testing.assert_allclose(table["alpha_deg"].to_numpy(), true, atol=2.0)


def test_propagation_centre_of_mass_matches_numpy(step):
    m = failure(step)
    prop = analysis.propagation(step, m)
    t, ids, X, Y = free_arrays(step)
    dr = np.vstack(
        [np.zeros(X.shape[1]), np.cumsum(np.hypot(np.diff(X, axis=0), np.diff(Y, axis=0)), axis=0)]
    )
    passed = dr > 0.2 * step.meta["d"]
    first = np.where(passed.any(axis=0), np.argmax(passed, axis=0), -1)
    km = int(np.flatnonzero(t == m.tm)[0])
    k90 = int(np.flatnonzero(t == m.t90)[0])
    assert prop["t"].to_list() == t[km : k90 + 1].tolist()
    xg = []
    for k in range(km, k90 + 1):
        sel = (first >= km) & (first <= k)
        xg.append(X[k, sel].mean() if sel.any() else np.nan)
    np.testing.assert_allclose(prop["X_g"].to_numpy(), xg)
    ref = next(v for v in xg if np.isfinite(v))
    np.testing.assert_allclose(prop["dX_g_d"].to_numpy(), (np.array(xg) - ref) / step.meta["d"])
    assert prop["t_rel_T"][0] == 0.0
    assert set(prop.drop_nulls("z")["z"].to_list()) >= {50, 80, 90}
    assert np.all(np.diff(prop["n"].to_numpy()) >= 0)


def test_propagation_does_not_depend_on_how_the_rows_are_stored(step):
    # The centre of mass sums each frame's grains in increasing id whatever
    # the rows' order: shuffled frames give the same bits.
    m = failure(step)
    shuffled = step.frames.sample(fraction=1.0, shuffle=True, seed=5)
    again = analysis.propagation(analysis.RunData(shuffled, step.meta, step.grains), m)
    assert again.equals(analysis.propagation(step, m), null_equal=True)


def test_propagation_ensemble_averages_frame_by_frame(ensemble):
    tabs = [analysis.propagation(r, failure(r)) for r in ensemble[:2]]
    ens = analysis.propagation_ensemble(tabs)
    k = 1
    vals = [tab.filter(pl.col("k") == k)["dX_g_d"].item() for tab in tabs]
    row = ens.filter(pl.col("k") == k)
    assert row["dX_g_d_mean"].item() == pytest.approx(np.mean(vals))
    assert row["n_runs"].item() == 2


# --- run directories and the CLI ------------------------------------------------------


def write_run_dir(run, root: Path) -> Path:
    root.mkdir(parents=True)
    meta = {k: v for k, v in run.meta.items() if isinstance(v, int | float | str | bool)}
    (root / "run.json").write_text(json.dumps(meta))
    run.grains.write_parquet(root / "grains.parquet")
    (root / "frames").mkdir()
    frames = run.frames.with_columns(theta=pl.lit(0.0), omega=pl.lit(0.0))
    half = frames["frame"].max() // 2
    frames.filter(pl.col("frame") <= half).write_parquet(root / "frames" / "part-000.parquet")
    frames.filter(pl.col("frame") > half).write_parquet(root / "frames" / "part-001.parquet")
    return root


def test_open_run_dir_reads_the_run_format(step, tmp_path):
    root = write_run_dir(step, tmp_path / "run0")
    run = analysis.open_run_dir(root)
    assert isinstance(run.frames, pl.LazyFrame)
    assert run.meta["d"] == step.meta["d"] and run.meta["path"] == str(root)
    assert failure(run).as_row()["alpha_deg"] == failure(step).alpha_deg
    with pytest.raises(ValueError, match="run.json"):
        analysis.open_run_dir(tmp_path)
    # A damaged run.json is a ValueError naming the file, whatever the
    # damage (a JSON array raised AttributeError, bad bytes a bare decode error).
    for damage in (b"[]", b"\xff\xfe", b"{"):
        (root / "run.json").write_bytes(damage)
        with pytest.raises(ValueError, match=r"run0/run.json: not"):
            analysis.open_run_dir(root)


def test_a_damaged_run_file_is_an_error_naming_it(step, tmp_path, capsys):
    """A frame part or grains.parquet cut short is a ValueError naming the
    file (a polars ComputeError traceback, naming no file, before), through
    the analysis's reader, granstep.runs.Run and the CLI (one line, status 2)."""
    import granstep.runs
    from granstep.cli import main

    root = write_run_dir(step, tmp_path / "run0")
    part = root / "frames" / "part-001.parquet"
    part.write_bytes(part.read_bytes()[:-100])  # a copy cut short: no footer
    for read in (analysis.open_run_dir, lambda p: granstep.runs.Run(p).frames):
        with pytest.raises(ValueError, match=r"part-001.parquet is not a readable Parquet file"):
            read(root)
    assert main(["analyze", str(root), "--out", str(tmp_path / "m.parquet")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "part-001.parquet is not a readable" in err, err
    (root / "grains.parquet").write_bytes(b"PAR1")
    with pytest.raises(ValueError, match=r"grains.parquet is not a readable Parquet file"):
        _ = granstep.runs.Run(root).grains
    (root / "grains.parquet").unlink()
    with pytest.raises(FileNotFoundError, match=r"grains.parquet"):
        _ = granstep.runs.Run(root).grains
    # A foreign Parquet file among the parts: named with the column it lacks
    # (`granstep vtk` raised polars' ColumnNotFoundError, a traceback).
    pl.DataFrame({"a": [1]}).write_parquet(part)
    assert main(["vtk", str(root), "--out", str(tmp_path / "vtk")]) == 2
    err = capsys.readouterr().err
    assert "part-001.parquet has no column `frame`" in err and err.count("\n") == 1, err


def test_a_runs_frame_parts_are_checked_once(step, tmp_path, monkeypatch):
    """`granstep vtk` and `animate` open the frames once per frame drawn:
    each part's footer is read at the first, not at every one."""
    import granstep.runs

    run = granstep.runs.Run(write_run_dir(step, tmp_path / "run0"))
    read, real = [], pl.read_parquet_schema
    monkeypatch.setattr(pl, "read_parquet_schema", lambda p: read.append(p) or real(p))
    for _ in range(3):
        assert run.frames.select(pl.len()).collect().item() == step.frames.height
    assert sorted(p.name for p in read) == ["part-000.parquet", "part-001.parquet"]


def test_analyze_main_writes_metrics_atomically(ensemble, tmp_path):
    dirs = [str(write_run_dir(r, tmp_path / f"r{i}")) for i, r in enumerate(ensemble[:2])]
    out = tmp_path / "out" / "metrics.parquet"
    assert analysis.analyze_main([*dirs, "--r-th", "0.2", "--out", str(out)]) == 0
    table = pl.read_parquet(out)
    assert table.height == 2
    assert table["path"].to_list() == dirs
    assert table["alpha_deg"][0] == pytest.approx(failure(ensemble[0]).alpha_deg)
    assert sorted(p.name for p in out.parent.iterdir()) == ["metrics.parquet"]


def test_analyze_says_which_runs_are_not_complete(ensemble, tmp_path, capsys):
    """An interrupted run is analysed up to its last frame, and the line says so."""
    dirs = [write_run_dir(r, tmp_path / f"r{i}") for i, r in enumerate(ensemble[:2])]
    meta = json.loads((dirs[1] / "run.json").read_text())
    (dirs[1] / "run.json").write_text(json.dumps({**meta, "status": "interrupted"}))
    out = tmp_path / "m.parquet"
    assert analysis.analyze_main([*map(str, dirs), "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert f"1 not complete: {dirs[1]} (interrupted) -> " in line, line
    assert str(dirs[0]) + " (" not in line


class MethodRun:
    """A run object whose frames and grains are methods, and whose meta has H but no T."""

    def __init__(self, run):
        self._run = run
        self.meta = {k: v for k, v in run.meta.items() if k != "T"}
        self.path = "/runs/x"

    def frames(self):
        return self._run.frames.lazy()

    def grains(self):
        return self._run.grains


def test_run_objects_tuples_and_derived_time_scale(step):
    ref = failure(step)
    m = failure(MethodRun(step))
    assert m.T == pytest.approx(math.sqrt(step.meta["H"] / 9.81))
    assert m.tm == ref.tm and m.alpha_deg == ref.alpha_deg
    assert m.meta["path"] == "/runs/x"
    pair = failure((step.meta, step.frames))  # no grains: the floor counts as free
    assert pair.n_grains == step.frames["id"].n_unique()


def test_a_metrics_table_in_run_order_makes_means_independent_of_row_order() -> None:
    """Means over rows depend on their order in the last bits; sorted by
    Bond number, seed and run first, any gathering of the rows gives the
    same summary bits (the figures and the report both sort)."""
    import random

    rng = random.Random(5)
    rows = [
        {
            "bond": float(b),
            "seed": s,
            "run": f"b{b}-s{s}",
            "alpha_deg": rng.uniform(0, 90) * 10 ** rng.uniform(-3, 3),
        }
        for b in (0, 10, 20)
        for s in range(11)
    ]
    table = pl.DataFrame(rows)

    def summary(t: pl.DataFrame) -> list[float]:
        return (
            t.group_by("bond").agg(pl.col("alpha_deg").mean()).sort("bond")["alpha_deg"].to_list()
        )

    base = summary(analysis.in_run_order(table))
    unsorted_differ = 0
    for k in range(20):
        order = list(range(table.height))
        random.Random(k).shuffle(order)
        shuffled = table[order]
        assert summary(analysis.in_run_order(shuffled)) == base
        unsorted_differ += summary(shuffled) != base
    # The order does matter without the sort (else this test proves nothing).
    assert unsorted_differ > 0
    assert analysis.in_run_order(table.drop("bond", "seed", "run")).equals(
        table.drop("bond", "seed", "run")
    )


# --- the threshold and the band at their bounds (mutation audit, session 18) ------------


def _exact_band_table(alpha_deg: float = 50.0) -> pl.DataFrame:
    """A hand-made run whose answer is known exactly: ten runners jump 1 d at
    frames 3, 4 (six of them), 5, 5 and 6, so that dN_th = [5, 0, 1, 6, 2, 1,
    0, ...], t_m = 0.03 s (N_m = 6) and t_80 = 0.05 s (first rate <= 1.2 after
    t_m); six band candidates move along x at frame 1 by exactly r_th d
    (grain 100, from x = 0, so that its displacement is r_th d to the bit),
    0.21 d, 0.219 d, 0.221 d, 0.25 d and 0.29 d, and stay. The first three end
    on the line y = 0.4 - tan(alpha) x (m); the others 5 cm above it."""
    thr = 0.2 * D
    levels = {100: 0.2, 101: 0.21, 102: 0.219, 103: 0.221, 104: 0.25, 105: 0.29}
    final_x = {100: thr, 101: 0.03, 102: 0.06, 103: 0.09, 104: 0.12, 105: 0.15}
    slope = -math.tan(math.radians(alpha_deg))
    rows = []
    for k in range(10):
        t = k * 0.01
        for i, kj in enumerate([3, 4, 4, 4, 4, 4, 4, 5, 5, 6]):
            rows.append({"t": t, "id": i, "x": (200 + 2 * i + (1 if k >= kj else 0)) * D, "y": 0.0})
        for i, level in levels.items():
            on_line = 0.4 + slope * final_x[i]
            y = on_line if i <= 102 else on_line + 0.05
            x0 = 0.0 if i == 100 else final_x[i] - level * D
            rows.append({"t": t, "id": i, "x": final_x[i] if k >= 1 else x0, "y": y})
    return pl.DataFrame(rows)


@pytest.mark.parametrize("displacement", ["path", "net"])
def test_a_grain_exactly_at_the_threshold_has_not_passed_it(displacement):
    """SPEC: N_th counts Delta r_i > r_th (strict). Grain 100 moves exactly
    r_th d and is never counted; the five candidates above it are, from frame 1."""
    frames = _exact_band_table()
    m = failure(frames, d=D, T=T, displacement=displacement)
    assert m.counts["N_th"].to_list() == [0, 5, 5, 6, 12, 14, 15, 15, 15, 15]
    assert m.counts["dN_th"].to_list() == [5, 0, 1, 6, 2, 1, 0, 0, 0, None]
    assert 100 not in m.passing["id"].to_list()
    assert sorted(m.passing["id"].to_list()) == [*range(10), 101, 102, 103, 104, 105]
    tc = analysis.threshold_counts(frames, d=D, T=T, r_th=(0.2,), displacement=displacement)
    assert tc.per_run.sort("t")["N_th"].to_list() == m.counts["N_th"].to_list()
    field = analysis.displacement_field(frames, d=D, T=T, displacement=displacement)
    assert field.filter((pl.col("id") == 100) & (pl.col("t") > 0))["dr"].to_list() == [0.2 * D] * 9


def test_the_band_is_the_closed_interval_r_th_to_1_1_r_th_relative_to_r_th():
    """SPEC: at t_80 the band is [r_th, r_th (1 + 10 %)]: the grain exactly at
    r_th d is in it, those at 0.221 d, 0.25 d and 0.29 d are not (the width is
    10 % of r_th, not of d); its three grains lie on a line at alpha exactly."""
    frames = _exact_band_table(alpha_deg=50.0)
    m = failure(frames, d=D, T=T)
    assert (m.t0, m.tm, m.n_peak, m.t80) == (0.0, 0.03, 6, 0.05)
    assert sorted(m.band["id"].to_list()) == [100, 101, 102]
    assert m.alpha_deg == pytest.approx(50.0, abs=1e-9)
    assert m.slope_stderr == pytest.approx(0.0, abs=1e-9)
    # a band twice as wide (0.24 d) takes the grain at 0.221 d too, off the line
    wide = failure(frames, d=D, T=T, band=0.2)
    assert sorted(wide.band["id"].to_list()) == [100, 101, 102, 103]
    assert wide.alpha_deg != pytest.approx(50.0, abs=1.0)


def test_bond_summary_durations_on_a_table_of_known_instants():
    """Durations t80 - tm and t80 - t0 over T, on a hand-made metrics table:
    two failed runs per Bond number and a standing one left out."""
    table = pl.DataFrame(
        {
            "bond": [0.0, 0.0, 0.0, 10.0, 10.0],
            "t0_T": [0.10, 0.20, 0.0, 0.05, 0.15],
            "tm_T": [0.30, 0.50, 0.0, 0.40, 0.60],
            "t80_T": [0.60, 0.90, 5.0, 1.00, 1.40],
            "alpha_deg": [50.0, 52.0, 10.0, 60.0, 64.0],
            "slope_stderr_pct": [1.0, 3.0, 50.0, 2.0, 2.0],
            "missing": ["", "", "failure: no failure", "", ""],
            "failed": [True, True, False, True, True],
        }
    )
    s = analysis.bond_summary(table)
    assert s["dur_m80_T_mean"].to_list() == pytest.approx([0.35, 0.7])
    assert s["dur_080_T_mean"].to_list() == pytest.approx([0.6, 1.1])
    assert s["dur_080_T_std"].to_list() == pytest.approx([0.2 / math.sqrt(2), 0.3 / math.sqrt(2)])
    assert s["alpha_deg_mean"].to_list() == pytest.approx([51.0, 62.0])
    assert s["stderr_pct_mean"].to_list() == pytest.approx([2.0, 2.0])
    assert s["n_runs"].to_list() == [3, 2] and s["n_failed"].to_list() == [2, 2]
    assert s["n_missing"].to_list() == [1, 0]


# --- the failure line: the band at t80, else at t90 (session 20) ------------------------


@pytest.mark.parametrize("displacement", ["path", "net"])
def test_a_block_at_t80_has_its_failure_line_read_at_t90(displacement):
    """SPEC's band at t80 is the block: its y-on-x line reads a low angle and
    its principal axis stands; the failure line is the band at t90, on the
    60 deg line, from exactly its five grains."""
    m = failure(block_then_line_frames(D), d=D, T=T, displacement=displacement)
    assert m.counts["dN_th"].to_list()[:6] == [8, 0, 0, 30, 5, 2]
    assert (m.tm, m.t80, m.t90) == pytest.approx((0.03, 0.04, 0.05))
    assert sorted(m.band["id"].to_list()) == list(range(200, 208))
    assert m.alpha_deg < 10.0 and m.alpha_orthogonal_deg > 80.0
    assert m.band_is_line is False
    assert m.line_at == 90
    assert sorted(m.line_band["id"].to_list()) == list(range(100, 105))
    assert m.alpha_line_deg == pytest.approx(60.0, abs=1e-9)
    assert "line" not in m.missing
    row = m.as_row()
    assert (row["line_at"], row["alpha_line_deg"]) == (90, m.alpha_line_deg)
    assert row["band_line"] is False and row["alpha_deg"] == m.alpha_deg
    assert "failure line at t90: 60.0 deg" in repr(m)
    assert analysis.run_line({**row, "bond": 10.0}) == (
        f"B = 10, failed, t0 = 0.000 T, tm = 0.300 T, t80 = 0.400 T, alpha = {m.alpha_deg:.1f}"
        f" deg (band not line-like: principal axis {m.alpha_orthogonal_deg:.1f} deg;"
        " failure line at t90: 60.0 deg)"
    )
    # In a metrics table the block's run is read late, and the summary says so.
    table = analysis.metrics_table([(block_then_line_frames(D), {"d": D, "T": T, "bond": 10.0})])
    s = analysis.bond_summary(table)
    assert (s["n_line"][0], s["n_line_late"][0]) == (1, 1)
    assert s["alpha_line_deg_mean"][0] == pytest.approx(60.0)
    assert analysis.line_reading_differs(table)
    assert analysis.line_like_runs(table)["alpha_deg"].to_list() == [row["alpha_line_deg"]]


def test_the_failure_line_is_the_first_line_like_band_of_line_at():
    frames = block_then_line_frames(D)
    only80 = failure(frames, d=D, T=T, line_at=(80,))
    assert only80.line_at is None and only80.alpha_line_deg is None and only80.line_fit is None
    why = only80.missing["line"]
    assert why.startswith("no line-like band at t80 (line ")
    assert f"principal axis {only80.alpha_orthogonal_deg:.1f} deg" in why
    # A sweep's log splits the reasons at "; name: ": this one stays whole.
    assert "; " not in why
    # The order is the caller's: t90 first finds the line there.
    assert failure(frames, d=D, T=T, line_at=(90, 80)).line_at == 90
    # The band itself at t90: it is the line, so the line is not read late.
    at90 = failure(frames, d=D, T=T, at=90)
    assert at90.band_is_line and at90.line_at == 90 == at90.band_at
    assert at90.alpha_line_deg == at90.alpha_deg == pytest.approx(60.0, abs=1e-9)
    assert not analysis.line_reading_differs(pl.DataFrame([at90.as_row()]))
    # Neither band there (t90 missing): the reason names the instant.
    none = failure(frames.filter(pl.col("t") < 0.055), d=D, T=T)
    assert none.t90 is None and none.line_at is None
    assert "t90 (t90 missing, no failure band)" in none.missing["line"]
    # t80 and t90 on one frame (the rate drops at once): the reason says so.
    drop = frames.filter(~pl.col("id").is_in([30, 31, *range(100, 105)]))
    same = failure(drop, d=D, T=T)
    assert same.t80 == same.t90 and same.line_at is None
    assert same.missing["line"].endswith(" or t90 (the frame of t80)")
    assert same.missing["line"].startswith("no line-like band at t80 (line ")
    # No instant asked: no line, and no reason for one.
    off = failure(frames, d=D, T=T, line_at=())
    assert off.line_at is None and "line" not in off.missing and off.alpha_deg is not None
    for bad in [(0,), (101,), (80.5,), "80"]:
        with pytest.raises(ValueError, match="line_at"):
            failure(frames, d=D, T=T, line_at=bad)
