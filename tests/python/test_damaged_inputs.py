"""Damaged runs and sweeps against every read-side command of the CLI.

Run files are written atomically, so a damaged one was damaged outside
granstep (a copy cut short, a foreign file, a hand edit). Whatever the
damage, a command either works or says what is wrong on one stderr line
naming the file, with status 2; it never raises (a traceback). The cases
are those of the session-19 fuzzes (CHANGELOG), in process: a few seconds.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import polars as pl
import pytest
from test_sweep import tiniest_sweep

from granstep.cli import main
from granstep.sweep import run_sweep


def _json_edit(change: Callable[[dict], object]) -> Callable[[Path], None]:
    def damage(run: Path) -> None:
        meta = json.loads((run / "run.json").read_text())
        change(meta)
        (run / "run.json").write_text(json.dumps(meta))

    return damage


def _first_part(run: Path) -> Path:
    return sorted((run / "frames").glob("part-*.parquet"))[0]


#: name -> how a copy of a complete collapse run is damaged.
RUN_DAMAGE: dict[str, Callable[[Path], object]] = {
    "run.json an array": lambda r: (r / "run.json").write_text("[]"),
    "run.json not text": lambda r: (r / "run.json").write_bytes(b"\xff\xfe"),
    "run.json cut short": lambda r: (r / "run.json").write_text("{"),
    "run.json without kind, d, config": _json_edit(
        lambda m: [m.pop(k, None) for k in ("status", "kind", "config", "d", "seed")]
    ),
    # Hand edits of a key's type (TypeError, AttributeError tracebacks before).
    "run.json d a list": _json_edit(lambda m: m.update(d=[])),
    "run.json T a list": _json_edit(lambda m: m.update(T=[])),
    "run.json bond null": _json_edit(lambda m: m.update(bond=None)),
    "run.json config a string": _json_edit(lambda m: m.update(config="abc")),
    "frame part garbage": lambda r: _first_part(r).write_bytes(b"junk"),
    "frame part cut short": lambda r: _first_part(r).write_bytes(_first_part(r).read_bytes()[:-64]),
    "frame part foreign": lambda r: pl.DataFrame({"a": [1]}).write_parquet(_first_part(r)),
    "no frames": lambda r: shutil.rmtree(r / "frames"),
    "grains garbage": lambda r: (r / "grains.parquet").write_bytes(b"PAR1"),
    "no grains": lambda r: (r / "grains.parquet").unlink(),
    "steps garbage": lambda r: (r / "steps.parquet").write_bytes(b"junk"),
    "checkpoint garbage, interrupted": lambda r: (
        (r / "checkpoint.bin").write_bytes(b"junk"),
        _json_edit(lambda m: m.update(status="interrupted"))(r),
    ),
}

#: name -> how a copy of a complete sweep is damaged.
SWEEP_DAMAGE: dict[str, Callable[[Path], object]] = {
    "catalog garbage": lambda s: (s / "catalog.parquet").write_bytes(b"junk"),
    "catalog foreign": lambda s: pl.DataFrame({"a": [1]}).write_parquet(s / "catalog.parquet"),
    "sweep.toml cut short": lambda s: (s / "sweep.toml").write_text("seeds = ["),
    "no runs": lambda s: shutil.rmtree(s / "runs"),
}


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep")
    run_sweep(tiniest_sweep(until=0.05), out, jobs=1, progress=False, log=lambda _: None)
    return out


def _commands(target: Path, out: Path, good_sweep: Path) -> list[list[str]]:
    t, o = str(target), str(out)
    return [
        ["analyze", t, "--out", f"{o}/m.parquet"],
        ["sensitivity", t, "--out", f"{o}/sens"],
        ["vtk", t, "--out", f"{o}/vtk", "--every", "100"],
        ["resume", t],
        ["collapse", t, "--bond", "0", "--until", "0.001", "--out", f"{o}/c"],
        ["compare", t, str(good_sweep)],
        ["compare", str(good_sweep), t],
        ["variants", t, "--solver", "tolerance=1e-4", "--seeds", "99", "--out", f"{o}/v"],
    ]


def _check(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    code = main(argv)  # an exception escaping here is the defect
    err = capsys.readouterr().err
    assert code in (0, 1, 2), (argv, code, err)
    if code == 2:
        assert err.startswith("error: ") and err.count("\n") == 1, (argv, err)


@pytest.mark.parametrize("damage", sorted(RUN_DAMAGE))
def test_a_damaged_run_is_read_or_refused_in_one_line(
    damage: str, sweep_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    shutil.copytree(sweep_dir / "runs" / "b0-s0", run)
    RUN_DAMAGE[damage](run)
    for argv in _commands(run, tmp_path / "out", sweep_dir):
        _check(argv, capsys)


@pytest.mark.parametrize("damage", sorted(SWEEP_DAMAGE))
def test_a_damaged_sweep_is_read_or_refused_in_one_line(
    damage: str, sweep_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = tmp_path / "sweep"
    shutil.copytree(sweep_dir, sweep)
    SWEEP_DAMAGE[damage](sweep)
    for argv in _commands(sweep, tmp_path / "out", sweep_dir):
        _check(argv, capsys)
    if damage != "sweep.toml cut short":  # figures never read it: 10 s of drawing
        _check(["figures", str(sweep), "--out", str(tmp_path / "fig")], capsys)


def test_what_is_not_a_run_or_sweep_is_refused_in_one_line(
    sweep_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty, file = tmp_path / "empty", tmp_path / "file"
    empty.mkdir()
    file.write_text("")
    for target in (empty, file, tmp_path / "nothing"):
        for argv in _commands(target, tmp_path / "out", sweep_dir):
            code = main(argv)
            err = capsys.readouterr().err
            assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, (argv, err)


def test_figures_and_sensitivity_name_each_run_they_leave_out(
    sweep_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    """A sweep run whose run.json cannot be read was dropped silently (26
    figure files instead of 30, status 0), and with every run damaged the
    error said only "has no complete collapse run". Each is now a warning
    line naming the file; with none left, the error names the first."""
    from granstep import figures, sensitivity
    from granstep.sweep import complete_collapses

    sweep = tmp_path / "sweep"
    shutil.copytree(sweep_dir, sweep)
    garbage, typed = sweep / "runs" / "b0-s0" / "run.json", sweep / "runs" / "b5-s0" / "run.json"
    garbage.write_text("garbage{")
    _json_edit(lambda m: m.update(status=5))(typed.parent)
    said: list[str] = []
    left = complete_collapses(sweep, on_damaged=said.append)
    assert [r.path.name for r in left] == ["b10-s0"]
    assert said == [
        f"{garbage}: not valid JSON (Expecting value: line 1 column 1 (char 0)) "
        "(run b0-s0 left out)",
        f"{typed}: `status` is 5, not a string (run b5-s0 left out)",
    ]
    with pytest.warns(UserWarning) as warned:
        complete_collapses(sweep)
    assert [str(w.message) for w in warned] == said
    assert sensitivity.find_runs([sweep], on_damaged=said.append) == [sweep / "runs" / "b10-s0"]
    assert said[2:] == said[:2]
    # The command draws the other runs (stubbed: the drawing is not the point).
    drawn: list[list[str]] = []
    monkeypatch.setattr(
        figures,
        "make_all_figures",
        lambda runs, out, **kw: drawn.append([r.path.name for r in runs]) or [],
    )
    assert main(["figures", str(sweep), "--out", str(tmp_path / "fig")]) == 0
    err = capsys.readouterr().err
    assert drawn == [["b10-s0"]]
    assert err.splitlines() == [f"warning: {line}" for line in said[:2]]
    # None left: the error names the first file left out.
    (sweep / "runs" / "b10-s0" / "run.json").write_bytes(b"\xff")
    assert main(["figures", str(sweep), "--out", str(tmp_path / "fig")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4 and err[:3] == [f"warning: {line}" for line in said[:2]] + [err[2]]
    assert err[3].startswith(
        f"error: sweep_dir: {sweep} has no complete collapse run; 3 left out, "
        f"the first: {garbage}: "
    )


def test_analyze_refuses_a_deposit_and_a_height_that_gives_no_time_scale(
    sweep_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A deposit was analysed as a collapse (status 0, a metrics row); a
    run.json with H = -1 and no T was "error: math domain error"."""
    dep, out = sweep_dir / "deposits" / "s0", tmp_path / "m.parquet"
    assert main(["analyze", str(sweep_dir / "runs" / "b0-s0"), str(dep), "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"error: {dep}: a deposit run, not a collapse (`kind` in its run.json is 'deposit'; "
        "analyze reads collapse runs)\n"
    )
    assert not out.exists()
    run = tmp_path / "run"
    shutil.copytree(sweep_dir / "runs" / "b0-s0", run)
    _json_edit(lambda m: m.update(H=-1, T=None))(run)
    assert main(["analyze", str(run), "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"error: {run}: H must be > 0 (T = sqrt(H / g) is not given), got -1\n"
    )
    assert not out.exists()
