"""Bad input at the Scene API: every invalid parameter or call raises ValueError
(a wrong value) or TypeError (a wrong type) whose message names the argument,
and none crashes the interpreter or leaves the scene unusable."""

from __future__ import annotations

import math
import string

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from granstep import Scene

FEW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf, np.float64("nan")])
NOT_A_NUMBER = st.one_of(
    st.text(max_size=5),
    st.binary(max_size=3),
    st.lists(st.floats(allow_nan=False), min_size=1, max_size=3),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.just(object()),
    st.just(1j),
)
HUGE_INT = st.integers(min_value=2**70, max_value=2**200) | st.integers(max_value=-(2**70))

KNOWN = set(Scene().params)


def raises_naming(name: str, call, *, kind=(ValueError, TypeError)) -> BaseException:
    """Runs `call`, which must raise `kind` with `name` in the message."""
    with pytest.raises(kind) as info:
        call()
    assert name in str(info.value), f"{name!r} not named in: {info.value}"
    return info.value


def below(x: float) -> st.SearchStrategy[float]:
    return st.floats(max_value=x, exclude_max=True, allow_nan=False, allow_infinity=False)


def above(x: float) -> st.SearchStrategy[float]:
    return st.floats(min_value=x, exclude_min=True, allow_nan=False, allow_infinity=False)


# (keyword, strategy of invalid values)
INVALID_VALUES = [
    ("dt", below(0.0) | st.just(0.0) | NON_FINITE),
    ("friction", below(0.0) | NON_FINITE),
    ("restitution", below(0.0) | above(1.0) | NON_FINITE),
    ("theta", below(0.0) | st.just(0.0) | above(1.0) | NON_FINITE),
    ("bond", below(0.0) | NON_FINITE),
    ("density", below(0.0) | st.just(0.0) | NON_FINITE),
    ("tolerance", below(0.0) | st.just(0.0) | NON_FINITE),
    ("relaxation", below(0.0) | st.just(0.0) | st.floats(min_value=2.0, allow_infinity=False)),
    ("keep_distance", below(0.0) | NON_FINITE),
    ("alert_distance", below(0.0) | st.just(0.0) | NON_FINITE),
    ("verlet_margin", below(0.0) | NON_FINITE),
    ("max_initial_overlap", below(0.0) | NON_FINITE),
    ("cohesion_range", NON_FINITE),
    ("max_iterations", st.integers(max_value=0) | st.integers(min_value=2**32) | HUGE_INT),
    ("check_interval", st.integers(max_value=0) | HUGE_INT),
    ("anderson_depth", st.integers(max_value=-1) | st.integers(min_value=9) | HUGE_INT),
    ("anderson_interval", st.integers(max_value=0) | HUGE_INT),
    ("energy_interval", st.integers(max_value=-1) | st.just(1) | HUGE_INT),
    ("seed", st.integers(max_value=-1) | st.integers(min_value=2**64)),
    ("gravity", st.tuples(NON_FINITE, st.floats()) | st.lists(st.floats(), max_size=1)),
    ("cohesion", st.text(max_size=8).filter(lambda s: s not in ("bond", "range", "irreversible"))),
    ("cone", st.text(max_size=8).filter(lambda s: s not in ("shifted", "unshifted"))),
    ("sweep_order", st.sampled_from(["Natural", "random ", "", "forward-backward"])),
    ("broad_phase", st.sampled_from(["BVH", "kd", ""])),
]


@FEW
@given(data=st.data())
def test_invalid_parameter_values_are_refused_naming_the_field(data: st.DataObject) -> None:
    name, strategy = data.draw(st.sampled_from(INVALID_VALUES))
    value = data.draw(strategy)
    err = raises_naming(name, lambda: Scene(**{name: value}))
    assert isinstance(err, ValueError | TypeError)


REAL_FIELDS = [
    "dt", "friction", "restitution", "bond", "density", "theta", "tolerance",
    "keep_distance", "cohesion_range", "alert_distance", "verlet_margin", "relaxation",
    "max_initial_overlap",
]  # fmt: skip


