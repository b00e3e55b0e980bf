"""``granstep bench --quick`` runs end to end and writes bench.json with every section.

Speed is never asserted here (the machines are shared and noisy); only that
each comparison ran, or says why it was skipped, and that the numbers are
finite. The quick bench uses a 120-grain step: about 10 s on 2 busy cores.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("granstep._core")
pytest.importorskip("scipy")

from granstep import bench  # noqa: E402


@pytest.fixture(scope="module")
def quick_bench(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("bench")
    assert bench.main(["--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "bench.json").read_text())


def test_quick_bench_writes_every_section(quick_bench: tuple[Path, dict]) -> None:
    _, res = quick_bench
    assert set(bench.SECTIONS) <= set(res)
    assert res["meta"]["quick"] is True
    assert res["meta"]["machine"]["nproc"] >= 1
    assert isinstance(res["meta"]["machine"]["four_row_updates"], bool)
    assert res["setup"]["grains"] > 0 and res["setup"]["settled_contacts"] > 0


def test_quick_bench_pymunk_section(quick_bench: tuple[Path, dict]) -> None:
    pm = quick_bench[1]["pymunk"]
    if not pm["available"]:
        assert "pymunk" in pm["note"]
        return
    assert [r["iterations"] for r in pm["fixed_iterations"]] == [10, 50, 100]
    for r in pm["fixed_iterations"]:
        assert r["granstep_ms"] > 0 and r["pymunk_ms"] > 0
    d = pm["default"]
    for key in ("granstep_max_overlap_d", "pymunk_max_overlap_d", "granstep_mean_iterations"):
        assert math.isfinite(d[key])


def test_quick_bench_siconos_section_ran_or_says_why(quick_bench: tuple[Path, dict]) -> None:
    sc = quick_bench[1]["siconos"]
    if not sc["available"]:
        assert "Siconos" in sc["note"]
        return
    names = [p["name"] for p in sc["problems"]]
    assert names == ["settled", "collapse"]
    for p in sc["problems"]:
        assert "error" not in p, p.get("error")
        assert p["siconos"]["cold"]["iterations"] >= 1
        assert p["granstep_cold"]["converged"]
        assert p["granstep_warm_2_threads"]["converged"]
        # In one measure (Siconos' own error) both solvers reach the tolerance,
        # and more sweeps leave granstep's iterate closer to a solution.
        for start in ("cold", "warm"):
            c = p["common_measure"][start]
            assert c["granstep"] is not None and c["siconos"] is not None
            assert c["granstep"]["error"] <= p["tolerance"] >= c["siconos"]["error"]
            errors = [e["error"] for e in c["granstep_errors"]]
            assert errors[-1] < errors[0]
            any_sweep = c["granstep_any_sweep"]
            assert any_sweep["iterations"] <= c["granstep"]["iterations"]
            assert any_sweep["error"] <= p["tolerance"]


def test_quick_bench_self_and_sweep_orders(quick_bench: tuple[Path, dict]) -> None:
    res = quick_bench[1]
    assert res["self"]["collapse_reduced_2T"]["steps"] > 0
    assert res["self"]["deposit_reduced"]["steps"] > 0
    assert "note" in res["self"]["reproduce_quick"]
    rows = res["sweep_orders"]["rows"]
    assert {(r["sweep_order"], r["relaxation"]) for r in rows} == {
        (o, w) for o in bench.SWEEP_ORDERS for w in bench.RELAXATIONS
    }
    assert all(r["mean_iterations"] >= 1 for r in rows)
    mixed = res["sweep_orders"]["anderson_rows"]
    assert [(r["anderson_depth"], r["anderson_interval"]) for r in mixed] == list(bench.ANDERSON)
    assert all(r["converged_fraction"] == 1.0 and r["mean_iterations"] >= 1 for r in mixed)
    assert "Anderson depth 2, every 4 sweeps" in bench.format_table(res)
    warm = {r["warm_start"]: r for r in res["sweep_orders"]["warm_start_rows"]}
    assert set(warm) == {True, False}
    # Starting every step from zero impulses takes more sweeps than the warm start.
    assert warm[False]["mean_iterations"] > warm[True]["mean_iterations"]
    assert "warm start off" in bench.format_table(res)


def test_quick_bench_prints_a_table(quick_bench: tuple[Path, dict]) -> None:
    text = bench.format_table(quick_bench[1])
    assert "pymunk" in text and "Siconos" in text and "sweep" not in text.split("\n")[0]


def test_quick_bench_threads_section(quick_bench: tuple[Path, dict]) -> None:
    th = quick_bench[1]["threads"]
    assert th["available"], th
    assert [r["threads"] for r in th["rows"]] == [1, 2]
    for r in th["rows"]:
        assert r["ms_per_step"] > 0 and math.isfinite(r["speedup"])
    assert th["rows"][0]["speedup"] == 1.0
    # The quick bench's 120 grains are too few for threads: the table says so.
    assert th["grains"] < bench.THREADS_PAY_FROM_GRAINS
    assert "too few for a second thread" in bench.format_table(quick_bench[1])
    big = {**quick_bench[1], "threads": {**th, "grains": bench.THREADS_PAY_FROM_GRAINS}}
    assert "too few for a second thread" not in bench.format_table(big)


def test_common_measure_finds_the_first_iterate_within_tolerance() -> None:
    # Synthetic errors falling below the tolerance at sweep 23: at granstep's
    # check points (1 and every 10th) the first within it is sweep 30.
    sweeps = list(range(1, 41))
    errors = [1.0 / k for k in sweeps]
    tol = 1.0 / 23
    seconds = [1e-3 * k for k in sweeps]
    sic = {
        "common": {
            "warm": {"granstep_errors": errors, "siconos": {"seconds": 0.5, "iterations": 33}}
        }
    }
    c = bench._common_measure(sic, sweeps, seconds, "warm", tol, 10)
    assert c["granstep"]["iterations"] == 30
    assert c["granstep_any_sweep"]["iterations"] == 23
    assert c["time_ratio"] == pytest.approx(0.5 / 0.030)
    assert c["time_ratio_any_sweep"] == pytest.approx(0.5 / 0.023)
    text = bench._format_common(c)
    assert "/ 30 it" in text and "at any sweep" in text and "/ 23 it" in text
    # Never within the tolerance: no ratio.
    c = bench._common_measure(sic, sweeps, seconds, "warm", 1e-6, 10)
    assert c["granstep"] is None and c["time_ratio_any_sweep"] is None
    assert bench._format_common(c) == "not reached by granstep"
