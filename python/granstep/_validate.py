"""Type checks of user input shared by the Python layer.

A bool is an int to Python; to a config it is a mistake (``jobs = true``), so
neither check accepts one. Each caller raises its own error, naming its field.
"""

from __future__ import annotations

import math
import os
from pathlib import Path


def is_integer(value: object, minimum: int | None = None) -> bool:
    """An ``int`` (not a bool), at least ``minimum`` when given."""
    return (
        isinstance(value, int)
        and not isinstance(value, bool)
        and (minimum is None or value >= minimum)
    )


#: The largest seed: the kernel's seeds are 64-bit unsigned integers.
MAX_SEED = 2**64 - 1
#: How a message says the seeds' range.
SEED_RANGE = "an integer from 0 to 2**64 - 1"


def is_seed(value: object, maximum: int = MAX_SEED) -> bool:
    """A seed: an ``int`` (not a bool) from 0 to ``maximum`` (a larger one was
    an OverflowError traceback from the kernel's bridge)."""
    return is_integer(value, minimum=0) and value <= maximum  # type: ignore[operator]


def is_number(value: object) -> bool:
    """A finite ``int`` or ``float`` (not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def why_not_a_dir(path: Path) -> str | None:
    """Why ``path`` cannot be read as a directory ("it does not exist", "it is a
    file"), or None when it is one."""
    if path.is_dir():
        return None
    return "it is a file" if path.exists() else "it does not exist"


#: The help of every command's output directory (see :func:`check_out_path`).
OUT_DIR_HELP = "output directory (created with its missing parents, like mkdir -p)"


def check_out_path(
    path: str | os.PathLike[str], field: str = "--out", *, file: bool = False
) -> None:
    """An output path the command will create, with its missing parents (like
    ``mkdir -p``): a directory (or, ``file``, a file) that is either absent or
    of that kind, below no file. Raises ValueError naming ``field`` and the path."""
    p = Path(path)
    what = "an output file" if file else "an output directory"
    if file and p.is_dir():
        raise ValueError(f"invalid value for `{field}`: {p} ({what}; this is a directory)")
    if not file and p.exists() and not p.is_dir():
        raise ValueError(f"invalid value for `{field}`: {p} ({what}; this is a file)")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(
                    f"invalid value for `{field}`: {p} ({what}; {parent} is a file, "
                    "not a directory)"
                )
            break
