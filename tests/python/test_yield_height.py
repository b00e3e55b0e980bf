"""Yield height: the bisection on a synthetic stability function, the model reading,
and one trimmed trial on a tiny deposit."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

import granstep
from granstep import model
from granstep import yield_height as yh


@pytest.mark.parametrize("threshold", [0.0123, 0.05, 0.0999])
def test_bisection_finds_the_threshold_of_a_stability_function(threshold: float) -> None:
    calls: list[float] = []

    def stands(h: float) -> bool:
        calls.append(h)
        return h < threshold

    tol = 1e-5
    h_y, (lo, hi) = yh.bisect_height(stands, 0.01, 0.1, tol)
    assert lo <= threshold <= hi
    assert hi - lo <= tol
    assert abs(h_y - threshold) <= tol / 2
    assert len(calls) == math.ceil(math.log2(0.09 / tol))


def test_bisection_refuses_a_bad_bracket() -> None:
    with pytest.raises(ValueError, match="hi > lo"):
        yh.bisect_height(lambda h: True, 1.0, 1.0, 0.1)
    with pytest.raises(ValueError, match="tol"):
        yh.bisect_height(lambda h: True, 0.0, 1.0, 0.0)


def test_model_reading_inverts_the_yield_height() -> None:
    phi, tau, d, bond = 20.0, 0.01, 0.005, 30.0
    alpha = 45.0 + phi / 2
    h_y = float(model.yield_height(tau, phi, alpha))
    out = yh.model_reading(h_y, alpha, bond, d)
    assert out["phi_deg"] == pytest.approx(phi)
    assert out["tau_c_over_rho_g"] == pytest.approx(tau)
    assert out["n"] == pytest.approx(math.pi * d * bond / (4 * tau))
    assert yh.model_reading(h_y, None, bond, d)["phi_deg"] is None
    none = {"phi_deg": None, "tau_c_over_rho_g": None, "n": None}
    # Without cohesion the model's H_y is 0: a small step's standing grains read nothing.
    assert yh.model_reading(h_y, alpha, 0.0, d) == none
    # Below 45 deg no positive friction angle fails at H_y (phi = 2 (alpha - 45) <= 0).
    assert yh.model_reading(h_y, 40.0, bond, d) == none
    assert yh.model_reading(h_y, 45.0, bond, d) == none


def test_trimmed_cohesionless_step_fails_and_a_short_cohesive_one_stands(tmp_path: Path) -> None:
    cfg = granstep.StepConfig.demo().replace(grains=120, width=0.05)
    dep = granstep.deposit(cfg, seed=0, out=tmp_path / "dep")
    d = dep.meta["d"]
    tall, _ = yh.run_trial(dep, 10 * d, 0.0, by_T=0.6)
    assert not tall.stands and tall.n_free < 120
    short, run = yh.run_trial(dep, 8 * d, 40.0, by_T=0.6)
    assert short.stands
    assert run.frames["id"].n_unique() == short.n_free


def test_the_yield_height_command_writes_its_tables_and_figure(tmp_path: Path) -> None:
    """`granstep yield-height --quick` end to end on one seed, with a reference
    sweep's metrics (synthetic): every file, one row per Bond number, cohesion
    raising H_y, and no model reading without cohesion or without a failure
    line."""
    import polars as pl

    from granstep import analysis, synthetic
    from granstep.cli import main

    metrics = tmp_path / "metrics.parquet"
    analysis.metrics_table(synthetic.synthetic_ensemble(seeds=(0, 1))).write_parquet(metrics)
    out = tmp_path / "yh"
    argv = ["yield-height", "--quick", "--bond", "0", "20", "--seeds", "0"]
    assert main([*argv, "--out", str(out), "--metrics", str(metrics)]) == 0
    for name in ("trials.parquet", "yield_height_per_seed.parquet", "yield_height.parquet"):
        assert (out / name).is_file()
    assert (out / "yield_height.png").is_file() and (out / "yield_height.pdf").is_file()
    trials = pl.read_parquet(out / "trials.parquet")
    assert {"alpha_deg", "alpha_line_deg", "stands", "height"} <= set(trials.columns)
    summary = pl.read_parquet(out / "yield_height.parquet").sort("bond")
    assert summary["bond"].to_list() == [0.0, 20.0]
    h0, h20 = summary["H_y_d"].to_list()
    assert 2.0 <= h0 < h20 <= 20.0
    per_seed = pl.read_parquet(out / "yield_height_per_seed.parquet").sort("bond")
    b0 = per_seed.row(0, named=True)
    assert b0["phi_deg"] is None and b0["n"] is None
    for r in per_seed.iter_rows(named=True):
        # A reading comes from a failure line at alpha > 45 deg only.
        if r["phi_deg"] is not None:
            assert r["alpha_line_deg"] > 45.0 and r["phi_deg"] > 0 and r["n"] > 0


def _sliding_corner(width_d: int, height_d: int = 10, d: float = 0.005):
    """A square grid of grains width_d x height_d (d apart), whose grains with
    x >= width - height / 2 move 0.5 d down and out between the two frames:
    half of the columns within one height of the face."""
    import numpy as np
    import polars as pl

    from granstep.analysis import RunData

    xs, ys = np.meshgrid(np.arange(width_d) + 0.5, np.arange(height_d) + 0.5)
    x, y = xs.ravel() * d, ys.ravel() * d
    moving = x >= (width_d - height_d / 2) * d
    step = np.where(moving, 0.5 * d / math.sqrt(2), 0.0)
    ids = np.arange(x.size)
    frames = pl.concat(
        [
            pl.DataFrame({"t": 0.0, "id": ids, "x": x, "y": y}),
            pl.DataFrame({"t": 0.01, "id": ids, "x": x + step, "y": y - step}),
        ]
    )
    meta = {"d": d, "T": 0.1, "H": height_d * d, "R": width_d * d}
    return RunData(frames=frames, meta=meta), int(moving.sum())


def test_the_failure_criterion_counts_the_grains_near_the_face_whatever_the_width() -> None:
    """The same corner sliding off steps 20 d and 60 d wide: half of the 100
    grains within one height of the face moved past r_th = 0.2 d, at both
    widths (the fraction of all grains would be 3x smaller on the wider
    step); a threshold above the move counts none."""
    for width in (20, 60):
        run, n_moving = _sliding_corner(width)
        # (9.5 d: no column on the region's edge, where rounding would decide)
        h = 9.5 * run.meta["d"]
        assert n_moving == 50
        assert yh.face_moved_fraction(run, h, r_th=0.2) == (0.5, 100)
        assert yh.face_moved_fraction(run, h, r_th=0.6) == (0.0, 100)


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.1, float("nan"), "0.1"])
def test_a_bad_failure_fraction_is_refused_before_any_run(tmp_path: Path, fraction) -> None:
    with pytest.raises(ValueError, match="fraction must be in"):
        yh.run_trial(None, 0.05, 0.0, fraction=fraction)
    with pytest.raises(ValueError, match="`by_T`: -0.5"):
        yh.run_trial(None, 0.05, 0.0, by_T=-0.5)
    from granstep.cli import main

    if isinstance(fraction, float) and math.isfinite(fraction):
        argv = ["yield-height", "--quick", "--bond", "0", "--fraction", str(fraction)]
        assert main([*argv, "--out", str(tmp_path / "yh")]) == 2
        assert not (tmp_path / "yh").exists()


def test_the_failure_time_is_the_first_frame_past_the_fraction() -> None:
    """The corner of the sliding-corner step moves at the third of four
    frames: the history is 0, 0, 0.5, 0.5 of the grains near the face, and a
    trial's failure time would be the third frame's."""
    import polars as pl

    from granstep.analysis import RunData

    run, _ = _sliding_corner(20)
    f = run.frames
    t0, t1 = f.filter(pl.col("t") == 0.0), f.filter(pl.col("t") == 0.01)
    frames = pl.concat(
        [t0, t0.with_columns(t=0.01), t1.with_columns(t=0.02), t1.with_columns(t=0.03)]
    )
    history, n_face = yh.face_moved_history(
        RunData(frames=frames, meta=run.meta), 9.5 * run.meta["d"], r_th=0.2
    )
    assert n_face == 100
    assert history["t"].to_list() == [0.0, 0.01, 0.02, 0.03]
    assert history["moved_fraction"].to_list() == [0.0, 0.0, 0.5, 0.5]


def test_a_trial_fails_from_its_failure_time_on(tmp_path: Path) -> None:
    """A failing trial's failure time lies within its window, and the same
    trial observed for a shorter window than that stands; a standing trial
    has none."""
    cfg = granstep.StepConfig.demo().replace(grains=120, width=0.05)
    dep = granstep.deposit(cfg, seed=0, out=tmp_path / "dep")
    d = dep.meta["d"]
    tall, _ = yh.run_trial(dep, 10 * d, 0.0, by_T=0.6)
    assert not tall.stands and 0.0 < tall.t_fail_T <= 0.6 + 1e-9
    if tall.t_fail_T > 0.1:
        early, _ = yh.run_trial(dep, 10 * d, 0.0, by_T=0.5 * tall.t_fail_T)
        assert early.stands and early.t_fail_T is None
    short, _ = yh.run_trial(dep, 8 * d, 40.0, by_T=0.6)
    assert short.stands and short.t_fail_T is None


def _tables(out: Path) -> dict[str, object]:
    import polars as pl

    names = ("trials.parquet", "yield_height_per_seed.parquet", "yield_height.parquet")
    return {n: pl.read_parquet(out / n) for n in names}


def test_an_interrupted_yield_height_goes_on_and_two_jobs_give_the_same_tables(
    tmp_path: Path, capsys
) -> None:
    """Each finished (seed, B) is kept in parts/: a second command in the same
    directory computes only what is missing (here one part removed) and
    writes the same tables; two processes write the same tables as one; a
    command with another option in that directory is refused before any
    run, naming the option, and leaves the tables as they were."""
    from granstep.cli import main

    argv = ["yield-height", "--quick", "--bond", "0", "20", "--seeds", "0", "1", "--tol", "4"]
    one, two = tmp_path / "one", tmp_path / "two"
    assert main([*argv, "--out", str(one), "--jobs", "1"]) == 0
    first = _tables(one)
    assert sorted(p.name for p in (one / "parts").iterdir()) == [
        "s0-B0.0.json",
        "s0-B20.0.json",
        "s1-B0.0.json",
        "s1-B20.0.json",
    ]
    assert "t_fail_T" in first["trials.parquet"].columns
    (one / "parts" / "s1-B20.0.json").unlink()
    (one / "trials.parquet").unlink()
    capsys.readouterr()
    assert main([*argv, "--out", str(one), "--jobs", "1"]) == 0
    assert "3 (seed, B) already done" in capsys.readouterr().out
    again = _tables(one)
    for name, table in first.items():
        assert again[name].equals(table), name
    assert main([*argv, "--out", str(two), "--jobs", "2"]) == 0
    for name, table in _tables(two).items():
        assert table.equals(first[name]), name
    before = (one / "trials.parquet").read_bytes()
    assert main([*argv, "--out", str(one), "--by-T", "0.75"]) == 2
    err = capsys.readouterr().err
    assert "by_T = 0.5" in err and "0.75" in err
    assert (one / "trials.parquet").read_bytes() == before


@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--by-T", "0"),
        ("--by-T", "-1"),
        ("--by-T", "nan"),
        ("--tol", "0"),
        ("--hi", "0"),
        ("--hi", "1"),
        ("--lo", "-2"),
        ("--r-th", "0"),
        ("--bond", "-1"),
        ("--bond", "inf"),
        ("--seeds", "-1"),
        ("--jobs", "0"),
    ],
)
def test_a_bad_yield_height_option_is_refused_before_any_run(
    tmp_path: Path, capsys, flag: str, value: str
) -> None:
    """Each is an error naming the option and its value (`--tol 0` and
    `--hi 0` were the defaults before session 23), with nothing written."""
    from granstep.cli import main

    argv = ["yield-height", "--quick", "--bond", "0", "--seeds", "0"]
    out = tmp_path / "yh"
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"`{flag}`" in err and value in err
    assert not out.exists()


def test_a_bond_number_given_twice_is_refused(tmp_path: Path, capsys) -> None:
    from granstep.cli import main

    argv = ["yield-height", "--quick", "--bond", "5", "5", "--out", str(tmp_path / "yh")]
    assert main(argv) == 2
    assert "5.0 given twice" in capsys.readouterr().err


def test_a_seed_past_64_bits_is_refused_before_any_run(tmp_path: Path, capsys) -> None:
    from granstep.cli import main

    argv = ["yield-height", "--quick", "--bond", "0", "--seeds", str(2**64)]
    assert main([*argv, "--out", str(tmp_path / "yh")]) == 2
    assert "`--seeds`: 18446744073709551616" in capsys.readouterr().err
    assert not (tmp_path / "yh").exists()
