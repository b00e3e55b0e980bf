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
    # The failure line of (0.2 d, 10 %) is the band at t90, on both rows, as
    # analysis.failure reads it.
    m = analysis.failure(run, r_th=0.2)
    for z in (80, 90):
        assert (by_z[z]["line_at"], by_z[z]["alpha_line_deg"]) == (90, m.alpha_line_deg)
    assert m.alpha_line_deg == pytest.approx(60.0, abs=1e-9)
    # Without t90 among the instants read, no line at all.
    only80 = sensitivity.sensitivity_table([run], r_th=(0.2,), bands=(0.10,), zs=(80,))
    assert only80["alpha_line_deg"].to_list() == [None]


def test_the_failure_lines_robustness_and_the_command(tmp_path: Path) -> None:
    """On synthetic runs (every band a line at t80) the failure lines'
    robustness is the SPEC's; `granstep sensitivity` writes both, and says
    both statements."""
    runs = synthetic.synthetic_ensemble(bonds=(0, 10, 20), seeds=(0, 1))
    table = sensitivity.sensitivity_table(runs, r_th=(0.19, 0.2, 0.205), zs=(80, 90))
    at80 = table.filter(pl.col("z") == 80)
    read = at80.filter(pl.col("alpha_deg").is_not_null())
    assert read.height >= 20 and read["band_line"].all()
    assert read["line_at"].to_list() == [80] * read.height
    assert read["alpha_line_deg"].to_list() == read["alpha_deg"].to_list()
    # where the window misses the strip (no grains at t80 or t90), no line either
    unread = at80.filter(pl.col("alpha_deg").is_null())
    assert unread.height > 0 and unread["alpha_line_deg"].null_count() == unread.height
    rob, rob_line = (
        sensitivity.robustness(table, value=v) for v in ("alpha_deg", "alpha_line_deg")
    )
    assert rob_line.equals(rob)
    with pytest.raises(ValueError, match="value"):
        sensitivity.robustness(table, value="t0_T")
    assert "on the failure lines" in sensitivity.statement(rob_line, what="on the failure lines")
    # The command on a tiny sweep: both tables, both statements.
    from granstep.cli import main
    from granstep.config import StepConfig
    from granstep.sweep import Sweep, run_sweep

    step = StepConfig.demo().replace(grains=120, width=0.05)
    sw = Sweep(step=step, seeds=(0, 1), bonds=(0.0, 5.0), until=0.05, base="demo", name="s")
    run_sweep(sw, tmp_path / "sweep", jobs=1, progress=False, log=lambda _: None)
    out = tmp_path / "sens"
    assert main(["sensitivity", str(tmp_path / "sweep"), "--out", str(out)]) == 0
    assert (out / "robustness.parquet").is_file() and (out / "robustness_line.parquet").is_file()
    md = (out / "robustness.md").read_text()
    # Each statement, robust or not, ends its criterion with what it read.
    assert "at t_80)" in md and "on the failure lines, t_80 else t_90)" in md
    # ... and the values criterion, its columns in the tables.
    assert md.count("Its values (each run's angle less its own") == 2
    assert md.count("within_spread") == 2 and md.count("max_shift_z") == 2
    lines = pl.read_parquet(out / "sensitivity.parquet")
    assert {"line_at", "alpha_line_deg"} <= set(lines.columns)
    for name in ("alpha_vs_r_th", "alpha_line_vs_r_th", "duration_vs_r_th"):
        assert (out / f"{name}.png").stat().st_size > 0 and (out / f"{name}.pdf").is_file()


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
    # The failure lines' figure draws their means: lines read 10 deg above
    # the bands draw 10 deg above the SPEC's figure, point for point.
    later = table.with_columns(alpha_line_deg=pl.col("alpha_deg") + 10.0)
    spec, line = (
        f.axes[0]
        for f in (
            sensitivity.fig_alpha_vs_threshold(later),
            sensitivity.fig_alpha_line_vs_threshold(later),
        )
    )
    assert "failure lines" in line.get_title()

    def means(ax):  # the curves' points, not the bars, caps or the r_th = 0.2 d mark
        return [ln for ln in ax.get_lines() if ln.get_marker() == "o"]

    drawn = list(zip(means(spec), means(line), strict=True))
    assert len(drawn) == 3  # one curve per Bond number
    for a, b in drawn:
        assert list(b.get_ydata()) == pytest.approx([y + 10.0 for y in a.get_ydata()])


