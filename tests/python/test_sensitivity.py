"""Threshold sensitivity on synthetic steps (band level 0.21 d +- 2 %)."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
from conftest import block_then_line_frames

from granstep import analysis, sensitivity, synthetic

ALPHA = 55.0
STRIP = (0.21 * 0.98, 0.21 * 1.02)  # the synthetic band's dr range, in d


def test_angle_is_recovered_at_every_threshold_whose_band_holds_the_strip() -> None:
    run = synthetic.synthetic_step(alpha_deg=ALPHA, seed=0)
    r_th = (0.17, 0.18, 0.19, 0.195, 0.2, 0.205)
    table = sensitivity.sensitivity_table([run], r_th=r_th, zs=(60, 70, 80, 90))
    assert table.height == len(r_th) * len(sensitivity.BANDS) * 4
    inside = table.filter(
        (pl.col("r_th") <= STRIP[0]) & (pl.col("r_th") * (1 + pl.col("band")) >= STRIP[1])
    )
    assert inside.height >= 40
    assert inside["missing"].to_list() == [""] * inside.height
    assert (inside["alpha_deg"] - ALPHA).abs().max() < 1.0


def test_reference_row_reproduces_analysis_failure() -> None:
    run = synthetic.synthetic_step(alpha_deg=50.0, seed=3)
    m = analysis.failure(run, r_th=0.2, band=0.10)
    row = sensitivity.sensitivity_table([run], r_th=(0.2,), bands=(0.10,), zs=(80,)).row(
        0, named=True
    )
    assert row["alpha_deg"] == pytest.approx(m.alpha_deg, abs=1e-12)
    assert row["n_band"] == m.band.height
    assert row["dur_m80_T"] == pytest.approx(m.t80_T - m.tm_T)
    assert row["alpha_orthogonal_deg"] == pytest.approx(m.alpha_orthogonal_deg, abs=1e-12)
    assert row["band_line"] is m.band_is_line is True


def test_each_reading_says_whether_its_band_is_line_like() -> None:
    """On the hand-made run whose band at t80 is a block and at t90 a line
    (conftest), the rows at the reference threshold say so, with the angles
    analysis.failure gives at each instant."""
    d, T = 0.005, 0.1
    run = (block_then_line_frames(d), {"d": d, "T": T})
    rows = sensitivity.sensitivity_table([run], r_th=(0.2,), bands=(0.10,), zs=(80, 90))
    by_z = {r["z"]: r for r in rows.iter_rows(named=True)}
    for z, line in ((80, False), (90, True)):
        m = analysis.failure(run, r_th=0.2, at=z)
        assert by_z[z]["band_line"] is line is m.band_is_line
        assert by_z[z]["alpha_deg"] == pytest.approx(m.alpha_deg, abs=1e-12)
        assert by_z[z]["alpha_orthogonal_deg"] == pytest.approx(m.alpha_orthogonal_deg, abs=1e-12)


def test_robustness_holds_at_the_reference_and_writes_figures(tmp_path: Path) -> None:
    from granstep.figures import save_figure

    runs = synthetic.synthetic_ensemble(bonds=(0, 10, 20), seeds=(0, 1))
    table = sensitivity.sensitivity_table(runs, r_th=(0.19, 0.2, 0.205), zs=(80,))
    rob = sensitivity.robustness(table)
    ref = rob.filter(pl.col("r_th") == 0.2).row(0, named=True)
    assert ref["robust"] and ref["spearman"] == pytest.approx(1.0)
    assert sensitivity.robust_range(rob) is not None
    assert "robust for r_th from" in sensitivity.statement(rob)
    for fig, name in (
        (sensitivity.fig_alpha_vs_threshold(table), "a"),
        (sensitivity.fig_duration_vs_threshold(table), "b"),
    ):
        paths = save_figure(fig, tmp_path, name)
        assert all(p.stat().st_size > 0 for p in paths)


def test_find_runs_keeps_complete_collapses_only(tmp_path: Path) -> None:
    for name, status in (("a", "complete"), ("b", "running")):
        (tmp_path / "runs" / name).mkdir(parents=True)
        meta = {"kind": "collapse", "status": status}
        (tmp_path / "runs" / name / "run.json").write_text(json.dumps(meta))
    assert sensitivity.find_runs([tmp_path]) == [tmp_path / "runs" / "a"]