@FEW
@given(name=st.sampled_from(REAL_FIELDS), value=NOT_A_NUMBER | st.none())
def test_wrong_types_for_numbers_are_type_errors_naming_the_field(name: str, value) -> None:
    raises_naming(name, lambda: Scene(**{name: value}), kind=TypeError)


@FEW
@given(
    name=st.sampled_from(
        [
            "max_iterations",
            "check_interval",
            "seed",
            "anderson_depth",
            "anderson_interval",
            "energy_interval",
        ]  # fmt: skip
    ),
    value=st.floats() | st.text(max_size=3) | st.booleans() | st.none(),
)
def test_wrong_types_for_integers_are_type_errors_naming_the_field(name: str, value) -> None:
    raises_naming(name, lambda: Scene(**{name: value}), kind=TypeError)


@FEW
@given(
    name=st.sampled_from(["cohesion", "cone", "sweep_order", "broad_phase", "warm_start"]),
    value=st.integers() | st.floats() | st.none() | st.lists(st.text(max_size=2), max_size=2),
)
def test_wrong_types_for_switches_are_type_errors_naming_the_field(name: str, value) -> None:
    raises_naming(name, lambda: Scene(**{name: value}), kind=TypeError)


@FEW
@given(
    name=st.from_regex(r"[a-z_][a-z0-9_]{0,14}", fullmatch=True).filter(lambda s: s not in KNOWN)
)
def test_unknown_keywords_are_type_errors_naming_them(name: str) -> None:
    raises_naming(repr(name), lambda: Scene(**{name: 1.0}), kind=TypeError)


def test_argument_count_and_repeats_are_type_errors() -> None:
    raises_naming("positional", lambda: Scene(*([0.1] * 10)), kind=TypeError)
    raises_naming("'dt'", lambda: Scene(2e-4, dt=2e-4), kind=TypeError)
    # Keyword-only extras may not be given by position (the tenth would be `cohesion`).
    ten = (2e-4, (0, -9.81), 0.2, 0, 0, 0.1, 0.5, 1e-4, 100, "bond")
    raises_naming("positional", lambda: Scene(*ten), kind=TypeError)


def scene_with_disks(n: int = 3) -> Scene:
    s = Scene()
    s.add_wall(point=(0.0, 0.0), normal=(0.0, 1.0))
    for k in range(n):
        s.add_disk(0.01 * k, 0.0025, 0.0025)
    return s


@FEW
@given(
    which=st.sampled_from(["x", "y", "radius"]),
    value=NON_FINITE | NOT_A_NUMBER,
)
def test_add_disk_refuses_non_finite_or_non_numeric_arguments(which: str, value) -> None:
    s = scene_with_disks()
    args = {"x": 0.5, "y": 0.5, "radius": 0.001, which: value}
    raises_naming(which, lambda: s.add_disk(**args))
    assert len(s) == 3


@FEW
@given(radius=below(0.0) | st.just(0.0) | st.just(-0))
def test_add_disk_refuses_non_positive_radii(radius: float) -> None:
    s = scene_with_disks()
    raises_naming("radius", lambda: s.add_disk(0.5, 0.5, radius), kind=ValueError)
    raises_naming("fixed", lambda: s.add_disk(0.5, 0.5, 0.001, fixed=1), kind=TypeError)
    raises_naming("fixed", lambda: s.add_disk(0.5, 0.5, 0.001, fixed="yes"), kind=TypeError)
    assert len(s) == 3


@FEW
@given(
    which=st.sampled_from(["point", "normal"]),
    value=st.one_of(
        st.tuples(NON_FINITE, st.floats(-1, 1)),
        st.tuples(st.floats(-1, 1), NON_FINITE),
        st.lists(st.floats(-1, 1), max_size=1) | st.lists(st.floats(-1, 1), min_size=3, max_size=4),
        st.text(max_size=3),
        st.just(1.0),
        st.tuples(st.text(min_size=1, max_size=2), st.floats(-1, 1)),
    ),
)
def test_add_wall_refuses_bad_points_and_normals(which: str, value) -> None:
    s = Scene()
    args = {"point": (0.0, 0.0), "normal": (0.0, 1.0), which: value}
    raises_naming(which, lambda: s.add_wall(**args))
    assert s.n_walls == 0


