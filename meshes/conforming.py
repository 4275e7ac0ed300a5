"""Meshes whose edges follow electrode boundaries, for the square and for any membrane.

One gmsh model serves both builders (:func:`_conforming_model`): the membrane's surface is
fragmented by the electrode polygons (each clipped to the membrane by an OCC intersection)
and the target points, refined along the polygons, and each resulting surface labelled
electrode or passive by the majority of its cell midpoints.

* :func:`conforming_mesh` ``(comm, ConformingMeshParams) -> MeshData``: any membrane
  description (``dea_fenicsx.geometry.Membrane``: square, rectangle, circle, polygon, DXF
  outline, holes) and a list of electrodes, each a list of closed rings (``(k, 2)``, m,
  the even-odd rule: ``levelset.contours`` or a mask's outlines and holes). Groups:
  ``"electrode"`` (2, 1) or ``"electrode_<name>"`` (2, 10 + i) with several electrodes,
  ``"passive"`` (2, 2), ``"interface"`` (1, 4) and one facet group per boundary part of the
  description named as the part (``"top"``, ``"outer"``, ``"hole0"``; tags 10, 11, ... in
  the order of ``Membrane.parts``), so that the clamped parts are looked up by name and
  free parts stay free. Glued bodies (``bodies``: rings strictly inside the membrane) are
  their own cell groups ``"body0"``, ``"body1"``, ... (2, 100 + k), as on the optimisation
  mesh (``outline.add_bodies``), and never electrode: the electrodes' polygons are cut by
  them.
* :func:`conforming_meshes`: several of them, each made by gmsh on its own rank.
* :func:`conforming_membrane`: the square of ``MembraneMeshParams`` and an ``inside``
  labelling callable, with the whole outline as the group ``"frame"`` (1, 3).

A curved boundary (a circular outline or hole) is met by the polygons only at their
vertices: a contour that runs along it (an electrode confined to the membrane) is a chain
of chords slightly inside the arc, and clipping would leave slivers between chord and
arc. Vertices within a tenth of the boundary's element size of a curved boundary (or a
circular body's edge) are therefore pushed just past it (by twice the largest chord's
sagitta), and the OCC intersection puts the exact arc back; straight boundaries are left
as they are.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from mpi4py import MPI

from dea_fenicsx.geometry import Membrane, Ring, square

from .contours import as_points, has_area, prepare_contour
from .membrane import (
    ELECTRODE,
    FRAME,
    INTERFACE,
    PASSIVE,
    MembraneMeshParams,
    MeshData,
    _add_group,
    _add_polylines,
    _boundary_curves,
    _curve_length,
    _drop_helpers,
    _fragment_targets,
    _generate,
    _mesh_options,
    _run_gmsh,
    _size_fields,
    check_elements,
    run_gmsh_all,
)
from .outline import FIRST_PART_TAG, _ring_curves, add_bodies, body_group
from .pinning import OCC_TOLERANCE, pin_targets, pin_tolerance

#: Tag of the first electrode's group with several electrodes (then one more per electrode).
FIRST_ELECTRODE_TAG = 11
#: Tag of the first body's cell group (then one more per body), past the electrodes' tags.
FIRST_BODY_TAG = 100


def _rings(rings, what: str) -> tuple[tuple[tuple[float, float], ...], ...]:
    out = []
    for k, ring in enumerate(rings):
        pts = as_points(ring, f"{what} ring {k}")
        out.append(tuple((float(x), float(y)) for x, y in pts))
    return tuple(out)


@dataclass(frozen=True)
class ConformingMeshParams:
    """Parameters of :func:`conforming_mesh` (lengths in metres).

    ``electrodes``: one entry per electrode, each a sequence of closed rings ``(k, 2)``
    whose even-odd fill is the electrode (they may leave the membrane: clipped);
    ``names``: the electrodes' names with several (``()``: one electrode ``"electrode"``).
    ``targets`` become mesh vertices, refined by ``target_refinement`` within
    ``target_radius``; the mesh is refined to ``size * boundary_refinement`` within
    ``boundary_width`` of the electrode boundaries. ``degree`` 2 curves the cells along a
    circular boundary. ``bodies``: rings (``geometry.Ring``) strictly inside the membrane,
    off its holes and the targets, meshed as their own cell groups.
    """

    membrane: Membrane
    size: float
    electrodes: tuple = ()
    names: tuple[str, ...] = ()
    targets: tuple[tuple[float, float], ...] = ()
    target_refinement: float = 1.0
    target_radius: float = 0.003
    boundary_refinement: float = 0.5
    boundary_width: float = 0.002
    cell_type: str = "triangle"
    degree: int = 1
    bodies: tuple[Ring, ...] = ()

    def __post_init__(self):
        if not self.size > 0:
            raise ValueError(f"size must be positive, got {self.size}")
        check_elements(self.cell_type, "right", self.degree)
        for name in ("target_refinement", "target_radius", "boundary_refinement", "boundary_width"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        electrodes = tuple(_rings(e, f"electrode {i}") for i, e in enumerate(self.electrodes))
        object.__setattr__(self, "electrodes", electrodes)
        object.__setattr__(self, "names", tuple(self.names))
        if self.names and len(self.names) != len(electrodes):
            raise ValueError(f"{len(self.names)} names for {len(electrodes)} electrodes")
        if not self.names and len(electrodes) > 1:
            raise ValueError("several electrodes need their names")
        targets = as_points(self.targets, "targets")
        if len(targets) and not np.all(self.membrane.contains(targets)):
            raise ValueError(f"targets must lie inside the membrane, got {targets.tolist()}")
        object.__setattr__(self, "targets", tuple((float(x), float(y)) for x, y in targets))
        object.__setattr__(self, "bodies", tuple(self.bodies))
        region = self.membrane.outline.polygon
        for hole in self.membrane.holes:
            region = region.difference(hole.polygon)
        for k, body in enumerate(self.bodies):
            if not region.contains(body.polygon) or body.polygon.touches(region.boundary):
                raise ValueError(f"body {k} must lie strictly inside the membrane, off holes")
            if len(targets) and np.any(body.contains(targets)):
                raise ValueError(f"body {k} must hold no target point")


def conforming_mesh(comm: MPI.Comm, params: ConformingMeshParams) -> MeshData:
    """Mesh of ``params.membrane`` whose edges follow the electrodes' boundaries (see the
    module for the groups)."""
    data = conforming_meshes(comm, [params])[0]
    if isinstance(data, Exception):
        raise data
    return data


def conforming_meshes(
    comm: MPI.Comm, params: Sequence[ConformingMeshParams]
) -> list[MeshData | Exception]:
    """``conforming_mesh`` of each of ``params``, the i-th made by gmsh on rank ``i %
    comm.size`` (``run_gmsh_all``): the meshes of a run's sharp checks side by side.

    Returns:
        Per entry its ``MeshData``, or the exception that refused it (its rings, or its
        gmsh build: the same on every rank), so that one refused mesh leaves the others.
    """
    prepared: list = []
    for p in params:
        try:
            prepared.append(_conforming_build(p))
        except Exception as exc:  # noqa: BLE001 (returned: the caller raises it)
            prepared.append(exc)
    jobs = [(job[0], p) for job, p in zip(prepared, params, strict=True) if isinstance(job, tuple)]
    made = iter(run_gmsh_all(comm, jobs))
    out = []
    for job, p in zip(prepared, params, strict=True):
        if isinstance(job, Exception):
            out.append(job)
            continue
        data = next(made)
        if not isinstance(data, Exception):
            data.info.update(polygons=[len(q) for q in job[1]], shape=p.membrane.shape)
        out.append(data)
    return out


def _conforming_build(params: ConformingMeshParams) -> tuple[Callable, list[np.ndarray]]:
    """The gmsh build of ``conforming_mesh`` and the electrodes' rings it meshes."""
    m = params.membrane
    hb = params.size * min(1.0, params.boundary_refinement)
    box = m.bounds if m.shape in ("square", "rectangle") and not m.holes else ()
    scale = 0.5 * max(m.bounds[2] - m.bounds[0], m.bounds[3] - m.bounds[1])
    per_electrode = [
        _meshable(e, params, hb, scale, box, _targets_size(params, hb)) for e in params.electrodes
    ]
    per_electrode = [[_reach_curved(p, m, hb, params.bodies) for p in e] for e in per_electrode]
    polygons = [p for e in per_electrode for p in e]
    labels = _even_odd_labels([[shapely.Polygon(p) for p in e] for e in per_electrode])

    def inside(xy: np.ndarray) -> np.ndarray:
        found = labels(xy)
        return found if params.names else found > 0

    def build(gmsh) -> dict:
        surfaces, label, interface, boundary, bodies = _conforming_model(
            gmsh, params, lambda occ: _membrane_surface(occ, m), polygons, inside, params.bodies
        )
        names = _electrode_groups(gmsh, surfaces, label, interface, params.names)
        for k, body in enumerate(bodies):
            _add_group(gmsh, 2, body, FIRST_BODY_TAG + k, body_group(k), names)
        curves = _part_curves(gmsh, m, boundary)
        for i, part in enumerate(m.parts):
            _add_group(gmsh, 1, curves[part.name], FIRST_PART_TAG + i, part.name, names)
        return names

    return build, polygons


