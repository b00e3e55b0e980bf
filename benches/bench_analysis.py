"""Time the full failure analysis of one synthetic 5572-grain, 300-frame run.

Usage: PYTHONPATH=python .venv/bin/python benches/bench_analysis.py [--repeat 3] [--lazy]

Target (issue 4): under 2 s wall time for ``analysis.failure`` on one run. The
run is a synthetic step (124 x 45 lattice cut to 5572 free grains, plus a row of
fixed floor grains) with velocities, as the recorder writes them; ``--lazy``
passes the frames as a LazyFrame, as a run directory scan would.
"""

from __future__ import annotations

import argparse
import time

from granstep import analysis
from granstep.synthetic import synthetic_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--lazy", action="store_true", help="pass the frames as a LazyFrame")
    args = parser.parse_args()

    t = time.perf_counter()
    run = synthetic_step(n_x=124, n_y=45, frames=300, n_grains=5572, alpha_deg=52.0)
    print(f"synthetic run: {run.frames.height} rows, built in {time.perf_counter() - t:.2f} s")
    frames = run.frames.lazy() if args.lazy else run.frames
    target = analysis.RunData(frames, run.meta, run.grains)
    best = float("inf")
    for i in range(args.repeat):
        t = time.perf_counter()
        m = analysis.failure(target)
        prop = analysis.propagation(target, m)
        wall = time.perf_counter() - t
        best = min(best, wall)
        print(
            f"run {i}: failure + propagation {wall:.3f} s "
            f"(t80/T = {m.t80_T:.3f}, alpha = {m.alpha_deg:.2f} deg, "
            f"{prop.height} propagation rows)"
        )
    verdict = "OK" if best < 2.0 else "SLOWER THAN TARGET"
    print(f"best wall time {best:.3f} s (target < 2 s): {verdict}")


if __name__ == "__main__":
    main()
