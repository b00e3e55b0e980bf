"""The run API end to end: the binary and Python write identical runs; a run
killed with SIGKILL and resumed equals one that never stopped; run files
round-trip through polars, pyarrow and pandas; damaged files are refused."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

import granstep
from granstep import StepConfig

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "cdsolver"


def tiny() -> StepConfig:
    return StepConfig.demo().replace(grains=120, width=0.05)


@pytest.fixture(scope="module")
def deposit_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "dep"
    granstep.deposit(tiny(), seed=4, out=out)
    return out


def frames_of(path: Path) -> pl.DataFrame:
    return granstep.open_run(path).frames.collect().sort("frame", "id")


def test_deposit_run_directory_is_complete(deposit_dir: Path) -> None:
    run = granstep.open_run(deposit_dir)
    assert run.status == "complete" and run.kind == "deposit"
    meta = run.meta
    assert meta["T"] == pytest.approx(np.sqrt(meta["H"] / 9.81), rel=1e-12)
    assert meta["d"] == pytest.approx(0.005, rel=0.05)
    assert meta["dt"] == 2e-4 and meta["frame_interval"] == 5
    assert meta["git_commit"] and meta["software_version"] == granstep.__version__
    g = run.grains
    assert g.columns == ["id", "radius", "mass", "fixed"]
    assert (~g["fixed"]).sum() == 120
    np.testing.assert_allclose(g["mass"], 0.1 * np.pi * g["radius"] ** 2, rtol=1e-12)
    steps = run.steps
    assert steps["max_overlap_d"].max() < 0.01
    assert steps.height == meta["steps_written"]


def test_binary_and_python_give_identical_runs(deposit_dir: Path, tmp_path: Path) -> None:
    if not BINARY.exists():
        pytest.skip("build the binary first: cargo build --release -p cdsolver")
    py_run = granstep.collapse(deposit_dir, bond=5.0, until=0.03, out=tmp_path / "py")
    subprocess.run(
        [
            BINARY,
            "collapse",
            deposit_dir,
            "--bond",
            "5",
            "--until",
            "0.03",
            "--out",
            tmp_path / "bin",
            "--quiet",
        ],
        check=True,
        capture_output=True,
    )
    a, b = frames_of(py_run.path), frames_of(tmp_path / "bin")
    assert a.equals(b), "the binary and Python must write the same frames, bit for bit"
    # And a deposit through the binary equals one through Python.
    toml = tmp_path / "tiny.toml"
    toml.write_text(tiny().to_toml())
    subprocess.run(
        [
            BINARY,
            "deposit",
            "--config",
            toml,
            "--seed",
            "4",
            "--out",
            tmp_path / "dep_bin",
            "--quiet",
        ],
        check=True,
        capture_output=True,
    )
    assert frames_of(deposit_dir).equals(frames_of(tmp_path / "dep_bin"))


def test_binary_refuses_bad_input_in_one_line_with_status_2(
    deposit_dir: Path, tmp_path: Path
) -> None:
    if not BINARY.exists():
        pytest.skip("build the binary first: cargo build --release -p cdsolver")
    out = tmp_path / "c"
    cases = [
        (["--bond", "-3", "--until", "0.01"], "invalid value for `bond`: -3"),
        (["--bond", "nan", "--until", "0.01"], "invalid value for `bond`: NaN"),
        (["--bond", "5", "--until", "-1"], "invalid value for `until`: -1"),
        (["--bond", "5", "--until", "soon"], 'invalid value for `until`: "soon"'),
        (["--bond", "5", "--until", "auto", "--stop-r-th", "-1"], "`stop_r_th`: -1"),
        (["--bond", "5", "--until", "0.01", "--solver", "relaxation=-1"], "`relaxation`"),
    ]
    for args, said in cases:
        argv = [BINARY, "--quiet", "collapse", deposit_dir, *args, "--out", out]
        r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.count("\n") == 1 and said in r.stderr, (args, r.stderr)
        assert not out.exists(), args
    # An interrupted run whose checkpoint is garbage: its content is the
    # caller's input (status 2, as Python's ValueError; it exited 1).
    broken = tmp_path / "broken"
    shutil.copytree(deposit_dir, broken)
    meta = json.loads((broken / "run.json").read_text())
    (broken / "run.json").write_text(json.dumps({**meta, "status": "interrupted"}))
    (broken / "checkpoint.bin").write_bytes(b"junk")
    for args, said in (
        (["resume", broken], "checkpoint.bin: truncated"),
        (["collapse", tmp_path, "--bond", "5", "--until", "0.01", "--out", out], "no run.json"),
        (["resume", tmp_path / "nope"], "it does not exist"),
        # A missing config is the caller's path, not the machine: an OS
        # error kept with its number (it was status 1).
        (
            ["deposit", "--config", tmp_path / "missing.toml", "--out", out],
            "missing.toml: No such file",
        ),
    ):
        r = subprocess.run([BINARY, *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and said in r.stderr, (args, r.stderr)


def test_killed_run_resumes_to_the_uninterrupted_result(deposit_dir: Path, tmp_path: Path) -> None:
    straight = granstep.collapse(deposit_dir, bond=0.0, until=0.25, out=tmp_path / "straight")
    target = tmp_path / "killed"
    code = (
        "import granstep, sys;"
        f"granstep.collapse({str(deposit_dir)!r}, bond=0.0, until=0.25, out={str(target)!r},"
        " checkpoint_every=0.05)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    # Kill it once a checkpoint exists and some frames were written.
    deadline = time.time() + 60
    while time.time() < deadline:
        meta_path = target / "run.json"
        if (target / "checkpoint.bin").exists() and meta_path.exists():
            if json.loads(meta_path.read_text()).get("frames_written", 0) > 30:
                break
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    meta = json.loads((target / "run.json").read_text())
    if meta["status"] == "complete":
        pytest.skip("the run finished before it could be killed (machine too fast)")
    resumed = granstep.resume(target)
    assert resumed.status == "complete"
    a, b = frames_of(straight.path), frames_of(target)
    assert b["frame"].unique().len() == b["frame"].max() + 1, "no gap"
    assert a.equals(b), "resumed run equals the uninterrupted one, bit for bit"
    assert resumed.steps.height == straight.steps.height


def test_run_files_are_readable_by_the_usual_tools(deposit_dir: Path) -> None:
    run = granstep.open_run(deposit_dir)
    parts = sorted((deposit_dir / "frames").glob("part-*.parquet"))
    table = pq.read_table(parts[0])
    assert table.schema.field("x").type == "double"
    pdf = pq.read_table(deposit_dir / "grains.parquet").to_pandas()
    assert len(pdf) == run.grains.height
    lazy = run.frames.filter(pl.col("frame") == 0).collect()
    assert lazy.height == 120
    import duckdb

    n = duckdb.sql(
        f"select count(*) from '{deposit_dir}/frames/*.parquet' where frame = 0"
    ).fetchall()
    assert n == [(120,)]


def test_damaged_run_files_are_refused(deposit_dir: Path, tmp_path: Path) -> None:
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(deposit_dir, broken)
    ck = broken / "checkpoint.bin"
    data = bytearray(ck.read_bytes())
    ck.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(ValueError, match="truncated"):
        granstep.collapse(broken, bond=1.0, until=0.01, out=tmp_path / "c")
    (broken / "run.json").write_text("{not json")
    with pytest.raises(ValueError, match="run.json"):
        granstep.open_run(broken)
    with pytest.raises(FileNotFoundError):
        granstep.open_run(tmp_path / "nowhere")


def test_bad_run_arguments_name_the_field(deposit_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="bond"):
        granstep.collapse(deposit_dir, bond=-1.0, until=0.1, out=tmp_path / "a")
    with pytest.raises(ValueError, match="until"):
        granstep.collapse(deposit_dir, bond=1.0, until=float("nan"), out=tmp_path / "b")
    with pytest.raises(ValueError, match="seed"):
        granstep.deposit(tiny(), seed=-3, out=tmp_path / "c")
    with pytest.raises(ValueError, match="solver.tolerance"):
        tiny().replace(solver={"tolerance": 0.0})
    with pytest.raises(ValueError, match="out"):
        granstep.deposit(tiny(), seed=4, out=deposit_dir)


@pytest.mark.parametrize(
    ("kw", "said"),
    [
        # A bool is not a number (bond=True ran at B = 1, until=True for 1 s).
        ({"bond": True}, "`bond`: True (a finite number >= 0)"),
        ({"bond": None}, "`bond`: None (a finite number >= 0)"),
        ({"until": True}, "`until`: True (a time in seconds > 0 or 'auto')"),
        ({"until": None}, "`until`: None (a time in seconds > 0 or 'auto')"),
        # max_time is checked when until is a time too, not ignored.
        ({"max_time": -1.0}, "`max_time`: -1.0 (a number of seconds > 0)"),
        ({"max_time": "x"}, "`max_time`: 'x' (a number of seconds > 0)"),
        ({"stop_r_th": True}, "`stop_r_th`: True (a number > 0 (in d))"),
        ({"checkpoint_every": True}, "`checkpoint_every`: True (a number of seconds >= 0)"),
        ({"checkpoint_every": "x"}, "`checkpoint_every`: 'x' (a number of seconds >= 0)"),
        # The solver's field and value, not "solver: not JSON (... column 8)".
        ({"solver": {"dt": float("nan")}}, "`solver.dt`: nan (a finite number)"),
        ({"solver": {"gravity": [0.0, float("inf")]}}, "`solver.gravity`: [0.0, inf] (finite"),
        ({"solver": {"dt": {1, 2}}}, "`solver.dt`: {1, 2} (a number, a string, a boolean or"),
        ({"solver": [1, 2]}, "`solver`: [1, 2] (a mapping of solver fields to values"),
    ],
    ids=lambda v: repr(v) if isinstance(v, dict) else "",
)
def test_a_bad_collapse_argument_is_named_with_its_value(
    deposit_dir: Path, tmp_path: Path, kw: dict, said: str
) -> None:
    args = {"bond": 5.0, "until": 0.01, **kw}
    with pytest.raises(ValueError) as info:
        granstep.collapse(deposit_dir, out=tmp_path / "c", **args)
    assert str(info.value).startswith(f"invalid value for {said}"), str(info.value)
    assert not (tmp_path / "c").exists()


def test_a_users_file_named_like_a_kernel_temp_is_kept(deposit_dir: Path, tmp_path: Path) -> None:
    """The kernel removed every `<name>.tmp-<pid>` in a run directory (and
    its frames/) when a run started or resumed: a user's data.tmp-1 in --out
    was deleted. Now only a run file's temporaries go (a killed session's
    run.json.tmp-77); the user's files stay, and the runs go on."""
    out = tmp_path / "userdir"
    out.mkdir()
    (out / "data.tmp-1").write_text("mine")
    (out / "run.json.tmp-77").write_text("half")
    run = granstep.collapse(deposit_dir, bond=0.0, until=0.01, out=out)
    assert run.status == "complete"
    assert (out / "data.tmp-1").read_text() == "mine"
    assert not (out / "run.json.tmp-77").exists()
    dep = tmp_path / "dep"
    dep.mkdir()
    (dep / "data.tmp-1").write_text("mine")
    assert granstep.deposit(tiny(), seed=0, out=dep).status == "complete"
    assert (dep / "data.tmp-1").read_text() == "mine"
    # A resume sweeps frames/ too.
    run = tmp_path / "run"
    shutil.copytree(deposit_dir, run)
    meta = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**meta, "status": "interrupted"}))
    (run / "frames" / "notes.tmp-2").write_text("mine")
    (run / "frames" / "part-00009.parquet.tmp-3").write_text("half")
    granstep.resume(run)
    assert (run / "frames" / "notes.tmp-2").read_text() == "mine"
    assert not (run / "frames" / "part-00009.parquet.tmp-3").exists()