def conforming_membrane(
    comm: MPI.Comm,
    params: MembraneMeshParams,
    contours: Sequence[np.ndarray],
    inside: Callable[[np.ndarray], np.ndarray],
    electrodes: Sequence[str] = (),
) -> MeshData:
    """Mesh of the square of ``params`` whose edges follow the closed electrode ``contours``
    (polylines (k, 2), m).

    With ``electrodes`` (names of several electrodes) ``inside`` returns an integer label
    per point instead (0: passive, ``i``: electrode ``electrodes[i - 1]``) and each
    electrode's surfaces are the group ``"electrode_<name>"`` (2, 10 + i).

    The contours may touch or leave the square; they are clipped to it (OCC intersection),
    points closer than h_b/4 (h_b = h * boundary_refinement) are dropped, a contour that
    passes within 1 % of the mesh size of a target is moved onto it (``pinning``: every
    target is a mesh vertex whatever the contours do near it), then the square is
    fragmented by the polygons (and the target points). Each resulting surface is
    ``"electrode"`` (2, 1) when ``inside(points (k, 2)) -> bool (k,)`` holds at the majority
    of its cell midpoints, else ``"passive"`` (2, 2). Groups ``"frame"`` (1, 3) and
    ``"interface"`` (1, 4, electrode/passive curves) tag the facets. The mesh is refined
    to h_b within ``boundary_width`` of the contours (in addition to ``params.boundary``
    polylines, if any, which are only used for refinement).
    """
    if params.structured:
        raise ValueError("conforming meshes are made with gmsh (structured=False)")
    half = 0.5 * params.length
    hb = params.size * min(1.0, params.boundary_refinement)
    polygons = _meshable(contours, params, hb, half, None, _targets_size(params, hb))
    membrane = square(params.length)

    def build(gmsh) -> dict:
        helpers = (params.boundary, 1e-9 * params.length)
        surfaces, label, interface, frame, _ = _conforming_model(
            gmsh,
            params,
            lambda occ: _membrane_surface(occ, membrane),
            polygons,
            inside,
            (),
            helpers,
        )
        names = _electrode_groups(gmsh, surfaces, label, interface, tuple(electrodes))
        _add_group(gmsh, 1, frame, 3, FRAME, names)
        return names

    data = _run_gmsh(comm, build, params)
    data.info["polygons"] = [len(p) for p in polygons]
    return data


