"""Are two sweeps the same? ``granstep compare A B [--frames] [--rtol R] [--atol A]``.

Reproducibility, checked rather than claimed: the catalogs of two sweep
directories are joined on the run name and compared column by column (every
column but wall times, paths and errors), and with ``--frames`` the recorded
frames of every run common to both are compared value for value. Exit status
0 when everything matches, 1 otherwise, with what differs and by how much.

By default the comparison is exact (bit for bit: polars compares floats
exactly), which is what the same config and seed must give. With a tolerance,
two floats ``x`` (of A) and ``y`` (of B) match when
``|x - y| <= atol + rtol * |y|`` (numpy's ``isclose`` rule), or when both are
null, or both NaN; other types must still be equal. That is for comparing
what is not bit-identical by design: another thread count, another release,
another machine's libm. Frames of two runs match only if they hold the same
frames and grains.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from granstep._run_files import scan_parquet_parts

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
    #: The tolerance of the comparison (0, 0: exact).
    rtol: float = 0.0
    atol: float = 0.0
    #: Largest |x - y| of each float column (catalog) among the common runs,
    #: and of each frame column among the compared frames (key "frames.<col>").
    max_abs_diff: dict[str, float] = field(default_factory=dict)
    #: Catalog columns one sweep has and the other lacks (another release
    #: adds columns): listed, not compared, so not a difference.
    columns_only_in_a: list[str] = field(default_factory=list)
    columns_only_in_b: list[str] = field(default_factory=list)
    #: Runs the catalog has whose directory is not on disk ("A: name"): a
    #: note when only the catalogs are compared.
    runs_not_on_disk: list[str] = field(default_factory=list)
    #: With frames: complete runs without a frame part on one side ("A:
    #: name"); their frames cannot be compared, so the sweeps are not the same.
    frames_missing: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        """Nothing differs beyond the tolerance (bit for bit at the default)."""
        return not (
            self.columns
            or self.only_in_a
            or self.only_in_b
            or self.frames_differ
            or self.frames_missing
        )

    @property
    def exact(self) -> bool:
        """The comparison was bit for bit (no tolerance)."""
        return self.rtol == 0.0 and self.atol == 0.0

    def text(self) -> str:
        lines = [f"{self.runs} runs in both sweeps"]
        if self.only_in_a or self.only_in_b:
            lines.append(f"only in A: {self.only_in_a}; only in B: {self.only_in_b}")
        if self.columns_only_in_a or self.columns_only_in_b:
            lines.append(
                f"not compared, catalog columns only in A: {self.columns_only_in_a}; "
                f"only in B: {self.columns_only_in_b}"
            )
        for col, names in self.columns.items():
            diff = self.max_abs_diff.get(col)
            by = f" (largest |difference| {diff:.3g})" if diff is not None else ""
            lines.append(f"column {col} differs in {len(names)} runs{by}: {names[:5]}")
        if self.runs_not_on_disk:
            lines.append(
                f"note: {len(self.runs_not_on_disk)} runs of the catalogs are not on disk "
                f"{self.runs_not_on_disk[:5]} (only their catalog rows were compared)"
            )
        if self.frames_missing:
            lines.append(
                f"frames missing for {len(self.frames_missing)} complete runs "
                f"{self.frames_missing[:5]}: not compared"
            )
        if self.frames_compared:
            lines.append(
                f"frames of {self.frames_compared} runs compared: "
                + (
                    f"{len(self.frames_differ)} differ {self.frames_differ[:5]}"
                    if self.frames_differ
                    else ("identical" if self.exact else "match")
                )
            )
            worst = {k[7:]: v for k, v in self.max_abs_diff.items() if k.startswith("frames.")}
            if worst and any(v > 0 for v in worst.values()):
                lines.append(
                    "largest |difference| in the frames: "
                    + ", ".join(f"{c} {v:.3g}" for c, v in worst.items())
                )
        if not self.identical:
            lines.append("DIFFERENT")
        elif self.exact:
            lines.append("identical")
        else:
            lines.append(f"the same within rtol = {self.rtol:g}, atol = {self.atol:g}")
        return "\n".join(lines)


def _check_tolerance(name: str, value: float) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name}: {value!r} (a finite number >= 0)")
    return float(value)


def _matches(x: pl.Series, y: pl.Series, rtol: float, atol: float) -> pl.Series:
    """Element-wise: x and y equal, or (floats) within the tolerance; nulls match nulls."""
    both_null = x.is_null() & y.is_null()
    if x.dtype.is_float() and y.dtype.is_float():
        close = (x == y) | ((x - y).abs() <= atol + rtol * y.abs()) | (x.is_nan() & y.is_nan())
        return (close | both_null).fill_null(False)
    return ((x == y) | both_null).fill_null(False)


def _largest_difference(x: pl.Series, y: pl.Series) -> float | None:
    if not (x.dtype.is_float() and y.dtype.is_float()):
        return None
    d = (x - y).abs().drop_nulls().drop_nans()
    return float(d.max()) if d.len() else 0.0


def _run_table(catalog: pl.DataFrame) -> dict[str, tuple[str, bool]]:
    """Each run's path and whether it is complete (every run of a catalog
    without a status column)."""
    done = (
        catalog["status"] == "complete"
        if "status" in catalog.columns
        else pl.Series([True] * catalog.height)
    )
    return {n: (p, bool(c)) for n, p, c in zip(catalog["name"], catalog["path"], done, strict=True)}


def _frame_parts(run_dir: Path) -> list[Path]:
    return sorted((run_dir / "frames").glob("part-*.parquet"))


def _frames(parts: list[Path]) -> pl.DataFrame:
    return scan_parquet_parts(parts).collect().sort("frame", "id") if parts else pl.DataFrame()


def _frames_match(
    fa: pl.DataFrame, fb: pl.DataFrame, rtol: float, atol: float, worst: dict[str, float]
) -> bool:
    if fa.columns != fb.columns or fa.height != fb.height:
        return False
    if rtol == 0.0 and atol == 0.0 and fa.equals(fb, null_equal=True):
        for c in fa.columns:
            if fa[c].dtype.is_float():
                worst.setdefault(f"frames.{c}", 0.0)
        return True
    same = True
    for c in fa.columns:
        x, y = fa[c], fb[c]
        diff = _largest_difference(x, y)
        if diff is not None:
            key = f"frames.{c}"
            worst[key] = max(worst.get(key, 0.0), diff)
        if not _matches(x, y, rtol, atol).all():
            same = False
    return same


def compare_sweeps(
    a: str | Path,
    b: str | Path,
    frames: bool = False,
    rtol: float = 0.0,
    atol: float = 0.0,
) -> SweepComparison:
    """Compare the sweeps in directories ``a`` and ``b`` (see the module text).

    ``rtol``, ``atol``: the tolerance on floats (default 0, 0: bit for bit).
    """
    from granstep.sweep import load_catalog

    rtol, atol = _check_tolerance("rtol", rtol), _check_tolerance("atol", atol)
    # The runs' names (and their paths for the frames) are all compare needs.
    need = ("name", "path") if frames else ("name",)
    ca, cb = load_catalog(a, require=need), load_catalog(b, require=need)
    names_a, names_b = set(ca["name"]), set(cb["name"])
    common = [c for c in ca.columns if c in cb.columns and c not in UNCOMPARED and c != "name"]
    joined = ca.select("name", *common).join(
        cb.select("name", *common), on="name", how="inner", suffix="__b"
    )
    out = SweepComparison(
        runs=joined.height,
        only_in_a=sorted(names_a - names_b),
        only_in_b=sorted(names_b - names_a),
        rtol=rtol,
        atol=atol,
        columns_only_in_a=[c for c in ca.columns if c not in cb.columns and c not in UNCOMPARED],
        columns_only_in_b=[c for c in cb.columns if c not in ca.columns and c not in UNCOMPARED],
    )
    for col in common:
        x, y = joined[col], joined[f"{col}__b"]
        diff = _largest_difference(x, y)
        if diff is not None:
            out.max_abs_diff[col] = diff
        same = _matches(x, y, rtol, atol)
        if not same.all():
            out.columns[col] = joined.filter(~same)["name"].to_list()
    for side, root, cat in (("A", a, ca), ("B", b, cb)):
        if "path" in cat.columns:
            out.runs_not_on_disk += [
                f"{side}: {name}"
                for name, path in zip(cat["name"], cat["path"], strict=True)
                if not (Path(root) / path).is_dir()
            ]
    if frames:
        sides = [("A", Path(a), _run_table(ca)), ("B", Path(b), _run_table(cb))]
        for name in sorted(names_a & names_b):
            parts = {side: _frame_parts(root / runs[name][0]) for side, root, runs in sides}
            missing = [
                f"{side}: {name}" for side, _, runs in sides if runs[name][1] and not parts[side]
            ]
            if missing:
                out.frames_missing += missing
                continue
            fa, fb = _frames(parts["A"]), _frames(parts["B"])
            out.frames_compared += 1
            if not _frames_match(fa, fb, rtol, atol, out.max_abs_diff):
                out.frames_differ.append(name)
    return out


def add_compare_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compare", help="are two sweep directories the same? (catalogs, optionally frames)"
    )
    p.add_argument("a", metavar="SWEEP_DIR_A")
    p.add_argument("b", metavar="SWEEP_DIR_B")
    p.add_argument("--frames", action="store_true", help="also compare every run's frames")
    p.add_argument(
        "--rtol",
        type=float,
        default=0.0,
        help="relative tolerance on floats: |a - b| <= atol + rtol |b| (default 0: exact)",
    )
    p.add_argument(
        "--atol", type=float, default=0.0, help="absolute tolerance on floats (default 0: exact)"
    )
    p.set_defaults(func=_handler)
    return p


def _handler(args: argparse.Namespace) -> int:
    try:
        result = compare_sweeps(args.a, args.b, frames=args.frames, rtol=args.rtol, atol=args.atol)
    except ValueError as e:
        # As every other command says it (cli.main): one line on stderr.
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(result.text())
    return 0 if result.identical else 1
