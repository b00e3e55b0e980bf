"""Views: VTK PolyData read back with VTK, the animation's frame count, force chains."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

import granstep
from granstep import views


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[granstep.Run, granstep.Run]:
    root = tmp_path_factory.mktemp("views")
    cfg = granstep.StepConfig.demo().replace(grains=120, width=0.05)
    dep = granstep.deposit(cfg, seed=1, out=root / "dep")
    run = granstep.collapse(dep, bond=5, until=0.03, out=root / "col")
    return dep, run


def test_glued_positions_lie_side_by_side_on_the_floor() -> None:
    r = np.array([0.002, 0.0025, 0.003])
    xy = views.glued_positions(r)
    np.testing.assert_allclose(xy[:, 0], [0.002, 0.0065, 0.012])
    np.testing.assert_allclose(xy[:, 1], r)


def test_vtk_holds_every_grain_and_contact(
    tiny: tuple[granstep.Run, granstep.Run], tmp_path: Path
) -> None:
    vtk_xml = pytest.importorskip("vtkmodules.vtkIOXML")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    _, run = tiny
    pvd = views.to_vtk(run, tmp_path / "vtk", every=10)
    files = sorted((tmp_path / "vtk").glob("frame_*.vtp"))
    n_frames = run.frames.select(pl.col("frame").n_unique()).collect().item()
    assert len(files) == len(range(0, n_frames, 10))
    assert all(f.name in pvd.read_text() for f in files)
    n_grains = run.grains.height
    fc = views.frame_contacts(run, 0)
    reader = vtk_xml.vtkXMLPolyDataReader()
    reader.SetFileName(str(files[0]))
    reader.Update()
    poly = reader.GetOutput()
    assert poly.GetNumberOfVerts() == n_grains
    assert poly.GetNumberOfLines() == fc.contacts.height > 0
    n_wall = int((fc.contacts["j"] < 0).sum())
    assert poly.GetNumberOfPoints() == n_grains + n_wall
    pdata, cdata = poly.GetPointData(), poly.GetCellData()
    ids = vtk_to_numpy(pdata.GetArray("grain_id"))[:n_grains]
    assert sorted(ids.tolist()) == list(range(n_grains))
    radius = vtk_to_numpy(pdata.GetArray("radius"))[:n_grains]
    expected = run.grains.sort("id")["radius"].to_numpy()
    np.testing.assert_allclose(radius[np.argsort(ids)], expected)
    assert vtk_to_numpy(pdata.GetArray("velocity")).shape == (n_grains + n_wall, 3)
    assert np.all(vtk_to_numpy(pdata.GetArray("cumulative_displacement")) == 0.0)  # t = 0
    fn = vtk_to_numpy(cdata.GetArray("normal_force"))[n_grains:]
    np.testing.assert_allclose(fn, fc.contacts["fn"].to_numpy())
    count = vtk_to_numpy(pdata.GetArray("contact_count"))
    assert count.sum() == 2 * fc.contacts.height - n_wall
    assert cdata.GetArray("tangential_force") is not None


def test_write_vtp_refuses_mismatched_cell_data(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cell_data"):
        views.write_vtp(
            tmp_path / "x.vtp",
            np.zeros((2, 3)),
            {},
            np.arange(2),
            np.array([[0, 1]]),
            {"f": np.zeros(2)},
        )


def test_animation_writes_one_frame_per_recorded_frame(
    tiny: tuple[granstep.Run, granstep.Run], tmp_path: Path
) -> None:
    from PIL import Image

    _, run = tiny
    out = views.animate(run, tmp_path / "anim.gif", fps=10, every=3)
    n_frames = run.frames.select(pl.col("frame").n_unique()).collect().item()
    with Image.open(out) as im:
        assert im.n_frames == len(range(0, n_frames, 3))


@pytest.mark.parametrize("which", ["deposit", "collapse"])
def test_force_chain_figure_is_written(
    tiny: tuple[granstep.Run, granstep.Run], tmp_path: Path, which: str
) -> None:
    dep, run = tiny
    fig = views.fig_force_chains(dep, -1) if which == "deposit" else views.fig_force_chains(run, 5)
    out = tmp_path / f"{which}.png"
    fig.savefig(out)
    assert out.stat().st_size > 5000
