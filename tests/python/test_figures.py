"""Each figure runs on synthetic data and is written as a non-empty PNG and PDF."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from granstep import analysis, figures


@pytest.fixture(scope="module")
def results(ensemble):
    metrics = [analysis.failure(r) for r in ensemble]
    table = analysis.metrics_table(ensemble)
    return metrics, table


@pytest.fixture(scope="module")
def written(ensemble, tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    return out, figures.make_all_figures(ensemble, out, dpi=80)


#: Drawn only where some run's band at t80 is a block (none on the synthetic steps).
BLOCK_FIGURE = "fig14_block_to_line"


def test_make_all_figures_writes_every_figure_as_png_and_pdf(written):
    out, paths = written
    names = {p.stem for p in paths}
    assert names == set(figures.FIGURES) - {BLOCK_FIGURE}
    assert len(paths) == 2 * (len(figures.FIGURES) - 1)
    for p in paths:
        assert p.parent == out and p.stat().st_size > 1000
        head = p.read_bytes()[:8]
        assert head.startswith(b"\x89PNG") if p.suffix == ".png" else head.startswith(b"%PDF")
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp file left


def test_single_run_figure_functions_return_figures(ensemble, results):
    metrics, _ = results
    run, m = ensemble[0], metrics[0]
    figs = [
        figures.fig_snapshots(run, m),
        figures.fig_snapshots(run, times_T=(0.0, 0.3)),
        figures.fig_threshold_counts(ensemble[:2]),
        figures.fig_rate(m),
        figures.fig_rate_and_speed(m),
        figures.fig_band(m),
        figures.fig_band_snapshots(run, m),
        figures.fig_band_centre(run, m),
    ]
    for fig in figs:
        assert isinstance(fig, Figure) and fig.axes


def test_cross_bond_figure_functions_return_figures(ensemble, results):
    metrics, table = results
    summary = analysis.bond_summary(table)
    props = {
        float(r.meta["bond"]): analysis.propagation(r, m)
        for r, m in zip(ensemble, metrics, strict=True)
    }
    figs = [
        figures.fig_rate_by_bond(metrics),
        figures.fig_instants_vs_bond(summary),
        figures.fig_propagation_by_bond(props),
        figures.fig_bands_by_bond(metrics),
        figures.fig_alpha_vs_bond(summary),
        figures.fig_model(table, H_over_d=22.0),
    ]
    for fig in figs:
        assert isinstance(fig, Figure) and fig.axes
    # figure 13 shows the three model curves and the fitted values in the legend
    labels = [t.get_text() for t in figs[-1].axes[0].get_legend().get_texts()]
    assert any("small-B" in s for s in labels)
    assert any("mu_0" in s and "n =" in s for s in labels)


def test_figure_13_draws_the_fits_that_can_be_made(results, monkeypatch):
    """A wedge-model fit that fails is named in the legend, the others drawn;
    with none, the figure is refused (and make_all_figures skips it)."""
    from granstep import model

    _, table = results

    def cannot(*_args, **_kwargs):
        raise ValueError("bond: too few points left below B_c to fit")

    monkeypatch.setattr(model, "fit_weakening_friction", cannot)
    fig = figures.fig_model(table, H_over_d=22.0)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("not fitted (bond: too few points left below B_c to fit)" in s for s in labels)
    curves = [
        line.get_label()
        for line in ax.get_lines()
        if line.get_label().startswith(("small-B", "full root")) and len(line.get_xdata())
    ]
    assert len(curves) == 2 and not any("mu_0" in c for c in curves)
    monkeypatch.setattr(model, "fit_n_constant_friction", cannot)
    with pytest.raises(ValueError, match="no wedge-model fit"):
        figures.fig_model(table, H_over_d=22.0)


def test_save_figure_writes_atomically(tmp_path, results):
    metrics, _ = results
    paths = figures.save_figure(figures.fig_rate(metrics[0]), tmp_path / "sub", "rate")
    assert [p.name for p in paths] == ["rate.png", "rate.pdf"]
    assert all(p.stat().st_size > 0 for p in paths)
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["rate.pdf", "rate.png"]


def test_figures_of_a_run_that_never_fails_are_skipped_not_faked(ensemble, tmp_path):
    import polars as pl

    run = ensemble[0]
    still = analysis.RunData(
        run.frames.with_columns(pl.col("x").first().over("id"), pl.col("y").first().over("id")),
        run.meta,
        run.grains,
    )
    paths = figures.make_all_figures([still], tmp_path, formats=("png",), dpi=30)
    names = {p.stem for p in paths}
    assert "fig05_band" not in names and "fig13_model" not in names
    assert "fig03_rate" in names


def test_make_all_figures_analyses_with_the_given_band(ensemble, tmp_path, monkeypatch):
    """A sweep's own band width reaches the analysis behind the figures."""
    from granstep import analysis

    seen = []
    real = analysis.failure

    def spy(*args, **kwargs):
        seen.append(kwargs.get("band"))
        return real(*args, **kwargs)

    monkeypatch.setattr(analysis, "failure", spy)
    figures.make_all_figures(ensemble[:1], tmp_path, formats=("png",), dpi=30, band=0.25)
    assert seen and set(seen) == {0.25}


