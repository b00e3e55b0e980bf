"""Views of a run beyond the paper's figures: VTK for ParaView, animations, force chains.

* :func:`to_vtk` writes one VTK XML PolyData file (``.vtp``) per frame, the grains
  as points with ``radius``, ``velocity``, ``cumulative_displacement`` and
  ``contact_count``, and the contact-force network as lines with
  ``normal_force`` and ``tangential_force``, plus a ``.pvd`` time series.
* :func:`animate` draws the grains as true-size disks on the grey scale of figure 1
  (white below r_th d, black above 1.4 r_th d) into an MP4 (ffmpeg) or a GIF (pillow).
* :func:`fig_force_chains` draws the contact-force network of one frame.

**Contacts are recomputed, not read.** The run format stores no contacts, so the
contacts of a frame are those of *one* contact-dynamics step of a
:class:`granstep.Scene` built from the frame: positions, velocities, radii, the
glued floor grains, the walls (floor y = 0, left wall x = 0, and the right wall
x = R for a deposit), the run's Bond number and solver parameters. That step has
no warm start (the NLGS starts from zero impulses) and no bond memory (every
closed pair is newly bonded, no open pair is), so forces in a statically
indeterminate packing are *a* solution of the contact problem, not necessarily
the one the run carried; the network's geometry and the magnitude of the forces
are right, their distribution among redundant contacts is approximate.

Glued grains are not recorded in the frames (they never move): their positions
are rebuilt as the deposit lays them, side by side on y = 0 from x = 0 in id
order (centre x = sum of the previous diameters + r, y = r).
"""

from __future__ import annotations

import argparse
import base64
import math
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np
import polars as pl
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from granstep import analysis
from granstep._validate import OUT_DIR_HELP
from granstep.atomic import write_atomic, write_text_atomic

__all__ = [
    "FrameContacts",
    "add_animate_parser",
    "add_vtk_parser",
    "animate",
    "fig_force_chains",
    "frame_contacts",
    "glued_positions",
    "scene_from_frame",
    "scene_kwargs",
    "to_vtk",
    "write_vtp",
]

PathLike = str | os.PathLike[str]


# ---------------------------------------------------------------------------
# Scenes from frames
# ---------------------------------------------------------------------------


def scene_kwargs(solver: Mapping[str, Any], **overrides: Any) -> dict[str, Any]:
    """``granstep.Scene`` keywords from a run's ``config["solver"]`` table.

    ``bond_number`` becomes ``bond``; unknown keys are dropped; ``overrides`` win.
    """
    from granstep.scene import Scene

    # The Scene's own keyword names (its params dict), so the list lives in one place.
    keys = Scene().params
    kw = {k: solver[k] for k in keys if k in solver}
    if "bond_number" in solver:
        kw["bond"] = solver["bond_number"]
    if "gravity" in kw:
        kw["gravity"] = tuple(float(g) for g in kw["gravity"])
    kw.update(overrides)
    return kw


def glued_positions(radii: np.ndarray) -> np.ndarray:
    """Centres (m) of glued floor grains laid side by side on y = 0 from x = 0, in order."""
    r = np.asarray(radii, dtype=float)
    x = np.cumsum(2.0 * r) - r
    return np.column_stack([x, r])