@FEW
@given(n=st.floats(-1e-13, 1e-13, allow_subnormal=True) | st.just(0.0))
def test_zero_wall_normals_are_refused(n: float) -> None:
    s = Scene()
    raises_naming("normal", lambda: s.add_wall(point=(0.0, 0.0), normal=(n, 0.0)), kind=ValueError)
    raises_naming("normal", lambda: s.add_wall((0.0, 0.0), np.zeros(2)), kind=ValueError)


@FEW
@given(i=st.integers(max_value=-1) | st.integers(min_value=3) | HUGE_INT | st.just(np.int64(-2)))
def test_bad_disk_indices_are_value_errors(i: int) -> None:
    s = scene_with_disks()
    name = "`i`" if i < 0 or i > 2**64 else "disk"
    raises_naming(name, lambda: s.set_velocity(i, 0.0, 0.0), kind=ValueError)
    raises_naming(name, lambda: s.set_position(i, 0.0, 0.0), kind=ValueError)


@FEW
@given(i=st.floats() | st.text(max_size=3) | st.booleans() | st.none())
def test_non_integer_indices_are_type_errors(i) -> None:
    s = scene_with_disks()
    raises_naming("`i`", lambda: s.set_velocity(i, 0.0, 0.0), kind=TypeError)
    raises_naming("`w`", lambda: s.remove_wall(i), kind=TypeError)


@FEW
@given(which=st.sampled_from(["vx", "vy", "omega"]), value=NON_FINITE | NOT_A_NUMBER)
def test_set_velocity_refuses_bad_velocities(which: str, value) -> None:
    s = scene_with_disks()
    args = {"vx": 0.0, "vy": 0.0, "omega": 0.0, which: value}
    raises_naming(which, lambda: s.set_velocity(0, **args))


def test_fixed_disks_cannot_be_given_a_velocity() -> None:
    s = Scene()
    i = s.add_disk(0.0, 0.0, 0.001, fixed=True)
    raises_naming("velocity", lambda: s.set_velocity(i, 1.0, 0.0), kind=ValueError)


@FEW
@given(w=st.integers(min_value=-5, max_value=5))
def test_removed_walls_cannot_be_removed_again(w: int) -> None:
    s = Scene()
    s.add_wall(point=(0.0, 0.0), normal=(0.0, 1.0))
    s.add_wall(point=(0.0, 0.0), normal=(1.0, 0.0))
    if w in (0, 1):
        s.remove_wall(w)
    raises_naming("wall" if w >= 0 else "`w`", lambda: s.remove_wall(w), kind=ValueError)
    assert s.n_walls == 2


@FEW
@given(n=st.integers(max_value=-1) | HUGE_INT)
def test_negative_step_counts_are_value_errors(n: int) -> None:
    s = scene_with_disks()
    raises_naming("`n`", lambda: s.step(n), kind=ValueError)
    assert s.step_index == 0


@FEW
@given(n=st.floats() | st.text(max_size=3) | st.booleans())
def test_non_integer_step_counts_are_type_errors(n) -> None:
    s = scene_with_disks()
    raises_naming("`n`", lambda: s.step(n), kind=TypeError)
    s.step(0)
    s.step(np.int64(2))
    assert s.step_index == 2


@FEW
@given(value=below(0.0) | NON_FINITE | NOT_A_NUMBER)
def test_bond_setter_refuses_bad_values(value) -> None:
    s = scene_with_disks()
    raises_naming("bond", lambda: setattr(s, "bond", value))
    assert s.bond == 0.0
    raises_naming("time", lambda: setattr(s, "time", math.nan), kind=ValueError)


