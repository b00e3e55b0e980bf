"""The Scene API against closed-form answers (the kernel's analytic cases of
crates/cdsolver/tests/analytic_cases.rs, through Python), plus the contract of
the bridge: array shapes and copies, exact save/load, contacts as a polars
DataFrame, the GIL released while stepping, Ctrl-C between steps."""

from __future__ import annotations

import _thread
import math
import signal
import threading
import time

import numpy as np
import polars as pl
import pytest

from granstep import Scene

R = 0.0025
G = 9.81


def mass(r: float = R) -> float:
    return 0.1 * math.pi * r * r


def precise(**kw: object) -> Scene:
    """A scene solved to a tight tolerance, as in the kernel's analytic tests."""
    return Scene(tolerance=1e-10, max_iterations=2000, **kw)


def disk_on_floor(**kw: object) -> tuple[Scene, int]:
    """A disk resting a nanometre into a floor wall at y = 0."""
    s = precise(**kw)
    s.add_wall(point=(0.0, 0.0), normal=(0.0, 1.0))
    return s, s.add_disk(0.0, R - 1e-9, R)


def test_disk_resting_on_the_floor_carries_its_weight() -> None:
    s, i = disk_on_floor()
    s.step(50)
    c = s.contacts()
    assert c.height == 1
    assert c["wall"][0] and c["i"][0] == i and c["j"][0] == 0
    expected = mass() * G
    assert c["fn"][0] == pytest.approx(expected, rel=1e-9)
    assert abs(c["ft"][0]) < 1e-12 * expected
    assert abs(s.velocities[i, 1]) < 1e-12
    assert s.last_step is not None and s.last_step["contacts"] == 1


def test_disk_in_a_frictionless_groove_carries_half_its_weight_over_cos_beta() -> None:
    s = precise(friction=0.0)
    big, a = 0.004, 0.003
    s.add_disk(-a, 0.0, big, fixed=True)
    s.add_disk(a, 0.0, big, fixed=True)
    reach = big + R - 1e-9
    y0 = math.sqrt(reach * reach - a * a)
    s.add_disk(0.0, y0, R)
    s.step(50)
    expected = mass() * G / (2.0 * (y0 / reach))
    c = s.contacts()
    assert c.height == 2
    assert not c["wall"].any()
    np.testing.assert_allclose(c["fn"].to_numpy(), expected, rtol=1e-8)


def incline(angle: float, friction: float, steps: int = 200) -> tuple[float, float, float]:
    """(acceleration, omega, vx) of a disk on a floor with gravity tilted by `angle`."""
    s, i = disk_on_floor(gravity=(G * math.sin(angle), -G * math.cos(angle)), friction=friction)
    s.step(steps)
    vx = s.velocities[i, 0]
    return vx / s.time, s.angular_velocities[i], vx


def test_disk_on_incline_rolls_without_slip_below_three_mu() -> None:
    angle = math.atan(0.3)  # tan a = 0.3 < 3 mu = 0.6
    acc, omega, vx = incline(angle, 0.2)
    assert acc == pytest.approx(2.0 / 3.0 * G * math.sin(angle), rel=0.01)
    assert abs(vx + omega * R) < 1e-9 * abs(vx)


def test_disk_on_incline_slips_above_three_mu() -> None:
    mu, angle = 0.2, math.atan(1.0)  # tan a = 1 > 3 mu
    acc, omega, vx = incline(angle, mu)
    assert acc == pytest.approx(G * (math.sin(angle) - mu * math.cos(angle)), rel=0.01)
    assert abs(vx + omega * R) > 0.1 * abs(vx)


def hanging_drop(bond: float, cohesion: str = "bond", steps: int = 500) -> float:
    """Drop of a disk hanging under a ceiling at y = 0, a nanometre into contact."""
    s = precise(bond=bond, cohesion=cohesion)
    s.add_wall(point=(0.0, 0.0), normal=(0.0, -1.0))
    i = s.add_disk(0.0, -(R - 1e-9), R)
    y0 = s.positions[i, 1]
    s.step(steps)
    return y0 - s.positions[i, 1]


@pytest.mark.parametrize("cohesion", ["bond", "range", "irreversible"])
def test_cohesive_disk_under_a_ceiling_holds_above_half_a_bond(cohesion: str) -> None:
    assert hanging_drop(0.55, cohesion) < 1e-8
    # Free of the ceiling it falls about g t^2 / 2 = 0.049 m in 0.1 s.
    assert hanging_drop(0.45, cohesion) > 0.04


def test_bond_setter_switches_cohesion_on_for_the_next_steps() -> None:
    s = precise()
    s.add_wall(point=(0.0, 0.0), normal=(0.0, -1.0))
    i = s.add_disk(0.0, -(R - 1e-9), R)
    s.bond = 0.55
    assert s.bond == 0.55 and s.params["bond"] == 0.55
    s.step(500)
    assert abs(s.positions[i, 1] + (R - 1e-9)) < 1e-8