def scene_from_frame(
    meta: Mapping[str, Any],
    grains: pl.DataFrame,
    frame: pl.DataFrame,
    *,
    bond: float | None = None,
    right_wall: bool | None = None,
    keep: np.ndarray | None = None,
    overlap_d: float = 0.05,
) -> tuple[Any, np.ndarray]:
    """A :class:`granstep.Scene` holding one recorded frame of a run.

    # Arguments
    * ``meta``: run.json (``config`` with ``solver`` and ``width``, ``d``, ``bond``, ``kind``).
    * ``grains``: the grains table (id, radius, fixed); ids must be 0..n-1.
    * ``frame``: one frame's rows (id, x, y, vx, vy, omega) for the free grains.
    * ``bond``: Bond number of the scene (default: the run's).
    * ``right_wall``: add the wall x = R (default: for a deposit only).
    * ``keep``: boolean mask over the grains table of the grains to add (default all).
    * ``overlap_d``: initial overlap tolerated, in d (recorded frames overlap slightly).

    # Returns
    ``(scene, ids)``: the scene (walls: floor, left, then right if any) and the
    grain id of each scene body (scene body k is grain ``ids[k]``).
    """
    from granstep.scene import Scene

    cfg = meta.get("config", {})
    d = float(meta["d"])
    g = grains.sort("id")
    ids_all = g["id"].to_numpy().astype(np.int64)
    if not np.array_equal(ids_all, np.arange(ids_all.size)):
        raise ValueError("grains: ids must be 0..n-1 in body-set order")
    radius = g["radius"].to_numpy()
    fixed = g["fixed"].to_numpy()
    pos = np.full((ids_all.size, 2), np.nan)
    vel = np.zeros((ids_all.size, 3))
    pos[fixed] = glued_positions(radius[fixed])
    f = frame.sort("id")
    fid = f["id"].to_numpy().astype(np.int64)
    pos[fid, 0], pos[fid, 1] = f["x"].to_numpy(), f["y"].to_numpy()
    for k, col in enumerate(("vx", "vy", "omega")):
        if col in f.columns:
            vel[fid, k] = f[col].to_numpy()
    mask = np.ones(ids_all.size, bool) if keep is None else np.asarray(keep, bool).copy()
    missing = mask & ~np.isfinite(pos[:, 0])
    if missing.any():
        raise ValueError(f"frame: no position for {int(missing.sum())} free grain(s)")
    kw = scene_kwargs(
        cfg.get("solver", {}),
        bond=float(meta.get("bond", 0.0) if bond is None else bond),
        max_initial_overlap=overlap_d * d,
    )
    scene = Scene(**kw)
    ids = np.flatnonzero(mask)
    for i in ids:
        k = scene.add_disk(float(pos[i, 0]), float(pos[i, 1]), float(radius[i]), bool(fixed[i]))
        if not fixed[i]:
            scene.set_velocity(k, float(vel[i, 0]), float(vel[i, 1]), float(vel[i, 2]))
    scene.add_wall(point=(0.0, 0.0), normal=(0.0, 1.0))
    scene.add_wall(point=(0.0, 0.0), normal=(1.0, 0.0))
    if right_wall if right_wall is not None else meta.get("kind") == "deposit":
        width = float(cfg.get("width", meta.get("R")))
        scene.add_wall(point=(width, 0.0), normal=(-1.0, 0.0))
    return scene, ids


@dataclass(frozen=True)
class FrameContacts:
    """The grains and contacts of one frame (contacts from one recomputed step).

    ``grains``: id, x, y, radius, fixed, vx, vy (m, m/s) at the frame (before the
    step). ``contacts``: i, j (grain ids; j = -1 for a wall), wall (wall index
    or -1), fn, ft (N), nx, ny (normal from j to i), and ``px``, ``py``: the
    other end of the contact's line (j's centre, or the contact point on the wall).
    """

    t: float
    grains: pl.DataFrame
    contacts: pl.DataFrame


def frame_contacts(run: Any, frame: int = -1, *, bond: float | None = None) -> FrameContacts:
    """The contact network of recorded frame ``frame`` (index; -1 the last), recomputed.

    See the module docstring for the approximation (one step, no warm start,
    no bond memory).
    """
    rows = run.frame(frame) if hasattr(run, "frame") else _frame_of(run, frame)
    return _contacts_of(run.meta, run.grains, rows, bond=bond)


def _frame_of(run: Any, index: int) -> pl.DataFrame:
    frames = run.frames.lazy()
    numbers = frames.select(pl.col("frame").unique().sort()).collect()["frame"]
    return frames.filter(pl.col("frame") == numbers[index]).collect()