def test_make_all_figures_analyses_alike_on_any_number_of_threads(ensemble, tmp_path, monkeypatch):
    """The runs analysed on one thread or several give the same results, in
    the runs' order, to the figures."""
    seen: dict[int, list] = {}
    real = figures.fig_rate_by_bond

    def spy(results):
        seen[len(seen)] = [m.as_row() for m in results]
        return real(results)

    monkeypatch.setattr(figures, "fig_rate_by_bond", spy)
    for jobs in (1, 3):
        figures.make_all_figures(
            ensemble, tmp_path / str(jobs), formats=("png",), dpi=20, jobs=jobs
        )
    assert len(seen) == 2 and seen[0] == seen[1]
    assert [r["run"] for r in seen[0]] == [r.meta.get("run") for r in ensemble]


@pytest.mark.parametrize("jobs", [0, -1, 1.5, True, "2"])
def test_make_all_figures_rejects_a_bad_thread_count(ensemble, tmp_path, jobs):
    with pytest.raises(ValueError, match=r"jobs: a positive integer or None, got"):
        figures.make_all_figures(ensemble[:1], tmp_path, formats=("png",), jobs=jobs)


def test_figure_13_shades_the_deposit_bootstrap_around_the_true_curve():
    """On a synthetic study on the model's alpha(B) (n = 3, 11 deposits, small
    noise), the bootstrap band contains the true curve below B_c and is narrow;
    without ``bootstrap`` there is no band."""
    import numpy as np
    import polars as pl
    from matplotlib.collections import PolyCollection

    from granstep import model

    rng = np.random.default_rng(7)
    mu, n_true, h = float(np.tan(np.radians(56.0))), 3.0, 46.0
    seed = np.repeat(np.arange(11), 3)
    bonds = np.tile([0.0, 5.0, 10.0], 11)
    alpha = model.failure_angle(bonds, mu, n_true, h) + rng.normal(0, 0.5, bonds.size)
    table = pl.DataFrame({"seed": seed, "bond": bonds, "alpha_deg": alpha, "failed": True})

    def bands(fig):
        return [c for c in fig.axes[0].collections if isinstance(c, PolyCollection)]

    assert bands(figures.fig_model(table, H_over_d=h)) == []
    fig = figures.fig_model(table, H_over_d=h, bootstrap=100)
    (band,) = bands(fig)
    assert "95 % of 100 resamples of the deposits" in band.get_label()
    vertices = band.get_paths()[0].vertices
    for b in (2.0, 5.0, 8.0):
        near = vertices[np.abs(vertices[:, 0] - b) < 0.2, 1]
        true = float(model.failure_angle(b, mu, n_true, h))
        assert near.min() < true < near.max() < true + 5.0


