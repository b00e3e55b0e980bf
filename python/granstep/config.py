"""Step configurations: the paper's reference step, the reduced demo step,
or one read from TOML. Validation is the kernel's (``cdsolver::StepConfig``),
so the Python API and the ``cdsolver`` binary accept and refuse exactly the
same configs, with errors naming the field and the value.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["StepConfig", "toml_dumps"]


def _core() -> Any:
    from granstep import _core

    return _core


def _merge(base: dict[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in changes.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _refuse_non_finite(data: Mapping[str, Any], prefix: str = "") -> None:
    """TOML reads `nan` and `inf`; JSON, the kernel's way in, has no word
    for them, so they are named here (the kernel's message would be a
    JSON column number)."""
    for key, value in data.items():
        if isinstance(value, Mapping):
            _refuse_non_finite(value, f"{prefix}{key}.")
        many = isinstance(value, list | tuple)
        if (many and any(map(_non_finite, value))) or _non_finite(value):
            expected = "finite numbers" if many else "a finite number"
            raise ValueError(f"invalid value for `{prefix}{key}`: {value!r} ({expected})")


def _refuse_huge_ints(data: Mapping[str, Any], prefix: str = "") -> None:
    """An integer past 64 bits reaches the kernel's JSON parser as a float
    ("invalid type: floating point 1.18e21, expected usize"): named here
    with its value, as Python holds it."""
    for key, value in data.items():
        if isinstance(value, Mapping):
            _refuse_huge_ints(value, f"{prefix}{key}.")
        elif isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 2**64:
            raise ValueError(
                f"invalid value for `{prefix}{key}`: {value} (past 64 bits: no field holds it)"
            )


def read_toml_text(path: Path, what: str) -> str:
    """The text of the TOML file ``path``; one that is not UTF-8 (TOML is) is
    a ValueError naming ``what`` and the file, not a bare codec message."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(
            f"{what}: {path}: not a TOML file (not UTF-8 text: {e.reason} at byte {e.start})"
        ) from None


#: The defaults a config is written over.
BASES = ("paper", "demo")


def _refuse_non_json(data: Mapping[str, Any], prefix: str = "") -> None:
    """A value JSON cannot hold (an object, a set) is named with its field
    (json.dumps said only "Object of type object is not JSON serializable")."""
    for key, value in data.items():
        if isinstance(value, Mapping):
            _refuse_non_json(value, f"{prefix}{key}.")
            continue
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError):
            raise ValueError(
                f"invalid value for `{prefix}{key}`: {value!r} "
                "(a number, a string, a boolean or a list of them)"
            ) from None


def config_fields_error(config: Mapping[str, Any]) -> str | None:
    """What is wrong with the keys of a run.json ``config`` table (a hand
    edit: StepConfig(**config) said "got an unexpected keyword argument"),
    or None when they are exactly a StepConfig's fields."""
    names = set(StepConfig.__dataclass_fields__)
    unknown = sorted(set(config) - names)
    if unknown:
        return f"`config.{unknown[0]}` is not a field of a step config (known: {sorted(names)})"
    missing = sorted(names - set(config))
    if missing:
        return f"`config` has no `{missing[0]}`"
    return None


def _non_finite(value: object) -> bool:
    return isinstance(value, float) and not math.isfinite(value)


@dataclass(frozen=True)
class StepConfig:
    """A validated step configuration (geometry, deposition, recording, solver).

    Fields mirror ``cdsolver::StepConfig`` (see ``cdsolver config`` for the
    TOML form); ``solver`` holds the time stepping and contact-law parameters
    (``dt``, ``theta``, ``gravity``, ``friction``, ``restitution``,
    ``cohesion``, ``cone``, ``keep_distance``, ``tolerance``, ...).
    """

    grains: int
    diameter_min: float
    diameter_max: float
    width: float
    floor_length: float
    initial_spacing: float
    rest_speed: float
    rest_frames: int
    max_deposit_time: float
    frame_interval: int
    solver: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def paper(cls) -> StepConfig:
        """The reference step of SPEC.md section 1 (5572 grains, 120 d wide)."""
        return cls.from_dict(json.loads(_core().default_config("paper")))

    @classmethod
    def demo(cls) -> StepConfig:
        """A reduced step (600 grains, 40 d wide) with the paper's grains and laws."""
        return cls.from_dict(json.loads(_core().default_config("demo")))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: str = "paper") -> StepConfig:
        """A config from a (possibly partial) mapping over the ``base`` defaults.

        Unknown keys and bad values raise ValueError naming them.
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"config must be a mapping, not {type(data).__name__}")
        if base not in BASES:  # the kernel's message named its own `name`
            raise ValueError(f"invalid value for `base`: {base!r} (one of {BASES})")
        defaults = json.loads(_core().default_config(base))
        merged = _merge(defaults, data)
        _refuse_non_finite(merged)
        _refuse_huge_ints(merged)
        _refuse_non_json(merged)
        checked = json.loads(_core().validate_config(json.dumps(merged)))
        return cls(**checked)

    @classmethod
    def from_toml(cls, source: str | Path, base: str = "paper") -> StepConfig:
        """A config from a TOML file path (or TOML text) over the ``base`` defaults.

        A ``str`` that names an existing file is that file (``"dir/a=b.toml"``
        too); any other ``str`` holding a newline or ``=`` is TOML text. A file
        that is not UTF-8 text is a ValueError naming it."""
        looks_like_toml = isinstance(source, str) and ("\n" in source or "=" in source)
        if looks_like_toml and not os.path.isfile(source):
            text = str(source)
        elif Path(source).is_file():
            text = read_toml_text(Path(source), "config")
        else:
            raise FileNotFoundError(f"no config file {source}")
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"config: {source}: {e}") from None
        return cls.from_dict(data, base=base)

    def replace(self, **changes: Any) -> StepConfig:
        """A copy with some fields changed (``solver={...}`` merges into the solver table)."""
        return StepConfig.from_dict(_merge(self.to_dict(), changes))

    def to_dict(self) -> dict[str, Any]:
        """The config as plain data (what run.json records)."""
        return {
            "grains": self.grains,
            "diameter_min": self.diameter_min,
            "diameter_max": self.diameter_max,
            "width": self.width,
            "floor_length": self.floor_length,
            "initial_spacing": self.initial_spacing,
            "rest_speed": self.rest_speed,
            "rest_frames": self.rest_frames,
            "max_deposit_time": self.max_deposit_time,
            "frame_interval": self.frame_interval,
            "solver": dict(self.solver),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def to_toml(self) -> str:
        """The config as TOML (readable by ``cdsolver deposit --config``)."""
        return toml_dumps(self.to_dict())

    @property
    def mean_diameter(self) -> float:
        """Mean grain diameter d of the size distribution, in metres."""
        return 0.5 * (self.diameter_min + self.diameter_max)


def toml_dumps(data: Mapping[str, Any], prefix: str = "") -> str:
    """A small TOML writer for nested tables of numbers, strings, booleans and lists."""
    scalars = [(k, v) for k, v in data.items() if not isinstance(v, Mapping)]
    tables = [(k, v) for k, v in data.items() if isinstance(v, Mapping)]
    lines = [f"{k} = {_toml_value(v)}" for k, v in scalars]
    text = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        text += f"\n[{name}]\n" + toml_dumps(v, prefix=f"{name}.")
    return text


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, int | float):
        return repr(v)
    raise ValueError(f"cannot write {v!r} ({type(v).__name__}) as TOML")
