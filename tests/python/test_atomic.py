"""Atomic outputs: a failed write leaves the old file and no temporary behind,
and written files get the umask's mode (not mkstemp's 0600)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import polars as pl
import pytest

from granstep.analysis import write_parquet_atomic
from granstep.atomic import umask_mode, write_atomic, write_text_atomic


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_written_files_are_readable_as_a_plain_open_would_make_them(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        assert umask_mode() == 0o644
        a = write_parquet_atomic(pl.DataFrame({"x": [1, 2]}), tmp_path / "t.parquet")
        b = write_text_atomic(tmp_path / "r.md", "hello")
        from matplotlib.figure import Figure

        from granstep.figures import save_figure

        figs = save_figure(Figure(), tmp_path / "figs", "f", formats=("png",))
    finally:
        os.umask(old)
    for p in (a, b, *figs):
        assert _mode(p) == 0o644, (p, oct(_mode(p)))
    assert pl.read_parquet(a)["x"].to_list() == [1, 2]
    assert not list(tmp_path.rglob("*.tmp"))


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    write_text_atomic(target, "old")

    def broken(tmp: str) -> None:
        Path(tmp).write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(target, broken)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
