"""Meshes of the square, framed membrane D = [-L/2, L/2]^2 (SI units, metres).

Builders have the signature ``(comm, params, ...) -> MeshData``. The gmsh work happens on
rank 0 only (several meshes at once, ``run_gmsh_all``: each on its own rank); the mesh is
distributed with :func:`dolfinx.io.gmshio.model_to_mesh`. Physical groups are named; the
name -> (dim, tag) map is broadcast from the rank that built the model and stored in
:attr:`MeshData.names`, so callers look tags up by name (never by number).

Physical groups:

* :func:`square_membrane`: ``"membrane"`` (2, 1) and ``"frame"`` (1, 2), the whole outer
  boundary (the rigid frame, Dirichlet).
* ``conforming.conforming_membrane``: ``"electrode"`` (2, 1), ``"passive"`` (2, 2), ``"frame"``
  (1, 3) and ``"interface"`` (1, 4), the interior facets between electrode and passive
  material. A group whose set is empty (e.g. no passive region) is left out of ``names``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import dolfinx
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI

from .contours import as_points

__all__ = [
    "ELECTRODE",
    "FRAME",
    "INTERFACE",
    "MEMBRANE",
    "PASSIVE",
    "MembraneMeshParams",
    "MeshData",
    "MeshGenerationError",
    "square_membrane",
]

MEMBRANE = "membrane"
FRAME = "frame"
ELECTRODE = "electrode"
PASSIVE = "passive"
INTERFACE = "interface"

_CELL_TYPES = ("triangle", "quadrilateral")
_DIAGONALS = ("left", "right", "crossed", "left/right", "right/left")


def check_elements(cell_type: str, diagonal: str, degree: int) -> None:
    """The element choices of a mesh's parameters (ValueError naming the bad one)."""
    if cell_type not in _CELL_TYPES:
        raise ValueError(f"cell_type must be one of {_CELL_TYPES}, got {cell_type!r}")
    if diagonal not in _DIAGONALS:
        raise ValueError(f"diagonal must be one of {_DIAGONALS}, got {diagonal!r}")
    if degree not in (1, 2):
        raise ValueError(f"degree must be 1 or 2, got {degree}")