def test_a_seed_past_64_bits_is_refused_naming_it(tmp_path: Path) -> None:
    """The kernel's seeds are u64: 2**64 was an OverflowError traceback from
    the bridge; 2**64 - 1 is a seed like any other."""
    for seed in (2**64, 10**23):
        with pytest.raises(
            ValueError,
            match=rf"invalid value for `seed`: {seed} \(an integer from 0 to 2\*\*64 - 1\)",
        ):
            granstep.deposit(tiny(), seed=seed, out=tmp_path / "big")
    assert not (tmp_path / "big").exists()
    cfg = StepConfig.demo().replace(grains=60, width=0.03)
    run = granstep.deposit(cfg, seed=2**64 - 1, out=tmp_path / "max")
    assert run.status == "complete" and run.meta["seed"] == 2**64 - 1


def test_interrupt_from_a_progress_callback_checkpoints_the_run(
    deposit_dir: Path, tmp_path: Path
) -> None:
    calls = []

    def stop(p: dict) -> None:
        calls.append(p)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        granstep.collapse(deposit_dir, bond=0.0, until=2.0, out=tmp_path / "x", progress=stop)
    meta = json.loads((tmp_path / "x" / "run.json").read_text())
    assert meta["status"] == "interrupted"
    assert calls and calls[0]["kind"] == "collapse"
    resumed = granstep.resume(tmp_path / "x")
    assert resumed.status == "complete"
    assert os.path.exists(tmp_path / "x" / "checkpoint.bin")


