"""Sweeps: local and dask executors agree, a killed sweep resumes with every run
exactly once, a different sweep is refused, and the report names its figures."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest

from granstep.config import StepConfig
from granstep.sweep import Sweep, SweepMismatchError, load_catalog, run_sweep

TIMING = ("wall_time_s", "analysis_s", "path")


def tiny_step() -> StepConfig:
    """120 grains in a 10 d box: a deposit in ~1 s, a 0.03 s collapse in ~0.1 s."""
    return StepConfig.demo().replace(grains=120, width=0.05)


def tiny_sweep(**changes: object) -> Sweep:
    sw = Sweep(
        step=tiny_step(), seeds=(0, 1), bonds=(0.0, 5.0), until=0.03, base="demo", name="tiny"
    )
    return sw.replace(**changes) if changes else sw


def frames_of(run_dir: Path) -> list[int]:
    parts = sorted((run_dir / "frames").glob("part-*.parquet"))
    return (
        pl.read_parquet(parts)
        .select(pl.col("frame").unique(maintain_order=True))["frame"]
        .to_list()
    )


def assert_every_run_once(out: Path, sweep: Sweep) -> None:
    """Every run dir complete, frames 0..n-1 each once per grain, one catalog row per run."""
    cat = load_catalog(out)
    assert cat.height == sweep.n_runs
    assert cat["name"].n_unique() == cat.height
    assert (cat["status"] == "complete").all(), cat.select("name", "status", "error")
    for rel in cat["path"]:
        run = out / rel
        meta = json.loads((run / "run.json").read_text())
        assert meta["status"] == "complete"
        parts = sorted((run / "frames").glob("part-*.parquet"))
        assert [p.name for p in parts] == [f"part-{i:05d}.parquet" for i in range(len(parts))]
        table = pl.read_parquet(parts)
        counts = table.group_by("frame").len().sort("frame")
        n_frames = meta["frames_written"]
        assert counts["frame"].to_list() == list(range(n_frames))
        assert counts["len"].n_unique() == 1  # every frame holds every grain once
        assert table.select(pl.struct("frame", "id").is_duplicated().any()).item() is False
        steps = pl.read_parquet(run / "steps.parquet")["step"].to_list()
        assert steps == list(range(1, len(steps) + 1))
    assert not list(out.rglob("*.tmp-*")), "a temporary file was left behind"


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local")
    run_sweep(tiny_sweep(), out, jobs=2, progress=False, log=lambda _: None)
    return out


def test_sweep_layout_and_catalog(local_sweep: Path) -> None:
    sw = tiny_sweep()
    assert Sweep.from_toml(local_sweep / "sweep.toml").identity() == sw.identity()
    assert sorted(p.name for p in (local_sweep / "deposits").iterdir()) == ["s0", "s1"]
    assert sorted(p.name for p in (local_sweep / "runs").iterdir()) == [
        "b0-s0",
        "b0-s1",
        "b5-s0",
        "b5-s1",
    ]
    assert_every_run_once(local_sweep, sw)
    cat = load_catalog(local_sweep)
    cols = cat.filter(pl.col("kind") == "collapse")
    # every collapse started from its seed's deposit, which was made once
    for rel in cols["path"]:
        meta = json.loads((local_sweep / rel / "run.json").read_text())
        assert Path(meta["deposit"]).name == f"s{meta['seed']}"
        assert rel.endswith(f"-s{meta['seed']}")
    assert cols["tm_T"].null_count() == 0 and (cols["tm_T"] > 0).all()
    metrics = pl.read_parquet(local_sweep / "metrics.parquet")
    assert metrics.height == 4
    joined = metrics.join(cols, left_on="run", right_on="name")
    assert (joined["alpha_deg"].fill_null(-1.0) == joined["alpha_deg_right"].fill_null(-1.0)).all()


def test_dask_cluster_gives_the_same_catalog(local_sweep: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        run_sweep(
            tiny_sweep(),
            tmp_path,
            scheduler=cluster.scheduler_address,
            progress=False,
            log=lambda _: None,
        )
    a = load_catalog(local_sweep).drop(TIMING)
    b = load_catalog(tmp_path).drop(TIMING)
    assert a.equals(b, null_equal=True), (a, b)
    from granstep.compare import compare_sweeps

    same = compare_sweeps(local_sweep, tmp_path, frames=True)
    assert same.identical, same.text()
    assert same.runs == 6 and same.frames_compared == 6
    assert (
        pl.read_parquet(local_sweep / "metrics.parquet")
        .drop("path")
        .equals(pl.read_parquet(tmp_path / "metrics.parquet").drop("path"), null_equal=True)
    )


def test_compare_reports_what_differs(local_sweep: Path, tmp_path: Path) -> None:
    """Another sweep (other seeds): runs only in one, and the common run's
    frames and metrics compared; the command exits 1."""
    other = tmp_path / "other"
    run_sweep(tiny_sweep(seeds=(1, 2)), other, jobs=2, progress=False, log=lambda _: None)
    from granstep.compare import compare_sweeps

    res = compare_sweeps(local_sweep, other, frames=True)
    assert not res.identical
    assert res.only_in_a == ["b0-s0", "b5-s0", "s0"]
    assert res.only_in_b == ["b0-s2", "b5-s2", "s2"]
    assert res.runs == 3 and res.frames_compared == 3 and res.frames_differ == []
    # A doctored catalog value is caught, naming the column and the run.
    cat = pl.read_parquet(other / "catalog.parquet").with_columns(
        pl.when(pl.col("name") == "b5-s1")
        .then(pl.col("tm_T") + 1e-12)
        .otherwise(pl.col("tm_T"))
        .alias("tm_T")
    )
    cat.write_parquet(other / "catalog.parquet")
    res = compare_sweeps(local_sweep, other)
    assert res.columns == {"tm_T": ["b5-s1"]}
    out = subprocess.run(
        [sys.executable, "-m", "granstep.cli", "compare", str(local_sweep), str(other)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 1 and "tm_T" in out.stdout and "DIFFERENT" in out.stdout


def test_compare_with_a_tolerance(local_sweep: Path, tmp_path: Path) -> None:
    """A copy of the sweep with one run's x moved by 1e-9 m and one metric by
    1e-12: exact comparison catches both and says by how much; a tolerance
    above the change lets them match, one below it does not."""
    import shutil

    from granstep.compare import compare_sweeps

    other = tmp_path / "copy"
    shutil.copytree(local_sweep, other)
    part = sorted((other / "runs" / "b5-s1" / "frames").glob("part-*.parquet"))[0]
    pl.read_parquet(part).with_columns(pl.col("x") + 1e-9).write_parquet(part)
    cat = pl.read_parquet(other / "catalog.parquet")
    cat = cat.with_columns(
        pl.when(pl.col("name") == "b0-s0")
        .then(pl.col("tm_T") * (1 + 1e-12))
        .otherwise(pl.col("tm_T"))
        .alias("tm_T")
    )
    cat.write_parquet(other / "catalog.parquet")

    exact = compare_sweeps(local_sweep, other, frames=True)
    assert exact.columns == {"tm_T": ["b0-s0"]} and exact.frames_differ == ["b5-s1"]
    assert 0.9e-9 < exact.max_abs_diff["frames.x"] < 1.1e-9
    assert exact.max_abs_diff["frames.y"] == 0.0
    assert "largest |difference| in the frames: " in exact.text()
    loose = compare_sweeps(local_sweep, other, frames=True, rtol=1e-9, atol=1e-8)
    assert loose.identical and loose.frames_compared == 6, loose.text()
    assert "the same within rtol = 1e-09, atol = 1e-08" in loose.text()
    tight = compare_sweeps(local_sweep, other, frames=True, rtol=1e-9, atol=1e-10)
    assert tight.columns == {} and tight.frames_differ == ["b5-s1"]
    with pytest.raises(ValueError, match="rtol: -1"):
        compare_sweeps(local_sweep, other, rtol=-1)
    cli = [sys.executable, "-m", "granstep.cli", "compare", str(local_sweep), str(other)]
    out = subprocess.run(
        [*cli, "--frames", "--atol", "1e-8", "--rtol", "1e-9"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stdout + out.stderr
    out = subprocess.run([*cli, "--atol", "nan"], capture_output=True, text=True)
    # Bad input on one stderr line, as every other command says it.
    assert out.returncode == 2 and out.stderr.startswith("error: ") and "atol: nan" in out.stderr
    (other / "catalog.parquet").write_bytes(b"PAR1")  # a copy cut short
    out = subprocess.run(cli, capture_output=True, text=True)
    assert out.returncode == 2 and out.stdout == "", out.stdout
    assert "copy/catalog.parquet is not a readable Parquet file" in out.stderr, out.stderr


def test_rerun_skips_complete_runs(local_sweep: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in (local_sweep / "runs").rglob("*") if p.is_file()}
    lines: list[str] = []
    # As a driver killed while it rewrote the catalog leaves it: removed.
    stale = local_sweep / ".catalog.parquet.q1w2e3r4.tmp"
    stale.write_bytes(b"PAR1 half")
    run_sweep(tiny_sweep(jobs=1), local_sweep, progress=False, log=lines.append)
    assert not stale.exists()
    after = {p: p.stat().st_mtime_ns for p in (local_sweep / "runs").rglob("*") if p.is_file()}
    assert before == after  # nothing rewritten
    assert len(lines) == 6 and all("already complete" in x for x in lines)


def test_a_different_sweep_is_refused(local_sweep: Path) -> None:
    with pytest.raises(SweepMismatchError, match="different sweep.*bonds"):
        run_sweep(tiny_sweep(bonds=(0.0, 10.0)), local_sweep, progress=False)
    with pytest.raises(SweepMismatchError, match="step.grains"):
        run_sweep(tiny_sweep(step=tiny_step().replace(grains=121)), local_sweep, progress=False)
    assert Sweep.from_toml(local_sweep / "sweep.toml").bonds == (0.0, 5.0)
    with pytest.raises(SweepMismatchError, match="step.solver.friction"):
        run_sweep(tiny_sweep(step=tiny_step().replace(solver={"friction": 0.3})), local_sweep)


def test_speed_only_settings_do_not_change_a_sweep(local_sweep: Path) -> None:
    # The broad phase's kind and margin change no bit of a run: the sweep resumes.
    faster = tiny_step().replace(solver={"verlet_margin": 2e-3, "broad_phase": "grid"})
    lines: list[str] = []
    run_sweep(tiny_sweep(step=faster, jobs=1), local_sweep, progress=False, log=lines.append)
    assert len(lines) == 6 and all("already complete" in x for x in lines)


def test_more_threads_than_cores_is_warned_before_the_sweep_starts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from granstep.sweep import _oversubscription

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.delenv("GRANSTEP_MAX_THREADS", raising=False)
    threaded = tiny_sweep(step=tiny_step().replace(solver={"threads": 2}))
    warning = _oversubscription(threaded, 2, None)
    assert warning is not None and "4 threads on 2 cores" in warning
    # The kernel's cap on threads counts: 2 runs x 1 thread fit.
    monkeypatch.setenv("GRANSTEP_MAX_THREADS", "1")
    assert _oversubscription(threaded, 2, None) is None
    monkeypatch.delenv("GRANSTEP_MAX_THREADS")
    assert _oversubscription(threaded, 1, None) is None
    assert _oversubscription(threaded, 2, "local") is None  # dask places its workers itself
    assert _oversubscription(tiny_sweep(), 2, None) is None
    # The warning goes to the sweep's log, and the sweep runs.
    lines: list[str] = []
    small = threaded.replace(seeds=(0,), bonds=(0.0,))
    run_sweep(small, tmp_path / "sw", jobs=2, progress=False, log=lines.append)
    assert any("4 threads on 2 cores" in line for line in lines)
    assert load_catalog(tmp_path / "sw")["status"].to_list() == ["complete", "complete"]


def test_sweep_toml_round_trip_and_bad_input(tmp_path: Path) -> None:
    text = """
