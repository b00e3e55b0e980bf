"""The granstep command line: subcommands, errors as exit status 2 naming the field."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from granstep.cli import main

SUBCOMMANDS = (
    "deposit",
    "collapse",
    "resume",
    "analyze",
    "figures",
    "sweep",
    "reproduce",
    "demo",
    "bench",
)


def test_help_lists_the_subcommands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in SUBCOMMANDS:
        assert f"    {name}" in out, name


def test_console_script_help() -> None:
    exe = Path(sys.executable).with_name("granstep")
    if not exe.is_file():
        pytest.skip("console script not installed")
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "reproduce" in r.stdout


@pytest.mark.parametrize(
    ("toml", "field"),
    [("width = -1.0\n", "width"), ("[solver]\nfriction = -0.2\n", "solver.friction")],
)
def test_bad_config_exits_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, field: str
) -> None:
    cfg = tmp_path / "step.toml"
    cfg.write_text(toml)
    code = main(["deposit", "--config", str(cfg), "--seed", "0", "--out", str(tmp_path / "d")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: ") and f"`{field}`" in err
    assert "Traceback" not in err
    assert not (tmp_path / "d" / "run.json").exists()


def test_bad_config_in_a_subprocess_has_no_traceback(tmp_path: Path) -> None:
    cfg = tmp_path / "step.toml"
    cfg.write_text("grains = 0\n")
    r = subprocess.run(
        [sys.executable, "-m", "granstep.cli", "deposit", "--config", str(cfg), "--out", "x"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
    )
    assert r.returncode == 2
    assert "`grains`" in r.stderr and "Traceback" not in r.stderr


def test_missing_sweep_file_and_bad_scheduler(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "nope.toml" in capsys.readouterr().err
    spec = tmp_path / "s.toml"
    spec.write_text('seeds = [0]\nbonds = [0]\nuntil = 0.01\n[step]\nbase = "demo"\ngrains = 60\n')
    code = main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--scheduler", "http://x"])
    assert code == 2 and "--scheduler" in capsys.readouterr().err
    # --jobs 0 (or less) is an error naming it, not the default, and writes nothing.
    for cmd in (["sweep", str(spec)], ["reproduce", "--sweep", str(spec)]):
        for jobs in ("0", "-2"):
            out = tmp_path / f"o-{cmd[0]}{jobs}"
            assert main([*cmd, "--out", str(out), "--jobs", jobs]) == 2
            assert f"invalid value for `jobs`: {int(jobs)}" in capsys.readouterr().err
            assert not out.exists()


def test_deposit_collapse_resume_analyze(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "step.toml"
    cfg.write_text("grains = 120\nwidth = 0.05\n")
    dep, run = tmp_path / "dep", tmp_path / "run"
    assert main(["deposit", "--config", str(cfg), "--base", "demo", "--out", str(dep)]) == 0
    meta = json.loads((dep / "run.json").read_text())
    assert meta["status"] == "complete" and meta["config"]["grains"] == 120
    assert main(["collapse", str(dep), "--bond", "5", "--until", "0.03", "--out", str(run)]) == 0
    assert json.loads((run / "run.json").read_text())["bond"] == 5.0
    # resuming a complete run is an error in the input, reported as such
    assert main(["resume", str(run)]) == 2
    assert "complete" in capsys.readouterr().err
    out = tmp_path / "m.parquet"
    assert main(["analyze", str(run), "--out", str(out)]) == 0
    import polars as pl

    m = pl.read_parquet(out)
    assert m.height == 1 and m["bond"][0] == 5.0


def test_ctrl_c_exits_130_with_a_resume_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from granstep import runs

    def interrupted(*args: object, **kw: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(runs, "resume", interrupted)
    assert main(["resume", str(tmp_path / "r")]) == 130
    err = capsys.readouterr().err
    assert "granstep resume" in err and str(tmp_path / "r") in err
