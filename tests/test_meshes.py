"""Tests of the membrane mesh builders (dea_fenicsx.meshes); serial and mpirun -n 2."""

from __future__ import annotations

import dolfinx
import dolfinx.cpp
import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx.meshes import (
    MembraneMeshParams,
    MeshData,
    conforming_membrane,
    read_mesh,
    square_membrane,
    write_mesh,
)

COMM = MPI.COMM_WORLD
L = 0.04
HALF = L / 2

# a disk of radius 10 mm as a 200-gon, and its exact polygon area
_THETA = np.linspace(0.0, 2 * np.pi, 201)[:-1]
DISK = 0.01 * np.column_stack([np.cos(_THETA), np.sin(_THETA)])
DISK_AREA = 0.5 * 200 * 0.01**2 * np.sin(2 * np.pi / 200)
DISK_PERIMETER = 200 * 2 * 0.01 * np.sin(np.pi / 200)
# the half-plane X < 0, as a closed contour along the frame
LEFT = np.array([[0.0, -HALF], [0.0, HALF], [-HALF, HALF], [-HALF, -HALF]])


def in_disk(x):
    return np.hypot(x[:, 0], x[:, 1]) < 0.01


def in_left(x):
    return x[:, 0] < 0.0


def integrate(data: MeshData, measure) -> float:
    one = dolfinx.fem.Constant(data.mesh, 1.0)
    local = dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure))
    return COMM.allreduce(local, op=MPI.SUM)


def area(data: MeshData, name: str | None = None) -> float:
    return integrate(data, data.dx if name is None else data.dx(data.tag(name)))


def frame_length(data: MeshData) -> float:
    """Length of the "frame" facets, checked to be exactly the facets on the square boundary."""
    facets = data.facets("frame")
    mid = dolfinx.mesh.compute_midpoints(data.mesh, 1, facets)[:, :2]
    assert np.allclose(np.max(np.abs(mid), axis=1), HALF, rtol=0, atol=1e-12)
    assert integrate(data, data.ds) == pytest.approx(integrate(data, data.ds(data.tag("frame"))))
    return integrate(data, data.ds(data.tag("frame")))


def global_count(data: MeshData, name: str, dim: int) -> int:
    get = data.cells if dim == data.mesh.topology.dim else data.facets
    return COMM.allreduce(len(get(name, owned_only=True)), op=MPI.SUM)


def is_vertex(data: MeshData, point, tol=1e-12 * L) -> bool:
    x = data.mesh.geometry.x[:, :2]
    dist = np.min(np.linalg.norm(x - np.asarray(point), axis=1)) if len(x) else np.inf
    return COMM.allreduce(dist, op=MPI.MIN) < tol


def cell_sizes(data: MeshData):
    """(midpoints (k, 2), diameters (k,)) of the owned cells."""
    tdim = data.mesh.topology.dim
    cells = np.arange(data.mesh.topology.index_map(tdim).size_local, dtype=np.int32)
    mid = dolfinx.mesh.compute_midpoints(data.mesh, tdim, cells)[:, :2]
    return mid, dolfinx.cpp.mesh.h(data.mesh._mesh, tdim, cells)


def mean_size(data: MeshData, select) -> float:
    mid, h = cell_sizes(data)
    sel = select(mid)
    total = COMM.allreduce(float(np.sum(h[sel])), op=MPI.SUM)
    count = COMM.allreduce(int(np.sum(sel)), op=MPI.SUM)
    assert count > 0
    return total / count


# --------------------------------------------------------------------------- square


SQUARE_VARIANTS = {
    "tri": {},
    "quad": {"cell_type": "quadrilateral"},
    "tri-p2": {"degree": 2},
    "structured-right": {"structured": True},
    "structured-crossed": {"structured": True, "diagonal": "crossed"},
    "structured-quad": {"structured": True, "cell_type": "quadrilateral"},
}


@pytest.fixture(scope="module", params=list(SQUARE_VARIANTS))
def square(request):
    kwargs = SQUARE_VARIANTS[request.param]
    return kwargs, square_membrane(COMM, MembraneMeshParams(n=20, **kwargs))


@pytest.mark.mpi
def test_square_area_names_and_cell_type(square):
    kwargs, data = square
    assert data.names == {"membrane": (2, 1), "frame": (1, 2)}
    assert area(data) == pytest.approx(L**2, rel=1e-12)
    assert area(data, "membrane") == pytest.approx(L**2, rel=1e-12)
    assert global_count(data, "membrane", 2) == data.num_cells
    assert data.mesh.topology.cell_type.name == kwargs.get("cell_type", "triangle")
    assert data.mesh.geometry.cmap.degree == kwargs.get("degree", 1)
    if kwargs.get("structured"):
        factor = {"right": 2, "crossed": 4}[kwargs.get("diagonal", "right")]
        expected = 20 * 20 * (factor if "cell_type" not in kwargs else 1)
        assert data.num_cells == expected


