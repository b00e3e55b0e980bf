"""Type checks of user input shared by the Python layer.

A bool is an int to Python; to a config it is a mistake (``jobs = true``), so
neither check accepts one. Each caller raises its own error, naming its field.
"""

from __future__ import annotations

import math


def is_integer(value: object, minimum: int | None = None) -> bool:
    """An ``int`` (not a bool), at least ``minimum`` when given."""
    return (
        isinstance(value, int)
        and not isinstance(value, bool)
        and (minimum is None or value >= minimum)
    )


def is_number(value: object) -> bool:
    """A finite ``int`` or ``float`` (not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