# --------------------------------------------------------------------------- the polygons


def _targets_size(params, hb: float) -> float:
    """The finest mesh size near a target: the pinning tolerance is 1 % of it."""
    return min(hb, params.size * params.target_refinement)


def _meshable(rings, params, hb: float, scale: float, box, size: float) -> list[np.ndarray]:
    """The rings as meshable polygons: thinned to h_b / 4 (snapped to the frame ``box``),
    moved onto the targets they pass near (pinning), those with an area kept."""
    thinned = [prepare_contour(c, scale, 0.25 * hb, box) for c in rings]
    pinned = pin_targets([q for q in thinned if q is not None], params.targets, pin_tolerance(size))
    return [q for q in pinned if has_area(q, 0.25 * hb)]


def _reach_curved(poly: np.ndarray, membrane: Membrane, hb: float, bodies=()) -> np.ndarray:
    """``poly`` with its vertices near a circular outline, hole or body pushed just past it
    (see the module), so that the OCC intersection (a body's cut) follows the exact arc."""
    out = poly.copy()
    # a body cuts the electrode as a hole does: pushed into it
    rings = [(membrane.outline, 1.0)] + [(h, -1.0) for h in (*membrane.holes, *bodies)]
    for ring, outward in rings:
        if not ring.is_circle:
            continue
        rel = out - np.asarray(ring.center)
        r = np.hypot(rel[:, 0], rel[:, 1])
        near = np.abs(r - ring.radius) < 0.1 * hb
        if not near.any():
            continue
        chords = np.linalg.norm(out - np.roll(out, -1, axis=0), axis=1)
        pair = near & np.roll(near, -1)
        sagitta = np.max(chords[pair], initial=0.0) ** 2 / (8 * ring.radius)
        push = 2 * sagitta + 1e-3 * hb + 10 * OCC_TOLERANCE
        new_r = ring.radius + outward * push
        out[near] = np.asarray(ring.center) + rel[near] * (new_r / r[near])[:, None]
    return out