def test_instant_lines_stay_apart_when_two_instants_coincide(results):
    """Figures 3 and 4 give each instant its own colour and dashes (t_50 = t_80
    in a fast failure: the first line shows beside the second), and the speed
    curve of figure 4 a colour no instant line has."""
    from dataclasses import replace

    metrics, _ = results
    m = metrics[0]
    same = replace(m, tz={**m.tz, 80: m.tz[50]})
    styles = [(c, str(s)) for c, s, _ in figures.INSTANT_STYLE.values()]
    assert len({c for c, _ in styles}) == len({s for _, s in styles}) == len(styles)
    for fig in (figures.fig_rate(same), figures.fig_rate_and_speed(same)):
        lines = {
            line.get_label()[:9]: line
            for line in fig.axes[0].get_lines()
            if line.get_label().startswith("$t_")
        }
        t50, t80 = lines["$t_{50}$ "], lines["$t_{80}$ "]
        assert t50.get_xdata()[0] == t80.get_xdata()[0]
        assert t50.get_linestyle() != t80.get_linestyle()
        assert t50.get_color() != t80.get_color()
        assert t50.get_linewidth() > t80.get_linewidth()  # the later one on top, narrower
    (speed,) = fig.axes[1].get_lines()
    instant_colours = {line.get_color() for line in lines.values()}
    assert speed.get_color() == figures.SPEED_COLOR and speed.get_color() not in instant_colours


def test_figures_name_the_runs_they_show(ensemble, results):
    """Single-run figures name B and the seed; figure 2 B and the number of
    runs; figures 8 and 11 (one run each) the seed."""
    metrics, _ = results
    run, m = ensemble[3], metrics[3]
    assert (run.meta["bond"], run.meta["seed"]) == (10, 1)

    def titles(fig):
        return " ".join(
            [fig.get_suptitle()]
            + [ax.get_title() for ax in fig.axes]
            + [ax.get_title("left") for ax in fig.axes]
        )

    for fig in (
        figures.fig_snapshots(run, m),
        figures.fig_rate(m),
        figures.fig_rate_and_speed(m),
        figures.fig_band(m),
        figures.fig_band_snapshots(run, m),
        figures.fig_band_centre(run, m),
    ):
        assert "B = 10, seed 1" in titles(fig)
    assert "B = 0, 2 runs" in titles(figures.fig_threshold_counts(ensemble[:2]))
    assert "B = 0, 1 run" in titles(figures.fig_threshold_counts(ensemble[:1]))
    for fig in (figures.fig_rate_by_bond(metrics), figures.fig_bands_by_bond(metrics)):
        assert "one run each, seed 0" in titles(fig)
    assert "one run each, seeds 0, 1" in titles(figures.fig_rate_by_bond(metrics[1:]))


def _standing(run):
    """``run`` with all grains frozen but a dozen passing the threshold one per
    frame: a standing step (peak rate 1 grain per frame) that still has a t_m
    and a t_90, hence a propagation table."""
    import polars as pl

    m = analysis.failure(run)
    movers = m.passing.sort("t_pass").unique("t_pass", keep="first", maintain_order=True)
    moving = pl.col("id").is_in(movers.head(12)["id"].to_list())
    frames = run.frames.with_columns(
        pl.when(moving).then(pl.col(c)).otherwise(pl.col(c).first().over("id")).alias(c)
        for c in ("x", "y")
    )
    return analysis.RunData(frames, dict(run.meta), run.grains)