def test_find_runs_keeps_complete_collapses_only(tmp_path: Path) -> None:
    for name, status in (("a", "complete"), ("b", "running")):
        (tmp_path / "runs" / name).mkdir(parents=True)
        meta = {"kind": "collapse", "status": status}
        (tmp_path / "runs" / name / "run.json").write_text(json.dumps(meta))
    assert sensitivity.find_runs([tmp_path]) == [tmp_path / "runs" / "a"]


def test_the_ensembles_take_the_runs_that_failed_only() -> None:
    """A standing step's band (a few grains rolling off) is no failure: the
    ensemble means and the robustness leave it out, as the report does."""
    runs = synthetic.synthetic_ensemble(bonds=(0, 10, 20), seeds=(0, 1))
    table = sensitivity.sensitivity_table(runs, r_th=(0.2,), bands=(0.10,), zs=(80,))
    assert table["failed"].all()
    one = table["run"][0]
    standing = table.with_columns(
        failed=pl.col("run") != one,
        alpha_deg=pl.when(pl.col("run") == one).then(5.0).otherwise(pl.col("alpha_deg")),
    )
    ens = sensitivity._ensemble(standing, "alpha_deg")
    bond = table.filter(pl.col("run") == one)["bond"][0]
    others = table.filter((pl.col("bond") == bond) & (pl.col("run") != one))["alpha_deg"]
    row = ens.filter(pl.col("bond") == bond).row(0, named=True)
    assert row["n_runs"] == others.len() and row["mean"] == pytest.approx(others.mean())
    # A table from before the column: every run, as then.
    assert (
        sensitivity._ensemble(standing.drop("failed"), "alpha_deg").filter(pl.col("bond") == bond)[
            "n_runs"
        ][0]
        == others.len() + 1
    )


def _hand_table(angles: dict[tuple[str, float, float], float], failed: set[str]) -> pl.DataFrame:
    """Rows (run, bond, r_th) -> angle at band 10 %, t80; both angles alike."""
    rows = [
        {
            "run": run,
            "bond": bond,
            "r_th": r,
            "band": 0.10,
            "z": 80,
            "failed": run in failed,
            "alpha_deg": a,
            "alpha_line_deg": a,
        }
        for (run, bond, r), a in angles.items()
    ]
    return pl.DataFrame(rows)


def test_the_values_criterion_reads_a_flat_curve_the_ranks_cannot() -> None:
    """A flat alpha(B) = 60 deg +- 2 (the spread between runs) over four Bond
    numbers, three runs each. At r_th = 0.15 every run's angle moves by a
    known amount below the spread, in an order that scrambles the means'
    ranks: the shape criterion fails, the values agree. At 0.3 one Bond
    number moves by 5 deg, past its 2 deg spread: the values disagree
    there. A standing run's angles (failed = False) are left out."""
    bonds = (0.0, 10.0, 20.0, 30.0)
    # The reference's per-Bond means rise by 0.1 deg a step (their ranks
    # 0, 1, 2, 3); each run reads 58, 60, 62 (+ that step): std exactly 2.
    ref = {(f"b{b:g}-s{s}", b): 58.0 + 2.0 * s + 0.01 * b for b in bonds for s in range(3)}
    moved_15 = {0.0: 1.5, 10.0: -1.0, 20.0: 0.5, 30.0: -1.5}  # ranks now 3, 1, 2, 0
    angles: dict[tuple[str, float, float], float] = {}
    for (run, b), a in ref.items():
        angles[(run, b, 0.2)] = a
        angles[(run, b, 0.15)] = a + moved_15[b]
        angles[(run, b, 0.3)] = a + (5.0 if b == 20.0 else 0.0)
    for r in (0.15, 0.2, 0.3):
        angles[("standing", 0.0, r)] = 5.0 + 80.0 * (r == 0.3)
    table = _hand_table(angles, failed={run for run, _ in ref})
    for value in sensitivity.ANGLES:
        moved = sensitivity.shifts(table, value=value)
        at15 = moved.filter(pl.col("r_th") == 0.15).sort("bond")
        assert at15["n_runs"].to_list() == [3, 3, 3, 3]
        assert at15["shift_deg"].to_list() == pytest.approx([moved_15[b] for b in bonds])
        assert at15["ref_std_deg"].to_list() == pytest.approx([2.0] * 4)
        # every run moved alike: no scatter in the shift
        assert at15["shift_stderr_deg"].to_list() == pytest.approx([0.0] * 4, abs=1e-12)
        rob = sensitivity.robustness(table, value=value)
        by_r = {row["r_th"]: row for row in rob.iter_rows(named=True)}
        assert by_r[0.15]["spearman"] < sensitivity.SPEARMAN_MIN and not by_r[0.15]["robust"]
        assert by_r[0.15]["within_spread"] and by_r[0.15]["max_shift_deg"] == pytest.approx(1.5)
        assert by_r[0.2]["within_spread"] and by_r[0.2]["max_shift_deg"] == 0.0
        assert not by_r[0.3]["within_spread"] and by_r[0.3]["max_shift_deg"] == pytest.approx(5.0)
        assert sensitivity.agreeing_range(rob) == (0.15, 0.2)
        text = sensitivity.statement(rob)
        assert "agree for r_th from 0.15 d to 0.2 d, moved at most 1.5 deg there" in text
        assert "5.0 deg over every r_th tested" in text