@FEW
@given(name=st.sampled_from(["friction", "theta", "dt", "restitution"]), value=NON_FINITE)
def test_set_params_refuses_bad_values_and_keeps_the_old_ones(name: str, value: float) -> None:
    s = scene_with_disks()
    before = s.params
    raises_naming(name, lambda: s.set_params(**{name: value}), kind=ValueError)
    raises_naming("'nope'", lambda: s.set_params(nope=1), kind=TypeError)
    assert s.params == before


@FEW
@given(
    dx=st.floats(-0.0049, 0.0049),
    dy=st.floats(-0.0049, 0.0049),
)
def test_overlapping_disks_are_refused_at_the_first_step(dx: float, dy: float) -> None:
    # Two disks of radius 2.5 mm whose centres are closer than 4.9*sqrt(2) mm
    # may still not overlap: keep the overlapping draws only.
    if math.hypot(dx, dy) > 0.0049:
        dx, dy = dx / 2, dy / 2
    s = Scene(gravity=(0.0, 0.0))
    s.add_disk(0.0, 0.0, 0.0025)
    s.add_disk(dx, dy, 0.0025)
    raises_naming("max_initial_overlap", s.step, kind=ValueError)
    assert s.step_index == 0
    s.set_position(1, 0.01, 0.0)  # fixed by the user, the scene runs again
    s.step(2)


def test_disk_through_a_wall_is_refused_at_the_first_step() -> None:
    s = Scene()
    s.add_wall(point=(0.0, 0.0), normal=(0.0, 1.0))
    s.add_disk(0.0, 0.001, 0.0025)
    raises_naming("max_initial_overlap", lambda: s.step(5), kind=ValueError)


def test_wrong_path_types_are_type_errors() -> None:
    s = Scene()
    raises_naming("path", lambda: s.save(3), kind=TypeError)
    raises_naming("path", lambda: Scene.load(None), kind=TypeError)


@pytest.fixture(scope="module")
def checkpoint_bytes(tmp_path_factory) -> bytes:
    s = scene_with_disks(5)
    s.bond = 2.0
    s.step(20)
    path = tmp_path_factory.mktemp("ckpt") / "good.ckpt"
    s.save(path)
    return path.read_bytes()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_corrupted_or_truncated_checkpoints_are_refused(
    checkpoint_bytes: bytes, tmp_path_factory, data: st.DataObject
) -> None:
    good = checkpoint_bytes
    how = data.draw(st.sampled_from(["truncate", "flip", "append", "garbage"]))
    if how == "truncate":
        bad = good[: data.draw(st.integers(0, len(good) - 1))]
    elif how == "flip":
        k = data.draw(st.integers(0, len(good) - 1))
        bit = data.draw(st.integers(0, 7))
        bad = good[:k] + bytes([good[k] ^ (1 << bit)]) + good[k + 1 :]
    elif how == "append":
        bad = good + data.draw(st.binary(min_size=1, max_size=16))
    else:
        bad = data.draw(st.binary(max_size=64))
    path = tmp_path_factory.getbasetemp() / "bad.ckpt"
    path.write_bytes(bad)
    raises_naming("checkpoint", lambda: Scene.load(path), kind=ValueError)


def test_missing_or_unreadable_checkpoint_is_an_os_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError) as info:
        Scene.load(tmp_path / "missing.ckpt")
    assert "missing.ckpt" in str(info.value)
    with pytest.raises(OSError):
        Scene.load(tmp_path)  # a directory
    # A kernel write keeps the OS error's number and path: Python picks
    # the subclass, as for its own calls (a plain OSError before).
    with pytest.raises(FileNotFoundError) as info:
        Scene().save(tmp_path / "no" / "such" / "dir" / "x.ckpt")
    assert info.value.filename.endswith("x.ckpt"), info.value.filename
    assert "(os error" not in str(info.value)