def head_on(restitution: float) -> tuple[float, float]:
    s = precise(gravity=(0.0, 0.0), restitution=restitution)
    a = s.add_disk(-R - 1e-5, 0.0, R)
    b = s.add_disk(R + 1e-5, 0.0, R)
    s.set_velocity(a, 0.1, 0.0)
    s.set_velocity(b, -0.1, 0.0, omega=0.0)
    s.step(20)
    v = s.velocities
    return v[a, 0], v[b, 0]


def test_perfectly_inelastic_collision_stops_two_equal_disks() -> None:
    va, vb = head_on(0.0)
    assert abs(va) < 1e-12 and abs(vb) < 1e-12


def test_elastic_collision_exchanges_velocities() -> None:
    va, vb = head_on(1.0)
    assert abs(va + 0.1) < 1e-12 and abs(vb - 0.1) < 1e-12
    assert abs(va + vb) < 1e-15


def pile(n: int = 40, **kw: object) -> Scene:
    """`n` disks of mixed sizes in a box of three walls, at rest, not touching."""
    s = Scene(**kw)
    s.add_wall(point=(0.0, 0.0), normal=(0.0, 1.0))
    s.add_wall(point=(0.0, 0.0), normal=(1.0, 0.0))
    s.add_wall(point=(0.05, 0.0), normal=(-1.0, 0.0))
    rng = np.random.default_rng(1)
    cols = 8
    for k in range(n):
        r = R * rng.uniform(0.8, 1.0)
        s.add_disk(0.003 + 0.006 * (k % cols), 0.003 + 0.006 * (k // cols), r)
    return s


def test_arrays_have_the_right_shapes_and_dtypes_and_are_copies() -> None:
    s = pile(12)
    s.add_disk(0.1, 0.1, R, fixed=True)
    s.step(5)
    n = len(s)
    assert n == 13 and s.n_walls == 3
    for name in ("positions", "velocities"):
        a = getattr(s, name)
        assert a.shape == (n, 2) and a.dtype == np.float64
    for name in ("angles", "angular_velocities", "radii", "masses"):
        a = getattr(s, name)
        assert a.shape == (n,) and a.dtype == np.float64
    assert s.fixed.dtype == np.bool_ and s.fixed.tolist() == [False] * 12 + [True]
    np.testing.assert_allclose(s.masses, 0.1 * np.pi * s.radii**2, rtol=1e-15)
    before = s.positions.copy()
    for name in ("positions", "velocities", "angles", "radii", "masses", "fixed"):
        a = getattr(s, name)
        a[...] = 0
    assert np.array_equal(s.positions, before)
    assert s.radii.min() > 0 and s.fixed[-1]


def test_empty_scene_gives_empty_arrays_and_contacts() -> None:
    s = Scene()
    assert s.positions.shape == (0, 2) and s.radii.shape == (0,)
    assert s.last_step is None
    c = s.contacts()
    assert c.height == 0
    assert c.schema["i"] == pl.Int64 and c.schema["fn"] == pl.Float64
    s.step(3)
    assert s.time == pytest.approx(3 * 2e-4)


def test_contacts_is_a_polars_frame_with_the_named_columns() -> None:
    s = pile(40, bond=5.0)
    s.step(400)
    c = s.contacts()
    assert isinstance(c, pl.DataFrame)
    for col in ("i", "j", "wall", "fn", "ft", "gap", "nx", "ny", "bonded"):
        assert col in c.columns
    assert c.schema["wall"] == pl.Boolean and c.schema["bonded"] == pl.Boolean
    assert c.height == s.last_step["contacts"] > 0
    # Wall contacts name an existing wall, disk contacts two disks i < j.
    walls = c.filter(pl.col("wall"))
    disks = c.filter(~pl.col("wall"))
    assert walls.height > 0 and disks.height > 0
    assert walls["j"].max() < s.n_walls
    assert (disks["i"] < disks["j"]).all() and disks["j"].max() < len(s)
    assert np.allclose(np.hypot(c["nx"].to_numpy(), c["ny"].to_numpy()), 1.0)


def test_last_step_reports_the_solver() -> None:
    s = pile(20)
    s.step(10)
    r = s.last_step
    assert r is not None
    for key in (
        "contacts",
        "iterations",
        "residual",
        "max_overlap",
        "converged",
        "max_overlap_d",
        "kinetic_energy",
        "detect_seconds",
        "solve_seconds",
        "cohesive",
        "bonds_broken",
    ):
        assert key in r
    assert r["step"] == 10 == s.step_index
    assert r["time"] == s.time


def test_params_round_trip_through_the_constructor() -> None:
    s = Scene(
        0.001,
        (0.1, -9.0),
        0.3,
        cohesion="range",
        cohesion_range=1e-7,
        seed=7,
        sweep_order="forward_backward",
        broad_phase="grid",
        warm_start=False,
    )
    p = s.params
    assert p["dt"] == 0.001 and p["gravity"] == (0.1, -9.0) and p["friction"] == 0.3
    assert p["cohesion"] == "range" and p["sweep_order"] == "forward_backward"
    assert p["tolerance"] == 1e-4 and p["max_iterations"] == 1000
    assert Scene(**p).params == p
    s.set_params(friction=0.5, cone="unshifted", sweep_order="banded")
    assert s.params["friction"] == 0.5 and s.params["cone"] == "unshifted"
    assert s.params["sweep_order"] == "banded"
    assert "Scene" in repr(s)


def test_removed_wall_stops_holding_the_disk() -> None:
    s, i = disk_on_floor()
    s.step(10)
    s.remove_wall(0)
    assert s.n_walls == 1 and not s.walls_active[0]
    s.step(100)
    # Free fall: g t^2 / 2 = 1.96 mm in 0.02 s.
    assert R - s.positions[i, 1] == pytest.approx(0.5 * G * 0.02**2, rel=0.02)


@pytest.mark.parametrize("sweep_order", ["interleaved", "random"])
def test_save_and_load_continue_bit_for_bit(tmp_path, sweep_order: str) -> None:
    def make() -> Scene:
        return pile(40, bond=3.0, sweep_order=sweep_order, seed=3)

    straight = make()
    straight.step(300)
    interrupted = make()
    interrupted.step(120)
    path = tmp_path / "scene.ckpt"
    interrupted.save(path)
    restored = Scene.load(str(path))
    assert type(restored) is Scene
    assert restored.time == interrupted.time and restored.step_index == 120
    assert restored.params == interrupted.params
    assert restored.contacts().equals(interrupted.contacts())
    restored.step(180)
    for name in ("positions", "velocities", "angles", "angular_velocities"):
        assert np.array_equal(getattr(restored, name), getattr(straight, name)), name
    assert restored.contacts().equals(straight.contacts())
    # A copy continues exactly as well.
    twin = straight.copy()
    straight.step(20)
    twin.step(20)
    assert np.array_equal(twin.positions, straight.positions)


def test_step_releases_the_gil() -> None:
    s = pile(300)  # a few hundred disks: each step takes a while
    ticks = 0
    stop = threading.Event()

    def count() -> None:
        nonlocal ticks
        while not stop.is_set():
            ticks += 1
            time.sleep(0.0005)

    t = threading.Thread(target=count)
    t.start()
    try:
        time.sleep(0.01)
        before = ticks
        start = time.perf_counter()
        s.step(2000)
        elapsed = time.perf_counter() - start
        during = ticks - before
    finally:
        stop.set()
        t.join()
    # Holding the GIL for the whole call would allow no tick at all; the
    # bound is far below what a free thread manages in `elapsed`.
    assert elapsed > 0.05, "the run is too short to tell"
    assert during >= 50, f"{during} ticks in {elapsed:.2f} s of stepping"


def test_ctrl_c_interrupts_a_long_step() -> None:
    # A process started in the background by a non-interactive shell inherits
    # SIGINT ignored, and then Python installs no KeyboardInterrupt handler and
    # interrupt_main does nothing: install Python's own handler for this test.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _ctrl_c_interrupts_a_long_step()
    finally:
        signal.signal(signal.SIGINT, previous)


def _ctrl_c_interrupts_a_long_step() -> None:
    s = pile(20)
    s.step(400)  # past the fall and the first impacts: the steps are now the cheap ones
    start = time.perf_counter()
    s.step(400)
    per_step = (time.perf_counter() - start) / 400
    # About 20 s of stepping if nothing stops it, so an interrupt that comes
    # 0.1 s in cannot miss the call even if later steps get cheaper still.
    n = int(20.0 / per_step) + 1000
    timer = threading.Timer(0.1, _thread.interrupt_main)
    done_before = s.step_index
    start = time.perf_counter()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            s.step(n)
    finally:
        timer.cancel()
    # Interrupted between two steps, well before the end of the call.
    assert s.step_index - done_before < n
    assert time.perf_counter() - start < 3.0
    s.step(1)  # still usable


_CAPPED = """
import sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_scene import pile
s = pile(40, bond=3.0, threads=2, seed=3)
s.step(150)
np.save({out!r}, np.concatenate([s.positions.ravel(), s.velocities.ravel()]))
"""


def test_a_thread_cap_from_the_environment_keeps_the_bits(tmp_path) -> None:
    """GRANSTEP_MAX_THREADS caps the threads; the `threads` parameter still sets
    the bands, so a 2-thread run capped at one thread gives the same bits; a
    bad cap is an error naming the variable."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    tests = str(Path(__file__).parent)

    def run(cap: str | None) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if k != "GRANSTEP_MAX_THREADS"}
        if cap is not None:
            env["GRANSTEP_MAX_THREADS"] = cap
        out = str(tmp_path / f"state-{cap}.npy")
        code = _CAPPED.format(tests=tests, out=out)
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)

    free, capped = run(None), run("1")
    assert free.returncode == 0 and capped.returncode == 0, free.stderr + capped.stderr
    a = np.load(tmp_path / "state-None.npy")
    b = np.load(tmp_path / "state-1.npy")
    assert a.tobytes() == b.tobytes()
    bad = run("two")
    assert bad.returncode != 0
    assert "GRANSTEP_MAX_THREADS" in bad.stderr and '"two"' in bad.stderr, bad.stderr