def _contacts_of(
    meta: Mapping[str, Any], grains: pl.DataFrame, rows: pl.DataFrame, *, bond: float | None
) -> FrameContacts:
    if rows.height == 0:
        raise ValueError("frame: no rows")
    scene, ids = scene_from_frame(meta, grains, rows, bond=bond)
    pos0 = scene.positions.copy()
    vel0 = scene.velocities.copy()
    radius, fixed = scene.radii.copy(), scene.fixed.copy()
    scene.step(1)
    c = scene.contacts()
    i = c["i"].to_numpy()
    j = c["j"].to_numpy()
    wall = c["wall"].to_numpy()
    nx, ny = c["nx"].to_numpy(), c["ny"].to_numpy()
    # other end: j's centre, or the contact point on the wall (i's centre - r_i n)
    jj = np.where(wall, 0, j)
    px = np.where(wall, pos0[i, 0] - radius[i] * nx, pos0[jj, 0])
    py = np.where(wall, pos0[i, 1] - radius[i] * ny, pos0[jj, 1])
    contacts = pl.DataFrame(
        {
            "i": ids[i].astype(np.int64),
            "j": np.where(wall, -1, ids[jj]).astype(np.int64),
            "wall": np.where(wall, j, -1).astype(np.int64),
            "fn": c["fn"].to_numpy(),
            "ft": c["ft"].to_numpy(),
            "nx": nx,
            "ny": ny,
            "px": px,
            "py": py,
        }
    )
    table = pl.DataFrame(
        {
            "id": ids.astype(np.int64),
            "x": pos0[:, 0],
            "y": pos0[:, 1],
            "radius": radius,
            "fixed": fixed,
            "vx": vel0[:, 0],
            "vy": vel0[:, 1],
        }
    )
    return FrameContacts(t=float(rows["t"][0]), grains=table, contacts=contacts)


# ---------------------------------------------------------------------------
# VTK XML PolyData
# ---------------------------------------------------------------------------


def _b64(array: np.ndarray) -> str:
    """VTK inline binary: base64 of (UInt64 byte count header + little-endian data)."""
    raw = np.ascontiguousarray(array).astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
    return base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")


_VTK_TYPES = {
    np.dtype(np.float64): "Float64",
    np.dtype(np.int64): "Int64",
    np.dtype(np.int32): "Int32",
    np.dtype(np.uint8): "UInt8",
}


def _data_array(name: str, array: np.ndarray) -> str:
    a = np.asarray(array)
    if a.dtype == bool:
        a = a.astype(np.uint8)
    a = a.astype(np.float64) if a.dtype.kind == "f" else a.astype(np.int64)
    ncomp = 1 if a.ndim == 1 else a.shape[1]
    return (
        f'<DataArray type="{_VTK_TYPES[a.dtype]}" Name={quoteattr(name)} '
        f'NumberOfComponents="{ncomp}" format="binary">{_b64(a.ravel())}</DataArray>'
    )


