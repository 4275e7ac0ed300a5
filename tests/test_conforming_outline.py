"""The conforming mesh of any membrane (``meshes.conforming_mesh``) and the sharp check on
it (``optim.verify``): areas and boundary parts of a circle and of a rectangle with a hole
and free edges, the clamped parts looked up by name, and the circle with a concentric disk
electrode against the independent axisymmetric solution (tests/axisymmetric.py) at default
settings. Serial and mpirun -n 2."""

from __future__ import annotations

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import shapely
from axisymmetric import Model, solve
from mpi4py import MPI

from dea_fenicsx import config, geometry
from dea_fenicsx.meshes import ConformingMeshParams, conforming_mesh
from dea_fenicsx.optim.analysis import design_grid
from dea_fenicsx.optim.verify import conforming_solve
from dea_fenicsx.state.meshing import frame_facets

COMM = MPI.COMM_WORLD
B, A = 0.02, 0.01  # membrane and electrode radii (m)


def _integral(data, measure) -> float:
    one = dolfinx.fem.Constant(data.mesh, 1.0)
    local = dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure))
    return COMM.allreduce(local, op=MPI.SUM)


def _min_altitude(data) -> float:
    """The smallest altitude (m) of the local triangles (P1 geometry)."""
    x = data.mesh.geometry.x[:, :2]
    tri = x[data.mesh.geometry.dofmap.array.reshape(-1, 3)]
    e = [tri[:, (i + 1) % 3] - tri[:, i] for i in range(3)]
    area = 0.5 * np.abs(e[0][:, 0] * e[1][:, 1] - e[0][:, 1] * e[1][:, 0])
    longest = np.max([np.linalg.norm(v, axis=1) for v in e], axis=0)
    return float(np.min(2 * area / longest, initial=np.inf))


def _circle_ring(radius: float, n: int, centre=(0.0, 0.0)) -> np.ndarray:
    t = np.linspace(0.0, 2 * np.pi, n + 1)
    return np.c_[centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)]


@pytest.mark.mpi
def test_a_circle_with_an_electrode_reaching_its_edge():
    """The left half of the disk (a chain of chords along the arc, as a confined level
    set's contour): the electrode meets the exact arc, no slivers, the parts named."""
    arc = np.linspace(0.5 * np.pi, 1.5 * np.pi, 121)
    half = np.r_[np.c_[B * np.cos(arc), B * np.sin(arc)], [[0.0, -B], [0.0, B]]]
    params = ConformingMeshParams(
        geometry.circle(B), 1e-3, electrodes=[[half]], targets=[(0.008, 0)]
    )
    data = conforming_mesh(COMM, params)
    assert set(data.names) == {"electrode", "passive", "interface", "outer"}
    disk = _integral(data, data.dx)
    assert disk == pytest.approx(np.pi * B**2, rel=2e-3)
    electrode = _integral(data, data.dx(data.tag("electrode")))
    assert electrode == pytest.approx(disk / 2, rel=1e-9)  # the arc's own chords
    assert _integral(data, data.dS(data.tag("interface"))) == pytest.approx(2 * B, rel=1e-12)
    assert _integral(data, data.ds(data.tag("outer"))) == pytest.approx(2 * np.pi * B, rel=2e-3)
    # the target is a vertex of the mesh
    x = data.mesh.geometry.x[:, :2]
    near = np.min(np.linalg.norm(x - [0.008, 0.0], axis=1), initial=np.inf)
    assert COMM.allreduce(near, op=MPI.MIN) < 1e-12
    # no sliver between chords and arc: the smallest altitude of a cell is a fraction of
    # the boundary's element size (0.5 mm)
    assert COMM.allreduce(_min_altitude(data), op=MPI.MIN) > 0.1e-3


