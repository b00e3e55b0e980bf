"""Accelerations of the NLGS tried on one collapse step's contact problem.

Not part of the product: the record behind BENCHMARKS.md, "Session 11: two
more accelerations tried", for a reader who wants to rerun it. It solves the
warm collapse problem of `granstep bench` (the one Siconos is given) by a
Gauss-Seidel sweep in contact order, plain or accelerated, and prints the
sweeps each needs to reach Siconos' error (fc2d's natural-map residual over
|q|) at a few tolerances:

- Anderson mixing as granstep does it (type II over the 4-sweep outputs);
- a coarse correction: impulses of a uniform stress per cell of h x h mean
  diameters (3 unknowns a cell), Galerkin on the Delassus operator;
- an energy step over the last sweeps' increments D: r <- r + D c with
  D'^T W D c = -D'^T u, where D' = D but for the tangential rows of the
  sliding contacts (Petrov-Galerkin: a sliding contact's equation is
  u_n = 0, not u_t = 0); the same over Anderson's history;
- local passes (session 13): after each sweep, a few more over the
  contacts whose impulse changed most and their neighbours, alone and
  with the energy step (sweeps / sweep-equivalents of work);
- block solves along the loading chains (session 19): the contacts that
  change most and their neighbours solved as one block, the rest held
  (`chain_blocks`; with `free`, the bound of an exact block at no cost).

Needs numba beside granstep's own dependencies:

    python -m venv /tmp/exp && /tmp/exp/bin/pip install numba scipy polars
    PYTHONPATH=python /tmp/exp/bin/python benches/solver_experiments.py \\
        --deposit BENCH_OUT/runs/deposit-paper          # exports, then solves
    ... --problem problem.npz                           # a saved export
    ... --only chain                                    # some cases alone
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numba as nb
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

TOLS = (1.666e-4, 5e-5, 2e-5, 1e-5)


def export(deposit: Path, out: Path) -> None:
    """The bench's warm collapse problem (150 steps after the wall goes)."""
    from granstep import bench

    class Run:
        path = deposit

    base = bench._load_scene(Run)
    flowing = base.copy()
    bench._single_thread(flowing)
    flowing.remove_wall(bench._right_wall(Run))
    flowing.step(150)
    before = flowing.copy()
    bench._single_thread(before)
    stepped = flowing.copy()
    bench._single_thread(stepped)
    stepped.step()
    prob = bench._contact_problem(stepped, before)
    c = stepped.contacts()
    contact_point = (
        before.positions[c["i"].to_numpy()]
        + before.radii[c["i"].to_numpy()][:, None] * np.c_[c["nx"].to_numpy(), c["ny"].to_numpy()]
    )
    np.savez(
        out,
        nx=c["nx"].to_numpy(),
        ny=c["ny"].to_numpy(),
        contact_point=contact_point,
        mean_diameter=2 * before.radii.mean(),
        **prob,
    )


@nb.njit(cache=True)
def sweep_rows(r, ip, ix, vx, diag, q, mu, rows):
    """One projected Gauss-Seidel pass over the contacts `rows`, in that
    order (all of them in contact order: fc2d's NSGS sweep)."""
    for a in rows:
        n, t = 2 * a, 2 * a + 1
        un, ut = q[n], q[t]
        for p in range(ip[n], ip[n + 1]):
            un += vx[p] * r[ix[p]]
        for p in range(ip[t], ip[t + 1]):
            ut += vx[p] * r[ix[p]]
        rn = max(r[n] - un / diag[n], 0.0)
        r[n] = rn
        r[t] = min(max(r[t] - ut / diag[t], -mu[a] * rn), mu[a] * rn)


@nb.njit(cache=True)
def block_gauss_seidel(r, ip, ix, vx, diag, q, mu, rows, max_passes, rel_change):
    """Gauss-Seidel over the contacts `rows` alone, forward then backward,
    until a pass changes no impulse by more than `rel_change` of the
    block's largest (the block's own problem solved, the rest held fixed).
    Returns the passes made."""
    m = len(rows)
    for k in range(max_passes):
        biggest, change = 1e-300, 0.0
        for j in range(m):
            a = rows[j] if k % 2 == 0 else rows[m - 1 - j]
            n, t = 2 * a, 2 * a + 1
            un, ut = q[n], q[t]
            for p in range(ip[n], ip[n + 1]):
                un += vx[p] * r[ix[p]]
            for p in range(ip[t], ip[t + 1]):
                ut += vx[p] * r[ix[p]]
            rn = max(r[n] - un / diag[n], 0.0)
            rt = min(max(r[t] - ut / diag[t], -mu[a] * rn), mu[a] * rn)
            change = max(change, abs(rn - r[n]) + abs(rt - r[t]))
            biggest = max(biggest, rn)
            r[n], r[t] = rn, rt
        if change <= rel_change * biggest:
            return k + 1
    return max_passes