@pytest.mark.mpi
def test_square_frame_facets_on_boundary(square):
    _, data = square
    # frame_length checks that the "frame" facets are exactly those on the boundary
    assert frame_length(data) == pytest.approx(4 * L, rel=1e-12)
    assert integrate(data, data.ds) == pytest.approx(4 * L, rel=1e-12)
    assert global_count(data, "frame", 1) > 0


def test_unstructured_cell_count_scales_with_n():
    counts = [square_membrane(COMM, MembraneMeshParams(n=n)).num_cells for n in (10, 20)]
    assert 3.0 < counts[1] / counts[0] < 5.0
    # roughly the 2 n^2 triangles of a structured mesh of the same size
    assert 1.5 * 20**2 < counts[1] < 3.5 * 20**2


TARGETS = ((0.0, 0.0), (0.005, 0.003), (HALF, 0.0), (-0.0131, 0.0171), (-HALF, -HALF))


@pytest.mark.mpi
@pytest.mark.parametrize("cell_type", ["triangle", "quadrilateral"])
def test_targets_are_vertices(cell_type):
    params = MembraneMeshParams(n=16, cell_type=cell_type, targets=TARGETS, target_refinement=0.5)
    data = square_membrane(COMM, params)
    for p in TARGETS:
        assert is_vertex(data, p), p
    assert not is_vertex(data, (0.0011, 0.0007))  # the check itself can fail
    assert area(data) == pytest.approx(L**2, rel=1e-12)
    assert frame_length(data) == pytest.approx(4 * L, rel=1e-12)


@pytest.mark.mpi
def test_target_refinement_gives_smaller_cells_near_targets():
    target = (0.005, -0.004)
    radius = 0.003
    coarse = square_membrane(COMM, MembraneMeshParams(n=20, targets=(target,)))
    fine = square_membrane(
        COMM,
        MembraneMeshParams(n=20, targets=(target,), target_refinement=0.2, target_radius=radius),
    )

    def near(mid):
        return np.linalg.norm(mid - np.asarray(target), axis=1) < radius

    def far(mid):
        return np.linalg.norm(mid - np.asarray(target), axis=1) > 4 * radius

    h = L / 20
    assert mean_size(fine, near) < 0.4 * mean_size(fine, far)
    assert mean_size(fine, near) < 0.4 * h
    assert mean_size(fine, far) == pytest.approx(mean_size(coarse, far), rel=0.15)
    assert mean_size(coarse, near) > 0.7 * h  # no refinement without the factor
    assert fine.num_cells > 1.5 * coarse.num_cells