def test_figure_10_averages_the_failed_runs_only(ensemble, tmp_path, monkeypatch):
    """A standing run (failed = False) enters neither the B curve of figure 10
    nor its run count, as it enters no table of the report."""
    standing = _standing(ensemble[3])
    s = analysis.failure(standing)
    assert not s.failed and s.tm is not None and s.t90 is not None
    assert analysis.propagation(standing, s).height > 0
    seen = {}
    real = figures.fig_propagation_by_bond

    def spy(prop_by_bond):
        seen.update(prop_by_bond)
        return real(prop_by_bond)

    monkeypatch.setattr(figures, "fig_propagation_by_bond", spy)
    runs = [ensemble[0], ensemble[1], ensemble[2], standing]
    paths = figures.make_all_figures(runs, tmp_path, formats=("png",), dpi=20, jobs=1)
    assert "fig10_propagation_by_bond" in {p.stem for p in paths}
    assert int(seen[0.0]["n_runs"].max()) == 2
    assert int(seen[10.0]["n_runs"].max()) == 1
    expected = analysis.propagation_ensemble(
        [analysis.propagation(ensemble[2], analysis.failure(ensemble[2]))]
    )
    assert seen[10.0]["dX_g_d_mean"].to_list() == pytest.approx(expected["dX_g_d_mean"].to_list())
    labels = [t.get_text() for t in real(seen).axes[0].get_legend().get_texts()]
    assert labels == ["B = 0 (2 runs)", "B = 10 (1 run)"]


def _open_points(ax):
    """(x, y) of the points drawn open (white face): the one-run points."""
    from matplotlib.colors import to_rgba

    return [
        (float(x), float(y))
        for line in ax.get_lines()
        if line.get_label() != figures.ONE_RUN
        and to_rgba(line.get_markerfacecolor()) == (1.0, 1.0, 1.0, 1.0)
        for x, y in zip(line.get_xdata(), line.get_ydata(), strict=True)
    ]


def _bars(ax):
    """(x, low, high) of the error bars drawn."""
    from matplotlib.collections import LineCollection

    return [
        (float(seg[0, 0]), float(seg[:, 1].min()), float(seg[:, 1].max()))
        for coll in ax.collections
        if isinstance(coll, LineCollection)
        for seg in coll.get_segments()
        if len(seg)
    ]