class Problem:
    def __init__(self, path: Path) -> None:
        d = np.load(path)
        self.mu = d["mu"].copy()
        m = 2 * len(self.mu)
        w = sp.coo_matrix((d["vals"], (d["rows"], d["cols"])), shape=(m, m)).tocsr()
        w.sum_duplicates()
        w.sort_indices()
        self.W, self.q, self.r_warm = w, d["q"].copy(), d["r_warm"].copy()
        self.diag = w.diagonal()
        self.every = np.arange(len(self.mu))
        self.n = np.c_[d["nx"], d["ny"]]
        self.t = np.c_[-d["ny"], d["nx"]]
        self.cp, self.dm = d["contact_point"], float(d["mean_diameter"])

    def sweep(self, r: np.ndarray) -> None:
        w = self.W
        sweep_rows(r, w.indptr, w.indices, w.data, self.diag, self.q, self.mu, self.every)

    def error(self, r: np.ndarray) -> float:
        """fc2d's error: |r - P_K(r - (u + mu |u_t| e_n))| / |q|."""
        u = self.W @ r + self.q
        rn, rt, un, ut = r[0::2], r[1::2], u[0::2], u[1::2]
        yn, yt = rn - (un + self.mu * np.abs(ut)), rt - ut
        pn, pt = yn.copy(), yt.copy()
        polar = self.mu * np.abs(yt) <= -yn
        mid = ~(np.abs(yt) <= self.mu * yn) & ~polar
        pn[polar] = pt[polar] = 0.0
        s = (yn[mid] + self.mu[mid] * np.abs(yt[mid])) / (1 + self.mu[mid] ** 2)
        pn[mid], pt[mid] = s, self.mu[mid] * s * np.sign(yt[mid])
        e = np.sqrt(((rn - pn) ** 2 + (rt - pt) ** 2).sum())
        return float(e / np.linalg.norm(self.q))

    def project(self, r: np.ndarray) -> None:
        rn = np.maximum(r[0::2], 0.0)
        r[0::2], r[1::2] = rn, np.clip(r[1::2], -self.mu * rn, self.mu * rn)

    def energy_step(self, r: np.ndarray, d: np.ndarray, petrov: bool = True) -> np.ndarray:
        """r + D c, c making the free rows' velocities vanish in span(D')."""
        rn, rt = r[0::2], r[1::2]
        test = d.copy()
        if petrov:
            sliding = (rn > 0) & (np.abs(rt) >= self.mu * rn * (1 - 1e-12))
            test[1::2][sliding] = 0.0
        g = test.T @ (self.W @ d)
        g += 1e-12 * np.trace(g) * np.eye(len(g))
        return r + d @ np.linalg.solve(g, -(test.T @ (self.W @ r + self.q)))

    def stress_modes(self, r: np.ndarray, h: float) -> sp.csr_matrix:
        """Impulses of a uniform stress per h x h cell on the compressed contacts."""
        rn, rt = r[0::2], r[1::2]
        idx = np.nonzero(rn > 0)[0]
        sliding = np.abs(rt[idx]) >= self.mu[idx] * rn[idx] * (1 - 1e-9)
        cx = np.floor((self.cp[idx, 0] - self.cp[:, 0].min()) / h).astype(int)
        cy = np.floor((self.cp[idx, 1] - self.cp[:, 1].min()) / h).astype(int)
        _, cell = np.unique(cx * (cy.max() + 1) + cy, return_inverse=True)
        n, t = self.n[idx], self.t[idx]
        rows, cols, vals = [], [], []
        for b, s in enumerate(([[1, 0], [0, 0]], [[0, 0], [0, 1]], [[0, 1], [1, 0]])):
            sn = n @ np.array(s, float).T
            vn, vt = (n * sn).sum(1), (t * sn).sum(1)
            vt = np.where(sliding, np.sign(rt[idx]) * self.mu[idx] * vn, vt)
            rows += [2 * idx, 2 * idx + 1]
            cols += [3 * cell + b] * 2
            vals += [vn, vt]
        shape = (len(r), 3 * (cell.max() + 1))
        return sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape
        )


