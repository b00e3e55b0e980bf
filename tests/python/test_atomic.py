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


def test_stale_temps_of_killed_writers_are_removed_and_nothing_else(tmp_path: Path) -> None:
    from granstep.atomic import remove_stale_temps

    stale = [".catalog.parquet.ab_9xk2q.tmp", ".catalog.parquet.zz0011yy.parquet"]
    stale += [".sweep.toml.k3j4h5g6.tmp", ".fig07.png.q1w2e3r4.png.tmp"]
    kept = ["catalog.parquet", ".catalog.parquet.notes", ".catalog.parquet.ab_9xk2q.bak"]
    kept += ["fig07.png", ".fig07.png.q1w2e3r4.pdf.tmp"]
    kept += [".other.parquet.ab_9xk2q.tmp", ".sweep.toml.toolong123.tmp"]
    # The kernel's temp form, or a user's file named like it: never ours.
    kept += ["data.tmp-1", "catalog.parquet.tmp-1"]
    for name in stale + kept:
        (tmp_path / name).write_text("x")
    removed = remove_stale_temps(tmp_path, ["catalog.parquet", "sweep.toml", "fig07.png"])
    assert sorted(p.name for p in removed) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept)
    # What write_atomic itself leaves when killed mid-write has that form.
    seen: list[str] = []
    write_atomic(tmp_path / "catalog.parquet", lambda tmp: seen.append(Path(tmp).name))
    assert len(seen) == 1
    (tmp_path / seen[0]).write_text("half a file")
    assert [p.name for p in remove_stale_temps(tmp_path, ["catalog.parquet"])] == seen


def test_the_new_file_is_a_new_inode_written_beside_the_old(tmp_path: Path) -> None:
    """A reader that holds the old file keeps reading all of it (a write in
    place would change it under the reader), and the temporary file is in the
    target's directory (a rename from elsewhere is a copy, not atomic)."""
    target = tmp_path / "t.parquet"
    write_parquet_atomic(pl.DataFrame({"x": [1]}), target)
    held = tmp_path / "held.parquet"
    os.link(target, held)  # the old file as an open reader sees it
    write_parquet_atomic(pl.DataFrame({"x": [2, 3]}), target)
    assert pl.read_parquet(held)["x"].to_list() == [1]
    assert pl.read_parquet(target)["x"].to_list() == [2, 3]
    seen: list[Path] = []

    def fill(tmp: str) -> None:
        seen.append(Path(tmp))
        Path(tmp).write_text("x")

    write_atomic(tmp_path / "sub" / "f.txt", fill)
    assert seen[0].parent == tmp_path / "sub" and seen[0].name.startswith(".f.txt.")


def test_a_directory_that_refuses_the_file_names_the_output_not_the_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`granstep analyze --out ro/m.parquet` in a read-only directory said
    "ro/.m.parquet.k3j4h5g6.tmp: Permission denied", a name the user never
    gave. (As root a mode does not refuse, so mkstemp is made to.)"""
    import tempfile

    from granstep.cli import _os_error_text

    def refuse(prefix: str, suffix: str, dir: Path) -> None:
        raise PermissionError(13, "Permission denied", str(Path(dir) / f"{prefix}abcdefgh{suffix}"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    target = tmp_path / "ro" / "m.parquet"
    with pytest.raises(PermissionError) as info:
        write_parquet_atomic(pl.DataFrame({"x": [1]}), target)
    assert _os_error_text(info.value) == f"{target}: Permission denied"