@dataclass(frozen=True)
class MembraneMeshParams:
    """Parameters of the membrane meshes (lengths in metres).

    ``targets`` and ``boundary`` are normalised to tuples of float tuples, so the
    parameters stay hashable and comparable; numpy arrays are accepted as input.
    """

    length: float = 0.04
    n: int = 40
    cell_type: str = "triangle"
    structured: bool = False
    diagonal: str = "right"
    targets: tuple[tuple[float, float], ...] = ()
    target_refinement: float = 1.0
    target_radius: float = 0.003
    boundary: tuple = ()
    boundary_refinement: float = 1.0
    boundary_width: float = 0.001
    degree: int = 1

    def __post_init__(self):
        if not self.length > 0:
            raise ValueError(f"length must be positive, got {self.length}")
        if int(self.n) != self.n or self.n < 1:
            raise ValueError(f"n must be a positive integer, got {self.n}")
        object.__setattr__(self, "n", int(self.n))
        check_elements(self.cell_type, self.diagonal, self.degree)
        for name in ("target_refinement", "target_radius", "boundary_refinement", "boundary_width"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        targets = as_points(self.targets, "targets")
        half = 0.5 * self.length * (1 + 1e-12)
        if np.any(np.abs(targets) > half):
            raise ValueError(f"targets must lie in the square [-L/2, L/2]^2, got {targets}")
        object.__setattr__(self, "targets", tuple((float(x), float(y)) for x, y in targets))
        lines = self.boundary
        if isinstance(lines, np.ndarray) and lines.ndim == 2:
            lines = (lines,)
        polylines = []
        for k, line in enumerate(lines):
            pts = as_points(line, f"boundary[{k}]")
            if len(pts) >= 2:
                polylines.append(tuple((float(x), float(y)) for x, y in pts))
        object.__setattr__(self, "boundary", tuple(polylines))

    @property
    def size(self) -> float:
        """Characteristic element size h = length / n."""
        return self.length / self.n


@dataclass
class MeshData:
    """A distributed mesh with its tags and the physical names ``name -> (dim, tag)``."""

    mesh: dolfinx.mesh.Mesh
    cell_tags: dolfinx.mesh.MeshTagsMetaClass | None
    facet_tags: dolfinx.mesh.MeshTagsMetaClass
    names: dict[str, tuple[int, int]]
    info: dict = field(default_factory=dict)

    def tag(self, name: str) -> int:
        """The integer tag of the physical group ``name``."""
        return self._lookup(name)[1]

    def _lookup(self, name: str) -> tuple[int, int]:
        try:
            return self.names[name]
        except KeyError:
            raise KeyError(
                f"no physical group {name!r}; this mesh has {sorted(self.names)}"
            ) from None

    def _entities(self, name: str, dim: int, tags, owned_only: bool) -> np.ndarray:
        gdim, tag = self._lookup(name)
        if gdim != dim:
            raise ValueError(f"physical group {name!r} has dimension {gdim}, not {dim}")
        if tags is None:
            return np.zeros(0, dtype=np.int32)
        idx = np.asarray(tags.indices[tags.values == tag], dtype=np.int32)
        if owned_only:
            idx = idx[idx < self.mesh.topology.index_map(dim).size_local]
        return idx

    def cells(self, name: str, owned_only: bool = False) -> np.ndarray:
        """Local cell indices (ghosts included unless ``owned_only``) of group ``name``."""
        return self._entities(name, self.mesh.topology.dim, self.cell_tags, owned_only)

    def facets(self, name: str, owned_only: bool = False) -> np.ndarray:
        """Local facet indices (ghosts included unless ``owned_only``) of group ``name``."""
        return self._entities(name, self.mesh.topology.dim - 1, self.facet_tags, owned_only)

    @property
    def dx(self) -> ufl.Measure:
        """Cell measure with the cell tags as subdomain data: ``data.dx(data.tag(name))``."""
        return ufl.Measure("dx", domain=self.mesh, subdomain_data=self.cell_tags)

    @property
    def ds(self) -> ufl.Measure:
        """Exterior facet measure with the facet tags: ``data.ds(data.tag("frame"))``."""
        return ufl.Measure("ds", domain=self.mesh, subdomain_data=self.facet_tags)

    @property
    def dS(self) -> ufl.Measure:  # noqa: N802 (UFL's name)
        """Interior facet measure with the facet tags: ``data.dS(data.tag("interface"))``."""
        return ufl.Measure("dS", domain=self.mesh, subdomain_data=self.facet_tags)

    @property
    def num_cells(self) -> int:
        """Global number of cells."""
        imap = self.mesh.topology.index_map(self.mesh.topology.dim)
        return imap.size_global


# --------------------------------------------------------------------------- gmsh session


def _run_gmsh(comm: MPI.Comm, build: Callable, params: MembraneMeshParams) -> MeshData:
    """Run ``build(gmsh) -> names`` on rank 0, then distribute the model to ``comm``.

    Errors on rank 0 are broadcast, so every rank raises instead of deadlocking.
    """
    data = run_gmsh_all(comm, [(build, params)])[0]
    if isinstance(data, Exception):
        raise data
    return data


def run_gmsh_all(
    comm: MPI.Comm, jobs: Sequence[tuple[Callable, MembraneMeshParams]]
) -> list[MeshData | RuntimeError]:
    """Run each ``build(gmsh) -> names`` of ``jobs`` (a gmsh model each) on rank ``i %
    comm.size``, the ranks' models side by side, then distribute each model to ``comm``
    from its rank: n meshes take the gmsh time of n / size of them.

    Returns:
        Per job its ``MeshData``, or the ``RuntimeError`` of its build (broadcast from its
        rank, so every rank holds the same entry and no rank deadlocks).
    """
    mine = range(comm.rank, len(jobs), comm.size)
    gmsh = None
    if len(mine):
        import gmsh

        gmsh.initialize(readConfigFiles=False)
    try:
        built = {i: _build_model(gmsh, i, *jobs[i]) for i in mine}
        return [
            _distribute(comm, gmsh, i, i % comm.size, built.get(i), params)
            for i, (_, params) in enumerate(jobs)
        ]
    finally:
        if gmsh is not None:
            gmsh.finalize()


def _model_name(i: int) -> str:
    return f"dea_membrane_{i}"


def _build_model(gmsh, i: int, build: Callable, params: MembraneMeshParams) -> tuple:
    """``build`` of the model ``i`` in its own gmsh model: ``(names, error, seconds)``."""
    t0 = time.perf_counter()
    names, error = None, None
    gmsh.option.setNumber("General.Terminal", 0)
    # errors are collected by the logger and raised in Python (_generate): an exception
    # thrown inside gmsh's OpenMP meshing loop would abort the process. A logger per model,
    # so that a model reads only its own errors
    gmsh.option.setNumber("General.AbortOnError", 0)
    gmsh.logger.start()
    try:
        gmsh.model.add(_model_name(i))
        names = build(gmsh)
    except Exception as exc:  # noqa: BLE001 (re-raised on every rank by _distribute)
        error = f"{type(exc).__name__}: {exc}"
    finally:
        # the logger outlives finalize(): its errors would fail every later mesh
        gmsh.logger.stop()
    return names, error, time.perf_counter() - t0


class MeshGenerationError(RuntimeError):
    """gmsh refused a model (its error, the same on every rank): e.g. the polygons of a
    mask DXF it cannot mesh, which ``solve --mask`` reports as bad input."""


def _distribute(
    comm: MPI.Comm, gmsh, i: int, root: int, built: tuple | None, params: MembraneMeshParams
) -> MeshData | MeshGenerationError:
    """The model ``i`` built on ``root`` (``_build_model``) as a mesh of ``comm``."""
    names, error, gmsh_s = comm.bcast(built, root=root)
    if error is not None:
        return MeshGenerationError(f"gmsh mesh generation failed on rank {root}: {error}")
    model = None
    if comm.rank == root:
        gmsh.model.setCurrent(_model_name(i))
        model = gmsh.model
    t1 = time.perf_counter()
    # imported here: gmshio imports gmsh (0.6 s of a start-up), which a square never needs
    from dolfinx.io import gmshio

    mesh, cell_tags, facet_tags = gmshio.model_to_mesh(model, comm, root, gdim=2)
    distribute_s = time.perf_counter() - t1
    mesh.name = "mesh"
    cell_tags.name = "cell_tags"
    facet_tags.name = "facet_tags"
    data = MeshData(mesh, cell_tags, facet_tags, dict(names))
    data.info.update(
        builder="gmsh",
        gmsh_s=gmsh_s,
        distribute_s=distribute_s,
        wall_s=gmsh_s + distribute_s,
        size=params.size,
    )
    return data


def _mesh_options(gmsh, params: MembraneMeshParams, surfaces: Sequence[int]) -> float:
    """Set the meshing options; returns the factor applied to all sizes of the size field."""
    scale = 1.0
    if params.cell_type == "quadrilateral":
        # Blossom recombination at size 2h, then one all-quad subdivision, so every cell is
        # a quadrilateral of size ~h (model_to_mesh would silently drop the triangles of a
        # mixed mesh). Not the "full-quad" recombination algorithms: they abort on curves
        # meshed with an odd number of segments, and Mesh.Algorithm 8 segfaults (gmsh 4.8).
        scale = 2.0
        gmsh.option.setNumber("Mesh.RecombinationAlgorithm", 1)
        gmsh.option.setNumber("Mesh.SubdivisionAlgorithm", 1)
        for s in surfaces:
            gmsh.model.mesh.setRecombine(2, s)
    else:
        # the options are gmsh's, not the model's: a quadrilateral model meshed before this
        # one in the same session (``run_gmsh_all``) left its subdivision on
        gmsh.option.setNumber("Mesh.SubdivisionAlgorithm", 0)
    gmsh.option.setNumber("Mesh.Algorithm", 6)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeMax", scale * params.size)
    gmsh.option.setNumber("Mesh.ElementOrder", 1)
    return scale


def _size_fields(
    gmsh,
    params: MembraneMeshParams,
    point_tags: Sequence[int],
    curve_tags: Sequence[int],
    curve_lengths: Sequence[float],
    scale: float,
):
    """Background size: h, refined to h*factor within the radius/width of points/curves."""
    h = scale * params.size
    fmesh = gmsh.model.mesh.field
    thresholds = []

    def threshold(dist_field: int, factor: float, radius: float):
        fid = fmesh.add("Threshold")
        fmesh.setNumber(fid, "InField", dist_field)
        fmesh.setNumber(fid, "SizeMin", h * factor)
        fmesh.setNumber(fid, "SizeMax", h)
        fmesh.setNumber(fid, "DistMin", radius)
        # linear grading of slope ~1/3 back to h
        fmesh.setNumber(fid, "DistMax", radius + 3.0 * h * abs(1.0 - factor))
        thresholds.append(fid)

    if point_tags and params.target_refinement != 1.0:
        fid = fmesh.add("Distance")
        fmesh.setNumbers(fid, "PointsList", list(point_tags))
        threshold(fid, params.target_refinement, params.target_radius)
    if curve_tags and params.boundary_refinement != 1.0:
        fid = fmesh.add("Distance")
        fmesh.setNumbers(fid, "CurvesList", list(curve_tags))
        spacing = 0.25 * h * min(1.0, params.boundary_refinement)
        npts = int(np.clip(np.ceil(max(curve_lengths) / spacing) + 1, 2, 4000))
        fmesh.setNumber(fid, "NumPointsPerCurve", npts)
        threshold(fid, params.boundary_refinement, params.boundary_width)
    if not thresholds:
        fid = fmesh.add("MathEval")
        fmesh.setString(fid, "F", repr(h))
        thresholds.append(fid)
    fmin = fmesh.add("Min")
    fmesh.setNumbers(fmin, "FieldsList", thresholds)
    fmesh.setAsBackgroundMesh(fmin)


def _generate(gmsh, params: MembraneMeshParams):
    gmsh.model.mesh.generate(2)
    errors = [m for m in gmsh.logger.get() if m.startswith("Error")]
    if errors:
        raise RuntimeError("; ".join(errors))
    if params.degree > 1:
        gmsh.model.mesh.setOrder(params.degree)
    types = set(gmsh.model.mesh.getElementTypes(2))
    wanted = {
        ("triangle", 1): 2,
        ("triangle", 2): 9,
        ("quadrilateral", 1): 3,
        ("quadrilateral", 2): 10,
    }[(params.cell_type, params.degree)]
    if types != {wanted}:
        raise RuntimeError(f"gmsh produced element types {sorted(types)}, expected {wanted}")


def _fragment_targets(
    occ, base: list[tuple[int, int]], tools: list[tuple[int, int]], targets
) -> list[int]:
    """Fragment the surfaces ``base`` with ``tools`` and the target points.

    Returns the point tags of the targets in the fragmented model.
    """
    pts = [(0, occ.addPoint(x, y, 0.0)) for x, y in targets]
    if not pts and not tools:
        return []
    _, out_map = occ.fragment(base, tools + pts)
    target_tags = []
    for k in range(len(pts)):
        children = [t for d, t in out_map[len(base) + len(tools) + k] if d == 0]
        if len(children) != 1:
            raise RuntimeError(f"target {targets[k]} was lost in the OCC fragment")
        target_tags.append(children[0])
    return target_tags


def _add_polylines(occ, polylines, tol: float) -> list[int]:
    """OCC line segments of open polylines (consecutive duplicate points dropped)."""
    curves = []
    for line in polylines:
        pts = np.asarray(line, dtype=float)
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > tol]
        tags = [occ.addPoint(x, y, 0.0) for x, y in pts[keep]]
        curves += [occ.addLine(a, b) for a, b in zip(tags[:-1], tags[1:], strict=True)]
    return curves


