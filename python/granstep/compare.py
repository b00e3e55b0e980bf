"""Are two sweeps the same? ``granstep compare A B [--frames]``.

Reproducibility, checked rather than claimed: the catalogs of two sweep
directories are joined on the run name and compared column by column (every
column but wall times, paths and errors), and with ``--frames`` the recorded
frames of every run common to both are compared value for value (bit for
bit: polars compares floats exactly). Exit status 0 when everything matches,
1 otherwise, with what differs.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

__all__ = ["SweepComparison", "add_compare_parser", "compare_sweeps"]

#: Catalog columns that differ between identical computations.
UNCOMPARED = ("wall_time_s", "analysis_s", "path", "error")


@dataclass
class SweepComparison:
    """The outcome of :func:`compare_sweeps`."""

    runs: int
    #: Columns that differ, with the runs where they do.
    columns: dict[str, list[str]] = field(default_factory=dict)
    #: Runs present in one sweep only.
    only_in_a: list[str] = field(default_factory=list)
    only_in_b: list[str] = field(default_factory=list)
    #: Runs whose frames were compared, and those that differ.
    frames_compared: int = 0
    frames_differ: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return not (self.columns or self.only_in_a or self.only_in_b or self.frames_differ)

    def text(self) -> str:
        lines = [f"{self.runs} runs in both sweeps"]
        if self.only_in_a or self.only_in_b:
            lines.append(f"only in A: {self.only_in_a}; only in B: {self.only_in_b}")
        for col, names in self.columns.items():
            lines.append(f"column {col} differs in {len(names)} runs: {names[:5]}")
        if self.frames_compared:
            lines.append(
                f"frames of {self.frames_compared} runs compared: "
                + (
                    f"{len(self.frames_differ)} differ {self.frames_differ[:5]}"
                    if self.frames_differ
                    else "identical"
                )
            )
        lines.append("identical" if self.identical else "DIFFERENT")
        return "\n".join(lines)


def _frames(run_dir: Path) -> pl.DataFrame:
    parts = sorted((run_dir / "frames").glob("part-*.parquet"))
    return pl.read_parquet(parts).sort("frame", "id") if parts else pl.DataFrame()


def compare_sweeps(a: str | Path, b: str | Path, frames: bool = False) -> SweepComparison:
    """Compare the sweeps in directories ``a`` and ``b`` (see the module text)."""
    from granstep.sweep import load_catalog

    ca, cb = load_catalog(a), load_catalog(b)
    names_a, names_b = set(ca["name"]), set(cb["name"])
    common = [c for c in ca.columns if c in cb.columns and c not in UNCOMPARED and c != "name"]
    joined = ca.select("name", *common).join(
        cb.select("name", *common), on="name", how="inner", suffix="__b"
    )
    out = SweepComparison(
        runs=joined.height,
        only_in_a=sorted(names_a - names_b),
        only_in_b=sorted(names_b - names_a),
    )
    for col in common:
        x, y = joined[col], joined[f"{col}__b"]
        same = ((x == y) | (x.is_null() & y.is_null())).fill_null(False)
        if not same.all():
            out.columns[col] = joined.filter(~same)["name"].to_list()
    if frames:
        pa = dict(zip(ca["name"], ca["path"], strict=True))
        pb = dict(zip(cb["name"], cb["path"], strict=True))
        for name in sorted(names_a & names_b):
            fa, fb = _frames(Path(a) / pa[name]), _frames(Path(b) / pb[name])
            out.frames_compared += 1
            if not fa.equals(fb, null_equal=True):
                out.frames_differ.append(name)
    return out


def add_compare_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compare", help="are two sweep directories the same? (catalogs, optionally frames)"
    )
    p.add_argument("a", metavar="SWEEP_DIR_A")
    p.add_argument("b", metavar="SWEEP_DIR_B")
    p.add_argument("--frames", action="store_true", help="also compare every run's frames")
    p.set_defaults(func=_handler)
    return p


def _handler(args: argparse.Namespace) -> int:
    result = compare_sweeps(args.a, args.b, frames=args.frames)
    print(result.text())
    return 0 if result.identical else 1