def solve(pb: Problem, accelerate, max_sweeps: int = 600) -> dict[float, int | str]:
    """Sweeps to each tolerance; `accelerate(g, r, history)` may replace r
    (and count extra work in history["work"], sweeps: shown as
    "sweeps/work")."""
    r, found, history = pb.r_warm.copy(), {}, {}
    for g in range(1, max_sweeps + 1):
        before = r.copy()
        pb.sweep(r)
        history.setdefault("increments", []).append(r - before)
        history["increments"] = history["increments"][-8:]
        e = pb.error(r)
        for tol in TOLS:
            if tol not in found and e <= tol:
                work = history.get("work")
                found[tol] = g if work is None else f"{g}/{g + work:.0f}"
        if len(found) == len(TOLS):
            break
        if accelerate is not None:
            r = accelerate(g, r, history)
    return found


def anderson(depth: int, interval: int, energy: bool = False):
    """granstep's mixing, or (energy) the energy step over the same history."""

    def step(g, r, h):
        if g % interval:
            return r
        h.setdefault("z", pb.r_warm.copy())
        outs = h.setdefault("g", [])
        outs.append(r.copy())
        changes = h.setdefault("f", [])
        changes.append(r - h["z"])
        del outs[: -(depth + 1)], changes[: -(depth + 1)]
        if energy:
            d = [r - h["z"]] + [r - o for o in outs[:-1]] + [h["increments"][-1]]
            r = pb.energy_step(r, np.array(d).T)
        elif len(changes) > 1:
            fk = changes[-1]
            dm = np.array([fk - f for f in changes[:-1]]).T
            gamma = np.linalg.lstsq(dm, fk, rcond=None)[0]
            r = outs[-1] - sum(c * (outs[-1] - o) for c, o in zip(gamma, outs[:-1], strict=True))
        h["z"] = r.copy()
        return r

    return step


def increments(depth: int, every: int, petrov: bool = True):
    def step(g, r, h):
        if g % every:
            return r
        return pb.energy_step(r, np.array(h["increments"][-depth:]).T, petrov)

    return step


def changed_rows(above: float, rings: int):
    """The contacts whose last change exceeds `above` times the mean, with
    those `rings` contacts away through a shared body (a function of the
    solve's history)."""
    w = pb.W
    touching = (abs(w[0::2, :][:, 0::2]) + abs(w[1::2, :][:, 1::2])).tocsr()

    def rows(h) -> np.ndarray:
        dr = h["increments"][-1]
        change = dr[0::2] ** 2 + dr[1::2] ** 2
        chosen = change > above * change.mean()
        for _ in range(rings):
            chosen = (touching @ chosen.astype(float)) > 0
        return np.nonzero(chosen)[0].astype(np.int64)

    return rows


def energy_step_every(every: int, g: int, r: np.ndarray, h: dict) -> np.ndarray:
    """The Petrov-Galerkin energy step over the last two sweeps' increments,
    every `every` sweeps (0: never), counted as 1/4 sweep of work."""
    if every and g % every == 0:
        r = pb.energy_step(r, np.array(h["increments"][-2:]).T)
        h["work"] += 0.25
    return r


def local_passes(above: float, passes: int, rings: int, energy_every: int = 0):
    """After each sweep, `passes` more over the contacts whose change exceeds
    `above` times the mean (and those `rings` contacts away through a shared
    body); with `energy_every`, the Petrov-Galerkin energy step over the last
    two sweeps' increments every that many sweeps. Counts the work in sweeps
    (a local pass over m of k contacts: m / k; an energy step: 1/4)."""
    w = pb.W
    changed = changed_rows(above, rings)

    def step(g, r, h):
        rows = changed(h)
        for _ in range(passes):
            sweep_rows(r, w.indptr, w.indices, w.data, pb.diag, pb.q, pb.mu, rows)
        h["work"] = h.get("work", 0.0) + passes * len(rows) / len(pb.mu)
        return energy_step_every(energy_every, g, r, h)

    return step


