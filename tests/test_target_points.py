"""Target points on the conforming mesh whatever the electrode boundary does near them, and
a failed sharp check that keeps the run (issue 28, point 8); serial and mpirun -n 2."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import dolfinx.fem
import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import config, levelset
from dea_fenicsx.meshes import MembraneMeshParams, conforming_membrane, square_membrane
from dea_fenicsx.meshes.membrane import _generate, _run_gmsh
from dea_fenicsx.meshes.pinning import pin_targets
from dea_fenicsx.optim.analysis import design_grid
from dea_fenicsx.optim.transfer import bilinear_matrix
from dea_fenicsx.optim.verify import conforming_solve, conforming_solve_electrodes
from dea_fenicsx.state.points import PointFunctional

COMM = MPI.COMM_WORLD
CFG = config.replace(config.load("case1"), mesh_n=12, grid_n=41)
GRID = design_grid(CFG)
H = GRID.dx  # 1 mm
X, Y = np.meshgrid(GRID.x, GRID.y)
#: a grid node and a point inside a grid cell (m)
TARGETS = {"node": (3e-3, -2e-3), "cell": (3.37e-3, 1.71e-3)}
#: offsets of the level set (m): the boundary through the target, within 1e-9 m, 1e-6 m
#: (a thousandth of a millimetre) and a tenth of a grid spacing, on either side
OFFSETS = [-0.1 * H, -1e-3 * H, -1e-6 * H, 0.0, 1e-6 * H, 1e-3 * H, 0.1 * H]


def _disk(centre, radius):
    return radius - np.hypot(X - centre[0], Y - centre[1])


def _shape(name: str, t, offset: float) -> np.ndarray:
    """A level set whose zero contour passes through ``t`` at ``offset`` 0."""
    t = np.asarray(t)
    if name == "line":  # a straight boundary crossing the target
        return offset - (X - t[0]) * np.cos(0.4) - (Y - t[1]) * np.sin(0.4)
    if name == "disk":  # a disk through the target
        return _disk(t + 5e-3 * np.array([np.cos(2.0), np.sin(2.0)]), 5e-3 + offset)
    if name == "two-disks":  # two disks tangent to each other at the target
        return np.maximum(_disk(t - [4e-3, 0], 4e-3 + offset), _disk(t + [3e-3, 0], 3e-3 + offset))
    # a hole tangent to the target from inside the electrode
    return -_disk(t + [0.0, 2e-3], 2e-3 - offset)


SHAPES = ("line", "disk", "two-disks", "hole")


def _mesh(t, phi):
    params = MembraneMeshParams(
        length=CFG.side, n=CFG.mesh_n, targets=(t,), boundary_refinement=0.5, boundary_width=0.002
    )

    def inside(p):
        return bilinear_matrix(GRID.x, GRID.y, np.asarray(p)[:, :2]) @ phi.ravel() > 0

    return conforming_membrane(COMM, params, levelset.contours(phi, GRID), inside)


def test_pin_targets_snaps_inserts_and_splits():
    t = np.array([0.0, 0.0])
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    # a vertex within the tolerance snaps onto the target
    near = square + [1.0 + 1e-4, 1.0]
    (out,) = pin_targets([near], [t], 1e-3)
    assert len(out) == 4 and np.sum(np.all(out == t, axis=1)) == 1
    # an edge within the tolerance gets the target as a vertex between its ends
    (out,) = pin_targets([square + [1.0 + 1e-4, 0.5]], [t], 1e-3)
    assert len(out) == 5 and np.array_equal(out[4], t)
    # a ring that passes the target twice: two loops that touch there, the same area
    bow = np.array([[1e-4, 0.0], [1.0, 1.0], [1.0, -1.0], [-1e-4, 0.0], [-1.0, -1.0], [-1.0, 1.0]])
    loops = pin_targets([bow], [t], 1e-3)
    assert len(loops) == 2 and all(np.array_equal(q[0], t) and len(q) == 3 for q in loops)
    # farther than the tolerance: untouched
    (out,) = pin_targets([square + [1.1, 0.0]], [t], 1e-3)
    assert np.array_equal(out, square + [1.1, 0.0])


def test_a_gmsh_error_does_not_fail_the_next_mesh():
    """gmsh's logger outlived ``finalize()``: after one refused geometry every later mesh
    of the process failed with that error (the intuitive design's check after the
    optimised design's, for instance)."""
    params = MembraneMeshParams(n=4)

    def refused(gmsh) -> dict:
        gmsh.model.occ.addRectangle(0.0, 0.0, 0.0, 1.0, 1.0)
        gmsh.model.occ.addCurveLoop([12345])
        gmsh.model.occ.synchronize()
        _generate(gmsh, params)
        return {}

    with pytest.raises(RuntimeError, match="Unknown OpenCASCADE curve"):
        _run_gmsh(COMM, refused, params)
    assert square_membrane(COMM, params).num_cells > 0


@pytest.mark.mpi
@pytest.mark.parametrize("where", list(TARGETS))
@pytest.mark.parametrize("shape", SHAPES)
def test_targets_stay_vertices_near_the_boundary(shape, where):
    t = TARGETS[where]
    for offset in OFFSETS:
        data = _mesh(t, _shape(shape, t, offset))
        x = data.mesh.geometry.x[:, :2]
        dist = np.min(np.linalg.norm(x - t, axis=1)) if len(x) else np.inf
        assert COMM.allreduce(dist, op=MPI.MIN) < 1e-12 * CFG.side, (shape, offset)
        # the whole square is meshed and the point search finds the target's cell: the
        # point value of u = x is the target itself
        area = dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * data.dx))
        assert COMM.allreduce(area, op=MPI.SUM) == pytest.approx(CFG.side**2, rel=1e-12)
        V = dolfinx.fem.VectorFunctionSpace(data.mesh, ("Lagrange", 1))
        u = dolfinx.fem.Function(V)
        u.interpolate(lambda p: p[:2])
        points = PointFunctional(V, np.array([t]), np.arange(u.x.array.size, dtype=np.int32))
        assert points.values(u.x.array) == pytest.approx(np.array([t]), abs=1e-12)


