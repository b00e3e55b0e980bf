"""A run directory's files, read with errors that name the file.

run.json and the Parquet files of the run format (docs/run-format.md) are
written atomically by the kernel, so a damaged one was damaged outside
granstep (a copy cut short, a foreign file). Reading one is then a
ValueError naming the file and the damage, as the kernel's own readers
say it (``RecordError::Corrupt``), never a polars traceback.
"""

from __future__ import annotations

import errno
import json
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

import polars as pl


def read_run_meta(run_dir: Path) -> dict[str, Any]:
    """A run directory's run.json as a dict; a file that is not valid JSON,
    not an object, or unreadable is a ValueError naming the file. The
    caller checks that run.json exists (its error says what it needs)."""
    meta_path = run_dir / "run.json"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{meta_path}: not valid JSON ({e})") from None
    except OSError as e:
        raise ValueError(f"{meta_path}: cannot be read ({e.strerror or e})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_path}: not a granstep run description (not a JSON object)")
    for key, value in meta.items():
        expected = _META_TYPES.get(key)
        if expected is None or (value is None and key not in _NEVER_NULL):
            continue
        if not _is(value, expected[0]):
            raise ValueError(f"{meta_path}: `{key}` is {value!r}, not {expected[1]}")
    return meta


#: The types of the run.json keys the Python layer reads (docs/run-format.md);
#: null is allowed (not computed, or not this kind's) but for the keys the
#: kernel always writes. A hand edit that breaks one is named here, not met
#: as a TypeError deep in a figure.
_META_TYPES: dict[str, tuple[type | tuple[type, ...], str]] = {
    **dict.fromkeys(
        ("H", "R", "T", "bond", "d", "dt", "end_time", "frame_dt", "g", "until", "time_to_rest"),
        ((int, float), "a number"),
    ),
    **dict.fromkeys(
        ("seed", "grains", "glued", "frames_written", "steps_written", "frame_interval"),
        (int, "an integer"),
    ),
    **dict.fromkeys(("kind", "status", "deposit"), (str, "a string")),
    "config": (dict, "a table of the step's fields"),
}


_NEVER_NULL = frozenset({"bond", "config"})


def _is(value: object, types: type | tuple[type, ...]) -> bool:
    return isinstance(value, types) and not isinstance(value, bool)


def run_meta_or_none(run_dir: Path) -> dict[str, Any] | None:
    """run.json as a dict, or None where there is no readable one (a run
    directory killed while being made, before its run.json was written)."""
    if not (run_dir / "run.json").is_file():
        return None
    try:
        return read_run_meta(run_dir)
    except ValueError:
        return None


def run_meta_or_report(
    run_dir: Path, on_damaged: Callable[[str], None] | None, stacklevel: int = 2
) -> dict[str, Any] | None:
    """run.json of a run a listing goes over, or None: without one (not
    started, or killed while being made), or a damaged one, which is not
    left out silently: ``on_damaged`` gets a line naming the file and the
    damage (default: a ``UserWarning`` at ``stacklevel`` above the caller)."""
    if not ((run_dir / "run.json").exists() or (run_dir / "run.json").is_symlink()):
        return None
    try:
        return read_run_meta(run_dir)
    except ValueError as e:
        line = f"{e} (run {run_dir.name} left out)"
        if on_damaged is None:
            import warnings

            warnings.warn(line, stacklevel=stacklevel + 1)
        else:
            on_damaged(line)
        return None


def read_parquet(
    path: Path, require: Sequence[str] = (), what: str = "", **options: Any
) -> pl.DataFrame:
    """``pl.read_parquet(path, **options)``; an unreadable file, or one
    without a ``require`` column, is a ValueError naming it (``what`` says
    what the file should have been), a missing one a FileNotFoundError."""
    if not Path(path).is_file():
        raise FileNotFoundError(errno.ENOENT, "no such file", str(path))
    try:
        table = pl.read_parquet(path, **options)
    except pl.exceptions.PolarsError as e:
        raise ValueError(_not_readable(path, e)) from None
    _check_columns(path, table.columns, require, what)
    return table


#: The columns of a frame part (docs/run-format.md), as the kernel writes them.
FRAME_COLUMNS = ("frame", "t", "id", "x", "y", "theta", "vx", "vy", "omega")


def scan_parquet_parts(
    parts: Sequence[Path], require: Sequence[str] = (), checked: set[Path] | None = None
) -> pl.LazyFrame:
    """The parts as one LazyFrame, each part's footer read first: a part cut
    short or not Parquet, or without one of the ``require`` columns, is a
    ValueError naming it, here rather than at a later ``collect`` that would
    not say which part. Parts in ``checked`` are not read again; the parts
    that pass are added to it (a caller scanning a run frame by frame reads
    each footer once)."""
    for part in parts:
        if checked is not None and part in checked:
            continue
        try:
            names = pl.read_parquet_schema(part)
        except pl.exceptions.PolarsError as e:
            raise ValueError(_not_readable(part, e)) from None
        _check_columns(
            part, names, require, f"a frame part of the run format has {', '.join(require)}"
        )
        if checked is not None:
            checked.add(part)
    return pl.scan_parquet(list(parts))


def _check_columns(path: Path, names: Collection[str], require: Sequence[str], what: str) -> None:
    absent = [c for c in require if c not in names]
    if absent:
        raise ValueError(f"{path} has no column `{absent[0]}` ({what})")


def _not_readable(path: Path, e: Exception) -> str:
    reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return f"{path} is not a readable Parquet file (corrupt or truncated): {reason}"
