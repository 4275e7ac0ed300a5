"""Masks of membranes other than the square (``app.mask``), read back with ezdxf: the
electrode clipped to the membrane, the outline on ``FRAME`` and the holes on
``FRAME_HOLES``, in the prestretched configuration; with free edges placed by the solved
prestretched state (its area the integral of det F, not lambda_x lambda_y times the
reference's). Serial and mpirun -n 2 (rank 0 writes, every rank reads)."""

from __future__ import annotations

import ezdxf
import numpy as np
import pytest
import shapely
import ufl
from dolfinx import fem
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.app import mask
from dea_fenicsx.cases import intuitive_levelset
from dea_fenicsx.optim.analysis import Problem

COMM = MPI.COMM_WORLD


def _layers(path) -> dict[str, list[shapely.Polygon]]:
    """The closed polylines of each layer of a DXF, as shapely polygons (mm)."""
    out: dict[str, list[shapely.Polygon]] = {}
    for e in ezdxf.readfile(str(path)).modelspace().query("LWPOLYLINE"):
        if e.closed:
            pts = [(p[0], p[1]) for p in e.get_points("xy")]
            out.setdefault(e.dxf.layer, []).append(shapely.Polygon(pts))
    return out


def _written(problem: Problem, phi: np.ndarray, folder) -> tuple[dict, mask.Mask]:
    pre_map = mask.prestretch_map(problem.state)  # collective
    m = mask.electrode_mask(problem.grid, phi, problem.cfg, "prestretched", mapping=pre_map)
    folder = COMM.bcast(str(folder), root=0)
    if COMM.rank == 0:
        mask.write_masks(m, folder)
    COMM.barrier()
    return _layers(f"{folder}/mask.dxf"), m


@pytest.mark.mpi
def test_circle_mask_is_the_half_disk_in_the_stretched_disk(tmp_path):
    cfg = config.load("circle", overrides={"mesh.n": 16})
    problem = Problem.build(cfg, COMM)
    grid = problem.grid
    layers, m = _written(problem, intuitive_levelset(cfg, grid.X, grid.Y), tmp_path)
    (frame,) = layers["FRAME"]
    lam, radius_mm = 3.0, 20.0
    # the 256-gon of the disk, stretched 3 x 3 (all clamped: the frame's map)
    assert frame.area == pytest.approx(lam**2 * np.pi * radius_mm**2, rel=2e-4)
    electrode = shapely.union_all(layers["ELECTRODE"])
    assert electrode.area == pytest.approx(0.5 * frame.area, rel=2e-3)
    assert frame.buffer(1e-6).covers(electrode)  # clipped to the membrane
    assert "FRAME_HOLES" not in layers
    assert m.frame_half_mm == pytest.approx(lam * radius_mm, rel=1e-9)
    np.testing.assert_allclose(m.targets_mm, [[lam * 8.0, 0.0]], atol=1e-9)
    svg = (tmp_path / "mask.svg").read_text() if COMM.rank == 0 else ""
    assert COMM.rank or ('<path id="frame"' in svg and "<rect" not in svg)