def test_two_thread_run_interrupted_and_resumed_has_the_frames_of_one_that_never_stopped(
    deposit_dir: Path, tmp_path: Path
) -> None:
    # At two threads a run encodes its frame parts on the threads its
    # stages use (both, unless the world's timed plan keeps the stages on
    # one); the parts flushed early at the interruption's checkpoint and
    # the rest after the resume read back as the straight run's, bit for
    # bit. (That the encoding on threads writes the same bytes is tested
    # in cdsolver's recording_roundtrip.)
    solver = {"threads": 2}
    until = 1.0
    straight = granstep.collapse(
        deposit_dir, bond=0.0, until=until, out=tmp_path / "straight", solver=solver
    )

    def stop(p: dict) -> None:
        # The first callback (200 ms of wall time in): mid-run.
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        granstep.collapse(
            deposit_dir, bond=0.0, until=until, out=tmp_path / "x", solver=solver, progress=stop
        )
    meta = json.loads((tmp_path / "x" / "run.json").read_text())
    assert meta["status"] == "interrupted" and meta["frames_written"] > 0
    resumed = granstep.resume(tmp_path / "x")
    assert resumed.status == "complete"
    a, b = frames_of(straight.path), frames_of(tmp_path / "x")
    assert a.height > 0 and b["frame"].unique().len() == b["frame"].max() + 1
    assert a.equals(b)
    # More than one part on each side (the encoding ran more than once).
    assert len(list((tmp_path / "x" / "frames").glob("part-*.parquet"))) > 1