def write_vtp(
    path: PathLike,
    points: np.ndarray,
    point_data: Mapping[str, np.ndarray],
    verts: np.ndarray,
    lines: np.ndarray,
    cell_data: Mapping[str, np.ndarray],
) -> Path:
    """Write a VTK XML PolyData file (inline base64 binary, header UInt64) atomically.

    ``points``: (n, 3) coordinates; ``verts``: point index of each vertex cell;
    ``lines``: (m, 2) point indices of each line cell. VTK orders cells as verts
    then lines, so each ``cell_data`` array has ``len(verts) + len(lines)`` rows.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(verts, dtype=np.int64).ravel()
    ln = np.asarray(lines, dtype=np.int64).reshape(-1, 2)
    n_cells = v.size + ln.shape[0]
    for name, arr in point_data.items():
        if len(arr) != pts.shape[0]:
            raise ValueError(f"point_data[{name!r}]: {len(arr)} rows for {pts.shape[0]} points")
    for name, arr in cell_data.items():
        if len(arr) != n_cells:
            raise ValueError(f"cell_data[{name!r}]: {len(arr)} rows for {n_cells} cells")
    parts = [
        '<?xml version="1.0"?>',
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">',
        "<PolyData>",
        f'<Piece NumberOfPoints="{pts.shape[0]}" NumberOfVerts="{v.size}" '
        f'NumberOfLines="{ln.shape[0]}" NumberOfStrips="0" NumberOfPolys="0">',
        "<PointData>",
        *(_data_array(k, a) for k, a in point_data.items()),
        "</PointData>",
        "<CellData>",
        *(_data_array(k, a) for k, a in cell_data.items()),
        "</CellData>",
        "<Points>",
        _data_array("Points", pts),
        "</Points>",
        "<Verts>",
        _data_array("connectivity", v),
        _data_array("offsets", np.arange(1, v.size + 1, dtype=np.int64)),
        "</Verts>",
        "<Lines>",
        _data_array("connectivity", ln.ravel()),
        _data_array("offsets", 2 * np.arange(1, ln.shape[0] + 1, dtype=np.int64)),
        "</Lines>",
        "</Piece>",
        "</PolyData>",
        "</VTKFile>",
    ]
    return write_text_atomic(Path(path), "\n".join(parts) + "\n")


def _cumulative(run: Any) -> pl.DataFrame:
    """Path length since t = 0 (m) of every free grain at every frame: t, id, dr."""
    return analysis.displacement_field(run, displacement="path").select("t", "id", "dr")


def _frame_vtp(fc: FrameContacts, dr: pl.DataFrame, path: Path) -> Path:
    g = fc.grains.join(dr.select("id", "dr"), on="id", how="left").with_columns(
        pl.col("dr").fill_null(0.0)
    )
    c = fc.contacts
    n = g.height
    count = np.zeros(n, np.int64)
    index = {int(k): m for m, k in enumerate(g["id"].to_list())}
    ci = np.array([index[int(k)] for k in c["i"].to_list()], dtype=np.int64)
    cj = np.array(
        [index[int(k)] if k >= 0 else -1 for k in c["j"].to_list()], dtype=np.int64
    ).reshape(-1)
    np.add.at(count, ci, 1)
    np.add.at(count, cj[cj >= 0], 1)
    on_wall = cj < 0
    n_wall = int(on_wall.sum())
    # wall contacts end on an extra point (the contact point on the wall)
    end = cj.copy()
    end[on_wall] = n + np.arange(n_wall)
    zeros = np.zeros(n + n_wall)
    pts = np.column_stack(
        [
            np.concatenate([g["x"].to_numpy(), c["px"].to_numpy()[on_wall]]),
            np.concatenate([g["y"].to_numpy(), c["py"].to_numpy()[on_wall]]),
            zeros,
        ]
    )
    vel = np.column_stack(
        [
            np.concatenate([g["vx"].to_numpy(), np.zeros(n_wall)]),
            np.concatenate([g["vy"].to_numpy(), np.zeros(n_wall)]),
            zeros,
        ]
    )
    pad = np.zeros(n_wall)
    point_data = {
        "grain_id": np.concatenate([g["id"].to_numpy(), -np.ones(n_wall, np.int64)]),
        "radius": np.concatenate([g["radius"].to_numpy(), pad]),
        "velocity": vel,
        "cumulative_displacement": np.concatenate([g["dr"].to_numpy(), pad]),
        "contact_count": np.concatenate([count, np.zeros(n_wall, np.int64)]),
        "fixed": np.concatenate(
            [g["fixed"].to_numpy().astype(np.int64), np.ones(n_wall, np.int64)]
        ),
    }
    nv = np.zeros(n)
    cell_data = {
        "normal_force": np.concatenate([nv, c["fn"].to_numpy()]),
        "tangential_force": np.concatenate([nv, c["ft"].to_numpy()]),
        "is_contact": np.concatenate([np.zeros(n, np.int64), np.ones(c.height, np.int64)]),
    }
    return write_vtp(
        path, pts, point_data, np.arange(n), np.column_stack([ci, end]).reshape(-1, 2), cell_data
    )


def to_vtk(run: Any, out_dir: PathLike, every: int = 1, bond: float | None = None) -> Path:
    """Write ``out_dir/frame_NNNNN.vtp`` for every ``every``-th frame and ``out_dir/run.pvd``.

    Each ``.vtp`` holds the grains as points (one vertex cell each, first) with
    point data ``grain_id``, ``radius`` (m), ``velocity`` (m/s, 3-vector, z = 0),
    ``cumulative_displacement`` (path length since t = 0, m; 0 for glued grains),
    ``contact_count`` and ``fixed``; then the contacts as line cells (grain centre
    to grain centre, or to the contact point on a wall, an extra point with
    ``grain_id`` -1) with cell data ``normal_force`` and ``tangential_force`` (N;
    0 on the vertex cells) and ``is_contact``. Contacts are recomputed (module
    docstring). The ``.pvd`` lists the files with their times (s). Returns the
    ``.pvd`` path. In ParaView: open ``run.pvd``, Glyph the points by ``radius``
    (or the Point Gaussian representation), Tube the lines by ``normal_force``.
    """
    if int(every) < 1:
        raise ValueError(f"every must be >= 1, got {every!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    numbers = run.frames.select(pl.col("frame").unique().sort()).collect()["frame"].to_list()
    cum = _cumulative(run)
    entries = []
    grains = run.grains
    for number in numbers[:: int(every)]:
        rows = run.frames.filter(pl.col("frame") == number).collect()
        fc = _contacts_of(run.meta, grains, rows, bond=bond)
        name = f"frame_{int(number):05d}.vtp"
        _frame_vtp(fc, cum.filter(pl.col("t") == fc.t), out / name)
        entries.append(f'<DataSet timestep="{fc.t!r}" part="0" file={quoteattr(name)}/>')
    pvd = "\n".join(
        [
            '<?xml version="1.0"?>',
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
            "<Collection>",
            *entries,
            "</Collection>",
            "</VTKFile>",
        ]
    )
    return write_text_atomic(out / "run.pvd", pvd + "\n")


# ---------------------------------------------------------------------------
# Drawing
# ---------------------------------------------------------------------------


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _disks(ax: Axes, x: np.ndarray, y: np.ndarray, r: np.ndarray, **kw: Any) -> EllipseCollection:
    """True-size disks in data units (the same drawing as figures' snapshots)."""
    coll = EllipseCollection(
        widths=2 * r,
        heights=2 * r,
        angles=np.zeros_like(r),
        units="xy",
        offsets=np.column_stack([x, y]),
        offset_transform=ax.transData,
        **kw,
    )
    ax.add_collection(coll, autolim=False)
    return coll


def _writer_for(out: Path, fps: int) -> tuple[Any, Path]:
    """An ffmpeg writer for .mp4 when ffmpeg is on PATH, else pillow and a .gif path."""
    from matplotlib import animation

    if out.suffix.lower() == ".mp4" and shutil.which("ffmpeg"):
        return animation.FFMpegWriter(fps=fps), out
    return animation.PillowWriter(fps=fps), out.with_suffix(".gif")


def animate(
    run: Any,
    out: PathLike,
    fps: int = 25,
    r_th: float = 0.2,
    every: int = 1,
    dpi: int = 100,
    displacement: str = "path",
) -> Path:
    """Animate a run: grains as true-size disks, grey by cumulative displacement.

    The grey scale is that of figure 1: white below ``r_th`` d, black above
    1.4 ``r_th`` d. One animation frame per ``every``-th recorded frame, ``fps``
    frames per second. ``out`` ending in ``.mp4`` is written with ffmpeg if it
    is on PATH; otherwise (or for any other suffix) a GIF with pillow, at
    ``out`` with the suffix ``.gif``. Written atomically. Returns the path written.
    """
    if int(every) < 1 or int(fps) < 1:
        raise ValueError(f"every and fps must be >= 1, got {every!r}, {fps!r}")
    r = analysis.as_run(run)
    d = float(r.meta["d"])
    T = float(r.meta["T"])
    field = analysis.displacement_field(r, displacement=displacement)
    times = field["t"].unique().sort().to_numpy()[:: int(every)]
    first = field.filter(pl.col("t") == times[0]).sort("id")
    ids = first["id"].to_numpy()
    radii = _radii(r, ids)
    xy = field.filter(pl.col("t").is_in(times.tolist())).sort("t", "id")
    x_all, y_all = xy["x"].to_numpy() / d, xy["y"].to_numpy() / d
    fig = _figure(8.0, 8.0 * _aspect(x_all, y_all) + 0.8)
    ax = fig.add_subplot()
    ax.set_xlim(float(x_all.min()) - 1, float(x_all.max()) + 1)
    ax.set_ylim(-1.0, float(y_all.max()) + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("$x\\,/\\,d$")
    ax.set_ylabel("$y\\,/\\,d$")
    if r.grains is not None and "fixed" in r.grains.columns:
        fixed = r.grains.filter(pl.col("fixed")).sort("id")
        if fixed.height:
            gp = glued_positions(fixed["radius"].to_numpy()) / d
            keep = gp[:, 0] <= float(x_all.max()) + 2
            _disks(
                ax,
                gp[keep, 0],
                gp[keep, 1],
                fixed["radius"].to_numpy()[keep] / d,
                facecolors="0.45",
                edgecolors="none",
            )
    norm = Normalize(vmin=r_th, vmax=1.4 * r_th, clip=True)
    coll = _disks(
        ax,
        first["x"].to_numpy() / d,
        first["y"].to_numpy() / d,
        radii / d,
        array=first["dr_d"].to_numpy(),
        cmap="Greys",
        norm=norm,
        edgecolors="0.6",
        linewidths=0.2,
    )
    cb = fig.colorbar(coll, ax=ax, shrink=0.6, extend="both")
    cb.set_label(f"$\\Delta r_i\\,/\\,d$ ({displacement})")
    title = ax.set_title("", loc="left", fontsize=9)
    target = Path(out)
    writer, target = _writer_for(target, int(fps))

    def fill(tmp: str) -> None:
        with writer.saving(fig, tmp, dpi):
            for t in times:
                snap = field.filter(pl.col("t") == t).sort("id")
                coll.set_offsets(np.column_stack([snap["x"].to_numpy(), snap["y"].to_numpy()]) / d)
                coll.set_array(snap["dr_d"].to_numpy())
                title.set_text(f"$t/T$ = {t / T:.3f},  $r_{{th}}$ = {r_th:g} d")
                writer.grab_frame()

    write_atomic(target, fill, suffix=target.suffix)
    return target


def _aspect(x: np.ndarray, y: np.ndarray) -> float:
    w = float(x.max() - x.min()) + 2
    h = float(y.max()) + 2
    return min(max(h / w, 0.15), 1.5)


def _radii(run: analysis.RunData, ids: np.ndarray) -> np.ndarray:
    d = float(run.meta["d"])
    if run.grains is None or "radius" not in run.grains.columns:
        return np.full(ids.size, 0.5 * d)
    table = pl.DataFrame({"id": ids.astype(np.int64)}).join(
        run.grains.select(pl.col("id").cast(pl.Int64), "radius"), on="id", how="left"
    )
    return table["radius"].fill_null(0.5 * d).to_numpy()


def fig_force_chains(
    run: Any,
    frame: int | str = -1,
    *,
    max_width: float = 3.0,
    bond: float | None = None,
) -> Figure:
    """The contact-force network of one frame: segments between contacting centres.

    ``frame`` is a recorded frame index (-1: the last, the deposit at rest) or
    ``"tm"``: the frame at t_m of ``analysis.failure(run)`` (a collapse at its
    peak rate). Line width is proportional to the normal force (the largest
    compression gets ``max_width`` points); tensile contacts (fn < 0, cohesion)
    are drawn in red. Contacts are recomputed (module docstring).
    """
    index = _frame_index(run, frame)
    fc = frame_contacts(run, index, bond=bond)
    d = float(run.meta["d"])
    g, c = fc.grains, fc.contacts
    fig = _figure(8.0, 8.0 * _aspect(g["x"].to_numpy() / d, g["y"].to_numpy() / d) + 0.8)
    ax = fig.add_subplot()
    _disks(
        ax,
        g["x"].to_numpy() / d,
        g["y"].to_numpy() / d,
        g["radius"].to_numpy() / d,
        facecolors=np.where(g["fixed"].to_numpy(), "0.6", "0.93").tolist(),
        edgecolors="0.75",
        linewidths=0.2,
    )
    fn = c["fn"].to_numpy()
    ix = {int(k): m for m, k in enumerate(g["id"].to_list())}
    ci = np.array([ix[int(k)] for k in c["i"].to_list()], dtype=np.int64)
    start = np.column_stack([g["x"].to_numpy()[ci], g["y"].to_numpy()[ci]]) / d
    end = np.column_stack([c["px"].to_numpy(), c["py"].to_numpy()]) / d
    scale = float(np.max(np.abs(fn))) if fn.size else 1.0
    widths = max_width * np.abs(fn) / (scale if scale > 0 else 1.0)
    colors = np.where(fn >= 0, "k", "tab:red").tolist()
    ax.add_collection(
        LineCollection(np.stack([start, end], axis=1), linewidths=widths, colors=colors)
    )
    free = ~g["fixed"].to_numpy()
    x, y = g["x"].to_numpy()[free] / d, g["y"].to_numpy()[free] / d
    ax.set_xlim(min(float(x.min()), 0.0) - 1, float(x.max()) + 2)
    ax.set_ylim(-1.0, float(y.max()) + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("$x\\,/\\,d$")
    ax.set_ylabel("$y\\,/\\,d$")
    T = float(run.meta.get("T") or math.nan)
    ax.set_title(
        f"{run.meta.get('kind', 'run')} B = {float(run.meta.get('bond', 0.0)):g}, "
        f"t/T = {fc.t / T:.3f}: {c.height} contacts, max $f_n$ = {scale:.3g} N "
        "(recomputed, one step)",
        fontsize=9,
        loc="left",
    )
    return fig


def _frame_index(run: Any, frame: int | str) -> int:
    if frame != "tm":
        return int(frame)
    tm = analysis.failure(run).tm
    if tm is None:
        raise ValueError("frame='tm': the run has no t_m (no grain passed the threshold)")
    times = run.frames.select(pl.col("t").unique().sort()).collect()["t"].to_numpy()
    return int(np.argmin(np.abs(times - tm)))


# ---------------------------------------------------------------------------
# CLI: granstep vtk RUN_DIR --out DIR ; granstep animate RUN_DIR --out FILE
# ---------------------------------------------------------------------------


def add_vtk_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``vtk`` (handler in ``func``)."""
    p = subparsers.add_parser("vtk", help="write a run as VTK PolyData (.vtp + .pvd) for ParaView")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument(
        "--out",
        required=True,
        help=OUT_DIR_HELP,
    )
    p.add_argument("--every", type=int, default=1, help="write every n-th frame")
    p.set_defaults(func=_vtk_handler)
    return p


def _vtk_handler(args: argparse.Namespace) -> int:
    from granstep.runs import open_run

    pvd = to_vtk(open_run(args.run_dir), args.out, every=args.every)
    print(f"wrote {pvd}")
    return 0


def add_animate_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``animate`` (handler in ``func``)."""
    p = subparsers.add_parser("animate", help="animate a run (MP4 with ffmpeg, else GIF)")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument(
        "--out",
        required=True,
        help="output file (.mp4 or .gif; missing parent directories are created)",
    )
    p.add_argument("--fps", type=int, default=25)
    p.add_argument("--r-th", type=float, default=0.2, help="threshold in units of d")
    p.add_argument("--every", type=int, default=1, help="draw every n-th frame")
    p.set_defaults(func=_animate_handler)
    return p


def _animate_handler(args: argparse.Namespace) -> int:
    from granstep.runs import open_run

    path = animate(open_run(args.run_dir), args.out, fps=args.fps, r_th=args.r_th, every=args.every)
    print(f"wrote {path}")
    return 0