def _curve_length(gmsh, tag: int) -> float:
    return float(gmsh.model.occ.getMass(1, tag))


def _boundary_curves(gmsh) -> list[int]:
    """Curves bounding exactly one surface: the outer boundary of a tiling of the square."""
    out = []
    for _, c in gmsh.model.getEntities(1):
        up, _ = gmsh.model.getAdjacencies(1, c)
        if len(up) == 1:
            out.append(int(c))
    return out


def _add_group(gmsh, dim: int, entities: Sequence[int], tag: int, name: str, names: dict):
    if len(entities) == 0:
        return
    gmsh.model.addPhysicalGroup(dim, list(entities), tag)
    gmsh.model.setPhysicalName(dim, tag, name)
    names[name] = (dim, tag)


def _check_targets_on_grid(comm, mesh, targets, tol):
    x = mesh.geometry.x[:, :2]
    for p in targets:
        hit = int(np.any(np.linalg.norm(x - np.asarray(p), axis=1) < tol)) if len(x) else 0
        if not comm.allreduce(hit, op=MPI.MAX):
            raise ValueError(
                f"target {p} is not a vertex of the structured mesh; use "
                "structured=False to embed targets as vertices"
            )


def _drop_helpers(gmsh, helpers: list[int]) -> None:
    """Remove the helper curves and their nodes: ``model_to_mesh`` needs contiguous nodes."""
    if helpers:
        gmsh.model.removeEntities([(1, c) for c in helpers], recursive=True)
        gmsh.model.mesh.renumberNodes()
        gmsh.model.mesh.renumberElements()