def test_until_auto_records_why_the_run_stopped(deposit_dir: Path, tmp_path: Path) -> None:
    run = granstep.collapse(
        deposit_dir, bond=0.0, until="auto", max_time=0.3, out=tmp_path / "auto"
    )
    assert run.status == "complete"
    assert run.meta["auto_stop"] is True
    reason = run.meta["stop_reason"]
    assert reason.startswith(("failure characterised", "grains back at rest", "until reached"))
    assert run.meta["end_time"] <= 0.3 + 1e-9
    with pytest.raises(ValueError, match="until"):
        granstep.collapse(deposit_dir, bond=0.0, until="soon", out=tmp_path / "bad")
    # The auto-stop's own settings are named as the caller wrote them.
    for kwargs, field in (
        ({"max_time": -1.0}, "max_time"),
        ({"stop_r_th": -1.0}, "stop_r_th"),
        ({"stop_margin_T": -0.5}, "stop_margin_T"),
    ):
        with pytest.raises(ValueError, match=f"`{field}`: -") as err:
            granstep.collapse(deposit_dir, bond=0.0, until="auto", out=tmp_path / "bad", **kwargs)
        assert str(next(iter(kwargs.values())))[:2] in str(err.value)
    assert not (tmp_path / "bad").exists()


def test_binary_ctrl_c_checkpoints_marks_the_run_and_resume_completes(
    deposit_dir: Path, tmp_path: Path
) -> None:
    if not BINARY.exists():
        pytest.skip("build the binary first: cargo build --release -p cdsolver")
    out = tmp_path / "sigint"
    cmd = [BINARY, "collapse", deposit_dir, "--bond", "0", "--until", "1.0", "--out", out]
    proc = subprocess.Popen([*cmd, "--quiet", "--checkpoint-every", "0.05"])
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "checkpoint.bin").exists():
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "interrupted" and "interrupted" in meta["error"]
    done = subprocess.run([BINARY, "resume", out, "--quiet"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    run = granstep.open_run(out)
    assert run.status == "complete"
    f = run.frames.select("frame").unique().collect()
    assert f.height == f["frame"].max() + 1 == 1001  # 1 s at one frame per ms, and frame 0


def test_step_config_toml_round_trip_and_type_errors_name_the_field(tmp_path: Path) -> None:
    cfg = tiny()
    assert StepConfig.from_toml(cfg.to_toml()) == cfg
    path = tmp_path / "step.toml"
    path.write_text(cfg.to_toml())
    assert StepConfig.from_toml(path) == cfg
    with pytest.raises(ValueError, match="`grains`"):
        StepConfig.from_toml("grains = -5\n")
    with pytest.raises(ValueError, match="solver.dt"):
        StepConfig.from_dict({"solver": {"dt": "fast"}})
    with pytest.raises(FileNotFoundError):
        StepConfig.from_toml(tmp_path / "missing.toml")
    # A derived bound names the fields it is made of: grains too big for
    # the box are refused as a width too small, saying by which fields.
    with pytest.raises(ValueError, match=r"`width`.*initial_spacing x diameter_max = 2 x 1.1 x 1"):
        StepConfig.demo().replace(diameter_max=1.0)
    # TOML reads nan and inf; the field is named (the kernel's JSON gave a
    # column number: "config: expected value at line 1 column 468").
    for toml, said in (
        ("[solver]\nfriction = nan\n", "`solver.friction`: nan (a finite number)"),
        ("grains = inf\n", "`grains`: inf (a finite number)"),
        ("[solver]\ngravity = [0.0, -inf]\n", "`solver.gravity`: [0.0, -inf] (finite numbers)"),
    ):
        with pytest.raises(ValueError) as info:
            StepConfig.from_toml(toml)
        assert said in str(info.value), str(info.value)


def test_config_errors_name_the_field_the_caller_gave(tmp_path: Path) -> None:
    """base= was named `name` (the kernel's word); a value JSON cannot hold
    was "Object of type object is not JSON serializable"; a run.json whose
    config has a key too many (or one too few) was a StepConfig.__init__
    TypeError."""
    with pytest.raises(ValueError, match=r"^invalid value for `base`: 'x' \(one of"):
        StepConfig.from_dict({}, base="x")
    for data, field in (({"grains": object()}, "grains"), ({"solver": {"dt": {1}}}, "solver.dt")):
        with pytest.raises(ValueError, match=rf"^invalid value for `{field}`: .* \(a number, a"):
            StepConfig.from_dict(data)
    run = tmp_path / "run"
    run.mkdir()
    meta = {"kind": "collapse", "status": "complete", "config": tiny().to_dict()}
    (run / "run.json").write_text(json.dumps(meta))
    assert granstep.open_run(run).config == tiny()
    for change, said in (
        (lambda c: c.update(extra=1), "`config.extra` is not a field of a step config"),
        (lambda c: c.pop("width"), "`config` has no `width`"),
    ):
        config = tiny().to_dict()
        change(config)
        (run / "run.json").write_text(json.dumps({**meta, "config": config}))
        with pytest.raises(ValueError) as info:
            _ = granstep.open_run(run).config
        assert str(info.value).startswith(f"{run / 'run.json'}: {said}"), str(info.value)


def test_a_str_naming_a_config_file_is_read_as_that_file(tmp_path: Path) -> None:
    """A str path holding '=' was read as TOML text (an error about the path's
    characters); a str naming an existing file is the file, any other str
    with '=' or a newline is still TOML text."""
    path = tmp_path / "run=1" / "a=b.toml"
    path.parent.mkdir()
    path.write_text("grains = 100\n")
    assert StepConfig.from_toml(str(path), base="demo").grains == 100
    assert StepConfig.from_toml(path, base="demo").grains == 100
    assert StepConfig.from_toml("grains = 101", base="demo").grains == 101


def test_a_config_file_that_is_not_utf8_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(b"\xff\xfe")
    with pytest.raises(ValueError, match=rf"^config: {path}: not a TOML file \(not UTF-8 text"):
        StepConfig.from_toml(path)


def test_the_progress_bar_opens_at_the_first_report(monkeypatch) -> None:
    """A run refused before it reports (bad input) prints no empty bar; the
    bar is drawn on a terminal only (a log gets no carriage returns)."""
    import io
    import sys

    from granstep import runs

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    for stream in (Terminal(), io.StringIO()):
        monkeypatch.setattr(sys, "stderr", stream)
        update = runs._progress_bar("collapse B=5.0", 0.01)
        assert update is not None
        update.close()  # type: ignore[attr-defined]
        assert stream.getvalue() == ""
        update = runs._progress_bar("collapse B=5.0", 0.01)
        update({"time": 0.005, "contacts": 10, "iterations": 3})
        update.close()  # type: ignore[attr-defined]
        if isinstance(stream, Terminal):
            assert "collapse B=5.0" in stream.getvalue()
        else:
            assert stream.getvalue() == ""


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"grains": 2**70}, "grains"),
        ({"frame_interval": -(2**64)}, "frame_interval"),
        ({"solver": {"max_iterations": 10**23}}, "solver.max_iterations"),
    ],
)
def test_a_config_integer_past_64_bits_is_named_with_its_value(data, field) -> None:
    """It reached the kernel's JSON as a float: 'invalid type: floating
    point 1.18e21, expected usize'."""
    value = next(iter(data.values()))
    value = value if isinstance(value, int) else next(iter(value.values()))
    with pytest.raises(ValueError) as info:
        StepConfig.from_dict(data)
    assert str(info.value) == (
        f"invalid value for `{field}`: {value} (past 64 bits: no field holds it)"
    )
    with pytest.raises(ValueError, match=f"`{field}`: {value} "):
        StepConfig.from_toml("\n".join(_toml_lines(data)))


def _toml_lines(data: dict) -> list[str]:
    flat = [f"{k} = {v}" for k, v in data.items() if not isinstance(v, dict)]
    tables = [
        line for k, v in data.items() if isinstance(v, dict) for line in [f"[{k}]", *_toml_lines(v)]
    ]
    return flat + tables
