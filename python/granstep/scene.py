"""The low-level Scene API: build a world of disks and walls, step it, read it back.

``granstep.Scene`` is the native ``granstep._core.Scene`` (a Rust
``cdsolver::World``) with ``contacts()`` as a polars DataFrame. Everything else
(parameters, ``add_disk``, ``add_wall``, ``step``, the numpy array properties,
``save`` / ``load``) is native; see ``granstep/_core.pyi`` for the signatures.

>>> from granstep import Scene
>>> s = Scene(dt=2e-4, friction=0.2)
>>> floor = s.add_wall(point=(0.0, 0.0), normal=(0.0, 1.0))
>>> i = s.add_disk(0.0, 0.0025 - 1e-9, 0.0025)
>>> s.step(50)
>>> s.contacts()["fn"][0]  # the disk's weight m g, in N  # doctest: +SKIP
"""

from __future__ import annotations

import polars as pl

from granstep import _core

__all__ = ["Scene", "CONTACT_COLUMNS"]

#: Columns of :meth:`Scene.contacts`, in order.
CONTACT_COLUMNS = ("i", "j", "wall", "fn", "ft", "gap", "nx", "ny", "bonded")


class Scene(_core.Scene):
    """A 2D world of rigid disks and half-plane walls in contact dynamics.

    Moreau-Jean theta scheme, nonlinear Gauss-Seidel contact solver, Coulomb
    friction and a cohesion threshold F_c = B m_ij |g| set by the Bond number
    ``bond`` (SPEC.md section 2). Units are SI.
    """

    __slots__ = ()

    def contacts(self) -> pl.DataFrame:
        """Last step's contacts, one row per contact.

        Columns: ``i``, ``j`` (Int64; ``j`` is a wall index when ``wall``),
        ``wall`` (Boolean), ``fn`` and ``ft`` (mean normal and tangential forces
        over the step, in N; ``fn > 0`` is compression), ``gap`` (predicted gap,
        in m; negative is overlap), ``nx``, ``ny`` (unit normal from j to i) and
        ``bonded`` (the pair is bonded after the step).
        """
        return pl.DataFrame(self._contacts_arrays())