@pytest.mark.mpi
def test_boundary_refinement_along_polyline():
    line = np.array([[-0.01, -0.015], [-0.01, 0.015], [0.012, 0.015]])
    data = square_membrane(
        COMM,
        MembraneMeshParams(n=20, boundary=(line,), boundary_refinement=0.25, boundary_width=0.001),
    )

    def distance(mid):
        d = np.full(len(mid), np.inf)
        for a, b in zip(line[:-1], line[1:], strict=True):
            t = np.clip((mid - a) @ (b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            d = np.minimum(d, np.linalg.norm(mid - (a + t[:, None] * (b - a)), axis=1))
        return d

    near = mean_size(data, lambda m: distance(m) < 0.001)
    far = mean_size(data, lambda m: distance(m) > 0.006)
    assert near < 0.5 * far
    assert area(data) == pytest.approx(L**2, rel=1e-12)
    assert frame_length(data) == pytest.approx(4 * L, rel=1e-12)


def test_structured_checks_targets():
    ok = square_membrane(
        COMM, MembraneMeshParams(n=8, structured=True, targets=((0.0, 0.0), (0.01, -0.005)))
    )
    assert is_vertex(ok, (0.01, -0.005))
    with pytest.raises(ValueError, match="not a vertex"):
        square_membrane(COMM, MembraneMeshParams(n=8, structured=True, targets=((0.001, 0.0),)))
    with pytest.raises(ValueError, match="refined"):
        square_membrane(
            COMM,
            MembraneMeshParams(n=8, structured=True, targets=((0.0, 0.0),), target_refinement=0.5),
        )


def test_params_validation_and_hashing():
    p = MembraneMeshParams(targets=np.array([[0.0, 0.0]]), boundary=(np.zeros((3, 2)),))
    assert p.targets == ((0.0, 0.0),)
    assert p == MembraneMeshParams(targets=((0.0, 0.0),), boundary=(np.zeros((3, 2)),))
    assert hash(p) == hash(
        MembraneMeshParams(targets=((0.0, 0.0),), boundary=(((0, 0), (0, 0), (0, 0)),))
    )
    assert p.size == pytest.approx(0.001)
    for bad in (
        {"cell_type": "hexagon"},
        {"n": 0},
        {"diagonal": "up"},
        {"degree": 3},
        {"targets": ((0.03, 0.0),)},
        {"target_refinement": 0.0},
    ):
        with pytest.raises(ValueError):
            MembraneMeshParams(**bad)


# --------------------------------------------------------------------------- conforming


@pytest.fixture(scope="module")
def disk_mesh():
    params = MembraneMeshParams(n=20, boundary_refinement=0.5, targets=((0.01, 0.0), (0.0, 0.0)))
    return conforming_membrane(COMM, params, [DISK], in_disk)


@pytest.fixture(scope="module")
def left_mesh():
    params = MembraneMeshParams(n=20, boundary_refinement=0.5, boundary_width=0.002)
    return conforming_membrane(COMM, params, [LEFT], in_left)


@pytest.mark.mpi
def test_conforming_disk_area(disk_mesh):
    data = disk_mesh
    assert set(data.names) == {"electrode", "passive", "frame", "interface"}
    assert area(data, "electrode") == pytest.approx(DISK_AREA, rel=5e-3)
    assert area(data, "electrode") + area(data, "passive") == pytest.approx(L**2, rel=1e-12)
    assert area(data) == pytest.approx(L**2, rel=1e-12)
    assert frame_length(data) == pytest.approx(4 * L, rel=1e-12)
    interface = integrate(data, data.dS(data.tag("interface")))
    assert interface == pytest.approx(DISK_PERIMETER, rel=5e-3)
    for p in ((0.01, 0.0), (0.0, 0.0)):
        assert is_vertex(data, p)
    # the mesh follows the contour: every electrode cell midpoint is inside the disk
    mid = dolfinx.mesh.compute_midpoints(data.mesh, 2, data.cells("electrode"))[:, :2]
    assert np.all(in_disk(mid))
    mid = dolfinx.mesh.compute_midpoints(data.mesh, 2, data.cells("passive"))[:, :2]
    assert not np.any(np.hypot(mid[:, 0], mid[:, 1]) < 0.0099)


@pytest.mark.mpi
def test_conforming_half_plane_touching_frame(left_mesh):
    data = left_mesh
    assert area(data, "electrode") == pytest.approx(L**2 / 2, rel=5e-3)
    assert area(data, "passive") == pytest.approx(L**2 / 2, rel=5e-3)
    assert frame_length(data) == pytest.approx(4 * L, rel=1e-12)
    assert integrate(data, data.dS(data.tag("interface"))) == pytest.approx(L, rel=1e-12)
    # refined along the electrode boundary X = 0
    near = mean_size(data, lambda m: np.abs(m[:, 0]) < 0.002)
    far = mean_size(data, lambda m: np.abs(m[:, 0]) > 0.01)
    assert near < 0.7 * far


def test_conforming_clips_contours_and_thins_points():
    # a disk centred on the right edge: only the left half is in the membrane;
    # sampled 4000 times, far denser than h/4, so most points are dropped
    theta = np.linspace(0.0, 2 * np.pi, 4001)
    contour = np.column_stack([HALF + 0.008 * np.cos(theta), 0.008 * np.sin(theta)])
    data = conforming_membrane(
        COMM,
        MembraneMeshParams(n=20),
        [contour],
        lambda x: np.hypot(x[:, 0] - HALF, x[:, 1]) < 0.008,
    )
    assert area(data, "electrode") == pytest.approx(0.5 * np.pi * 0.008**2, rel=5e-3)
    assert area(data) == pytest.approx(L**2, rel=1e-12)
    assert frame_length(data) == pytest.approx(4 * L, rel=1e-12)
    assert 30 < data.info["polygons"][0] < 400


def test_conforming_sliver_along_the_frame():
    """A level-set contour (from an optimised Case I design, mm) of a sliver on the frame
    whose boundary passes 0.03 mm from the frame: snapping that point onto the frame made
    the polygon touch itself and gmsh refused the curve loop."""
    sliver = 1e-3 * np.array(
        [
            [13.348, -20.0],
            [13.5, -20.0],
            [14.0, -20.0],
            [14.5, -20.0],
            [15.0, -20.0],
            [15.5, -20.0],
            [16.0, -20.0],
            [16.5, -20.0],
            [17.0, -20.0],
            [17.5, -20.0],
            [18.0, -20.0],
            [18.5, -20.0],
            [19.0, -20.0],
            [19.5, -20.0],
            [20.0, -20.0],
            [20.0, -19.5],
            [20.0, -19.0],
            [20.0, -18.622],
            [19.5, -18.982],
            [19.475, -19.0],
            [19.0, -19.32],
            [18.605, -19.5],
            [18.5, -19.543],
            [18.0, -19.72],
            [17.5, -19.968],
            [17.0, -19.783],
            [16.5, -19.652],
            [16.006, -19.5],
            [16.0, -19.498],
            [15.5, -19.275],
            [15.0, -19.29],
            [14.5, -19.3],
            [14.099, -19.5],
            [14.0, -19.554],
            [13.5, -19.854],
            [13.348, -20.0],
        ]
    )
    data = conforming_membrane(
        COMM,
        MembraneMeshParams(n=40, boundary_refinement=0.5),
        [sliver],
        lambda p: np.zeros(len(p), bool),
    )
    assert area(data) == pytest.approx(L**2, rel=1e-12)


def test_conforming_quadrilaterals_and_holes():
    # an annulus electrode: outer and inner contours, classified by `inside`
    ring = [DISK, 0.5 * DISK]
    data = conforming_membrane(
        COMM,
        MembraneMeshParams(n=20, cell_type="quadrilateral"),
        ring,
        lambda x: np.abs(np.hypot(x[:, 0], x[:, 1]) - 0.0075) < 0.0025,
    )
    assert data.mesh.topology.cell_type.name == "quadrilateral"
    assert area(data, "electrode") == pytest.approx(0.75 * DISK_AREA, rel=5e-3)
    assert area(data, "passive") == pytest.approx(L**2 - 0.75 * DISK_AREA, rel=5e-3)


# --------------------------------------------------------------------------- names, I/O


@pytest.mark.mpi
def test_names_lookup_in_parallel(disk_mesh):
    data = disk_mesh
    names = COMM.allgather(data.names)
    assert all(n == names[0] for n in names)
    n_el = global_count(data, "electrode", 2)
    n_pa = global_count(data, "passive", 2)
    assert n_el > 0 and n_pa > 0
    assert n_el + n_pa == data.num_cells
    assert len(data.cells("electrode")) >= len(data.cells("electrode", owned_only=True))
    assert data.cell_tags.values[
        np.isin(data.cell_tags.indices, data.cells("electrode"))
    ].tolist() == [data.tag("electrode")] * len(data.cells("electrode"))
    with pytest.raises(KeyError, match="membrane"):
        data.cells("membrane")
    with pytest.raises(ValueError, match="dimension"):
        data.facets("electrode")


@pytest.fixture
def shared_tmp(tmp_path):
    return COMM.bcast(str(tmp_path), root=0)


@pytest.mark.mpi
@pytest.mark.parametrize("suffix", [".xdmf", ".msh"])
def test_write_read_round_trip(disk_mesh, shared_tmp, suffix):
    path = f"{shared_tmp}/disk{suffix}"
    write_mesh(path, disk_mesh)
    back = read_mesh(path, COMM)
    assert back.names == disk_mesh.names
    assert back.num_cells == disk_mesh.num_cells
    for name in ("electrode", "passive"):
        assert area(back, name) == pytest.approx(area(disk_mesh, name), rel=1e-12)
        assert global_count(back, name, 2) == global_count(disk_mesh, name, 2)
    assert frame_length(back) == pytest.approx(4 * L, rel=1e-12)
    assert global_count(back, "frame", 1) == global_count(disk_mesh, "frame", 1)
    assert global_count(back, "interface", 1) == global_count(disk_mesh, "interface", 1)
    assert is_vertex(back, (0.01, 0.0))


@pytest.mark.mpi
def test_round_trip_quadratic_quadrilaterals_and_vtu(shared_tmp):
    data = square_membrane(COMM, MembraneMeshParams(n=8, cell_type="quadrilateral", degree=2))
    write_mesh(f"{shared_tmp}/q.msh", data)
    back = read_mesh(f"{shared_tmp}/q.msh", COMM)
    assert back.mesh.geometry.cmap.degree == 2
    assert back.names == data.names
    assert frame_length(back) == pytest.approx(4 * L, rel=1e-12)
    write_mesh(f"{shared_tmp}/q.vtu", data)  # VTU keeps the tags, not the names
    vtu = read_mesh(f"{shared_tmp}/q.vtu", COMM)
    vtu.names = dict(data.names)
    assert area(vtu, "membrane") == pytest.approx(L**2, rel=1e-12)
    assert frame_length(vtu) == pytest.approx(4 * L, rel=1e-12)