def _even_odd_labels(electrodes: list[list[shapely.Polygon]]) -> Callable:
    """``labels(xy (k, 2)) -> int (k,)``: 1 + the index of the electrode whose rings hold a
    point an odd number of times, 0 in none."""

    def labels(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        out = np.zeros(len(xy), dtype=int)
        for i, polys in enumerate(electrodes, start=1):
            count = sum(shapely.contains_xy(p, xy[:, 0], xy[:, 1]).astype(int) for p in polys)
            out[np.asarray(count) % 2 == 1] = i
        return out

    return labels


# --------------------------------------------------------------------------- the gmsh model


def _membrane_surface(occ, membrane: Membrane) -> int:
    """The membrane's OCC surface: a rectangle for an axis-parallel one without holes (the
    square's own call), else the outline's curve loop minus the holes'."""
    if membrane.shape in ("square", "rectangle") and not membrane.holes:
        x0, y0, x1, y1 = membrane.bounds
        return occ.addRectangle(x0, y0, 0.0, x1 - x0, y1 - y0)
    rings = [_counter_clockwise(r) for r in (membrane.outline, *membrane.holes)]
    loops = [occ.addCurveLoop(_ring_curves(occ, r, split=False)[0]) for r in rings]
    return occ.addPlaneSurface(loops)


def _counter_clockwise(ring: Ring) -> Ring:
    """``ring`` traversed counter-clockwise, as OCC draws a circle: OCC's booleans read the
    loops of a face that turn different ways as a face of the hole (a clockwise CAD outline
    with a circular hole clipped the electrode to the hole). The boundary parts are told by
    position (``_part_curves``), so the reversed edges keep their names."""
    if ring.is_circle or shapely.LinearRing(ring.points).is_ccw:
        return ring
    return Ring(points=ring.points[::-1])


def _conforming_model(
    gmsh, params, add_membrane: Callable, polygons, inside, bodies=(), helpers=((), 0)
):
    """Mesh the membrane (``add_membrane(occ) -> surface``) fragmented by the ``polygons``
    (each clipped to a fresh membrane surface, the ``bodies`` (rings) cut out), the bodies'
    surfaces and the target points; ``helpers``: polylines only refined along, and the
    distance below which their points are one.

    Returns:
        The surfaces off the bodies, their labels, the interface curves, the boundary
        curves and each body's surfaces.
    """
    occ = gmsh.model.occ
    base = add_membrane(occ)
    _, body_surfaces = add_bodies(occ, bodies)
    cutters = [(2, b) for b in body_surfaces]
    pieces = []
    for poly in polygons:
        pts = [occ.addPoint(x, y, 0.0) for x, y in poly]
        lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
        surf = occ.addPlaneSurface([occ.addCurveLoop(lines)])
        out, _ = occ.intersect([(2, surf)], [(2, add_membrane(occ))])
        out = [dt for dt in out if dt[0] == 2]
        if cutters and out:  # never electrode on a body; each piece alone (even-odd)
            out = [dt for piece in out for dt in occ.cut([piece], cutters, removeTool=False)[0]]
        pieces += [dt for dt in out if dt[0] == 2]
    target_tags = _fragment_targets(occ, [(2, base)], pieces + cutters, params.targets)
    occ.synchronize()
    surfaces = [t for _, t in gmsh.model.getEntities(2)]
    boundary = _boundary_curves(gmsh)
    contour_curves = [c for _, c in gmsh.model.getEntities(1) if c not in set(boundary)]
    extra = _add_polylines(occ, *helpers)
    occ.synchronize()
    refine = contour_curves + extra
    lengths = [_curve_length(gmsh, c) for c in refine]
    scale = _mesh_options(gmsh, params, surfaces)
    _size_fields(gmsh, params, target_tags, refine, lengths, scale)
    _generate(gmsh, params)
    _drop_helpers(gmsh, extra)
    per_body = []
    if bodies:  # each body's surfaces, by the majority of their cell midpoints
        found = _even_odd_labels([[b.polygon] for b in bodies])
        in_body, _ = _label_surfaces(gmsh, surfaces, [], found)
        per_body = [[s for s in surfaces if in_body[s] == k + 1] for k in range(len(bodies))]
        surfaces = [s for s in surfaces if not in_body[s]]
    label, interface = _label_surfaces(gmsh, surfaces, contour_curves, inside)
    return surfaces, label, interface, boundary, per_body


def _label_surfaces(gmsh, surfaces: list, curves: list, inside: Callable) -> tuple[dict, list]:
    """Each surface's label (``inside`` at the majority of its cell midpoints) and the
    ``curves`` between surfaces of different labels."""
    label = {}
    for s in surfaces:
        votes = []
        for etype in gmsh.model.mesh.getElementTypes(2, s):
            mid = gmsh.model.mesh.getBarycenters(etype, s, False, True).reshape(-1, 3)
            votes.append(np.asarray(inside(mid[:, :2]), dtype=int).reshape(-1))
        votes = np.concatenate(votes)
        # the majority label of the surface's cell midpoints
        label[s] = int(np.argmax(np.bincount(votes, minlength=2)))
    interface = []
    for c in curves:
        up, _ = gmsh.model.getAdjacencies(1, c)
        # a body's edge is no interface (its surfaces are not labelled)
        if len({label[int(s)] for s in up if int(s) in label}) == 2:
            interface.append(c)
    return label, interface


def _electrode_groups(gmsh, surfaces, label: dict, interface, electrodes: tuple) -> dict:
    """The electrode, passive and interface groups (see the module); returns the names."""
    names: dict = {}
    if electrodes:
        for i, name in enumerate(electrodes, start=1):
            group = [s for s in surfaces if label[s] == i]
            _add_group(gmsh, 2, group, FIRST_ELECTRODE_TAG - 1 + i, f"{ELECTRODE}_{name}", names)
    else:
        _add_group(gmsh, 2, [s for s in surfaces if label[s]], 1, ELECTRODE, names)
    _add_group(gmsh, 2, [s for s in surfaces if not label[s]], 2, PASSIVE, names)
    _add_group(gmsh, 1, interface, 4, INTERFACE, names)
    return names


def _part_curves(gmsh, membrane: Membrane, curves: list[int]) -> dict[str, list[int]]:
    """The boundary ``curves`` of each boundary part: the part nearest each curve's
    parametric midpoint (on the curve, unlike an arc's centre of mass)."""
    parts = membrane.parts
    out: dict[str, list[int]] = {p.name: [] for p in parts}
    for c in curves:
        lo, hi = gmsh.model.getParametrizationBounds(1, c)
        p = np.asarray(gmsh.model.getValue(1, c, [0.5 * (lo[0] + hi[0])]))[:2]
        out[parts[int(np.argmin([_part_distance(membrane, q, p) for q in parts]))].name].append(c)
    return out


def _part_distance(membrane: Membrane, part, point: np.ndarray) -> float:
    """Distance (m) of ``point`` to a boundary part's curve."""
    if part.edge >= 0:
        a, b = membrane.segment(part)
        return float(shapely.distance(shapely.LineString([a, b]), shapely.Point(point)))
    ring: Ring = membrane.holes[part.ring] if part.is_hole else membrane.outline
    return float(ring.distance(point[None, :])[0])
