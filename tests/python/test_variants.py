"""Solver variants on a sweep's grains: paired runs, recorded overrides, resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from granstep.config import StepConfig
from granstep.sweep import Sweep, run_sweep
from granstep.variants import METRICS, _parse_overrides, compare_solver


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("variants-sweep")
    step = StepConfig.demo().replace(grains=120, width=0.05)
    sw = Sweep(step=step, seeds=(0, 1), bonds=(0.0,), until=0.05, base="demo", name="v")
    run_sweep(sw, out, jobs=1, progress=False, log=lambda _: None)
    return out


def test_variant_runs_pair_with_the_sweep_and_record_their_solver(
    sweep_dir: Path, tmp_path: Path
) -> None:
    table = compare_solver(sweep_dir, {"relaxation": 1.4}, tmp_path, seeds=[0, 1], bonds=[0])
    assert table.height == 2 and set(table["seed"]) == {0, 1}
    for key in METRICS:
        assert {f"{key}_ref", f"{key}_var", f"d_{key}", f"sd_{key}"} <= set(table.columns)
    run = tmp_path / "runs" / "relaxation1.4" / "b0-s0"
    meta = json.loads((run / "run.json").read_text())
    assert meta["solver_overrides"] == {"relaxation": 1.4}
    assert meta["until"] == pytest.approx(0.05)
    # Same grains, another solver: the sweep's own run is the reference.
    row = table.filter(table["seed"] == 0).row(0, named=True)
    assert row["end_ref"] == pytest.approx(row["end_var"])
    assert row["it_var"] > 0 and row["it_ref"] > 0
    # Rerunning reuses the complete runs: same table.
    again = compare_solver(sweep_dir, {"relaxation": 1.4}, tmp_path, seeds=[0, 1], bonds=[0])
    assert again.drop("wall_s_var").equals(table.drop("wall_s_var"))
    assert (tmp_path / "variants.parquet").is_file()


def test_bad_variants_are_refused_naming_what(sweep_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="relaxaton"):
        compare_solver(sweep_dir, {"relaxaton": 1.4}, tmp_path, seeds=[0], bonds=[0])
    with pytest.raises(ValueError, match="seed 7"):
        compare_solver(sweep_dir, {"relaxation": 1.4}, tmp_path, seeds=[7], bonds=[0])
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        _parse_overrides(["relaxation"])
    assert _parse_overrides(["relaxation=1.4", "sweep_order=random"]) == {
        "relaxation": 1.4,
        "sweep_order": "random",
    }


def test_a_catalog_from_before_a_metric_compares_without_its_spread(
    sweep_dir: Path, tmp_path: Path
) -> None:
    """A sweep whose catalog predates alpha_line_deg (session 20) still pairs:
    both runs' lines are read from the runs, only the sweep's spread is null."""
    import shutil

    import polars as pl

    old = tmp_path / "old"
    shutil.copytree(sweep_dir, old)
    cat = pl.read_parquet(old / "catalog.parquet")
    cat.drop("alpha_line_deg", "line_at").write_parquet(old / "catalog.parquet")
    table = compare_solver(old, {"relaxation": 1.4}, tmp_path / "v", seeds=[0], bonds=[0])
    new = compare_solver(sweep_dir, {"relaxation": 1.4}, tmp_path / "w", seeds=[0], bonds=[0])
    assert table["sd_alpha_line_deg"].to_list() == [None]
    same = [c for c in new.columns if c not in ("sd_alpha_line_deg", "wall_s_var")]
    assert table.select(same).equals(new.select(same))


def test_the_variants_command_prints_each_pair_and_the_yardstick(
    sweep_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`granstep variants` end to end: a header naming every compared metric,
    one line per (seed, B), the sweep's spread per B, and the table written."""
    from granstep.cli import main

    argv = ["variants", str(sweep_dir), "--solver", "relaxation=1.2", "--seeds", "0", "1"]
    assert main([*argv, "--bonds", "0", "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert all(f"d {k}" in lines[0] for k in METRICS)
    assert [ln.split()[:2] for ln in lines[1:3]] == [["0", "0"], ["1", "0"]]
    assert lines[3] == "seed-to-seed std of the sweep at each B (the yardstick):"
    assert lines[4].startswith("  B = 0: t0_T ") and "alpha_line_deg" in lines[4]
    assert lines[5] == f"wrote {tmp_path / 'variants.parquet'}"


def test_the_yardstick_leaves_a_standing_run_out(sweep_dir: Path, tmp_path: Path) -> None:
    """The sweep's seed-to-seed std at each B is over the runs that failed,
    as the report's: a run marked standing in the catalog is left out."""
    import shutil

    import polars as pl

    table = compare_solver(sweep_dir, {"relaxation": 1.4}, tmp_path / "a", seeds=[0], bonds=[0])
    assert table["sd_t0_T"][0] is not None  # two failed runs at B = 0
    marked = tmp_path / "marked"
    shutil.copytree(sweep_dir, marked)
    cat = pl.read_parquet(marked / "catalog.parquet")
    standing = (pl.col("kind") == "collapse") & (pl.col("seed") == 1)
    cat.with_columns(
        failed=pl.when(standing).then(False).otherwise(pl.col("failed"))
    ).write_parquet(marked / "catalog.parquet")
    again = compare_solver(marked, {"relaxation": 1.4}, tmp_path / "b", seeds=[0], bonds=[0])
    assert again["sd_t0_T"][0] is None  # one failed run left: no spread


def test_a_damaged_variant_run_is_named_not_taken_for_a_missing_one(
    sweep_dir: Path, tmp_path: Path
) -> None:
    """A variant run whose run.json is garbage was read as no run, and the
    collapse then refused its directory as holding one: the error names the
    damaged run.json, and the directory is left as it was."""
    compare_solver(sweep_dir, {"relaxation": 1.4}, tmp_path, seeds=[0], bonds=[0])
    run = tmp_path / "runs" / "relaxation1.4" / "b0-s0"
    (run / "run.json").write_text("garbage{")
    with pytest.raises(ValueError, match=r"b0-s0/run.json"):
        compare_solver(sweep_dir, {"relaxation": 1.4}, tmp_path, seeds=[0], bonds=[0])
    assert (run / "run.json").read_text() == "garbage{"
