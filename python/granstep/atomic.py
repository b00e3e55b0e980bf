"""Atomic output files: written beside their target, synced, renamed over it.

Every file granstep writes outside the kernel goes through :func:`write_atomic`,
so a reader (or a resumed sweep) never sees half a file, and a file is
readable as a plain ``open()`` would have made it (``mkstemp`` alone gives
0600, unreadable by the rest of a group sharing a cluster directory).
"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["remove_stale_temps", "umask_mode", "write_atomic", "write_text_atomic"]


def umask_mode() -> int:
    """The mode a plain ``open()`` would give a new file under the current umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_atomic(
    path: str | os.PathLike[str], fill: Callable[[str], None], suffix: str = ".tmp"
) -> Path:
    """Call ``fill(tmp)`` on a temporary file beside ``path``, fsync it, give it
    the umask's mode and rename it over ``path``; on any error the temporary
    file is removed and ``path`` is left as it was. ``suffix`` is the temporary
    file's ending (writers that pick a format from it need the real one)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    except OSError as e:
        # A directory that refuses the file: the error is the output's, not
        # that of mkstemp's random name (which the user never gave).
        raise type(e)(e.errno, e.strerror, os.fspath(target)) from None
    os.close(fd)
    try:
        fill(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, umask_mode())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def remove_stale_temps(directory: str | os.PathLike[str], names: list[str]) -> list[Path]:
    """Remove the temporary files that writers of ``names`` killed mid-write
    (SIGKILL, a node lost) left in ``directory``: ``mkstemp``'s
    ``.{name}.<8 characters>`` followed by ``.tmp``, the name's own ending,
    or both (a figure's ``.png.tmp``).

    Call it only while no other process writes there (a sweep holds its lock).
    Returns the files removed."""
    removed = []
    root = Path(directory)
    for name in names:
        own = Path(name).suffix
        endings = "|".join(re.escape(e) for e in {".tmp", own, own + ".tmp"} if e)
        pattern = re.compile(rf"\.{re.escape(name)}\.[a-z0-9_]{{8}}({endings})")
        for p in root.glob(f".{name}.*"):
            if pattern.fullmatch(p.name) and p.is_file():
                p.unlink(missing_ok=True)
                removed.append(p)
    return removed