@pytest.mark.mpi
def test_point_search_finds_a_vertex_moved_by_occ(monkeypatch):
    """Without the pinning, OCC moves the target's vertex (by 6.6e-10 m here) and DOLFINx's
    collision test misses the target: the point search still finds its cell."""
    import dea_fenicsx.meshes.conforming as conforming

    monkeypatch.setattr(conforming, "pin_tolerance", lambda size: 0.0)
    t = TARGETS["node"]
    for offset in (-1e-6 * H, 1e-6 * H):
        data = _mesh(t, _shape("disk", t, offset))
        x = data.mesh.geometry.x[:, :2]
        dist = np.min(np.linalg.norm(x - t, axis=1)) if len(x) else np.inf
        assert 0 < COMM.allreduce(dist, op=MPI.MIN) < 1e-7  # moved, not embedded
        V = dolfinx.fem.VectorFunctionSpace(data.mesh, ("Lagrange", 1))
        u = dolfinx.fem.Function(V)
        u.interpolate(lambda p: p[:2])
        points = PointFunctional(V, np.array([t]), np.arange(u.x.array.size, dtype=np.int32))
        assert points.values(u.x.array) == pytest.approx(np.array([t]), abs=1e-12)


# on two ranks too for the tangent disks (the mesh sweep above has every shape)
@pytest.mark.parametrize(
    "shape", [pytest.param(s, marks=[pytest.mark.mpi] if s == "two-disks" else []) for s in SHAPES]
)
def test_sharp_objective_near_the_boundary_is_continuous(shape):
    """The sharp objective of designs whose boundary passes through, near or a tenth of a
    grid spacing from the target: found and finite everywhere, the offsets within 1e-6 m
    within 0.015 mm of the boundary through the target, a tenth of a spacing within 0.115 mm
    (measured: 0.008 and 0.057 mm at most)."""
    t = TARGETS["node"]
    target = dataclasses.replace(CFG.targets[0], point=t)
    cfg = config.replace(CFG, targets=[target])
    j = [
        conforming_solve(cfg, GRID, _shape(shape, t, o), comm=COMM)["objective_mm"] for o in OFFSETS
    ]
    assert np.all(np.isfinite(j))
    at = OFFSETS.index(0.0)
    for o, value in zip(OFFSETS, j, strict=True):
        assert abs(value - j[at]) <= 0.015 + abs(o) / H * 1.0, (o, j)