def _legend_texts(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_figure_12_clips_the_bars_to_the_range_of_alpha_and_marks_single_runs():
    """alpha = atan|a| lies in [0, 90] deg: a bar 30.6 +- 38.2 is drawn from 0,
    88 +- 5 up to 90; a Bond number with one run is an open point, no bar."""
    import polars as pl

    summary = pl.DataFrame(
        {
            "bond": [0.0, 5.0, 10.0, 20.0],
            "alpha_deg_mean": [55.0, 30.6, 88.0, 47.7],
            "alpha_deg_std": [1.0, 38.2, 5.0, None],
        }
    )
    ax = figures.fig_alpha_vs_bond(summary).axes[0]
    bars = {x: (lo, hi) for x, lo, hi in _bars(ax)}
    assert set(bars) == {0.0, 5.0, 10.0}  # none at B = 20
    assert bars[0.0] == pytest.approx((54.0, 56.0))
    assert bars[5.0] == pytest.approx((0.0, 68.8))
    assert bars[10.0] == pytest.approx((83.0, 90.0))
    assert _open_points(ax) == [(20.0, 47.7)]
    assert _legend_texts(ax)[-1] == figures.ONE_RUN  # after the data series
    # with a std everywhere: no open point, no legend entry for them
    full = summary.with_columns(pl.col("alpha_deg_std").fill_null(2.0))
    ax = figures.fig_alpha_vs_bond(full).axes[0]
    assert _open_points(ax) == [] and figures.ONE_RUN not in _legend_texts(ax)


def test_figures_9_and_13_mark_the_points_of_a_single_run(results):
    """Where one run is all a Bond number has (no std), figures 9 and 13 draw
    it open, without a bar, and say so in the legend."""
    import polars as pl

    _, table = results
    one = table.filter(~((pl.col("bond") == 30) & (pl.col("seed") == 1)))
    fig9 = figures.fig_instants_vs_bond(analysis.bond_summary(one))
    for ax in fig9.axes:
        assert {x for x, _ in _open_points(ax)} == {30.0}
        assert 30.0 not in {x for x, _, _ in _bars(ax)}
        assert _legend_texts(ax)[-1] == figures.ONE_RUN
        assert min(lo for _, lo, _ in _bars(ax)) >= 0.0
    ax = figures.fig_model(one, H_over_d=22.0).axes[0]
    assert [x for x, _ in _open_points(ax)] == [30.0]
    assert figures.ONE_RUN in _legend_texts(ax)
    ax = figures.fig_model(table, H_over_d=22.0).axes[0]
    assert _open_points(ax) == [] and figures.ONE_RUN not in _legend_texts(ax)


def test_figure_13_legend_sits_outside_the_axes(results):
    """The legend is below the axes, inside the figure: it cannot cover a
    measured point (at loc="upper left" it did)."""
    _, table = results
    fig = figures.fig_model(table, H_over_d=22.0)
    ax = fig.axes[0]
    fig.canvas.draw()
    legend_box = ax.get_legend().get_window_extent()
    assert not legend_box.overlaps(ax.get_window_extent())
    assert legend_box.y1 < ax.get_window_extent().y0
    assert fig.bbox.contains(legend_box.x0, legend_box.y0)
    assert fig.bbox.contains(legend_box.x1, legend_box.y1)


def test_figure_13_says_when_n_is_at_its_bound(results, monkeypatch):
    """A fit whose n ended at its bound (the report's test, model.n_at_bound)
    says so, with no error, where it printed 'n = 10000 ± 11377324'."""
    from dataclasses import replace

    from granstep import model

    _, table = results
    real = model.fit_n_constant_friction

    def stuck(*args, **kwargs):
        return replace(real(*args, **kwargs), n=model.N_MAX, n_stderr=11377324.0)

    monkeypatch.setattr(model, "fit_n_constant_friction", stuck)
    labels = _legend_texts(figures.fig_model(table, H_over_d=22.0).axes[0])
    at_bound = [s for s in labels if s.startswith(("small-B", "full root, $\\mu$ ="))]
    assert len(at_bound) == 2
    for s in at_bound:
        assert f"n at its bound {model.N_MAX:g}" in s and "±" not in s and "11377324" not in s
    assert any("mu_0" in s and "n = " in s and "±" in s for s in labels)  # not at its bound


def test_band_figures_draw_true_angles(results):
    """Figures 5 and 11 plot (x/R, y/H) at the aspect H/R, where a fitted line
    shows its angle alpha (at aspect 1 a 55 deg line looked like 75 deg)."""
    import math

    metrics, _ = results
    m = metrics[0]
    aspect = m.meta["H"] / m.meta["R"]
    assert aspect != pytest.approx(1.0, abs=0.1)
    for fig in (figures.fig_band(m), figures.fig_bands_by_bond(metrics)):
        ax = fig.axes[0]
        assert ax.get_aspect() == pytest.approx(aspect)
        # the fitted line's angle on the page is alpha
        fig.canvas.draw()
        line = next(ln for ln in ax.get_lines() if "alpha" in ln.get_label())
        (x0, y0), (x1, y1) = ax.transData.transform(line.get_xydata())
        drawn = math.degrees(math.atan(abs((y1 - y0) / (x1 - x0))))
        assert drawn == pytest.approx(m.alpha_deg, abs=0.2)  # the B = 0 line of figure 11


def _blank_margins(path):
    """The fractions of the image width left blank (white) at left and right."""
    from matplotlib.image import imread

    img = imread(path)
    inked = np.where((img[..., :3] < 0.95).any(axis=(0, 2)))[0]
    return inked[0] / img.shape[1], 1 - (inked[-1] + 1) / img.shape[1]


def test_snapshot_figures_leave_no_empty_margin(ensemble, results, tmp_path):
    """Figures 1 and 6 (rows at equal aspect) fill their width: the left margin
    was a third of the image wide."""
    metrics, _ = results
    run, m = ensemble[0], metrics[0]
    for name, fig in (
        ("fig01", figures.fig_snapshots(run, m)),
        ("fig06", figures.fig_band_snapshots(run, m)),
    ):
        (png,) = figures.save_figure(fig, tmp_path, name, formats=("png",), dpi=40)
        left, right = _blank_margins(png)
        assert left < 0.05 and right < 0.05, (name, left, right)
        # and nothing clipped: the y label is inside the image
        fig.canvas.draw()
        label = fig.axes[0].yaxis.label.get_window_extent()
        assert label.x0 >= 0


def test_open_points_keep_the_colour_cycle(results):
    """The one-run points take their series' colour, not the next of the
    cycle: figure 9's series have the colours they have without them."""
    import polars as pl

    _, table = results
    one = table.filter(~((pl.col("bond") == 30) & (pl.col("seed") == 1)))

    def colours(summary):
        ax = figures.fig_instants_vs_bond(summary).axes[0]
        return [c.lines[0].get_color() for c in ax.containers]

    assert colours(analysis.bond_summary(one)) == colours(analysis.bond_summary(table))


def _a_block(table, run: str, alpha_deg: float, line_deg: float | None = None):
    """``table`` with run ``run``'s band at t80 a block read at ``alpha_deg``,
    its failure line found at t90 at ``line_deg`` (None: no line at all)."""
    import polars as pl

    it = pl.col("run") == run
    return table.with_columns(
        alpha_deg=pl.when(it).then(alpha_deg).otherwise(pl.col("alpha_deg")),
        band_line=~it,
        alpha_line_deg=pl.when(it).then(line_deg).otherwise(pl.col("alpha_line_deg")),
        line_at=pl.when(it).then(None if line_deg is None else 90).otherwise(pl.col("line_at")),
    )


def test_figure_12_and_13_show_the_line_like_bands_beside_all_runs(results):
    """With a run whose band is not line-like, figure 12 draws the line-like
    means beside the SPEC's, and figure 13 the points and the full root fitted
    on them; without the columns (an older table) neither."""
    import polars as pl

    _, table = results
    first = table.filter(pl.col("bond") == 10)["run"][0]
    blocky = _a_block(table, first, 5.0)
    summary = analysis.bond_summary(blocky)
    ax = figures.fig_alpha_vs_bond(summary).axes[0]
    assert "line-like bands (t80, else t90)" in _legend_texts(ax)
    kept = blocky.filter((pl.col("bond") == 10) & pl.col("band_line"))["alpha_deg"][0]
    bars = next(c for c in ax.containers if c.get_label() == "line-like bands (t80, else t90)")
    assert kept in list(bars.lines[0].get_ydata())  # one run left at B = 10: its own angle
    ax = figures.fig_model(blocky, H_over_d=22.0).axes[0]
    texts = _legend_texts(ax)
    assert "measured, line-like bands" in texts
    assert any(t.startswith("full root on the line-like bands") for t in texts)
    # a block at B = 0: the line-like curve takes the line-like runs' mu
    from granstep import report

    first0 = table.filter(pl.col("bond") == 0)["run"][0]
    block0 = _a_block(table, first0, 20.0)
    fits = report.fit_models(block0, 22.0)
    assert fits.constant_line.mu != pytest.approx(fits.constant.mu)
    texts = _legend_texts(figures.fig_model(block0, H_over_d=22.0).axes[0])
    line_label = next(t for t in texts if t.startswith("full root on the line-like bands"))
    assert f"= {fits.constant_line.mu:.3f}," in line_label
    # every band line-like: nothing drawn twice
    assert table["band_line"].all()
    assert "line-like bands (t80, else t90)" not in _legend_texts(
        figures.fig_alpha_vs_bond(analysis.bond_summary(table)).axes[0]
    )
    assert not any(
        "line-like" in t for t in _legend_texts(figures.fig_model(table, H_over_d=22.0).axes[0])
    )
    old = blocky.drop("band_line", "alpha_line_deg", "line_at", "line_stderr_pct")
    assert "line-like bands (t80, else t90)" not in _legend_texts(
        figures.fig_alpha_vs_bond(analysis.bond_summary(old)).axes[0]
    )
    assert not any(
        "line-like" in t for t in _legend_texts(figures.fig_model(old, H_over_d=22.0).axes[0])
    )


def test_band_figure_draws_the_principal_axis_of_a_band_that_is_not_a_line(results):
    """A band the SPEC's line misreads (the two fits 80 deg apart) gets its
    principal axis drawn, dotted, at its angle on the page; a line-like band
    does not."""
    import math
    from dataclasses import replace

    metrics, _ = results
    m = metrics[0]
    assert m.band_is_line
    assert not any("principal axis" in t for t in _legend_texts(figures.fig_band(m).axes[0]))
    steep = replace(m, alpha_orthogonal_deg=m.alpha_deg + 20.0)
    assert steep.band_is_line is False
    fig = figures.fig_band(steep)
    ax = fig.axes[0]
    fig.canvas.draw()
    line = next(ln for ln in ax.get_lines() if "principal axis" in ln.get_label())
    (x0, y0), (x1, y1) = ax.transData.transform(line.get_xydata())
    drawn = math.degrees(math.atan(abs((y1 - y0) / (x1 - x0))))
    assert drawn == pytest.approx(steep.alpha_orthogonal_deg, abs=0.2)


def test_figures_8_and_11_show_a_failed_run_at_each_bond(results):
    """Figures 8 and 11 (one run per Bond number) take the first run that
    failed: a standing step first in the list is passed over, unless it is
    all that Bond number has."""
    from dataclasses import replace

    metrics, _ = results
    at10 = [m for m in metrics if m.meta["bond"] == 10]
    assert len(at10) == 2 and at10[0].failed and at10[1].failed
    standing = replace(at10[0], n_peak=0)
    assert not standing.failed
    others = [m for m in metrics if m.meta["bond"] != 10]
    chosen = figures._by_bond([standing, at10[1], *others])
    assert chosen[10.0] is at10[1]
    title = figures.fig_bands_by_bond([standing, at10[1], *others]).axes[0].get_title()
    assert f"seed {at10[1].meta['seed']}" in title or "seeds" in title
    assert figures._by_bond([standing, *others])[10.0] is standing  # nothing better


def test_band_figure_draws_the_failure_line_found_at_t90(results):
    """Where the band at t80 is a block and the failure line is found at t90,
    figures 5 and 11 draw that line dashed, on its grains' extent, with its
    instant and angle; where the line is the band at t80, nothing more."""
    import math
    from dataclasses import replace

    import polars as pl

    metrics, _ = results
    m = metrics[0]
    assert m.line_at == 80 == m.band_at
    assert not any("failure line" in t for t in _legend_texts(figures.fig_band(m).axes[0]))
    fit = analysis.fit_line(np.array([0.1, 0.2, 0.3]), np.array([0.3, 0.2, 0.1]) * 0.6)
    band = m.band.head(3).with_columns(x=pl.Series([0.1, 0.2, 0.3]))
    block = replace(
        m, alpha_orthogonal_deg=m.alpha_deg + 30.0, line_at=90, line_band=band, line_fit=fit
    )
    for fig in (figures.fig_band(block), figures.fig_bands_by_bond([block])):
        ax = fig.axes[0]
        line = next(ln for ln in ax.get_lines() if "failure line" in ln.get_label())
        assert line.get_label().endswith(f"failure line at $t_{{90}}$: {fit.alpha_deg:.1f}°")
        assert line.get_linestyle() == "--"
        R, H = float(m.meta["R"]), float(m.meta["H"])
        xs, ys = line.get_xdata(), line.get_ydata()
        assert list(xs) == pytest.approx([0.1 / R, 0.3 / R])
        assert list(ys) == pytest.approx([(fit.slope * x + fit.intercept) / H for x in (0.1, 0.3)])
        assert math.isclose(fit.alpha_deg, math.degrees(math.atan(0.6)))


def _block_run(seed: int, bond: float = 10.0):
    from conftest import block_then_line_frames

    d = 0.005
    meta = {"d": d, "T": 0.1, "R": 0.6, "H": 0.3, "bond": bond, "seed": seed, "run": f"b-s{seed}"}
    return (meta, block_then_line_frames(d))


def test_the_block_figure_draws_the_block_and_its_failure_line(tmp_path):
    """Figure 14 on the hand-made run whose band at t80 is the block of eight
    grains and at t90 five grains on a 60 deg line (conftest): the t80 panel
    draws the block's y-on-x line and principal axis, the t90 panel the
    failure line through exactly those five grains at 60 deg, in d."""
    import math

    run = _block_run(3)
    m = analysis.failure(run)
    assert figures.is_block_run(m) and (m.band_at, m.line_at) == (80, 90)
    fig = figures.fig_block_to_line(run, m)
    top, bottom = fig.axes[:2]
    assert top.get_title(loc="left").startswith("$t_{80}$") and "8 band grains" in top.get_title(
        loc="left"
    )
    assert bottom.get_title(loc="left").startswith("$t_{90}$")
    assert "5 band grains" in bottom.get_title(loc="left")
    d = m.d
    solid = next(ln for ln in top.get_lines() if ln.get_label().startswith("y-on-x"))
    xs, ys = solid.get_xdata(), solid.get_ydata()
    assert (ys[1] - ys[0]) / (xs[1] - xs[0]) == pytest.approx(m.slope)
    axis = next(ln for ln in top.get_lines() if "principal axis" in ln.get_label())
    assert f"{m.alpha_orthogonal_deg:.1f}° (a block)" in axis.get_label()
    dashed = next(ln for ln in bottom.get_lines() if "failure line" in ln.get_label())
    assert dashed.get_linestyle() == "--"
    xs, ys = dashed.get_xdata(), dashed.get_ydata()
    assert math.degrees(math.atan(-(ys[1] - ys[0]) / (xs[1] - xs[0]))) == pytest.approx(60.0)
    line_x = m.line_band["x"].to_numpy() / d
    assert list(xs) == pytest.approx([line_x.min(), line_x.max()])
    assert "failure line: $\\alpha$ = 60.0°" in dashed.get_label()
    # Figure 6's panels at other instants: the same band grains, no lines.
    six = figures.fig_band_snapshots(run, m, instants=("t80", "t90"))
    titles = [ax.get_title(loc="left") for ax in six.axes[:2]]
    assert titles == [top.get_title(loc="left"), bottom.get_title(loc="left")]
    assert not any(ax.get_lines() for ax in six.axes)


def test_the_block_figure_is_drawn_for_the_first_block_and_refused_without_one(
    ensemble, tmp_path, monkeypatch
):
    """make_all_figures draws figure 14 from the block of smallest (Bond
    number, seed) among the runs; a run whose band at t80 is its line has no
    figure 14 (ValueError naming both instants)."""
    runs = [*ensemble[:2], _block_run(7), _block_run(2)]
    drawn = []
    real = figures.fig_block_to_line

    def spy(run, metrics):
        drawn.append(metrics.meta["seed"])
        return real(run, metrics)

    monkeypatch.setattr(figures, "fig_block_to_line", spy)
    paths = figures.make_all_figures(runs, tmp_path, formats=("png",), dpi=30)
    assert drawn == [2]
    assert BLOCK_FIGURE in {p.stem for p in paths}
    line_run = analysis.failure(ensemble[0])
    assert not figures.is_block_run(line_run)
    # A band at t80 too small to fit is no block, though its line comes later.
    from dataclasses import replace

    block = analysis.failure(_block_run(2))
    unfitted = replace(block, slope=None, intercept=None, alpha_deg=None, alpha_orthogonal_deg=None)
    assert figures.is_block_run(block) and unfitted.band_is_line is None
    assert not figures.is_block_run(unfitted)
    with pytest.raises(ValueError, match="band at t80, failure line at t80"):
        real(ensemble[0], line_run)
