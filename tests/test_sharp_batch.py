"""Several sharp checks with their meshes made side by side (``meshes.conforming_meshes``,
``optim.verify.solve_all``): the same meshes and records as one at a time, whichever rank
made the mesh, and a refused mesh or a failed check leaves the others. Serial and
mpirun -n 2 (there the i-th mesh is made on rank i % 2)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from mpi4py import MPI

from dea_fenicsx import config, geometry
from dea_fenicsx.meshes import ConformingMeshParams, conforming_mesh, conforming_meshes
from dea_fenicsx.meshes.membrane import MembraneMeshParams, _generate, run_gmsh_all
from dea_fenicsx.optim import verify
from dea_fenicsx.optim.analysis import design_grid

COMM = MPI.COMM_WORLD


def _square(half: float, centre=(0.0, 0.0)) -> np.ndarray:
    x, y = centre
    return np.array([[x - half, y - half], [x + half, y - half], [x + half, y + half],
                     [x - half, y + half], [x - half, y - half]])  # fmt: skip


def _vertices(data) -> np.ndarray:
    """Every rank's owned vertices (m), gathered and sorted: the mesh whatever its partition."""
    owned = data.mesh.geometry.index_map().size_local
    x = np.concatenate(COMM.allgather(data.mesh.geometry.x[:owned, :2]))
    return x[np.lexsort(x.T)]


def _cells(data) -> int:
    return COMM.allreduce(data.mesh.topology.index_map(2).size_local, op=MPI.SUM)


def _count(data, name: str) -> int:
    dim = data.names[name][0]
    owned = data.cells(name, True) if dim == 2 else data.facets(name, True)
    return COMM.allreduce(owned.size, op=MPI.SUM)


@pytest.mark.mpi
def test_meshes_side_by_side_are_those_made_one_at_a_time():
    """Three meshes of a square with one, two and no electrodes: each the mesh
    ``conforming_mesh`` makes, vertex for vertex, with the same groups."""
    membrane = geometry.square(0.04)
    electrodes = [
        [[_square(0.008)]],
        [[_square(0.004, (-0.01, 0.0)), _square(0.003, (0.01, 0.005))]],
        [[]],
    ]
    params = [
        ConformingMeshParams(membrane, 2e-3, electrodes=e, targets=[(0.015, 0.0)])
        for e in electrodes
    ]
    made = conforming_meshes(COMM, params)
    for data, p in zip(made, params, strict=True):
        alone = conforming_mesh(COMM, p)
        assert data.names == alone.names and _cells(data) == _cells(alone)
        assert np.array_equal(_vertices(data), _vertices(alone))
        assert all(_count(data, n) == _count(alone, n) for n in data.names)
    assert "electrode" not in made[2].names and _count(made[1], "electrode") > 0
    assert [len(m.info["polygons"]) for m in made] == [1, 2, 0]


def test_a_refused_model_leaves_the_others():
    """``run_gmsh_all`` with a build gmsh refuses between two squares: its entry is the
    error (raised from the rank that built it, 1 under two ranks), the others are meshed."""

    def square(gmsh) -> dict:
        gmsh.model.occ.addRectangle(0.0, 0.0, 0.0, 1.0, 1.0)
        gmsh.model.occ.synchronize()
        _generate(gmsh, params)
        surfaces = [t for _, t in gmsh.model.getEntities(2)]
        gmsh.model.addPhysicalGroup(2, surfaces, 1)
        return {"membrane": (2, 1)}

    def refused(gmsh) -> dict:  # gmsh logs the error, _generate raises it
        gmsh.model.occ.addRectangle(0.0, 0.0, 0.0, 1.0, 1.0)
        gmsh.model.occ.addCurveLoop([12345])
        gmsh.model.occ.synchronize()
        _generate(gmsh, params)
        return {}

    params = MembraneMeshParams(n=4)
    made = run_gmsh_all(COMM, [(square, params), (refused, params), (square, params)])
    assert isinstance(made[1], RuntimeError) and "Unknown OpenCASCADE curve" in str(made[1])
    assert f"on rank {1 % COMM.size}" in str(made[1])
    for data in (made[0], made[2]):
        assert _cells(data) > 0 and data.names == {"membrane": (2, 1)}
    assert np.array_equal(_vertices(made[0]), _vertices(made[2]))


def _failing_steps():
    raise RuntimeError("no rings")
    yield  # a generator: it fails when started, as a check whose preparation fails


@pytest.mark.mpi
def test_solve_all_gives_each_check_its_record_or_its_error():
    """The contour's check, one that fails in its preparation and a polygon's check: the
    records of ``solve_steps`` one at a time (the mesh made on another rank only moves the
    partition: 1e-12), the failure in its place."""
    cfg = config.load("case1", {"mesh": {"n": 12}, "levelset": {"grid": 25}})
    grid = design_grid(cfg)
    phi = 0.006 - np.hypot(grid.X - 0.003, grid.Y)  # a disk, off centre
    disk = shapely.Point(-0.004, 0.002).buffer(0.007)

    def checks():
        return [
            verify.conforming_solve_steps(cfg, grid, phi),
            _failing_steps(),
            verify.polygons_solve_steps(cfg, disk),
        ]

    together = verify.solve_all(COMM, checks())
    assert isinstance(together[1], RuntimeError) and "no rings" in str(together[1])
    alone = [verify.solve_steps(COMM, c) for i, c in enumerate(checks()) if i != 1]
    for a, b in zip([together[0], together[2]], alone, strict=True):
        assert a["cells"] == b["cells"] and a["dofs"] == b["dofs"]
        assert a["objective_mm"] == pytest.approx(b["objective_mm"], rel=1e-12)
        assert a["targets_mm"] == pytest.approx(b["targets_mm"], rel=1e-12)
        assert a["electrode_area_fraction"] == pytest.approx(b["electrode_area_fraction"])
    # the disks' sharp electrodes: their areas on the 40 mm square
    assert together[2]["electrode_area_fraction"] == pytest.approx(disk.area / 0.04**2, rel=1e-3)
    assert together[0]["electrode_area_fraction"] == pytest.approx(
        np.pi * 0.006**2 / 0.04**2,
        rel=3e-2,  # the contour: chords of a 1.7 mm grid
    )


@pytest.mark.mpi
def test_a_triangle_model_after_a_quadrilateral_one_in_the_same_session():
    """gmsh's options are its session's: the quadrilateral models' subdivision must not
    reach the triangle models built after them on the same rank (models 0 and 2 on rank 0,
    1 and 3 on rank 1 under two ranks; all four in one session serially)."""
    membrane = geometry.square(0.04)
    electrodes = [[_square(0.008)]]
    params = [
        ConformingMeshParams(membrane, 3e-3, electrodes=electrodes, cell_type=cell_type)
        for cell_type in ("quadrilateral", "quadrilateral", "triangle", "triangle")
    ]
    made = conforming_meshes(COMM, params)
    for data, p in zip(made, params, strict=True):
        assert data.mesh.topology.cell_name() == p.cell_type
        alone = conforming_mesh(COMM, p)
        assert _cells(data) == _cells(alone)
        assert np.array_equal(_vertices(data), _vertices(alone))
