"""granstep: contact dynamics of cohesive granular steps, and their failure analysis.

The kernel (Rust, ``granstep._core``) is imported lazily so that the analysis,
the wedge model and the figures work on any table of grain positions even
where the extension has not been built.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "Scene": ("granstep.scene", "Scene"),
    "StepConfig": ("granstep.config", "StepConfig"),
    "deposit": ("granstep.runs", "deposit"),
    "collapse": ("granstep.runs", "collapse"),
    "open_run": ("granstep.runs", "open_run"),
    "resume": ("granstep.runs", "resume"),
    "Run": ("granstep.runs", "Run"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'granstep' has no attribute {name!r}")


__all__ = sorted(_LAZY) + ["__version__"]