def test_the_values_criterion_needs_two_runs_at_every_bond_number() -> None:
    """With one run at a Bond number there is no spread to compare with: the
    values are not said to agree, and the statement says why."""
    angles = {
        (run, b, r): 60.0 + s + r
        for b, seeds in ((0.0, 2), (10.0, 1))
        for s in range(seeds)
        for run in [f"b{b:g}-s{s}"]
        for r in (0.1, 0.2)
    }
    table = _hand_table(angles, failed={run for run, _, _ in angles})
    rob = sensitivity.robustness(table)
    assert not any(rob["within_spread"].to_list())
    assert sensitivity.agreeing_range(rob) is None
    assert "fewer than two runs" in sensitivity.statement(rob)


def test_no_failed_run_is_said_plainly_and_every_output_is_written(tmp_path: Path) -> None:
    """Where no run failed (every step standing) the robustness tables have
    no row: the statement crashed on them (a polars ColumnNotFoundError, after
    writing some outputs). It now says no run failed, the tables keep their
    columns, and the command writes every output and exits 0."""
    angles = {(f"b{b:g}-s0", b, r): 5.0 for b in (0.0, 10.0) for r in (0.1, 0.2)}
    table = _hand_table(angles, failed=set())
    for value in sensitivity.ANGLES:
        rob = sensitivity.robustness(table, value=value)
        assert rob.is_empty() and "within_spread" in rob.columns and "robust" in rob.columns
        assert sensitivity.robust_range(rob) is None and sensitivity.agreeing_range(rob) is None
        assert sensitivity.statement(rob).startswith("No run failed with a measurable alpha")
    # The command on a real standing run (B = 0 for 0.01 s: nothing fails yet).
    from granstep.cli import main
    from granstep.config import StepConfig
    from granstep.sweep import Sweep, run_sweep

    step = StepConfig.demo().replace(grains=60, width=0.03)
    sw = Sweep(step=step, seeds=(0,), bonds=(0.0,), until=0.01, base="demo", name="s")
    run_sweep(sw, tmp_path / "sweep", jobs=1, progress=False, log=lambda _: None)
    out = tmp_path / "sens"
    assert main(["sensitivity", str(tmp_path / "sweep"), "--out", str(out)]) == 0
    md = (out / "robustness.md").read_text()
    assert md.count("No run failed with a measurable alpha") == 2
    assert pl.read_parquet(out / "robustness.parquet").columns == list(
        sensitivity.ROBUSTNESS_SCHEMA
    )
    for name in ("alpha_vs_r_th", "alpha_line_vs_r_th", "duration_vs_r_th"):
        assert (out / f"{name}.png").stat().st_size > 0