@pytest.mark.mpi
def test_a_rectangle_with_a_hole_keeps_its_free_parts_free():
    """40 x 20 mm clamped top and bottom, free left, right and the hole; an electrode disk
    across the hole: each part its length, the frame the clamped parts' facets only."""
    m = geometry.rectangle(
        0.04,
        0.02,
        holes=[geometry.Ring(center=(0.005, 0.0), radius=0.003)],
        clamped=["top", "bottom"],
    )
    ring = _circle_ring(0.006, 200, (0.005, 0.0))
    data = conforming_mesh(COMM, ConformingMeshParams(m, 1e-3, electrodes=[[ring]]))
    lengths = {"bottom": 0.04, "top": 0.04, "left": 0.02, "right": 0.02, "hole0": 2 * np.pi * 0.003}
    for name, length in lengths.items():
        assert _integral(data, data.ds(data.tag(name))) == pytest.approx(length, rel=5e-3), name
    ring_area = 0.5 * 200 * 0.006**2 * np.sin(2 * np.pi / 200)
    assert _integral(data, data.dx(data.tag("electrode"))) == pytest.approx(
        ring_area - np.pi * 0.003**2, rel=5e-3
    )
    cfg = config.from_dict(
        {
            "name": "slot",
            "membrane": {
                "shape": "rectangle",
                "width_mm": 40.0,
                "height_mm": 20.0,
                "holes": [{"center_mm": [5.0, 0.0], "radius_mm": 3.0}],
                "clamped": ["top", "bottom"],
            },
            "targets": [{"point_mm": [-10.0, 0.0], "direction": [1.0, 0.0]}],
        }
    )
    held = frame_facets(cfg, data)
    mid = dolfinx.mesh.compute_midpoints(data.mesh, 1, held)
    assert np.allclose(np.abs(mid[:, 1]), 0.01)  # top and bottom only
    assert COMM.allreduce(len(held), op=MPI.SUM) >= 2 * 40


@pytest.mark.mpi
def test_a_polygon_with_two_named_electrodes_one_leaving_it():
    """An L-shaped polygon with a square hole, clamped on edges 0 and 1: electrode a a
    rectangle reaching past the outline (clipped there), b a triangle; straight edges, so
    the areas are shapely's to round-off and each edge its own length."""
    outline = [(-0.02, -0.02), (0.02, -0.02), (0.02, 0.0), (0.0, 0.0), (0.0, 0.02), (-0.02, 0.02)]
    hole = [(-0.012, -0.012), (-0.008, -0.012), (-0.008, -0.008), (-0.012, -0.008)]
    m = geometry.polygon(outline, holes=[geometry.Ring(points=tuple(hole))], clamped=[0, 1])
    a = [(0.005, -0.015), (0.03, -0.015), (0.03, -0.005), (0.005, -0.005)]
    b = [(-0.015, 0.005), (-0.005, 0.005), (-0.01, 0.015)]
    params = ConformingMeshParams(m, 1.5e-3, electrodes=[[a], [b]], names=("a", "b"))
    data = conforming_mesh(COMM, params)
    region = shapely.Polygon(outline, [hole])
    for name, ring in (("a", a), ("b", b)):
        expected = region.intersection(shapely.Polygon(ring)).area
        area = _integral(data, data.dx(data.tag(f"electrode_{name}")))
        assert area == pytest.approx(expected, rel=1e-9), name
    assert _integral(data, data.dx) == pytest.approx(region.area, rel=1e-12)
    for i in range(6):
        length = shapely.LineString([outline[i], outline[(i + 1) % 6]]).length
        assert _integral(data, data.ds(data.tag(f"edge{i}"))) == pytest.approx(length, rel=1e-12)
    assert _integral(data, data.ds(data.tag("hole0"))) == pytest.approx(0.016, rel=1e-12)
    assert m.clamped == ("edge0", "edge1")


@pytest.mark.mpi
def test_the_sharp_check_leaves_free_edges_free():
    """A strip electrode X in (-14, -2) mm on the 40 x 20 mm rectangle with a hole at
    [1.5, 2]: clamped top and bottom only, the sharp solve is the smoothed one's (measured
    0.6 % apart); clamped all round, both are less than half of it (the free sides let the
    strip spread: measured -0.197 against -0.084 mm)."""
    from dea_fenicsx.optim.analysis import Problem

    sharp, smoothed = {}, {}
    for clamped in (("top", "bottom"), ("outer",)):
        cfg = config.from_dict(
            {
                "name": "slot",
                "membrane": {
                    "shape": "rectangle",
                    "width_mm": 40.0,
                    "height_mm": 20.0,
                    "holes": [{"center_mm": [5.0, 0.0], "radius_mm": 3.0}],
                    "clamped": list(clamped),
                    "prestretch": [1.5, 2.0],
                },
                "mesh": {"n": 24},
                "targets": [{"point_mm": [-10.0, 0.0], "direction": [1.0, 0.0]}],
            }
        )
        problem = Problem.build(cfg, COMM)
        grid = problem.grid
        phi = 0.006 - np.abs(grid.X + 0.008)
        problem.solve(phi)
        smoothed[clamped[0]] = float(problem.state.directional_displacements()[0] * 1e3)
        sharp[clamped[0]] = conforming_solve(cfg, grid, phi, comm=COMM)["objective_mm"]
    assert sharp["top"] == pytest.approx(smoothed["top"], rel=0.02)
    assert sharp["outer"] == pytest.approx(smoothed["outer"], rel=0.05)
    assert abs(sharp["outer"]) < 0.5 * abs(sharp["top"])


