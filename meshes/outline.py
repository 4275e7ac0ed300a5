"""Meshes of any membrane description (``dea_fenicsx.geometry.Membrane``), SI units.

:func:`outline_membrane` meshes the outline with its holes: structured
(:func:`dolfinx.mesh.create_rectangle`) for a square or rectangle without holes when asked,
gmsh OCC otherwise (on rank 0, distributed by DOLFINx). Physical groups, looked up by name:
``"membrane"`` (2, 1) and one facet group per boundary part of the description, named as
the part (``"top"``, ``"edge2"``, ``"outer"``, ``"hole0"``), tags 10, 11, ... in the order
of ``Membrane.parts``. Bodies glued to the membrane (``bodies``: rings strictly inside it)
are meshed as their own cell groups ``"body0"``, ``"body1"``, ... (tags 2, 3, ...; gmsh
only), the membrane's group ``"membrane"`` then the rest; :func:`add_bodies` builds them
for any gmsh builder. :func:`clamped_facets` gathers the facets of the clamped parts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import dolfinx
import dolfinx.mesh
import numpy as np
from mpi4py import MPI

from dea_fenicsx.geometry import Membrane, Ring

from .membrane import (
    MEMBRANE,
    MeshData,
    _add_group,
    _generate,
    _mesh_options,
    _run_gmsh,
    _size_fields,
    check_elements,
)

#: Tag of the first boundary part's facet group (then one more per part).
FIRST_PART_TAG = 10
#: Tag of the first body's cell group (then one more per body; the membrane's is 1).
FIRST_BODY_TAG = 2


def body_group(k: int) -> str:
    """The physical name of body ``k``'s cells."""
    return f"body{k}"


@dataclass(frozen=True)
class OutlineMeshParams:
    """Parameters of :func:`outline_membrane`: the description and the element size (m).

    ``embedded``: closed curves (``geometry.Ring``) inside the membrane that the mesh's
    edges follow (gmsh only), e.g. the edge of a disk electrode of a sharp comparison.
    ``bodies``: rings strictly inside the membrane meshed as their own cell groups.
    """

    membrane: Membrane
    size: float
    cell_type: str = "triangle"
    structured: bool = False
    diagonal: str = "right"
    degree: int = 1
    embedded: tuple[Ring, ...] = ()
    bodies: tuple[Ring, ...] = ()

    def __post_init__(self):
        if not self.size > 0:
            raise ValueError(f"size must be positive, got {self.size}")
        check_elements(self.cell_type, self.diagonal, self.degree)
        if self.structured and not self.fits_structured:
            raise ValueError(
                f"a structured mesh fits a square or rectangle without holes, not a "
                f"{self.membrane.shape} with {len(self.membrane.holes)} holes"
            )
        object.__setattr__(self, "embedded", tuple(self.embedded))
        object.__setattr__(self, "bodies", tuple(self.bodies))
        if (self.embedded or self.bodies) and self.structured:
            raise ValueError("embedded curves and bodies need a gmsh mesh (structured=False)")
        region = self.membrane.outline.polygon
        for hole in self.membrane.holes:
            region = region.difference(hole.polygon)
        for k, body in enumerate(self.bodies):
            if not region.contains(body.polygon) or body.polygon.touches(region.boundary):
                raise ValueError(f"body {k} must lie strictly inside the membrane, off holes")
            region = region.difference(body.polygon)
        for k, ring in enumerate(self.embedded):
            curve = ring.polygon.exterior
            if not region.contains(curve):
                raise ValueError(f"embedded curve {k} must lie inside the membrane, off holes")

    @property
    def fits_structured(self) -> bool:
        """Whether the membrane is an axis-parallel rectangle without holes."""
        m = self.membrane
        return m.shape in ("square", "rectangle") and not m.holes and not self.bodies


