"""Masks of a membrane with a hole on an outline other than a circle: the vertices on the
membrane's edge are snapped each onto its own ring (outline or hole), so the half-plane
is one wide island, its mask reads back as the region shapely cuts, and the sharp check
and ``solve --mask`` of it work; a mask gmsh cannot mesh is a clean error (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely

from dea_fenicsx import config, levelset
from dea_fenicsx.app import mask, maskcheck, polylines
from dea_fenicsx.optim.analysis import design_grid

#: A 40 mm square with a hole of radius 3 mm at (-6, 0) mm, a target on the right.
SQUARE_WITH_HOLE = """name = "sqh"
[membrane]
shape = "square"
[[membrane.holes]]
center_mm = [-6.0, 0.0]
radius_mm = 3.0
[[targets]]
point_mm = [8.0, 0.0]
direction = [1.0, 0.0]
[optimization]
area_fraction = 0.4
[mesh]
n = 12
[levelset]
grid = 41
"""


def _config(tmp_path: Path) -> tuple[Path, config.Config]:
    path = tmp_path / "sqh.toml"
    path.write_text(SQUARE_WITH_HOLE)
    return path, config.load(path)


def test_snap_keeps_each_vertex_on_its_own_ring_of_the_edge():
    """The membrane's hole ring snapped onto the outline-and-hole edge stays where it is:
    its first vertex is where the outline's parametrisation ends and the hole's begins,
    which the distance along the edge put on the outline's last vertex (60 mm away)."""
    hole = np.asarray(shapely.Point(-18.0, 0.0).buffer(9.0, 64).exterior.coords)
    outline = np.array([(-60.0, -60.0), (60.0, -60.0), (60.0, 60.0), (-60.0, 60.0), (-60, -60)])
    edge = shapely.MultiLineString([outline, hole])
    for ring in (hole, hole * (1 + 1e-12)):  # on the edge, and off it by round-off
        snapped = polylines.snap(ring, edge, 1e-6)
        assert np.abs(snapped - ring).max() < 1e-9
        on = shapely.distance(shapely.points(snapped), edge)
        np.testing.assert_allclose(on, 0.0, atol=1e-12)
    bottom = polylines.snap(np.array([[30.1, -60.0 + 1e-9]]), edge, 1e-6)
    # exactly on the axis-parallel frame, along it to round-off
    assert bottom[0, 1] == -60.0 and bottom[0, 0] == pytest.approx(30.1, abs=1e-12)


@pytest.mark.parametrize("configuration", ["reference", "prestretched"])
def test_the_half_plane_of_a_square_with_a_hole_is_one_wide_island(tmp_path, configuration):
    """The left half of the square less the hole (the frame's stretch of 3 prestretched):
    read back it is one island of shapely's area, no narrow part or gap, and passes."""
    _, cfg = _config(tmp_path)
    grid = design_grid(cfg)
    phi = levelset.half_plane(grid, (0.0, 0.0), (1.0, 0.0))
    drawn = mask.electrode_mask(grid, phi, cfg, configuration)
    back = maskcheck.read(mask.write_dxf(drawn, tmp_path / "mask.dxf"), cfg)
    assert back.configuration == configuration
    scale = cfg.prestretch if configuration == "prestretched" else 1.0
    left = shapely.box(-20, -20, 0, 20).difference(shapely.Point(-6, 0).buffer(3, 4096))
    # the contour cuts each of the four corners where the electrode meets the frame by
    # half a grid cell (its nodes on the edge hold 0); the cleaning moves 0.07 mm^2 more
    cut = 4 * 0.5 * (grid.dx * 1e3) ** 2
    assert back.electrode.area == pytest.approx((left.area - cut) * scale**2, rel=2e-4)
    out = maskcheck.check(back, maskcheck.terminals(cfg, configuration), 1.0, 10.0)
    assert out["islands"] == 1 and out["holes"] == 1
    assert out["feature_width_mm"]["value"] is None  # none up to the membrane's size
    assert out["gap_mm"]["value"] is None and out["pass"], out


def test_sharp_check_and_solve_mask_of_a_square_with_a_hole(tmp_path):
    """``solve --sharp`` of the intuitive design draws a mask that passes its check and
    scores a finite value near the level-set contour's; ``solve --mask`` of that file
    gives the same value."""
    from dea_fenicsx.app.cli import main

    path, _ = _config(tmp_path)
    run, record = tmp_path / "run", tmp_path / "sharp.json"
    argv = ["solve", str(path), "--sharp", "-q", "--out", str(run), "--json", str(record)]
    assert main(argv) == 0
    sharp = json.loads(record.read_text())
    check = sharp["mask_check"]
    assert check["pass"] and check["islands"] == 1, check
    assert np.isfinite(sharp["objective_sharp_mm"]) and sharp["objective_sharp_mm"] > 0
    assert sharp["objective_sharp_mm"] == pytest.approx(
        sharp["objective_levelset_sharp_mm"], rel=0.02
    )
    again = tmp_path / "mask.json"
    assert main(["solve", str(path), "--mask", str(run / "mask.dxf"), "--json", str(again)]) == 0
    rec = json.loads(again.read_text())
    assert rec["objective_sharp_mm"] == pytest.approx(sharp["objective_sharp_mm"], rel=1e-9)


def test_solve_mask_that_gmsh_cannot_mesh_is_an_error_naming_the_file(
    tmp_path, monkeypatch, capsys
):
    """gmsh's refusal inside the model's build (as of a mask whose hole ring ran out to the
    outline: 'Line Loop is not closed') is exit 2 with the file named, no traceback."""
    from dea_fenicsx.app.cli import main
    from dea_fenicsx.meshes import conforming

    path, cfg = _config(tmp_path)
    grid = design_grid(cfg)
    phi = levelset.half_plane(grid, (0.0, 0.0), (1.0, 0.0))
    dxf = mask.write_dxf(mask.electrode_mask(grid, phi, cfg, "reference"), tmp_path / "bad.dxf")

    def refused(*args, **kwargs):
        raise RuntimeError("Error: Line Loop is not closed")

    monkeypatch.setattr(conforming, "_conforming_model", refused)
    assert main(["solve", str(path), "--mask", str(dxf)]) == 2
    err = capsys.readouterr().err
    assert f"--mask {dxf}" in err and "cannot be meshed" in err
    assert "Line Loop is not closed" in err and "Traceback" not in err


def test_solve_mask_whose_solve_diverges_names_the_file(tmp_path, monkeypatch, capsys):
    """A mask's solve that diverges (driven past its limit) is exit 2 with the file named
    before the solver's reason (the reason alone before)."""
    from dea_fenicsx.app import sharpsolve
    from dea_fenicsx.app.cli import main
    from dea_fenicsx.state import SolverDivergedError

    path, cfg = _config(tmp_path)
    grid = design_grid(cfg)
    phi = levelset.half_plane(grid, (0.0, 0.0), (1.0, 0.0))
    dxf = mask.write_dxf(mask.electrode_mask(grid, phi, cfg, "reference"), tmp_path / "m.dxf")

    def diverged(*args, **kwargs):
        raise SolverDivergedError(6.968e3, 6.975e3, "DIVERGED_MAX_IT", 50)

    monkeypatch.setattr(sharpsolve.maskcheck, "score_file", diverged)
    assert main(["solve", str(path), "--mask", str(dxf)]) == 2
    err = capsys.readouterr().err
    assert f"--mask {dxf}: the mask's sharp solve failed, SNES diverged at 6.975 kV" in err
    assert "Traceback" not in err