@pytest.mark.mpi
def test_free_edges_and_hole_follow_the_solved_prestretch(tmp_path):
    """40 x 20 mm clamped top and bottom, free left, right and the hole, prestretch
    [1.5, 2]: the whole membrane electroded; the mask's membrane is int det F dA."""
    cfg = config.from_dict(
        {
            "name": "slot",
            "membrane": {
                "shape": "rectangle",
                "width_mm": 40.0,
                "height_mm": 20.0,
                "holes": [{"center_mm": [5.0, 0.0], "radius_mm": 3.0}],
                "clamped": ["top", "bottom"],
                "prestretch": [1.5, 2.0],
            },
            "mesh": {"n": 24},
            "targets": [{"point_mm": [-10.0, 0.0], "direction": [1.0, 0.0]}],
        }
    )
    problem = Problem.build(cfg, COMM)
    phi = np.full(problem.grid.shape, 0.01)  # cut to the membrane by the grid's region
    layers, m = _written(problem, phi, tmp_path)
    (frame,) = layers["FRAME"]
    (hole,) = layers["FRAME_HOLES"]
    membrane_mm2 = frame.area - hole.area
    state = problem.state
    u = fem.Function(state.V)
    u.x.array[:] = state.w_pre[state.V_to_W]
    F = ufl.Identity(2) + ufl.grad(u)
    solved = COMM.allreduce(fem.assemble_scalar(fem.form(ufl.det(F) * ufl.dx)), op=MPI.SUM) * 1e6
    homogeneous = 1.5 * 2.0 * (800.0 - np.pi * 9.0)
    # the free edges pull in: the solved area is well below the homogeneous one ...
    assert solved < 0.97 * homogeneous
    # ... and the mask's membrane is the solved one (the P1 chords of the hole aside)
    assert membrane_mm2 == pytest.approx(solved, rel=3e-3)
    electrode = shapely.union_all(layers["ELECTRODE"]).difference(
        shapely.union_all(layers.get("HOLES", []))
    )
    assert electrode.area == pytest.approx(membrane_mm2, rel=3e-3)
    assert m.area_mm2 == pytest.approx(electrode.area, rel=1e-9)


@pytest.mark.mpi
def test_points_just_off_a_curved_edge_take_their_closest_cell():
    """The 256-gon of the disk lies partly outside the P1 mesh of the disk (its chords): a
    linear field is extrapolated exactly there with ``nearest``, NaN without."""
    from dea_fenicsx import geometry
    from dea_fenicsx.app.post import point_values
    from dea_fenicsx.meshes import OutlineMeshParams, outline_membrane

    data = outline_membrane(COMM, OutlineMeshParams(geometry.circle(0.02), 2e-3))
    u = fem.Function(fem.VectorFunctionSpace(data.mesh, ("Lagrange", 1)))
    u.interpolate(lambda x: np.vstack([2 * x[0] + x[1] + 1e-3, -x[0] + 3 * x[1]]))
    points = mask.membrane_ring(geometry.circle(0.02).outline)[:-1]
    plain = point_values(u, points)
    assert np.isnan(plain[:, 0]).sum() > 10  # off the mesh
    found = point_values(u, points, nearest=True)
    exact = np.c_[2 * points[:, 0] + points[:, 1] + 1e-3, -points[:, 0] + 3 * points[:, 1]]
    np.testing.assert_allclose(found[:, :2], exact, rtol=0, atol=1e-12)


@pytest.mark.mpi
def test_a_masks_outlines_feed_the_conforming_mesh(tmp_path):
    """The circle's reference-configuration mask, read back from mask.dxf (mm), is a list
    of electrode rings for ``meshes.conforming_mesh``: its electrode cells cover the mask's
    area (the outline's chords along the disk's edge put back on the arc, which the 1 mm
    mesh's chords cut again: measured 0.024 %)."""
    from dea_fenicsx.meshes import ConformingMeshParams, conforming_mesh

    cfg = config.load("circle", overrides={"mesh.n": 16})
    problem = Problem.build(cfg, COMM)
    grid = problem.grid
    m = mask.electrode_mask(grid, intuitive_levelset(cfg, grid.X, grid.Y), cfg, "reference")
    folder = COMM.bcast(str(tmp_path), root=0)
    if COMM.rank == 0:
        mask.write_dxf(m, f"{folder}/mask.dxf")
    COMM.barrier()
    layers = _layers(f"{folder}/mask.dxf")
    rings = [np.asarray(p.exterior.coords) * 1e-3 for p in layers["ELECTRODE"]]
    rings += [np.asarray(p.exterior.coords) * 1e-3 for p in layers.get("HOLES", [])]
    params = ConformingMeshParams(cfg.membrane, 1e-3, electrodes=[rings])
    data = conforming_mesh(COMM, params)
    one = fem.Constant(data.mesh, 1.0)
    measure = ufl.Measure("dx", domain=data.mesh, subdomain_data=data.cell_tags)
    local = fem.assemble_scalar(fem.form(one * measure(data.tag("electrode"))))
    area_mm2 = COMM.allreduce(local, op=MPI.SUM) * 1e6
    assert area_mm2 == pytest.approx(m.area_mm2, rel=1e-3)