def _reference(cfg, radii: np.ndarray) -> np.ndarray:
    model = Model(
        mu=cfg.constants["mu"],
        kappa=cfg.constants["kappa"],
        permittivity=cfg.permittivity,
        thickness=cfg.thickness,
    )
    u = solve(model, B, cfg.prestretch, cfg.voltage, A).radial_displacement(radii)
    return u - (cfg.prestretch - 1) * radii


@pytest.mark.mpi
def test_sharp_check_of_a_concentric_disk_against_the_axisymmetric_solution():
    """The circle case's defaults (mesh 40, grid 81), a disk electrode of radius 10 mm as a
    level set: the conforming sharp solve's voltage-induced radial displacements at five
    radii within 0.5 % of the radial ODE's (measured 0.14-0.21 %)."""
    radii = np.array([4.0, 8.0, 12.0, 15.0, 18.0]) * 1e-3
    angles = np.linspace(0.4, 2.8, len(radii))
    directions = np.c_[np.cos(angles), np.sin(angles)]
    targets = [
        {"point_mm": (r * d * 1e3).tolist(), "direction": d.tolist()}
        for r, d in zip(radii, directions, strict=True)
    ]
    cfg = config.load("circle", overrides={"targets": targets})
    grid = design_grid(cfg)
    record = conforming_solve(cfg, grid, A - np.hypot(grid.X, grid.Y), comm=COMM)
    induced = np.array(record["targets_mm"]) * 1e-3
    np.testing.assert_allclose(induced, _reference(cfg, radii), rtol=5e-3)
    assert record["electrode_area_fraction"] == pytest.approx(0.25, rel=2e-3)


def test_bad_parameters_are_refused():
    m = geometry.circle(B)
    with pytest.raises(ValueError, match="inside the membrane"):
        ConformingMeshParams(m, 1e-3, targets=[(0.03, 0.0)])
    with pytest.raises(ValueError, match="names"):
        ConformingMeshParams(m, 1e-3, electrodes=[[], []])
    with pytest.raises(ValueError, match="size"):
        ConformingMeshParams(m, 0.0)


@pytest.mark.mpi
def test_a_clockwise_outline_with_a_circular_hole():
    """A CAD drawing's outline may run clockwise; a circular hole is always an OCC circle,
    counter-clockwise. OCC's booleans read the loops of a face turning different ways as a
    face of the hole: the electrode clipped to the membrane came out inside the hole and the
    hole was meshed as membrane (a lab's DXF: the sharp value 1.7e-15 mm for 0.26 mm, and a
    segfault in DOLFINx when a target was fragmented off the mesh). The electrode here is
    the left half with the hole's contour as its hole, as a mask read back draws it."""
    outline = [(-0.03, -0.015), (-0.03, 0.015), (0.03, 0.015), (0.03, -0.015)]  # clockwise
    hole = geometry.Ring(center=(-0.012, 0.0), radius=0.004)
    m = geometry.polygon(outline, holes=[hole], clamped=[1, 3])
    half = [(-0.03, -0.015), (0.0, -0.015), (0.0, 0.015), (-0.03, 0.015)]
    ring = _circle_ring(0.00399, 64, hole.center)
    data = conforming_mesh(COMM, ConformingMeshParams(m, 2e-3, electrodes=[[half, ring]]))
    hole_area = np.pi * 0.004**2  # the mesh's chords take 4 % of it
    assert _integral(data, data.dx) == pytest.approx(0.06 * 0.03 - hole_area, rel=2e-3)
    assert _integral(data, data.dx(data.tag("passive"))) == pytest.approx(0.03**2, rel=1e-9)
    assert _integral(data, data.ds(data.tag("hole0"))) == pytest.approx(0.008 * np.pi, rel=0.02)
