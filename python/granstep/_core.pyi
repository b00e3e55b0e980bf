"""Type stubs for the native module ``granstep._core`` (crates/pybridge).

Exports: ``Scene`` (crates/pybridge/src/scene.rs) and the run functions
(crates/pybridge/src/runs.rs), wrapped by ``granstep.runs``.
"""

from collections.abc import Callable
from os import PathLike
from typing import Any, Literal, Self, SupportsFloat, SupportsIndex, TypedDict

import numpy as np
import numpy.typing as npt

_Real = SupportsFloat
_Pair = tuple[SupportsFloat, SupportsFloat] | list[float] | npt.NDArray[np.float64]
_Path = str | PathLike[str]

class _Params(TypedDict):
    dt: float
    gravity: tuple[float, float]
    friction: float
    restitution: float
    bond: float
    density: float
    theta: float
    tolerance: float
    max_iterations: int
    cohesion: Literal["bond", "range", "irreversible"]
    cone: Literal["shifted", "unshifted"]
    keep_distance: float
    cohesion_range: float
    alert_distance: float
    verlet_margin: float
    check_interval: int
    sweep_order: Literal["natural", "interleaved", "random", "forward_backward", "banded"]
    relaxation: float
    warm_start: bool
    anderson_depth: int
    anderson_interval: int
    energy_interval: int
    broad_phase: Literal["bvh", "grid"]
    max_initial_overlap: float
    seed: int
    threads: int

class _StepReport(TypedDict):
    step: int
    time: float
    contacts: int
    iterations: int
    residual: float
    converged: bool
    max_overlap: float
    max_overlap_d: float
    kinetic_energy: float
    cohesive: int
    bonds_broken: int
    detect_seconds: float
    solve_seconds: float
    stages_on_one_thread: bool
    sweeps_on_one_thread: bool

class Scene:
    """A 2D world of rigid disks and half-plane walls in contact dynamics."""

    def __new__(
        cls,
        dt: _Real = 2e-4,
        gravity: _Pair = (0.0, -9.81),
        friction: _Real = 0.2,
        restitution: _Real = 0.0,
        bond: _Real = 0.0,
        density: _Real = 0.1,
        theta: _Real = 0.5,
        tolerance: _Real = 1e-4,
        max_iterations: SupportsIndex = 1000,
        *,
        cohesion: Literal["bond", "range", "irreversible"] = "bond",
        cone: Literal["shifted", "unshifted"] = "shifted",
        keep_distance: _Real = 1e-6,
        cohesion_range: _Real = 0.0,
        alert_distance: _Real = 2.5e-4,
        verlet_margin: _Real = 5e-4,
        check_interval: SupportsIndex = 10,
        sweep_order: Literal[
            "natural", "interleaved", "random", "forward_backward", "banded"
        ] = "interleaved",
        relaxation: _Real = 1.0,
        warm_start: bool = True,
        anderson_depth: SupportsIndex = 0,
        anderson_interval: SupportsIndex = 4,
        energy_interval: SupportsIndex = 5,
        broad_phase: Literal["bvh", "grid"] = "bvh",
        max_initial_overlap: _Real = 1e-6,
        seed: SupportsIndex = 0,
        threads: SupportsIndex = 1,
    ) -> Self: ...
    def set_params(self, **kwargs: Any) -> None: ...
    def add_disk(self, x: _Real, y: _Real, radius: _Real, fixed: bool = False) -> int: ...
    def add_wall(self, point: _Pair, normal: _Pair) -> int: ...
    def remove_wall(self, w: SupportsIndex) -> None: ...
    def set_velocity(self, i: SupportsIndex, vx: _Real, vy: _Real, omega: _Real = 0.0) -> None: ...
    def set_position(self, i: SupportsIndex, x: _Real, y: _Real) -> None: ...
    def step(self, n: SupportsIndex = 1) -> None: ...
    def save(self, path: _Path) -> None: ...
    @classmethod
    def load(cls, path: _Path) -> Self: ...
    def copy(self) -> Self: ...
    def _contacts_arrays(self) -> dict[str, npt.NDArray[Any]]: ...
    @property
    def positions(self) -> npt.NDArray[np.float64]: ...
    @property
    def velocities(self) -> npt.NDArray[np.float64]: ...
    @property
    def angles(self) -> npt.NDArray[np.float64]: ...
    @property
    def angular_velocities(self) -> npt.NDArray[np.float64]: ...
    @property
    def radii(self) -> npt.NDArray[np.float64]: ...
    @property
    def masses(self) -> npt.NDArray[np.float64]: ...
    @property
    def fixed(self) -> npt.NDArray[np.bool_]: ...
    @property
    def walls_active(self) -> npt.NDArray[np.bool_]: ...
    @property
    def n_walls(self) -> int: ...
    @property
    def time(self) -> float: ...
    @time.setter
    def time(self, value: _Real) -> None: ...
    @property
    def step_index(self) -> int: ...
    @property
    def bond(self) -> float: ...
    @bond.setter
    def bond(self, value: _Real) -> None: ...
    @property
    def dt(self) -> float: ...
    @property
    def mean_diameter(self) -> float: ...
    @property
    def params(self) -> _Params: ...
    @property
    def last_step(self) -> _StepReport | None: ...
    def __len__(self) -> int: ...

# The run API's native half (crates/pybridge/src/runs.rs); use granstep.runs.
_Progress = Callable[[dict[str, Any]], object]

def run_deposit(
    config_json: str,
    seed: int,
    out: _Path,
    checkpoint_every: float = 10.0,
    progress: _Progress | None = None,
) -> dict[str, Any]: ...
def run_collapse(
    deposit: _Path,
    bond: _Real,
    until: _Real,
    out: _Path,
    checkpoint_every: float = 10.0,
    progress: _Progress | None = None,
    auto_stop: bool = False,
    stop_r_th: _Real | None = None,
    stop_margin_t: _Real | None = None,
    solver_json: str | None = None,
) -> dict[str, Any]: ...
def resume_run(
    out: _Path,
    checkpoint_every: float = 10.0,
    progress: _Progress | None = None,
) -> dict[str, Any]: ...
def default_config(name: str) -> str: ...
def four_row_updates() -> bool: ...
def core_round_trip_ns(round_trips: int | None = None) -> float | None: ...
def fork_join_us(samples: int | None = None) -> dict[str, float] | None: ...
def validate_config(config_json: str) -> str: ...
def software() -> tuple[str, str]: ...