def chain_blocks(above, rings, max_passes, energy_every=0, free=False, rel_change=1e-3):
    """Block Gauss-Seidel along the loading chains (session 19): after each
    sweep, the contacts whose change exceeds `above` times the mean (and
    `rings` contacts around them) are solved as one block to convergence
    (forward-backward passes until `rel_change`), the rest held. With
    `free`, the block's work is not counted: the bound of an exact block
    solve at no cost. With `energy_every`, the Petrov-Galerkin energy step
    over the last two sweeps' increments as granstep makes it."""
    w = pb.W
    changed = changed_rows(above, rings)

    def step(g, r, h):
        rows = changed(h)
        # Along a chain from the top: the rows in the order of height.
        rows = rows[np.argsort(-pb.cp[rows, 1], kind="stable")]
        passes = block_gauss_seidel(
            r, w.indptr, w.indices, w.data, pb.diag, pb.q, pb.mu, rows, max_passes, rel_change
        )
        h.setdefault("work", 0.0)
        h.setdefault("block_rows", []).append(len(rows))
        if not free:
            h["work"] += passes * len(rows) / len(pb.mu)
        return energy_step_every(energy_every, g, r, h)

    return step


def stress_cells(cell_diameters: float, every: int):
    def step(g, r, h):
        if g % every:
            return r
        p = pb.stress_modes(r, cell_diameters * pb.dm)
        wc = (p.T @ (pb.W @ p)).tocsc()
        wc = wc + sp.identity(p.shape[1]) * 1e-10 * wc.diagonal().max()
        r = r + p @ spl.spsolve(wc, -(p.T @ (pb.W @ r + pb.q)))
        pb.project(r)
        return r

    return step


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--deposit", type=Path, help="a bench deposit run to export from")
    src.add_argument("--problem", type=Path, help="an exported problem (.npz)")
    ap.add_argument("--save", type=Path, default=Path("collapse-problem.npz"))
    ap.add_argument("--only", default="", help="the cases whose name contains this text")
    a = ap.parse_args()
    if a.deposit is not None:
        export(a.deposit, a.save)
        a.problem = a.save
    pb = Problem(a.problem)
    print(f"{len(pb.mu)} contacts; sweeps to Siconos' error at {TOLS}", file=sys.stderr)
    cases = {
        "plain NSGS": None,
        "Anderson (2, 4), granstep's": anderson(2, 4),
        "stress cells 5 d, every 10": stress_cells(5, 10),
        "energy step, Galerkin, 3 increments, every 4": increments(3, 4, petrov=False),
        "energy step, Petrov-Galerkin, 2 increments, every 4": increments(2, 4),
        "energy step, Petrov-Galerkin, 3 increments, every 4": increments(3, 4),
        "energy step, Petrov-Galerkin, 8 increments, every 8": increments(8, 8),
        "energy step over Anderson's (2, 4) history": anderson(2, 4, energy=True),
        "PG energy step, 4 increments, every 3": increments(4, 3),
        "PG energy step, last increment, every 3": increments(1, 3),
        "local passes: 4 over > 3x mean and 2 rings": local_passes(3, 4, 2),
        "local passes: 2 over > 10x mean and 1 ring": local_passes(10, 2, 1),
        "local passes (4, 3x, 2 rings) + PG energy every 4": local_passes(3, 4, 2, 4),
        "local passes (2, 10x, 1 ring) + PG energy every 4": local_passes(10, 2, 1, 4),
        "PG energy step, 2 increments, every 5 (granstep's default)": increments(2, 5),
        "chain blocks > 10x, 1 ring, exact, free (bound)": chain_blocks(10, 1, 2000, free=True),
        "chain blocks > 3x, 2 rings, exact, free (bound)": chain_blocks(3, 2, 2000, free=True),
        "chain blocks > 1x, 2 rings, exact, free (bound)": chain_blocks(1, 2, 2000, free=True),
        "chain blocks > 10x, 1 ring, exact": chain_blocks(10, 1, 2000),
        "chain blocks > 3x, 2 rings, exact": chain_blocks(3, 2, 2000),
        "chain blocks > 3x, 2 rings, 20 passes": chain_blocks(3, 2, 20),
        "chain blocks > 10x, 1 ring, exact + PG energy every 5": chain_blocks(10, 1, 2000, 5),
        "chain blocks > 3x, 2 rings, exact + PG energy every 5": chain_blocks(3, 2, 2000, 5),
        "chain blocks > 3x, 2 rings, exact, free + PG energy 5 (bound)": chain_blocks(
            3, 2, 2000, 5, free=True
        ),
    }
    cases = {name: acc for name, acc in cases.items() if a.only in name}
    for name, acc in cases.items():
        found = solve(pb, acc)
        cells = "  ".join(f"{found.get(t, '-'):>7}" for t in TOLS)
        print(f"{name:54s} {cells}", flush=True)