def _structured(comm: MPI.Comm, params: MembraneMeshParams) -> MeshData:
    if params.degree != 1:
        raise ValueError("structured meshes are affine (degree=1) only")
    if params.targets and params.target_refinement != 1.0:
        raise ValueError("structured meshes cannot be refined near targets (structured=False)")
    if params.boundary and params.boundary_refinement != 1.0:
        raise ValueError("structured meshes cannot be refined along a boundary (structured=False)")
    t0 = time.perf_counter()
    half = 0.5 * params.length
    cell_type = getattr(dolfinx.mesh.CellType, params.cell_type)
    diagonal = getattr(dolfinx.mesh.DiagonalType, params.diagonal.replace("/", "_"))
    mesh = dolfinx.mesh.create_rectangle(
        comm,
        [np.array([-half, -half]), np.array([half, half])],
        [params.n, params.n],
        cell_type=cell_type,
        diagonal=diagonal,
    )
    mesh.name = "mesh"
    tdim = mesh.topology.dim
    _check_targets_on_grid(comm, mesh, params.targets, 1e-9 * params.length)
    imap = mesh.topology.index_map(tdim)
    cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    cell_tags = dolfinx.mesh.meshtags(mesh, tdim, cells, np.full(len(cells), 1, np.int32))
    atol = 1e-9 * params.length

    def on_frame(x):
        return np.isclose(np.abs(x[0]), half, rtol=0, atol=atol) | np.isclose(
            np.abs(x[1]), half, rtol=0, atol=atol
        )

    facets = np.sort(dolfinx.mesh.locate_entities_boundary(mesh, tdim - 1, on_frame))
    facet_tags = dolfinx.mesh.meshtags(
        mesh, tdim - 1, facets.astype(np.int32), np.full(len(facets), 2, np.int32)
    )
    mesh.topology.create_connectivity(tdim - 1, tdim)
    cell_tags.name = "cell_tags"
    facet_tags.name = "facet_tags"
    data = MeshData(mesh, cell_tags, facet_tags, {MEMBRANE: (2, 1), FRAME: (1, 2)})
    data.info.update(builder="structured", wall_s=time.perf_counter() - t0, size=params.size)
    return data


