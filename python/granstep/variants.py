"""Solver variants on a sweep's own grains: does a faster setting change the answer?

``granstep variants SWEEP_DIR --solver relaxation=1.4 --seeds 0 1 2 --bonds 0 30
--out DIR`` collapses the sweep's deposits again, at the given Bond numbers,
with solver parameters changed for the collapse only (``runs.collapse(solver=)``),
ends them like the sweep did (same ``until``, same ``r_th``), analyses them like
the sweep did (same ``r_th`` and ``band``) and sets each beside the sweep's own
run of the same (seed, B): wall time, mean NLGS sweeps per step, and the
failure metrics with their differences. The seed-to-seed spread of the sweep at
that Bond number is the yardstick: a variant "does not change the answer" when
its differences are well inside it.

Output: ``DIR/variants.parquet`` (one row per pair) and a printed table.
Runs already complete in ``DIR/runs`` are reused (``granstep variants`` resumes).
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import polars as pl

from granstep import analysis
from granstep._run_files import read_parquet, read_run_meta
from granstep._validate import OUT_DIR_HELP
from granstep.analysis import write_parquet_atomic

__all__ = ["METRICS", "compare_solver", "main"]

#: The failure metrics compared, each over T or in degrees: the SPEC's alpha
#: and the failure line's (a block at t80 read at t90, docs/analysis.md).
METRICS = ("t0_T", "t_on_T", "tm_T", "t80_T", "t90_T", "alpha_deg", "alpha_line_deg")


def _parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"invalid --solver {pair!r} (FIELD=VALUE)")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def _mean_iterations(run_dir: Path) -> float:
    steps = read_parquet(run_dir / "steps.parquet", columns=["iterations"])
    return float(steps["iterations"].mean())  # type: ignore[arg-type]


def _variant_name(overrides: Mapping[str, Any]) -> str:
    return "-".join(f"{k}{v}" for k, v in sorted(overrides.items())) or "same"


def compare_solver(
    sweep_dir: str | Path,
    overrides: Mapping[str, Any],
    out: str | Path,
    seeds: Sequence[int] | None = None,
    bonds: Sequence[float] | None = None,
) -> pl.DataFrame:
    """Rerun the sweep's collapses of ``seeds`` x ``bonds`` (default: all) with
    ``overrides`` and return one row per (seed, B) with both runs' metrics.

    Columns: seed, bond, variant, wall_s_ref, wall_s_var, it_ref, it_var,
    end_ref, end_var, then for each metric m of :data:`METRICS` m_ref, m_var,
    d_m (var - ref) and sd_m (the sweep's std of m over its seeds at that B).
    """
    from granstep import runs
    from granstep.sweep import Sweep, deposit_dir, load_catalog, run_name

    root = Path(sweep_dir)
    sweep = Sweep.from_toml(root / "sweep.toml")
    if not overrides:
        raise ValueError("overrides: give at least one solver field to change")
    cat = load_catalog(root).filter(
        (pl.col("kind") == "collapse") & (pl.col("status") == "complete")
    )
    seeds = list(sweep.seeds if seeds is None else seeds)
    bonds = [float(b) for b in (sweep.bonds if bonds is None else bonds)]
    # The yardstick over the runs that failed, as the report's std; a catalog
    # made before a metric existed has no spread for it (null).
    failed = cat.filter(pl.col("failed").fill_null(False)) if "failed" in cat.columns else cat
    spread = failed.group_by("bond").agg(
        [
            (pl.col(m).std() if m in cat.columns else pl.lit(None, dtype=pl.Float64)).alias(m)
            for m in METRICS
        ]
    )
    out_root = Path(out)
    name = _variant_name(overrides)
    rows = []
    for seed in seeds:
        for bond in bonds:
            ref = cat.filter((pl.col("seed") == seed) & (pl.col("bond") == bond))
            if ref.height == 0:
                raise ValueError(
                    f"seeds/bonds: the sweep has no complete run B = {bond}, seed {seed}"
                )
            ref_row = ref.row(0, named=True)
            ref_dir = root / ref_row["path"]
            dep = deposit_dir(root, seed)
            var_dir = out_root / "runs" / name / run_name(bond, seed)
            # A damaged run.json is named, not taken for a missing run (the
            # kernel would then refuse the directory as holding one).
            meta = read_run_meta(var_dir) if (var_dir / "run.json").is_file() else {}
            if meta.get("status") == "complete":
                run = runs.open_run(var_dir)
            elif meta:
                run = runs.resume(var_dir)
            else:
                until = sweep.until_for(float(ref_row["T"]))
                kwargs: dict[str, Any] = {"until": until}
                if sweep.auto:
                    kwargs = {"until": "auto", "max_time": until, "stop_r_th": sweep.r_th}
                run = runs.collapse(dep, bond=bond, out=var_dir, solver=dict(overrides), **kwargs)
            m = analysis.failure(run, r_th=sweep.r_th, band=sweep.band).as_row()
            ref_m = analysis.failure(
                runs.open_run(ref_dir), r_th=sweep.r_th, band=sweep.band
            ).as_row()
            sd = spread.filter(pl.col("bond") == bond)
            row: dict[str, Any] = {
                "seed": seed,
                "bond": bond,
                "variant": name,
                "wall_s_ref": float(ref_row["wall_time_s"]),
                "wall_s_var": float(run.meta["wall_time_s"]),
                "it_ref": _mean_iterations(ref_dir),
                "it_var": _mean_iterations(Path(run.path)),
                "end_ref": float(ref_row["end_time"] or ref_row["until"]),
                "end_var": float(run.meta["end_time"]),
            }
            for key in METRICS:
                a, b = ref_m.get(key), m.get(key)
                row[f"{key}_ref"], row[f"{key}_var"] = a, b
                row[f"d_{key}"] = None if a is None or b is None else b - a
                row[f"sd_{key}"] = sd[key][0] if sd.height else None
            rows.append(row)
    table = pl.DataFrame(rows, infer_schema_length=None)
    write_parquet_atomic(table, out_root / "variants.parquet")
    return table


def format_table(table: pl.DataFrame) -> str:
    """Paired differences as plain text (one line per run, then the means)."""

    def f(v: Any, fmt: str) -> str:
        return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    lines = [
        f"{'seed':>4} {'B':>5} {'it ref':>7} {'it var':>7} {'wall ref':>9} {'wall var':>9} "
        + " ".join(f"{'d ' + k:>12}" for k in METRICS)
    ]
    for r in table.iter_rows(named=True):
        lines.append(
            f"{r['seed']:>4} {r['bond']:>5g} {r['it_ref']:>7.1f} {r['it_var']:>7.1f} "
            f"{r['wall_s_ref']:>9.1f} {r['wall_s_var']:>9.1f} "
            + " ".join(f"{f(r['d_' + k], '+.4f'):>12}" for k in METRICS)
        )
    lines.append("seed-to-seed std of the sweep at each B (the yardstick):")
    for bond in table["bond"].unique().sort().to_list():
        r = table.filter(pl.col("bond") == bond).row(0, named=True)
        lines.append(
            f"  B = {bond:g}: " + ", ".join(f"{k} {f(r['sd_' + k], '.4f')}" for k in METRICS)
        )
    return "\n".join(lines)


def add_variants_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "variants", help="rerun a sweep's collapses under another solver setting and compare"
    )
    p.add_argument("sweep_dir", metavar="SWEEP_DIR")
    p.add_argument("--solver", action="append", default=[], metavar="FIELD=VALUE", required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=None)
    p.add_argument("--bonds", type=float, nargs="+", default=None)
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help=OUT_DIR_HELP,
    )
    p.set_defaults(func=_handler)
    return p


def _handler(args: argparse.Namespace) -> int:
    table = compare_solver(
        args.sweep_dir, _parse_overrides(args.solver), args.out, seeds=args.seeds, bonds=args.bonds
    )
    print(format_table(table))
    print(f"wrote {Path(args.out) / 'variants.parquet'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="granstep")
    add_variants_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["variants", *(argv or [])])
    return int(args.func(args))