def outline_membrane(comm: MPI.Comm, params: OutlineMeshParams) -> MeshData:
    """Mesh of ``params.membrane`` with a facet group per boundary part (see module)."""
    if params.structured:
        return _structured(comm, params)
    m = params.membrane

    def build(gmsh) -> dict:
        occ = gmsh.model.occ
        outer, part_curves = _ring_curves(occ, m.outline, split=True)
        loops = [occ.addCurveLoop(outer)]
        for hole in m.holes:
            curves, _ = _ring_curves(occ, hole, split=False)
            loops.append(occ.addCurveLoop(curves))
            part_curves.append(curves)
        body_loops, body_surfaces = add_bodies(occ, params.bodies)
        surface = occ.addPlaneSurface(loops + body_loops)
        inner = [c for ring in params.embedded for c in _ring_curves(occ, ring, False)[0]]
        occ.synchronize()
        if inner:
            gmsh.model.mesh.embed(1, inner, 2, surface)
        scale = _mesh_options(gmsh, params, [surface, *body_surfaces])
        _size_fields(gmsh, params, [], [], [], scale)
        _generate(gmsh, params)
        names: dict = {}
        _add_group(gmsh, 2, [surface], 1, MEMBRANE, names)
        for k, body in enumerate(body_surfaces):
            _add_group(gmsh, 2, [body], FIRST_BODY_TAG + k, body_group(k), names)
        for i, (part, curves) in enumerate(zip(m.parts, part_curves, strict=True)):
            _add_group(gmsh, 1, curves, FIRST_PART_TAG + i, part.name, names)
        return names

    data = _run_gmsh(comm, build, params)
    data.info["shape"] = m.shape
    return data


def add_bodies(occ, bodies) -> tuple[list[int], list[int]]:
    """The bodies' OCC curve loops (holes of the membrane's surface) and their own plane
    surfaces on the same curves, so that the mesh conforms to every body's outline."""
    loops, surfaces = [], []
    for ring in bodies:
        curves, _ = _ring_curves(occ, ring, split=False)
        loops.append(occ.addCurveLoop(curves))
        surfaces.append(occ.addPlaneSurface([occ.addCurveLoop(curves)]))
    return loops, surfaces


def _ring_curves(occ, ring: Ring, split: bool) -> tuple[list[int], list[list[int]]]:
    """OCC curves of a ring (a circle: one curve; a polygon: one line per edge), and the
    curves of each boundary part (each edge when ``split``, else the ring as one part)."""
    if ring.is_circle:
        c = occ.addCircle(ring.center[0], ring.center[1], 0.0, ring.radius)
        return [c], [[c]]
    pts = [occ.addPoint(x, y, 0.0) for x, y in ring.points]
    lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
    return lines, ([[c] for c in lines] if split else [lines])


def _structured(comm: MPI.Comm, params: OutlineMeshParams) -> MeshData:
    if params.degree != 1:
        raise ValueError("structured meshes are affine (degree=1) only")
    t0 = time.perf_counter()
    m = params.membrane
    x0, y0, x1, y1 = m.bounds
    counts = [max(1, round((x1 - x0) / params.size)), max(1, round((y1 - y0) / params.size))]
    mesh = dolfinx.mesh.create_rectangle(
        comm,
        [np.array([x0, y0]), np.array([x1, y1])],
        counts,
        cell_type=getattr(dolfinx.mesh.CellType, params.cell_type),
        diagonal=getattr(dolfinx.mesh.DiagonalType, params.diagonal.replace("/", "_")),
    )
    mesh.name = "mesh"
    tdim = mesh.topology.dim
    imap = mesh.topology.index_map(tdim)
    cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    cell_tags = dolfinx.mesh.meshtags(mesh, tdim, cells, np.full(len(cells), 1, np.int32))
    atol = 1e-9 * max(x1 - x0, y1 - y0)
    # sides in the order of geometry.SIDES: bottom, right, top, left
    sides = [(1, y0), (0, x1), (1, y1), (0, x0)]
    facets, values = [], []
    for i, (axis, at) in enumerate(sides):
        found = dolfinx.mesh.locate_entities_boundary(
            mesh, tdim - 1, lambda x, a=axis, v=at: np.isclose(x[a], v, rtol=0, atol=atol)
        )
        facets.append(found)
        values.append(np.full(len(found), FIRST_PART_TAG + i, np.int32))
    facets, values = np.concatenate(facets), np.concatenate(values)
    order = np.argsort(facets)
    facet_tags = dolfinx.mesh.meshtags(
        mesh, tdim - 1, facets[order].astype(np.int32), values[order]
    )
    mesh.topology.create_connectivity(tdim - 1, tdim)
    cell_tags.name = "cell_tags"
    facet_tags.name = "facet_tags"
    names = {MEMBRANE: (2, 1)}
    names.update({p.name: (1, FIRST_PART_TAG + i) for i, p in enumerate(m.parts)})
    data = MeshData(mesh, cell_tags, facet_tags, names)
    data.info.update(builder="structured", wall_s=time.perf_counter() - t0, size=params.size)
    data.info["shape"] = m.shape
    return data


def clamped_facets(data: MeshData, membrane: Membrane) -> np.ndarray:
    """Local facet indices (ghosts included) of the membrane's clamped boundary parts."""
    found = [data.facets(name) for name in membrane.clamped if name in data.names]
    return np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.int32)