# --------------------------------------------------------------------------- builders


def square_membrane(comm: MPI.Comm, params: MembraneMeshParams | None = None) -> MeshData:
    """Mesh of the square membrane with groups ``"membrane"`` (2, 1) and ``"frame"`` (1, 2).

    Unstructured (gmsh OCC): ``params.targets`` are mesh vertices, refined within
    ``target_radius`` by ``target_refinement``; the mesh is refined to
    ``h * boundary_refinement`` within ``boundary_width`` of the ``boundary`` polylines
    (the mesh does not follow them; see :func:`conforming_membrane`). Structured
    (``params.structured``): :func:`dolfinx.mesh.create_rectangle` with ``params.diagonal``;
    targets must then be grid vertices (checked) and no refinement is possible.
    """
    params = MembraneMeshParams() if params is None else params
    if params.structured:
        return _structured(comm, params)

    def build(gmsh) -> dict:
        occ = gmsh.model.occ
        half = 0.5 * params.length
        rect = occ.addRectangle(-half, -half, 0.0, params.length, params.length)
        target_tags = _fragment_targets(occ, [(2, rect)], [], params.targets)
        # curves of the boundary polylines, only used by the size field
        helpers = _add_polylines(occ, params.boundary, 1e-9 * params.length)
        occ.synchronize()
        surfaces = [t for _, t in gmsh.model.getEntities(2)]
        frame = [c for c in _boundary_curves(gmsh) if c not in set(helpers)]
        lengths = [_curve_length(gmsh, c) for c in helpers]
        scale = _mesh_options(gmsh, params, surfaces)
        _size_fields(gmsh, params, target_tags, helpers, lengths, scale)
        _generate(gmsh, params)
        _drop_helpers(gmsh, helpers)
        names: dict = {}
        _add_group(gmsh, 2, surfaces, 1, MEMBRANE, names)
        _add_group(gmsh, 1, frame, 2, FRAME, names)
        return names

    return _run_gmsh(comm, build, params)