def test_a_good_checkpoint_still_loads(checkpoint_bytes: bytes, tmp_path) -> None:
    path = tmp_path / "good.ckpt"
    path.write_bytes(checkpoint_bytes)
    s = Scene.load(path)
    assert len(s) == 5 and s.bond == 2.0 and s.step_index == 20


CALLS = st.sampled_from(
    [
        lambda s: s.add_disk(math.nan, 0.0, 0.001),
        lambda s: s.add_disk(0.0, 0.0, -1.0),
        lambda s: s.add_wall((0.0, 0.0), (0.0, 0.0)),
        lambda s: s.remove_wall(7),
        lambda s: s.set_velocity(99, 0.0, 0.0),
        lambda s: s.set_velocity(-1, 0.0, 0.0),
        lambda s: s.step(-3),
        lambda s: s.step("1"),
        lambda s: setattr(s, "bond", -1.0),
        lambda s: s.set_params(theta=0.0),
        lambda s: s.set_position(0, math.inf, 0.0),
        lambda s: s.add_disk("0", 0.0, 0.001),
    ]
)


@FEW
@given(calls=st.lists(CALLS, min_size=1, max_size=6), letters=st.text(string.ascii_letters))
def test_a_scene_survives_any_sequence_of_bad_calls(calls, letters: str) -> None:
    s = scene_with_disks()
    s.step(3)
    before = s.positions
    for call in calls:
        with pytest.raises((ValueError, TypeError)):
            call(s)
    assert np.array_equal(s.positions, before)
    s.step(3)
    assert s.step_index == 6 and np.isfinite(s.positions).all()


@pytest.mark.parametrize(
    ("value", "minimum", "ok"),
    [(3, None, True), (0, 1, False), (1, 1, True), (True, None, False), (2.0, None, False)],
)
def test_is_integer_refuses_bools_floats_and_values_below_the_minimum(value, minimum, ok) -> None:
    from granstep._validate import is_integer

    assert is_integer(value, minimum) is ok


@pytest.mark.parametrize(
    ("value", "ok"),
    [
        (1, True),
        (2.5, True),
        (True, False),
        (float("nan"), False),
        (float("inf"), False),
        ("1", False),
    ],
)
def test_is_number_refuses_bools_non_finite_values_and_strings(value, ok) -> None:
    from granstep._validate import is_number

    assert is_number(value) is ok


def test_two_accelerations_at_once_are_refused_naming_the_choice() -> None:
    err = raises_naming("anderson_depth", lambda: Scene(energy_interval=5, anderson_depth=2))
    assert "one acceleration at a time" in str(err)
    raises_naming("energy_interval", lambda: Scene(energy_interval=1, anderson_depth=0))
    scene = Scene(energy_interval=5, anderson_depth=0)
    assert (scene.params["energy_interval"], scene.params["anderson_depth"]) == (5, 0)
    scene.set_params(energy_interval=0, anderson_depth=2)
    assert (scene.params["energy_interval"], scene.params["anderson_depth"]) == (0, 2)
    # Setting both on at once is refused, and the scene keeps its settings.
    raises_naming("anderson_depth", lambda: scene.set_params(energy_interval=4, anderson_depth=1))
    assert (scene.params["energy_interval"], scene.params["anderson_depth"]) == (0, 2)


def test_the_energy_step_is_the_default_and_naming_a_depth_alone_chooses_mixing() -> None:
    def accel(scene: Scene) -> tuple[int, int]:
        return scene.params["anderson_depth"], scene.params["energy_interval"]

    assert accel(Scene()) == (0, 5)
    assert accel(Scene(anderson_depth=2)) == (2, 0)
    assert accel(Scene(anderson_depth=0)) == (0, 0)  # the plain NLGS
    assert accel(Scene(energy_interval=3)) == (0, 3)
    scene = Scene()
    scene.set_params(anderson_depth=3)
    assert accel(scene) == (3, 0)
    scene.set_params(energy_interval=6)
    assert accel(scene) == (0, 6)
    scene.set_params(tolerance=1e-5)
    assert accel(scene) == (0, 6)