name = "t"
seeds = [3, 1]
bonds = [0, 2.5]
until_T = 0.4
[step]
base = "demo"
grains = 120
width = 0.05
[step.solver]
friction = 0.3
"""
    f = tmp_path / "s.toml"
    f.write_text(text)
    sw = Sweep.from_toml(f)
    assert sw.seeds == (3, 1) and sw.bonds == (0.0, 2.5) and sw.until_T == 0.4
    assert sw.step.solver["friction"] == 0.3 and sw.step.grains == 120
    assert sw.until_for(0.1) == pytest.approx(0.04)
    g = tmp_path / "r.toml"
    g.write_text(sw.to_toml())
    assert Sweep.from_toml(g) == sw
    for bad, field in (
        ("seeds = [0]\nbonds = [0]\nuntil = 0.1\nfoo = 1", "foo"),
        ("seeds = [0, 0]\nbonds = [0]\nuntil = 0.1", "seeds"),
        ("seeds = [0]\nbonds = [-1]\nuntil = 0.1", "bonds"),
        ("seeds = [0]\nbonds = [0]", "until"),
        ('seeds = [0]\nbonds = [0]\nuntil = "soon"', "until"),
        ('seeds = [0]\nbonds = [0]\nuntil = "auto"\nmax_until_T = 0', "max_until_T"),
        # A step field is `step.X` in a sweep file, as the file spells it.
        ("seeds = [0]\nbonds = [0]\nuntil = 0.1\n[step]\nwidth = -1.0", "`step.width`: -1 "),
        ("seeds = [0]\nbonds = [0]\nuntil = 0.1\n[step]\nfoo = 1", "`step.foo`: unknown"),
        ("seeds = [0]\nbonds = [0]\nuntil = 0.1\n[step.solver]\ndt = nan", "`step.solver.dt`"),
        # The field and the value, never a default in their place.
        ("seeds = [0]\nbonds = [0]\nuntil = 0.1\njobs = 0", "`jobs`: 0 "),
        ("seeds = [0]\nbonds = [0]\nuntil = 0.1\njobs = true", "`jobs`: True "),
        ("seeds = [true]\nbonds = [0]\nuntil = 0.1", "`seeds`: True "),
        # Past the catalog's Int64 column: refused here, not at its first write.
        (
            "seeds = [9223372036854775808]\nbonds = [0]\nuntil = 0.1",
            "`seeds`: 9223372036854775808 ",
        ),
        ("seeds = [99999999999999999999999]\nbonds = [0]\nuntil = 0.1", "2\\*\\*63 - 1"),
        ("seeds = [0]\nbonds = [nan]\nuntil = 0.1", "`bonds`: nan "),
        ("seeds = [0]\nbonds = [inf]\nuntil = 0.1", "`bonds`: inf "),
        ("seeds = [0]\nbonds = [0]\nuntil = nan", "`until`: nan "),
    ):
        f.write_text(bad)
        with pytest.raises(ValueError, match=field):
            Sweep.from_toml(f)


def test_auto_sweep_ends_each_collapse_by_itself(tmp_path: Path) -> None:
    """until = "auto": each collapse ends by itself at the sweep's own r_th,
    at max_until_T T at the latest, and the catalog says when and why."""
    sw = tiny_sweep(until="auto", max_until_T=1.5, r_th=0.3, seeds=(0,))
    text = sw.to_toml()
    assert 'until = "auto"' in text and "max_until_T = 1.5" in text
    f = tmp_path / "auto.toml"
    f.write_text(text)
    assert Sweep.from_toml(f) == sw
    out = tmp_path / "out"
    run_sweep(sw, out, jobs=1, progress=False, log=lambda _: None)
    assert_every_run_once(out, sw)
    cols = load_catalog(out).filter(pl.col("kind") == "collapse")
    assert cols.height == 2
    for row in cols.iter_rows(named=True):
        assert row["until"] == pytest.approx(1.5 * row["T"])
        assert row["end_time"] <= row["until"] + 1e-9
        assert row["stop_reason"], row
        meta = json.loads((out / row["path"] / "run.json").read_text())
        assert meta["auto_stop"] is True and meta["auto_stop_r_th"] == 0.3
        assert meta["stop_reason"] == row["stop_reason"]
    # ... and the catalog's metrics are analysed at that r_th too.
    assert pl.read_parquet(out / "metrics.parquet")["r_th"].to_list() == [0.3, 0.3]


def _granstep(*args: str) -> list[str]:
    return [
        sys.executable,
        "-c",
        "import sys; from granstep.cli import main; sys.exit(main())",
        *args,
    ]


def test_killed_sweep_resumes_every_run_exactly_once(tmp_path: Path) -> None:
    # Longer collapses so that the kill lands while runs are in flight.
    sw = tiny_sweep(bonds=(0.0, 5.0, 10.0), until=0.12)
    spec = tmp_path / "sweep.toml"
    spec.write_text(sw.to_toml())
    out = tmp_path / "out"
    cmd = _granstep("sweep", str(spec), "--out", str(out), "--jobs", "2")
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the kill takes the workers too
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            done = [
                p
                for p in out.glob("runs/*/run.json")
                if json.loads(p.read_text()).get("status") == "complete"
            ]
            if done:
                break
            assert proc.poll() is None, "the sweep ended before it could be killed"
            time.sleep(0.01)
        else:
            pytest.fail("no run completed within 60 s")
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    statuses = {
        p.parent.name: json.loads(p.read_text())["status"] for p in out.glob("*/*/run.json")
    }
    assert "complete" in statuses.values()
    assert len(statuses) < sw.n_runs or "running" in statuses.values(), statuses
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert_every_run_once(out, sw)
    # the resumed sweep gives the numbers of an uninterrupted one
    ref = tmp_path / "ref"
    run_sweep(sw, ref, jobs=2, progress=False, log=lambda _: None)
    a = load_catalog(out).drop(TIMING)
    b = load_catalog(ref).drop(TIMING)
    assert a.equals(b, null_equal=True)


def test_reproduce_report_names_every_figure(tmp_path: Path) -> None:
    from granstep.cli import main
    from granstep.report import CAPTIONS

    spec = tmp_path / "tiny.toml"
    spec.write_text(tiny_sweep(bonds=(0.0, 5.0, 10.0), until=0.05).to_toml())
    out = tmp_path / "out"
    assert main(["reproduce", "--sweep", str(spec), "--out", str(out), "--jobs", "2"]) == 0
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    shown = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(shown) >= 10, "the report shows too few figures"
    pngs = sorted(p.relative_to(out).as_posix() for p in (out / "figures").glob("*.png"))
    assert sorted(shown) == pngs  # every image exists, every figure file is shown
    for rel in shown:
        name = Path(rel).stem
        assert (out / "figures" / f"{name}.pdf").is_file()
        assert f"**{name}.** {CAPTIONS[name]}" in md
        assert f'<figure id="{name}"><img alt="{name}" src="data:image/png;base64,' in html
    assert html.count("<img ") == len(shown)
    assert 'src="figures/' not in html  # self-contained
    for text in ("seeds (2): 0, 1", "Bond numbers (3): 0, 5, 10", "B_c", "mu (constant"):
        assert text in md
    for text in (
        "t0/T",
        "(t80−tm)/T",
        "(t80−t0)/T",
        "alpha (°)",
        "alpha, median (°)",
        "alpha, line-like bands (°)",
        "| sweep (wall) |",
        "| figures |",
    ):
        assert text in md
    from granstep import _core

    version, built = _core.software()
    assert f"granstep {version}, commit `" in md and f"`{built}`" in md
    assert "[step.solver]" in md  # the full config
    # `granstep figures` on the sweep draws the report's figures bit for bit
    # (the same metrics order and the same step height for the model).
    again = tmp_path / "again"
    assert main(["figures", str(out), "--out", str(again)]) == 0
    drawn = sorted(p.name for p in again.glob("*.png"))
    assert drawn == [Path(p).name for p in pngs]
    for name in drawn:
        assert (again / name).read_bytes() == (out / "figures" / name).read_bytes(), name
    # A killed reproduction's temporary files beside the report and the
    # figures go at the next one (which resumes the finished sweep); other
    # files stay.
    fig = Path(pngs[0]).name
    stale = [out / ".report.md.k1ll3d00.tmp", out / ".report.html.k1ll3d00.tmp"]
    stale += [out / "figures" / f".{fig}.k1ll3d00.png.tmp"]
    mine = out / "figures" / f".{fig}.notes"
    for p in [*stale, mine]:
        p.write_text("half a file")
    assert main(["reproduce", "--sweep", str(spec), "--out", str(out), "--jobs", "2"]) == 0
    assert not any(p.exists() for p in stale)
    assert mine.exists() and (out / "report.md").is_file()


def test_a_run_line_says_when_its_band_is_not_line_like():
    from granstep.sweep import _finished_line

    res = {
        "kind": "collapse",
        "seed": 1,
        "bond": 5.0,
        "status": "complete",
        "wall_time_s": 1.4,
        "metrics": {"alpha_deg": 3.6, "band_line": False, "alpha_orthogonal_deg": 87.9},
    }
    assert _finished_line(res).endswith(
        "alpha = 3.6 deg (band not line-like: principal axis 87.9 deg)"
    )
    res["metrics"].update(line_at=90, alpha_line_deg=66.4)
    assert _finished_line(res).endswith(
        "alpha = 3.6 deg (band not line-like: principal axis 87.9 deg;"
        " failure line at t90: 66.4 deg)"
    )
    res["metrics"] = {"alpha_deg": 55.3, "band_line": True, "alpha_orthogonal_deg": 56.0}
    assert _finished_line(res).endswith("alpha = 55.3 deg")


# --- Session 18 mutation audit: what the tests above could not catch.


def tiniest_sweep(**changes: object) -> Sweep:
    """60 grains in a 6 d box, 0.01 s collapses: a whole sweep in about a second."""
    sw = Sweep(
        step=StepConfig.demo().replace(grains=60, width=0.03),
        seeds=(0,),
        bonds=(0.0, 5.0, 10.0),
        until=0.01,
        base="demo",
        name="tiniest",
    )
    return sw.replace(**changes) if changes else sw


def test_a_rerun_resumes_unfinished_runs_and_restarts_half_made_ones(tmp_path: Path) -> None:
    """Deterministic, unlike the SIGKILL test (whose kill may land between runs,
    leaving none unfinished): a run left "running" after its last checkpoint,
    one left "running" before its first, and a directory killed while being
    created (a frame part, no run.json). The catalog says what each is before
    the rerun; the rerun completes them to the numbers and frames of a sweep
    never stopped."""
    import shutil

    from granstep.compare import compare_sweeps
    from granstep.sweep import SweepState

    sw = tiniest_sweep()
    ref = tmp_path / "ref"
    run_sweep(sw, ref, jobs=1, progress=False, log=lambda _: None)
    out = tmp_path / "out"
    shutil.copytree(ref, out)
    for name in ("b0-s0", "b5-s0"):
        meta_path = out / "runs" / name / "run.json"
        meta = json.loads(meta_path.read_text())
        meta["status"] = "running"  # as SIGKILL leaves it
        if name == "b5-s0":
            # Killed before its first checkpoint, run.json counts nothing
            # written at one (a count with no checkpoint is a lost one).
            meta["steps_written"] = meta["frames_written"] = 0
        meta_path.write_text(json.dumps(meta))
    (out / "runs" / "b5-s0" / "checkpoint.bin").unlink()
    half = out / "runs" / "b10-s0"
    shutil.rmtree(half)
    (half / "frames").mkdir(parents=True)
    (half / "frames" / "part-00000.parquet").write_bytes(b"PAR1 half")
    before = SweepState.plan(sw, out.resolve()).catalog()
    assert dict(zip(before["name"], before["status"], strict=True)) == {
        "s0": "complete",
        "b0-s0": "running",
        "b5-s0": "running",
        "b10-s0": "pending",
    }
    lines: list[str] = []
    run_sweep(sw, out, jobs=1, progress=False, log=lines.append)
    assert sum("already complete" in x for x in lines) == 1, lines  # the deposit only
    assert_every_run_once(out, sw)
    same = compare_sweeps(ref, out, frames=True)
    assert same.identical and same.frames_compared == 4, same.text()


def test_every_part_of_a_sweeps_identity_is_checked(tmp_path: Path) -> None:
    """No kernel run: only jobs, name and the speed-only solver settings may
    differ from the sweep a directory holds; the solver's thread count is not
    one of them (another thread count is not bit-identical, docs/sweeps.md)."""
    from granstep.sweep import claim_dir

    sw = tiniest_sweep()
    claim_dir(sw, tmp_path)
    claim_dir(sw.replace(jobs=3, name="again"), tmp_path)
    step = sw.step
    for changes, field in (
        ({"seeds": (0, 1)}, "seeds"),
        ({"bonds": (0.0, 5.0, 20.0)}, "bonds"),
        ({"until": 0.02}, "until"),
        ({"until_T": 0.5}, "until_T"),
        ({"r_th": 0.3}, "r_th"),
        ({"band": 0.2}, "band"),
        ({"step": step.replace(grains=61)}, "step.grains"),
        ({"step": step.replace(solver={"threads": 2})}, "step.solver.threads"),
    ):
        with pytest.raises(SweepMismatchError, match=f"differs in .*{field}"):
            claim_dir(sw.replace(**changes), tmp_path)
    assert Sweep.from_toml(tmp_path / "sweep.toml") == sw


def test_one_driver_per_sweep_directory(tmp_path: Path) -> None:
    from granstep.sweep import exclusive

    with exclusive(tmp_path):
        with pytest.raises(SweepMismatchError, match="another granstep sweep is running"):
            with exclusive(tmp_path):
                pass
    with exclusive(tmp_path):  # released
        pass


def test_run_names_keep_bond_numbers_apart() -> None:
    """b{bond}-s{seed} as docs/sweeps.md shows it; two Bond numbers never share
    a directory ({bond:g} alone gave 0.1234567 and 0.1234568 both b0.123457)."""
    from granstep.sweep import run_name

    assert run_name(2.5, 3) == "b2.5-s3" and run_name(30.0, 3) == "b30-s3"
    assert run_name(0.0, 0) == "b0-s0" and run_name(None, 3) == "s3"
    bonds = (0.1234567, 0.1234568, 1234567.0, 1234568.0, 2.0, 2.5, 1e-7, 1.5e-7)
    assert len({run_name(b, 0) for b in bonds}) == len(bonds)
    assert len({run_name(5.0, s) for s in range(12)}) == 12


def _fake_sweep(root: Path, rows: list[dict], x_last: float = 0.0) -> Path:
    """A sweep directory without a kernel: a catalog, and for each run two
    frame parts, the second with grain 1 at ``x_last``."""
    root.mkdir(parents=True)
    for r in rows:
        r.setdefault("kind", "collapse")
        r.setdefault("status", "complete")
        r.setdefault("tm_T", 1.0)
        r["path"] = f"runs/{r['name']}"
        frames = root / r["path"] / "frames"
        frames.mkdir(parents=True)
        for i in range(2):
            x = [0.0, x_last if i == 1 else 0.0]
            pl.DataFrame({"frame": [i, i], "id": [0, 1], "x": x}).write_parquet(
                frames / f"part-{i:05d}.parquet"
            )
    pl.DataFrame(rows, schema_overrides={"tm_T": pl.Float64}).write_parquet(
        root / "catalog.parquet"
    )
    return root


def test_compare_catches_each_kind_of_difference(tmp_path: Path) -> None:
    """No kernel: a status, a null against a value (with and without a
    tolerance), a run present only in B, and a frame past the first part."""
    from granstep.compare import compare_sweeps

    def two() -> list[dict]:
        return [{"name": "b0-s0"}, {"name": "b5-s0"}]

    a = _fake_sweep(tmp_path / "a", two())
    same = compare_sweeps(a, _fake_sweep(tmp_path / "same", two()), frames=True)
    assert same.identical and same.runs == 2 and same.frames_compared == 2, same.text()

    rows = two()
    rows[1]["status"] = "interrupted"
    res = compare_sweeps(a, _fake_sweep(tmp_path / "status", rows))
    assert res.columns == {"status": ["b5-s0"]}, res.text()

    rows = two()
    rows[0]["tm_T"] = None
    for tol in ({}, {"rtol": 1.0, "atol": 1.0}):
        res = compare_sweeps(a, _fake_sweep(tmp_path / f"null{len(tol)}", rows), **tol)
        assert res.columns == {"tm_T": ["b0-s0"]}, res.text()

    b = _fake_sweep(tmp_path / "more", [*two(), {"name": "b10-s0"}])
    res = compare_sweeps(a, b, frames=True)
    assert not res.identical and res.only_in_b == ["b10-s0"] and res.only_in_a == []
    assert "DIFFERENT" in res.text()
    cli = [sys.executable, "-m", "granstep.cli", "compare", str(a), str(b)]
    assert subprocess.run(cli, capture_output=True, text=True).returncode == 1

    res = compare_sweeps(a, _fake_sweep(tmp_path / "moved", two(), x_last=1e-9), frames=True)
    assert res.frames_differ == ["b0-s0", "b5-s0"] and res.columns == {}, res.text()
    assert res.max_abs_diff["frames.x"] == pytest.approx(1e-9)

    # A run deleted from disk: the catalogs alone still match, with a note;
    # with --frames its frames cannot be compared, so not the same (both
    # sides without frames compared "identical" before).
    import shutil

    gone = _fake_sweep(tmp_path / "gone", two())
    shutil.rmtree(gone / "runs" / "b5-s0")
    res = compare_sweeps(a, gone)
    assert res.identical and res.runs_not_on_disk == ["B: b5-s0"], res.text()
    assert "note: 1 runs of the catalogs are not on disk ['B: b5-s0']" in res.text()
    res = compare_sweeps(gone, gone, frames=True)
    assert not res.identical and res.frames_missing == ["A: b5-s0", "B: b5-s0"], res.text()
    assert res.frames_compared == 1 and "DIFFERENT" in res.text()

    # A column only one catalog has (another release added it) is listed, not
    # compared: the shared columns decide.
    rows = [{**r, "band_line": True} for r in two()]
    res = compare_sweeps(a, _fake_sweep(tmp_path / "newer", rows))
    assert res.identical and res.columns_only_in_b == ["band_line"], res.text()
    assert res.columns_only_in_a == []
    assert "not compared, catalog columns only in A: []; only in B: ['band_line']" in res.text()


def test_a_run_whose_checkpoint_is_damaged_says_how_to_start_it_again(tmp_path: Path) -> None:
    """The sweep does not delete a damaged checkpoint (the user may want it):
    the run's error names the file and the directory to delete; once deleted,
    the next rerun makes the run again."""
    import shutil

    out = tmp_path / "s"
    sw = tiniest_sweep(bonds=(0.0,))
    run_sweep(sw, out, jobs=1, progress=False, log=lambda _: None)
    run = out / "runs" / "b0-s0"
    meta = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**meta, "status": "interrupted"}))
    (run / "checkpoint.bin").write_bytes(b"junk")
    cat = run_sweep(sw, out, jobs=1, progress=False, log=lambda _: None)
    row = cat.filter(pl.col("name") == "b0-s0").row(0, named=True)
    assert row["status"] == "interrupted"
    assert "checkpoint.bin" in row["error"]
    assert row["error"].endswith(f"(delete {run} to start the run again)")
    assert (run / "checkpoint.bin").read_bytes() == b"junk"
    shutil.rmtree(run)
    cat = run_sweep(sw, out, jobs=1, progress=False, log=lambda _: None)
    assert cat.filter(pl.col("name") == "b0-s0")["status"].to_list() == ["complete"]


@pytest.mark.parametrize(
    "damage",
    [
        lambda meta: b"garbage{",
        lambda meta: b"\xff\xfe",  # not even text
        lambda meta: json.dumps({**meta, "status": 3}).encode(),  # one value of a wrong type
    ],
    ids=["garbage", "not-text", "wrong-type"],
)
def test_a_run_whose_run_json_is_damaged_is_kept_and_reported(tmp_path: Path, damage) -> None:
    """A damaged run.json is not "no run.json": the rerun deleted the whole
    directory (and a user's file in it) and made the run again. The directory
    is kept as it is; the catalog's error names run.json and the directory to
    delete to start the run again."""
    out = tmp_path / "s"
    sw = tiniest_sweep(bonds=(0.0,))
    run_sweep(sw, out, jobs=1, progress=False, log=lambda _: None)
    run = out / "runs" / "b0-s0"
    meta = json.loads((run / "run.json").read_text())
    damaged = damage(meta)
    (run / "run.json").write_bytes(damaged)
    (run / "notes.txt").write_text("mine")
    before = sorted(p.name for p in run.iterdir())
    lines: list[str] = []
    cat = run_sweep(sw, out, jobs=1, progress=False, log=lines.append)
    assert sorted(p.name for p in run.iterdir()) == before
    assert (run / "run.json").read_bytes() == damaged
    assert (run / "notes.txt").read_text() == "mine"
    row = cat.filter(pl.col("name") == "b0-s0").row(0, named=True)
    assert row["status"] == "failed"
    assert f"{run / 'run.json'}: " in row["error"]
    assert row["error"].endswith(f"(delete {run} to start the run again)")
    assert any("run.json" in x and "delete" in x for x in lines), lines