def test_several_electrodes_with_the_target_on_a_boundary():
    """The positioner's target (0, 0) on electrode A's boundary (a disk through it, up to
    1e-6 m away) and near B's (a disk 0.1 grid spacing below it): every offset is solved,
    the load cases' sharp objectives within 0.015 mm of the boundary through the target."""
    cfg = config.replace(config.load("positioner"), mesh_n=12, grid_n=41)
    t = np.zeros(2)
    offsets = [o for o in OFFSETS if abs(o) < 0.1 * H]
    values = []
    for o in offsets:
        a = _disk(t - [5e-3, 0.0], 5e-3 + o)
        b = _disk(t + [0.0, -4.1e-3], 4e-3)
        record = conforming_solve_electrodes(cfg, GRID, [a, b], comm=COMM)
        values.append([c["objective_mm"] for c in record["load_cases"]])
    values = np.array(values)
    assert np.all(np.isfinite(values))
    assert np.abs(values - values[offsets.index(0.0)]).max() <= 0.015


def _shared(tmp_path: Path) -> Path:
    return Path(COMM.bcast(str(tmp_path), root=0))


OUTSIDE = "target points [[0.0, 0.0]] mm are outside the mesh"


def _fail(*args, **kwargs):
    raise ValueError(OUTSIDE)


@pytest.mark.mpi
def test_failed_sharp_check_keeps_the_run(tmp_path, monkeypatch, capsys):
    from dea_fenicsx.app.cli import main
    from dea_fenicsx.optim import verify

    # every sharp check's solve, after its mesh (the contour's and the masks')
    monkeypatch.setattr(verify, "_cold_record", _fail)
    out = _shared(tmp_path) / "run"
    args = ["--max-iter", "2", "--mesh", "12", "--grid", "41", "--no-report", "-q"]
    assert main(["optimize", "case1", "--out", str(out), *args]) == 0
    COMM.barrier()  # rank 0 writes result.json
    record = json.loads((out / "result.json").read_text())
    assert (
        OUTSIDE in record["conforming"]["error"] and "ValueError" in record["conforming"]["error"]
    )
    assert record["objective_sharp_mm"] is None and np.isfinite(record["objective_mm"])
    assert np.isfinite(record["improvement_smoothed_percent"]) and "improvement_error" in record
    for name in ("history.csv", "levelset.npz", "checkpoint.npz"):
        assert (out / name).exists()
    err = capsys.readouterr().err
    if COMM.rank == 0:
        assert "sharp check of the optimized design failed" in err and OUTSIDE in err
        assert "result.json keeps the smoothed values" in err
        assert "sharp check of the optimized design failed" in (out / "run.log").read_text()
    else:
        assert "sharp check" not in err


@pytest.mark.mpi
def test_failed_sharp_check_keeps_the_run_of_several_electrodes(tmp_path, monkeypatch, capsys):
    from dea_fenicsx.app.cli import main
    from dea_fenicsx.optim import verify

    monkeypatch.setattr(verify, "_load_cases_record", _fail)  # every check's, after its mesh
    out = _shared(tmp_path) / "run"
    args = ["--max-iter", "2", "--mesh", "12", "--grid", "41", "--no-report", "-q"]
    assert main(["optimize", "positioner", "--out", str(out), *args]) == 0
    COMM.barrier()
    record = json.loads((out / "result.json").read_text())
    for rec in (record, record["intuitive"]):
        assert OUTSIDE in rec["conforming"]["error"] and rec["objective_sharp_mm"] is None
    assert np.isfinite(record["objective_mm"]) and "improvement_error" in record
    assert np.isfinite(record["improvement_smoothed_percent"])
    assert all(np.isfinite(c["objective_mm"]) for c in record["load_cases"])
    assert (out / "levelsets.npz").exists() and (out / "history.csv").exists()
    err = capsys.readouterr().err
    if COMM.rank == 0:
        for design in ("optimized", "intuitive"):
            assert f"sharp check of the {design} design failed" in err
