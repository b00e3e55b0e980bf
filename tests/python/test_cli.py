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


def test_a_seed_past_64_bits_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "d"
    code = main(["deposit", "--demo", "--seed", "99999999999999999999999", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert err == (
        "error: invalid value for `seed`: 99999999999999999999999 "
        "(an integer from 0 to 2**64 - 1)\n"
    )
    assert not out.exists()


@pytest.mark.parametrize(
    ("cmd", "what"),
    [
        (["deposit", "--config"], "config"),
        (["sweep"], "sweep"),
        (["reproduce", "--sweep"], "sweep"),
    ],
)
def test_a_toml_file_that_is_not_utf8_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], cmd: list[str], what: str
) -> None:
    """The error was the codec's alone ('utf-8' codec can't decode byte
    0xff ...), naming no file."""
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe")
    out = tmp_path / "o"
    assert main([*cmd, str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {what}: {bad}: not a TOML file (not UTF-8 text"), err
    assert "Traceback" not in err and not out.exists()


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
    # Refused before anything is written (sweep.toml, the catalog and the
    # lock were left behind).
    for cmd in (["sweep", str(spec)], ["reproduce", "--sweep", str(spec)]):
        out = tmp_path / f"sched-{cmd[0]}"
        assert main([*cmd, "--out", str(out), "--scheduler", "foo"]) == 2
        assert capsys.readouterr().err == (
            "error: invalid value for `--scheduler`: 'foo' (tcp://HOST:PORT or 'local')\n"
        )
        assert not out.exists()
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
    capsys.readouterr()
    assert main(["analyze", str(run), "--out", str(out)]) == 0
    import polars as pl

    from granstep.analysis import run_line

    m = pl.read_parquet(out)
    assert m.height == 1 and m["bond"][0] == 5.0
    # one line per run, then the count
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{run}: {run_line(m.row(0, named=True))}"
    assert lines[0].startswith(f"{run}: B = 5, ")
    assert lines[1].startswith("analysed 1 run(s)")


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


# --- Paths that are not what a subcommand needs: exit 2, the path named, no traceback.


def _bad_paths(tmp_path: Path) -> dict[str, Path]:
    """A missing path, an empty directory, a file, and run directories whose
    run.json is not JSON, is empty, is a list, or has no ``kind``."""
    paths = {"missing": tmp_path / "nope", "empty": tmp_path / "empty", "file": tmp_path / "f"}
    paths["empty"].mkdir()
    paths["file"].write_text("not a directory\n")
    for name, text in (
        ("corrupt", "{not json"),
        ("blank", ""),
        ("list", "[1, 2]"),
        ("binary", "\udcff"),
    ):
        d = tmp_path / name
        d.mkdir()
        if name == "binary":
            (d / "run.json").write_bytes(b"\xff\xfe\x00garbage")
        else:
            (d / "run.json").write_text(text)
        paths[name] = d
    return paths


# Each subcommand with a path argument, ``{p}`` standing for the bad path.
PATH_COMMANDS = (
    ("collapse", "{p}", "--bond", "1", "--until", "0.01", "--out", "{o}"),
    ("resume", "{p}"),
    ("analyze", "{p}", "--out", "{o}.parquet"),
    ("figures", "{p}", "--out", "{o}"),
    ("sensitivity", "{p}", "--out", "{o}"),
    ("vtk", "{p}", "--out", "{o}"),
    ("animate", "{p}", "--out", "{o}.gif"),
    ("variants", "{p}", "--solver", "relaxation=1.2", "--out", "{o}"),
    ("compare", "{p}", "{p}"),
    ("sweep", "{p}", "--out", "{o}"),
    ("reproduce", "--sweep", "{p}", "--out", "{o}"),
    ("deposit", "--config", "{p}", "--out", "{o}"),
    ("yield-height", "--bond", "1", "--metrics", "{p}", "--out", "{o}"),
)


@pytest.mark.parametrize("command", PATH_COMMANDS, ids=lambda c: c[0])
def test_a_bad_input_path_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: tuple[str, ...]
) -> None:
    for kind, p in _bad_paths(tmp_path).items():
        out = tmp_path / f"out-{command[0]}-{kind}"
        argv = [a.format(p=p, o=out) for a in command]
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2, (kind, argv, err)
        assert err.startswith("error: ") and err.count("\n") == 1, (kind, err)
        assert p.name in err, (kind, err)
        assert "Traceback" not in err


def test_collapse_of_a_missing_or_empty_deposit_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The reviewer's case: an OSError traceback from the kernel before."""
    paths = _bad_paths(tmp_path)
    expected = {
        "missing": "is not a run directory (it does not exist)",
        "empty": "is not a run directory (no run.json)",
        "file": "is not a run directory (it is a file)",
        "corrupt": "run.json: not valid JSON",
        "list": "run.json: not a granstep run description",
    }
    for kind, text in expected.items():
        argv = ["collapse", str(paths[kind]), "--bond", "1", "--out", str(tmp_path / "o")]
        assert main(argv) == 2
        assert f"error: {paths[kind]}" in capsys.readouterr().err
        assert main(argv) == 2 and text in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_collapse_of_a_missing_deposit_in_a_subprocess_has_no_traceback(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "granstep.cli", "collapse", "/nope", "--bond", "1", "--out", "o"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr == "error: /nope is not a run directory (it does not exist)\n"


def test_an_out_path_of_the_wrong_kind_exits_2_and_missing_parents_are_made(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    afile, adir = tmp_path / "afile", tmp_path / "adir"
    afile.write_text("x\n")
    adir.mkdir()
    spec = tmp_path / "s.toml"
    spec.write_text('seeds = [0]\nbonds = [0]\nuntil = 0.01\n[step]\nbase = "demo"\ngrains = 60\n')
    for argv, path, text in (
        (["sweep", str(spec), "--out", str(afile)], afile, "an output directory; this is a file"),
        (["deposit", "--demo", "--out", str(afile / "d")], afile / "d", f"{afile} is a file"),
        (["analyze", str(adir), "--out", str(adir)], adir, "an output file; this is a directory"),
        (["bench", "--quick", "--out", str(afile)], afile, "this is a file"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith(f"error: invalid value for `--out`: {path} (")
        assert err.count("\n") == 1
        assert text in err and "Traceback" not in err
    # A missing parent is made, like mkdir -p (said in --help).
    dep = tmp_path / "a" / "b" / "dep"
    cfg = tmp_path / "step.toml"
    cfg.write_text("grains = 60\nwidth = 0.03\n")
    assert main(["deposit", "--config", str(cfg), "--base", "demo", "--out", str(dep)]) == 0
    assert (dep / "run.json").is_file()
    capsys.readouterr()
    for name in ("deposit", "collapse", "sweep", "figures", "demo", "reproduce"):
        with pytest.raises(SystemExit):
            main([name, "--help"])
        assert "like mkdir -p" in " ".join(capsys.readouterr().out.split()), name


def test_an_os_error_is_one_line_naming_the_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from granstep import runs

    def refused(*args: object, **kw: object) -> None:
        raise PermissionError(13, "Permission denied", str(tmp_path / "r" / "run.json"))

    monkeypatch.setattr(runs, "resume", refused)
    assert main(["resume", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path / 'r' / 'run.json'}: Permission denied\n"


def test_a_full_disk_is_one_line_and_status_1_not_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    from granstep import runs

    where = str(tmp_path / "r" / "checkpoint.bin")

    def full(*args: object, **kw: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", where)

    monkeypatch.setattr(runs, "resume", full)
    assert main(["resume", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    said = "No space left on device (what was written before it is intact)"
    assert err == f"error: {where}: {said}\n"


def test_python_m_granstep_bench_refuses_a_file_out_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "afile"
    out.write_text("")
    r = subprocess.run(
        [sys.executable, "-m", "granstep.bench", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("error: invalid value for `--out`"), r.stderr


def test_bench_help_says_siconos_is_optional(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    with pytest.raises(SystemExit) as e:
        main(["bench", "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "Siconos (when installed)" in text
    assert "python3-siconos" in text and "Otherwise the section is skipped" in text
    # ... which is what bench does where no Python imports Siconos.
    from granstep import bench

    def no_siconos(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(cmd, 1, "", "ModuleNotFoundError: siconos")

    monkeypatch.setattr(bench.subprocess, "run", no_siconos)
    res = bench.bench_siconos(None, True, tmp_path)
    assert res == {"available": False, "note": res["note"]}
    assert res["note"].startswith("Siconos is not importable")
    # ... and says, for each Python tried, which import failed.
    assert f"{sys.executable}: ModuleNotFoundError: siconos" in res["note"], res["note"]


# --- Logs: no progress bar and one line per run when the output is not a terminal.


def test_a_sweep_logged_to_a_file_has_one_plain_line_per_run(tmp_path: Path) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(
        'seeds = [0]\nbonds = [0, 5]\nuntil = 0.01\n[step]\nbase = "demo"\ngrains = 60\n'
        "width = 0.03\n"
    )
    log = tmp_path / "sweep.log"
    with log.open("w") as f:
        r = subprocess.run(
            [sys.executable, "-m", "granstep.cli", "sweep", str(spec), "--out", "o"],
            stdout=f,
            stderr=subprocess.STDOUT,
            cwd=tmp_path,
            timeout=300,
        )
    text = log.read_text()
    assert r.returncode == 0, text
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    runs = [line for line in lines if line.startswith(("deposit ", "collapse "))]
    assert len(runs) == 3, text
    assert sum("seed" in line for line in lines) == 3  # no run line glued to another
    assert lines[-1] == "3 of 3 runs complete"


def test_the_sweep_bar_is_drawn_on_a_terminal_only(monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    from granstep.sweep import _Progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    for tty in (False, True):
        err, out = (Terminal() if tty else io.StringIO()), io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        monkeypatch.setattr(sys, "stdout", out)
        bar = _Progress(2, True, None)
        bar.line("collapse seed   0  B = 5     complete")
        bar.advance()
        bar.close()
        if tty:
            assert "\r" in err.getvalue() and "sweep" in err.getvalue()
        else:
            assert err.getvalue() == ""
            assert out.getvalue() == "collapse seed   0  B = 5     complete\n"


def test_a_run_line_says_why_a_run_has_no_angle() -> None:
    from granstep.sweep import _finished_line

    base = {"kind": "collapse", "seed": 1, "bond": 10.0, "status": "complete", "wall_time_s": 0.1}
    standing = {"alpha_deg": None, "failed": False, "missing": "t_on: N_th never reached"}
    thin = {"alpha_deg": None, "failed": True, "missing": "fit: only 2 band grains at t80 (need 3)"}
    line = _finished_line({**base, "metrics": standing})
    assert line.endswith("alpha = - (standing: no failure)"), line
    line = _finished_line({**base, "metrics": thin})
    assert line.endswith("alpha = - (only 2 band grains at t80 (need 3))"), line
    line = _finished_line({**base, "metrics": {"alpha_deg": 52.2, "failed": True, "missing": ""}})
    assert line.endswith("alpha = 52.2 deg"), line
    # A reason may hold "; " (a fit's error text): the row's joined reasons
    # split only before the next "name: ".
    joined = "t90: t90 missing; fit: singular fit; band grains collinear"  # missing_text's form
    metrics = {"alpha_deg": None, "failed": True, "missing": joined}
    line = _finished_line({**base, "metrics": metrics})
    assert line.endswith("alpha = - (singular fit; band grains collinear)"), line


def test_a_sweep_whose_deposit_cannot_be_made_exits_1_and_keeps_its_collapses_pending(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """No kernel run: a file where the deposit's directory goes fails that
    deposit; its collapses are never started, and the command says so."""
    import polars as pl

    from granstep.sweep import load_catalog

    spec = tmp_path / "s.toml"
    spec.write_text(
        'seeds = [0]\nbonds = [0, 5]\nuntil = 0.01\n[step]\nbase = "demo"\ngrains = 60\n'
        "width = 0.03\n"
    )
    out = tmp_path / "o"
    (out / "deposits").mkdir(parents=True)
    (out / "deposits" / "s0").write_text("a file, not a run directory\n")
    assert main(["sweep", str(spec), "--out", str(out), "--jobs", "1"]) == 1
    assert capsys.readouterr().out.splitlines()[-1] == "0 of 3 runs complete"
    rows = {r["name"]: r for r in load_catalog(out).iter_rows(named=True)}
    assert rows["s0"]["status"] == "failed" and "NotADirectoryError" in rows["s0"]["error"]
    for name in ("b0-s0", "b5-s0"):
        assert rows[name]["status"] == "pending" and rows[name]["error"] == "deposit s0 is failed"
    assert not (out / "runs").exists()
    from granstep.cli import _sweep_exit

    ok = pl.DataFrame({"status": ["complete", "complete"]})
    assert _sweep_exit(ok) == 0
    assert _sweep_exit(ok.vstack(pl.DataFrame({"status": ["interrupted"]}))) == 1
