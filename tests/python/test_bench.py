"""``granstep bench --quick`` runs end to end and writes bench.json with every section.

Speed is never asserted here (the machines are shared and noisy); only that
each comparison ran, or says why it was skipped, and that the numbers are
finite. The quick bench uses a 120-grain step: about 10 s on 2 busy cores.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import statistics
from pathlib import Path

import numpy as np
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
    assert {"meta", "setup", *bench.SECTIONS} <= set(res)
    assert res["meta"]["quick"] is True
    assert res["meta"]["machine"]["nproc"] >= 1
    assert isinstance(res["meta"]["machine"]["four_row_updates"], bool)
    rt = res["meta"]["machine"]["core_round_trip_ns"]
    assert rt is None or (math.isfinite(rt) and rt > 1.0)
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
    anderson = [(r["anderson_depth"], r["anderson_interval"]) for r in mixed[: len(bench.ANDERSON)]]
    assert anderson == list(bench.ANDERSON)
    assert [r["energy_interval"] for r in mixed] == [0] * len(bench.ANDERSON) + list(bench.ENERGY)
    assert all(r["converged_fraction"] == 1.0 and r["mean_iterations"] >= 1 for r in mixed)
    assert "Anderson depth 2, every 4 sweeps" in bench.format_table(res)
    assert "energy step every 5 sweeps" in bench.format_table(res)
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
    assert [r["threads"] for r in th["rows"]] == [1, 1, 2]
    assert [r["sweep_order"] for r in th["rows"]] == ["interleaved", "banded", "interleaved"]
    for r in th["rows"]:
        assert r["ms_per_step"] > 0 and math.isfinite(r["speedup"])
    assert th["rows"][0]["speedup"] == 1.0
    # One thread on the banded order is two threads' arithmetic: the same
    # bits and the same sweeps; the table names it and the ratio over it.
    assert th["same_bits"] is True
    assert th["rows"][1]["mean_iterations"] == th["rows"][2]["mean_iterations"]
    assert math.isfinite(th["speedup_same_arithmetic"]) and th["speedup_same_arithmetic"] > 0
    text = bench.format_table(quick_bench[1])
    assert "threads = 1, banded order:" in text
    assert "threads = 2 over 1 on the banded order:" in text and "(the same bits)" in text
    differ = {**quick_bench[1], "threads": {**th, "same_bits": False}}
    assert "NOT the same bits" in bench.format_table(differ)
    # Each row splits a step into the NLGS and the rest (medians over the
    # steps, each below the step's median wall time plus noise); the table
    # sets the banded 1-thread row beside the 2-thread one.
    for r in th["rows"]:
        assert 0 < r["nlgs_ms"] and 0 < r["rest_ms"]
        assert r["nlgs_ms"] + r["rest_ms"] < 3 * r["ms_per_step"]
    split = {
        **quick_bench[1],
        "threads": {
            **th,
            "rows": [
                th["rows"][0],
                {**th["rows"][1], "nlgs_ms": 6.0, "rest_ms": 1.0},
                {**th["rows"][2], "nlgs_ms": 3.0, "rest_ms": 0.8},
            ],
        },
    }
    assert (
        "of a step, 1 thread (banded) / 2: the NLGS 6.00 / 3.00 ms (2.00x), "
        "the rest 1.00 / 0.80 ms (1.25x)" in bench.format_table(split)
    )
    # The quick bench's 120 grains are too few for threads: the table says so.
    assert th["grains"] < bench.THREADS_PAY_FROM_GRAINS
    assert "too few for a second thread" in bench.format_table(quick_bench[1])
    big = {**quick_bench[1], "threads": {**th, "grains": bench.THREADS_PAY_FROM_GRAINS}}
    assert "too few for a second thread" not in bench.format_table(big)
    # The cores' round trip, one per round, and its range in the table.
    trips = th["core_round_trip_ns"]
    assert len(trips) == th["rounds"] == len(th["round_speedups"])
    assert statistics.median(th["round_speedups"]) == pytest.approx(th["rows"][2]["speedup"])
    assert all(t is None or (math.isfinite(t) and t > 1.0) for t in trips)
    fake = {**quick_bench[1], "threads": {**th, "core_round_trip_ns": [480.0, None, 35.2]}}
    assert "core-to-core round trip 35-480 ns over the 3 rounds" in bench.format_table(fake)
    # The spread of the rounds' ratios beside their median.
    spread = {**quick_bench[1], "threads": {**th, "round_speedups": [1.31, 1.72, 1.5]}}
    assert "(the median of rounds 1.31-1.72)" in bench.format_table(spread)


def test_quick_bench_whole_runs_at_one_and_two_threads(quick_bench: tuple[Path, dict]) -> None:
    whole = quick_bench[1]["threads"]["whole_runs"]
    assert whole["pairs"] == 2
    assert [(r["threads"], r["pair"]) for r in whole["runs"]] == [(1, 0), (2, 0), (1, 1), (2, 1)]
    for r in whole["runs"]:
        # The steps' NLGS and rest are parts of the run's wall time.
        assert r["steps"] > 0 and 0 < r["nlgs_s"] and 0 < r["rest_s"]
        assert r["nlgs_s"] + r["rest_s"] + r["between_steps_s"] == pytest.approx(r["wall_s"])
        assert r["between_steps_s"] > 0
    # Each pair's ratio, 1 thread's wall over 2 threads', and their median.
    runs = whole["runs"]
    assert whole["speedups"] == pytest.approx(
        [runs[0]["wall_s"] / runs[1]["wall_s"], runs[2]["wall_s"] / runs[3]["wall_s"]]
    )
    assert whole["speedup"] == pytest.approx(statistics.median(whole["speedups"]))
    # The same thread count gives the same bits (the last frames of two runs).
    assert whole["repeatable"] is True
    # Both thread counts run to the same end (2T), the runs' frames removed.
    assert len({r["steps"] for r in runs}) == 1
    assert not list((quick_bench[0] / "runs").glob("whole-*"))
    text = bench.format_table(quick_bench[1])
    assert "a whole collapse to 2T, frames recorded (2 pair(s) in turn)" in text
    assert f"speed-up {whole['speedup']:.2f} (pairs " in text
    assert "between steps (frames, log)" in text and "NOT repeatable" not in text
    th = quick_bench[1]["threads"]
    broken = {**quick_bench[1], "threads": {**th, "whole_runs": {**whole, "repeatable": False}}}
    assert "NOT repeatable" in bench.format_table(broken)


def test_quick_bench_reports_the_targets_and_says_they_are_for_the_reference_size(
    quick_bench: tuple[Path, dict],
) -> None:
    res = quick_bench[1]
    assert [t["key"] for t in res["targets"]] == [t.key for t in bench.TARGETS]
    text = bench.format_table(res)
    assert "against the targets of issue 6" in text and "run with --full" in text
    # Every measurement the quick bench makes is there and finite.
    measured = {t["key"]: t["measured"] for t in res["targets"]}
    assert measured["quasi_static_ms"] > 0 and measured["outside_nlgs_ms"] > 0
    assert all(v is None or math.isfinite(v) for v in measured.values())


def _bench_results(**over: float) -> dict:
    """A bench.json with every measured target, at the values given."""
    v = {
        "cold_ups": 1.9e8,
        "warm_ups": 2.8e8,
        "own": 91.7,
        "at_solution": 111.9,
        "common": 30.6,
        "pymunk": (5.9, 6.6, 7.0),
        "qs_ms": 0.70,
        "rest_ms": 0.54,
        "two": 1.76,
    } | over
    solution = 2.48e-5
    collapse = {
        "name": "collapse",
        "granstep_cold": {"iterations": 1840, "updates_per_s": v["cold_ups"]},
        "granstep_warm": {"iterations": 50, "updates_per_s": 1.0},
        "time_ratio_warm": v["own"],
        "common_measure": {"warm": {"time_ratio": v["common"]}},
        "accuracy": {
            "warm": {
                "granstep_solution_error": solution,
                "rows": [
                    {"tol": 1e-4, "time_ratio": 58.0},
                    {"tol": solution, "time_ratio": v["at_solution"]},
                ],
            }
        },
    }
    settled = {
        "name": "settled",
        "granstep_cold": {"iterations": 550, "updates_per_s": v["warm_ups"]},
        "granstep_warm": {"iterations": 1, "updates_per_s": 5e7},
    }
    return {
        "meta": {"full": True},
        "siconos": {"problems": [settled, collapse]},
        "pymunk": {
            "available": True,
            "fixed_iterations": [{"pymunk_over_granstep": x} for x in v["pymunk"]],
            "default": {"granstep_ms": v["qs_ms"]},
        },
        "threads": {
            "rows": [{"threads": 1, "rest_ms": v["rest_ms"]}, {"threads": 2, "rest_ms": 0.4}],
            "whole_runs": {"speedup": v["two"]},
        },
    }


def test_the_targets_read_the_right_numbers_and_bounds() -> None:
    got = {t["key"]: (t["measured"], t["met"]) for t in bench.targets(_bench_results())}
    assert got == {
        # The least of the long solves (a one-sweep solve is its set-up).
        "nlgs_updates": (pytest.approx(1.9e8), True),
        "siconos_own_tests": (pytest.approx(91.7), False),
        # The row at granstep's own solution error.
        "siconos_at_granstep_accuracy": (pytest.approx(111.9), True),
        "siconos_at_tolerance": (pytest.approx(30.6), False),
        "pymunk_equal_iterations": (pytest.approx(5.9), True),  # the least ratio
        "outside_nlgs_ms": (pytest.approx(0.54), True),  # one thread's rest of the step
        "quasi_static_ms": (pytest.approx(0.70), True),
        "two_threads": (pytest.approx(1.76), True),
    }
    # Each bound is a bound: at it a target is met, just past it not.
    worse = _bench_results(
        cold_ups=1.1e8, own=100.0, pymunk=(2.4, 9.0), rest_ms=1.01, qs_ms=5.0, two=1.69
    )
    met = {t["key"]: t["met"] for t in bench.targets(worse)}
    assert met == {
        "nlgs_updates": False,
        "siconos_own_tests": True,
        "siconos_at_granstep_accuracy": True,
        "siconos_at_tolerance": False,
        "pymunk_equal_iterations": False,
        "outside_nlgs_ms": False,
        "quasi_static_ms": True,
        "two_threads": False,
    }


def test_targets_a_bench_did_not_measure_are_said_so() -> None:
    # The sections ran, but pymunk and Siconos were not installed and the
    # threads section made no whole runs: nothing to judge, nothing missed.
    res = {
        "meta": {"full": False},
        "pymunk": {"available": False},
        "siconos": {"available": False},
        "threads": {"rows": []},
    }
    rows = bench.targets(res)
    assert len(rows) == len(bench.TARGETS)
    assert all(t["measured"] is None and t["met"] is None for t in rows)
    text = "\n".join(bench._format_targets(res))
    assert text.count("not measured") == len(bench.TARGETS) and "MISSED" not in text
    assert "run with --full" in text
    # A section that did not run has no targets in the report.
    assert bench.targets({"meta": {}, "pymunk": {"available": False}}) == [
        t for t in rows if t["key"] in {t.key for t in bench.TARGETS if t.section == "pymunk"}
    ]
    assert bench._format_targets({"meta": {}}) == []


def test_common_measure_finds_the_first_iterate_within_tolerance() -> None:
    # Synthetic errors falling below the tolerance at sweep 23: at granstep's
    # check points (1 and every 10th) the first within it is sweep 30.
    sweeps = list(range(1, 41))
    errors = [1.0 / k for k in sweeps]
    tol = 1.0 / 23
    seconds = [1e-3 * k for k in sweeps]
    si = {"seconds": 0.5, "iterations": 33}
    c = bench._common_measure(errors, si, sweeps, seconds, tol, 10)
    assert c["granstep"]["iterations"] == 30
    assert c["granstep_any_sweep"]["iterations"] == 23
    assert c["time_ratio"] == pytest.approx(0.5 / 0.030)
    assert c["time_ratio_any_sweep"] == pytest.approx(0.5 / 0.023)
    text = bench._format_common(c)
    assert "/ 30 it" in text and "at any sweep" in text and "/ 23 it" in text
    # Never within the tolerance: no ratio.
    c = bench._common_measure(errors, si, sweeps, seconds, 1e-6, 10)
    assert c["granstep"] is None and c["time_ratio_any_sweep"] is None
    assert bench._format_common(c) == "not reached by granstep"


def test_common_measure_retimes_only_the_chosen_iterates() -> None:
    # The times of the chosen sweep counts (30 at the check points, 23 at any
    # sweep) are replaced by what the retimer gives; no other count is retimed.
    sweeps = list(range(1, 41))
    errors = [1.0 / k for k in sweeps]
    seconds = [1e-3 * k for k in sweeps]
    si = {"seconds": 0.5, "iterations": 33}
    asked: list[tuple[int, float]] = []

    def retime(k: int, first: float) -> float:
        asked.append((k, first))
        return 2e-3 * k

    c = bench._common_measure(errors, si, sweeps, seconds, 1.0 / 23, 10, retime)
    assert asked == [(30, pytest.approx(0.030)), (23, pytest.approx(0.023))]
    assert c["granstep"]["seconds"] == pytest.approx(0.060)
    assert c["time_ratio_any_sweep"] == pytest.approx(0.5 / 0.046)


def test_the_siconos_script_times_short_solves_as_a_median(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The subprocess's script run against a stand-in for siconos.numerics whose
    # NSGS error after k iterations is 1/(k+1) and whose clock is scripted: the
    # fewest iterations to tol = 1/24 are 23, searched with single runs, and
    # each reported time is the median of three runs.
    import sys
    import types

    calls: list[int] = []
    clock = itertools.count()

    class Options:
        def __init__(self, _solver: int) -> None:
            self.iparam = [0] * 8
            self.dparam = [0.0] * 8

    def fc2d_driver(_problem, r, _v, opts) -> int:
        # The impulses carry the iterations done so far (r[0]), so that a run
        # continued from another's iterate goes on where it stopped.
        k = opts.iparam[0]
        calls.append(k)
        done = int(r[0]) + k
        r[0] = done
        opts.iparam[1] = k
        opts.dparam[1] = 1.0 / (done + 1)
        return 0

    # perf_counter pairs: each solve "lasts" 1, 2, 3, 1, 2, 3, ... ms.
    ticks: list[float] = []

    def perf_counter() -> float:
        n = next(clock)
        if n % 2 == 0:
            ticks.append(0.0)
            return 0.0
        return 1e-3 * (1 + (n // 2) % 3)

    sn = types.SimpleNamespace(
        SolverOptions=Options,
        SICONOS_FRICTION_2D_NSGS=0,
        SICONOS_DPARAM_TOL=0,
        SICONOS_IPARAM_MAX_ITER=0,
        SICONOS_IPARAM_ITER_DONE=1,
        SICONOS_DPARAM_RESIDU=1,
        fc2d_driver=fc2d_driver,
        SBM_from_csparse=lambda *_: (0, None),
        NM_csc=lambda m: m,
        NumericsMatrix=lambda m: m,
        NM_new_SBM=lambda *_: None,
        FrictionContactProblem=lambda *_: None,
    )
    siconos = types.ModuleType("siconos")
    siconos.numerics = sn  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "siconos", siconos)
    monkeypatch.setitem(sys.modules, "siconos.numerics", sn)
    fake_time = types.SimpleNamespace(perf_counter=perf_counter)
    monkeypatch.setitem(sys.modules, "time", fake_time)
    path = tmp_path / "p.npz"
    np.savez(
        path,
        vals=np.ones(2),
        rows=np.array([0, 1]),
        cols=np.array([0, 1]),
        q=np.zeros(2),
        mu=np.array([0.2]),
        tol=1.0 / 24,
        max_iter=50,
        gs_cold_iterates=np.zeros((1, 2)),
        gs_warm_iterates=np.zeros((1, 2)),
        r_warm=np.zeros(2),
        r_granstep=np.zeros(2),
        accuracy_tols=np.array([1.0 / 24, 1.0 / 60]),
        accuracy_cap=150,
    )
    monkeypatch.setattr(sys, "argv", ["-c", str(path)])
    exec(compile(bench._SICONOS_SOLVE, "siconos_solve", "exec"), {"__name__": "__main__"})
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # Own stopping test (max_iter 50): three timed runs of 50, median 2 ms.
    assert out["cold"]["iterations"] == 50 and out["cold"]["seconds"] == pytest.approx(2e-3)
    found = out["common"]["cold"]["siconos"]
    assert found["iterations"] == 23 and found["seconds"] == pytest.approx(2e-3)
    # The search for the common measure: 1, 2, 4, ..., 32 doubling, then
    # bisection down to 23, each once; then 23 three times.
    search = [1, 2, 4, 8, 16, 32, 24, 20, 22, 23]
    start = calls.index(1)
    assert calls[start : start + len(search)] == search
    assert calls[start + len(search) : start + len(search) + 3] == [23, 23, 23]
    assert bench.TIMED_REPEATS == 3
    # The accuracy curve: the error of granstep's solution (1/(0 + 1): its
    # stand-in impulses carry no iterations) joins the tolerances; Siconos'
    # error is traced one iteration at a time, each run continuing the last,
    # up to the lowest tolerance (1/60 after 59), and each count found is
    # run again from the start, three times, with its traced error.
    acc = out["accuracy"]["cold"]
    assert acc["granstep_solution_error"] == 1.0
    assert [row["tol"] for row in acc["rows"]] == [1.0, 1.0 / 24, 1.0 / 60]
    assert [k for k, _ in acc["trace"]] == list(range(1, 60))
    assert [row["siconos"]["iterations"] for row in acc["rows"]] == [1, 23, 59]
    for row in acc["rows"]:
        assert row["siconos"]["error"] == row["siconos"]["traced_error"] <= row["tol"]
        assert row["siconos"]["seconds"] == pytest.approx(2e-3)
    # (after the one evaluation, max_iter 0, of granstep's solution)
    trace_start = next(
        i for i in range(1, len(calls)) if calls[i - 1] == 0 and calls[i : i + 59] == [1] * 59
    )
    assert calls[trace_start : trace_start + 59] == [1] * 59
    assert calls[trace_start + 59 : trace_start + 68] == [1] * 3 + [23] * 3 + [59] * 3
    # Past Siconos' cap a tolerance is not reached, and says so.
    np.savez(path, **{**dict(np.load(path)), "accuracy_cap": 30})
    exec(compile(bench._SICONOS_SOLVE, "siconos_solve", "exec"), {"__name__": "__main__"})
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = out["accuracy"]["warm"]["rows"]
    assert [row["siconos"] is None for row in rows] == [False, False, True]
    assert out["accuracy"]["warm"]["trace"][-1][0] == 30


@pytest.mark.parametrize("bad", [0, -1, 2**40, True, 2.5, "x"])
def test_the_round_trip_probe_names_a_bad_count(bad: object) -> None:
    from granstep import _core

    with pytest.raises(
        ValueError, match=r"invalid value for `round_trips`: .* \(an integer from 1"
    ):
        _core.core_round_trip_ns(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [0, -1, 2**32, True, 1.5, "20"])
def test_the_fork_join_probe_names_a_bad_count(bad: object) -> None:
    from granstep import _core

    with pytest.raises(ValueError, match=r"invalid value for `samples`: .* \(an integer from 1"):
        _core.fork_join_us(bad)  # type: ignore[arg-type]


def test_the_fork_join_probe_times_both_ways() -> None:
    from granstep import _core

    cost = _core.fork_join_us(10)
    if (os.cpu_count() or 1) < 2:
        assert cost is None
        return
    assert cost is not None and set(cost) == {"asleep_us", "warm_us"}
    assert all(0.0 < v < 1e6 for v in cost.values()), cost


def test_only_the_sections_asked_for_run_and_print(tmp_path: Path) -> None:
    res = bench.run_benchmarks(tmp_path / "b", quick=True, only=["self"])
    assert res["meta"]["sections"] == ["self"]
    assert "self" in res and not {"pymunk", "siconos", "sweep_orders", "threads"} & set(res)
    assert json.loads((tmp_path / "b" / "bench.json").read_text())["meta"]["sections"] == ["self"]
    text = bench.format_table(res)
    assert "granstep itself" in text and "pymunk" not in text and "Siconos" not in text


@pytest.mark.parametrize("bad", [["nope"], []])
def test_unknown_sections_are_refused_by_name(tmp_path: Path, bad: list[str]) -> None:
    with pytest.raises(ValueError, match="`only`"):
        bench.run_benchmarks(tmp_path / "b", quick=True, only=bad)
    assert not (tmp_path / "b").exists()
