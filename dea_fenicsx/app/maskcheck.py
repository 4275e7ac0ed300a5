"""The mask as it is cut: a ``mask.dxf`` read back, its polygons, and what a fabricator
checks on them (``result.json["mask_check"]``).

Reading: the closed polylines of the layers ``ELECTRODE`` and ``HOLES`` (or
``ELECTRODE_<name>`` and ``HOLES_<name>`` per electrode) are combined by the even-odd rule
(an island inside a hole is electrode again), the ``FRAME`` polyline (less
``FRAME_HOLES``) is the membrane's edge and tells the mask's configuration (its bounding
box is the reference outline's, or the frame's ``diag(lambda_x, lambda_y)`` placement of
it prestretched); the electrode's vertices within ``TOUCH_MM`` of that edge are put onto
it (``snapped``: round-off slivers along the frame are no necks). Scoring maps the
electrode back to the reference configuration (``to_reference``: by the inverse of the
solved prestretch it was drawn with) and solves it on a mesh of the configuration's
membrane conforming to its polygons.

Widths (millimetres, in the mask's configuration). A set has no feature narrower than
``2 r`` when its morphological opening by a disk of radius ``r`` (shapely: ``buffer(-r)``
then ``buffer(r)``) removes no more than corner rounding: every connected piece of the
set minus its opening lies within ``REACH * r`` of what the opening keeps (plus the
drawing's ``TOUCH_MM``: a sub-micrometre wedge where a vertex was snapped is no feature). A convex
corner of angle ``theta`` loses a piece reaching ``(1 / sin(theta / 2) - 1) r`` from the
rounded boundary (0.41 r at 90 degrees, 1.0 r at 60), a strip of width ``w < 2 r`` and
length ``L`` one reaching ``L``, a speck or an island narrower than ``2 r`` one reaching
as far as the nearest kept part; so ``REACH = 1`` passes corners of 60 degrees and more,
and fails a strip that sticks out by more than ``r``. (A criterion on the pieces' areas,
as a tolerance on the area the opening changes, cannot tell a long strip from the
corners at a large radius: corner losses grow as ``r^2``.) The outside of the membrane is
added to the set before the opening: the electrode is painted on under the frame, where
it is wired, so a part bounded by the frame is not a narrow feature there (frame corners
aside: the contact angle of a contour with the frame is no wedge). A speck on the frame
is caught by its area (``smallest_island_mm2``), not its width. The electrode's smallest
width is ``2 r`` at the smallest radius that fails (``smallest_width``), its smallest gap
the same of the complement in the membrane
(holes and gaps between islands).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely

from dea_fenicsx.app.mask import CONFIGURATION_VAR, MM_DECIMALS
from dea_fenicsx.app.polylines import TOUCH_MM, narrow_pieces, rings_polygon
from dea_fenicsx.geometry import terminal_curves

if TYPE_CHECKING:
    from dea_fenicsx.optim.verify import SharpSteps

#: The width search: the first radius (mm) and the bisection steps (to 2^-20 of the
#: doubling's last step).
START_MM = 1e-3
BISECTIONS = 20


@dataclass
class MaskPolygons:
    """A mask read back: the electrode and the membrane (mm, ``configuration``)."""

    electrode: shapely.MultiPolygon
    membrane: shapely.Polygon
    configuration: str


#: Layers of a mask DXF read back: the electrode's, the membrane's edge and its holes.
ELECTRODE_LAYERS = ("ELECTRODE", "HOLES")
#: A frame is of a configuration when its bounding box is that configuration's to this
#: fraction of the membrane's size: the clamped parts are placed by the frame exactly (a
#: free edge necks inwards, inside the box of the clamped ones).
FRAME_TOL = 1e-4
#: The clamped parts of a recorded configuration lie on the frame's edge to this fraction of
#: the membrane's size (a circle's edge as chords of the grid spacing, drawn with the
#: geometry's 256 segments: 1e-4 apart).
CLAMPED_TOL = 1e-3


def _layers(path: Path) -> tuple[dict[str, list[np.ndarray]], str | None]:
    """The closed polylines (mm, closed: last point = first) of a DXF, by layer, and the
    configuration its header records (``mask.CONFIGURATION_VAR``; None: a drawing of
    another program)."""
    import ezdxf

    doc = ezdxf.readfile(str(path))
    out: dict[str, list[np.ndarray]] = {}
    for e in doc.modelspace().query("LWPOLYLINE"):
        if e.closed:
            pts = np.array([(p[0], p[1]) for p in e.get_points("xy")])
            out.setdefault(e.dxf.layer, []).append(np.vstack([pts, pts[:1]]))
    return out, doc.header.custom_vars.get(CONFIGURATION_VAR)


def _membrane(
    path: Path, layers: dict, cfg, recorded: str | None = None
) -> tuple[shapely.Polygon, str]:
    """The membrane of a mask (``FRAME`` less ``FRAME_HOLES``, mm) and its configuration:
    the one whose placement of the membrane's outline (the reference, or the frame's
    ``diag(lambda_x, lambda_y) X``) has the frame's bounding box (``FRAME_TOL``), else
    the ``recorded`` one when the membrane's clamped parts lie on the frame's edge there
    (``CLAMPED_TOL``: a free outline necks, so its extent is the solved state's)."""
    if not layers.get("FRAME"):
        raise ValueError(f"{path}: no closed polyline on layer FRAME (the membrane's edge)")
    frame = layers["FRAME"][0]
    membrane = shapely.Polygon(frame, layers.get("FRAME_HOLES", []))
    outline = np.asarray(cfg.membrane.outline.polygon.exterior.coords) * 1e3
    placed = {"reference": outline, "prestretched": cfg.membrane.frame_map(outline)}
    box = np.r_[frame.min(axis=0), frame.max(axis=0)]
    size = float(np.ptp(placed["prestretched"], axis=0).max())
    found = [
        c
        for c, ring in placed.items()
        if np.max(np.abs(np.r_[ring.min(axis=0), ring.max(axis=0)] - box)) <= FRAME_TOL * size
    ]
    if not found and recorded in placed:
        clamped = shapely.segmentize(clamped_lines(cfg.membrane, recorded), 1e-2 * size)
        far = shapely.distance(membrane.boundary, shapely.points(shapely.get_coordinates(clamped)))
        found = [recorded] if np.max(far) <= CLAMPED_TOL * size else []
    if not found:
        extent = " x ".join(f"{v:.6g}" for v in np.ptp(frame, axis=0))
        sizes = {c: " x ".join(f"{v:.6g}" for v in np.ptp(r, axis=0)) for c, r in placed.items()}
        clamped_parts = ", ".join(cfg.membrane.clamped)
        why = (
            f"its clamped parts ({clamped_parts}) do not lie on the frame in the {recorded} "
            "configuration the file records"
            if recorded
            else f"the file records no configuration (the DXF header's {CONFIGURATION_VAR}, "
            "which dea-fenicsx's masks carry) for a frame the clamped parts "
            f"({clamped_parts}) do not fix"
        )
        raise ValueError(
            f"{path}: the frame's extent {extent} mm is neither the reference "
            f"{sizes['reference']} mm nor the prestretched {sizes['prestretched']} mm "
            f"of this configuration's membrane, and {why}"
        )
    return membrane, found[-1]


def snapped(rings: list[np.ndarray], membrane: shapely.Polygon) -> list[np.ndarray]:
    """The electrode's ``rings`` (mm) with their vertices within ``TOUCH_MM`` of the
    membrane's edge (the frame and its holes) moved onto it (``polylines.snap``).

    A DXF drawn elsewhere puts its contacts on the frame only to its own round-off; a
    vertex 1e-9 mm inside leaves a sliver of gap along the frame between it and the next
    contact, and the electrode between the sliver and its contour then reads as a wedge
    at the contact angle, a neck at every radius (the width search bisects to its floor,
    ~79 s). A fabricator reads a contact within a micrometre as a contact (the wiring's
    ``TOUCH_MM`` already does)."""
    from dea_fenicsx.app import polylines

    edge = membrane.boundary
    return [polylines.snap(r, edge, TOUCH_MM) for r in rings]


def read(path: Path, cfg) -> MaskPolygons:
    """The electrode and membrane of a mask DXF of ``cfg``'s membrane (one electrode:
    layers ``ELECTRODE``, ``HOLES``, ``FRAME``, ``FRAME_HOLES``; glued bodies are the
    configuration's, their ``BODIES`` layer is not read); its configuration from the
    frame (``_membrane``).

    Raises:
        ValueError: no closed FRAME polyline, or a frame of neither configuration
            (``_membrane``).
    """
    layers, recorded = _layers(path)
    membrane, configuration = _membrane(path, layers, cfg, recorded)
    rings = [r for layer in ELECTRODE_LAYERS for r in layers.get(layer, [])]
    return MaskPolygons(rings_polygon(snapped(rings, membrane)), membrane, configuration)


def read_electrodes(path: Path, cfg) -> tuple[dict[str, MaskPolygons], str]:
    """Each electrode of ``cfg.electrodes`` in a mask DXF of several (layers
    ``ELECTRODE_<name>``, ``HOLES_<name>``, the membrane's as ``read``), by name, and the
    configuration.

    Raises:
        ValueError: as ``read``, or an electrode of the configuration missing.
    """
    layers, recorded = _layers(path)
    membrane, configuration = _membrane(path, layers, cfg, recorded)
    out = {}
    for e in cfg.electrodes:
        rings = [r for kind in ELECTRODE_LAYERS for r in layers.get(f"{kind}_{e.name}", [])]
        if f"ELECTRODE_{e.name}" not in layers:
            raise ValueError(f"{path}: no closed polyline on layer ELECTRODE_{e.name}")
        out[e.name] = MaskPolygons(rings_polygon(snapped(rings, membrane)), membrane, configuration)
    return out, configuration


def smallest_width(region, membrane: shapely.Polygon) -> float | None:
    """The smallest feature width of ``region`` (mm): ``2 r`` at the smallest radius whose
    opening removes a narrow piece, found by doubling from ``START_MM`` and bisection
    (the reach test is not monotone at large radii, where a piece lies within ``REACH r``
    of far-away parts); None for an empty region or none found up to the membrane's size.
    """
    if region.is_empty:
        return None
    lo, size = 0.0, float(np.sqrt(membrane.area))
    hi = START_MM
    while not narrow_pieces(region, membrane, hi):
        lo, hi = hi, 2 * hi
        if hi > size:
            return None
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if not narrow_pieces(region, membrane, mid) else (lo, mid)
    return 2 * lo


def curvature_radius(electrode, membrane: shapely.Polygon) -> float | None:
    """The smallest radius of curvature (mm) of the electrode's polylines off the
    membrane's edge (``polylines.free_curvature``: the vertices on the frame, where a
    contour meets it at an angle, left out); None without such vertices."""
    from dea_fenicsx.app import polylines

    edge = membrane.boundary
    largest = max(
        (
            float(polylines.free_curvature(np.asarray(ring.coords), edge).max())
            for poly in electrode.geoms
            for ring in (poly.exterior, *poly.interiors)
        ),
        default=0.0,
    )
    return 1.0 / largest if largest > 0 else None


def _entry(value: float | None, limit: float) -> dict:
    """``value`` and whether it is at least ``limit`` (None: nothing of the kind, passes)."""
    return {"value": value, "pass": value is None or value >= limit}


def check(mask: MaskPolygons, terminals, min_feature_mm: float, min_area_mm2: float) -> dict:
    """``result.json["mask_check"]`` of a mask: the smallest feature width and gap, the
    smallest island and hole, the unwired islands (touching none of ``terminals``, a
    shapely geometry in the mask's configuration), each with its pass/fail against
    ``min_feature_mm`` and ``min_area_mm2`` (0: no limit; an unwired island always fails),
    and the polylines' smallest curvature radius off the frame against half the feature.
    """
    electrode, membrane = mask.electrode, mask.membrane
    r = 0.5 * min_feature_mm
    gaps = membrane.difference(electrode)
    islands = list(electrode.geoms)
    holes = [shapely.Polygon(h).area for p in islands for h in p.interiors]
    unwired = [p.area for p in islands if p.distance(terminals) > TOUCH_MM]
    out = {
        "configuration": mask.configuration,
        "min_feature_mm": min_feature_mm,
        "min_area_mm2": min_area_mm2,
        "feature_width_mm": _entry(smallest_width(electrode, membrane), min_feature_mm),
        "gap_mm": _entry(smallest_width(gaps, membrane), min_feature_mm),
        "curvature_radius_mm": _entry(curvature_radius(electrode, membrane), r),
        "islands": len(islands),
        "smallest_island_mm2": _entry(min((p.area for p in islands), default=None), min_area_mm2),
        "holes": len(holes),
        "smallest_hole_mm2": _entry(min(holes, default=None), min_area_mm2),
        "unwired_islands": {
            "count": len(unwired),
            "area_mm2": float(sum(unwired)),
            "pass": not unwired,
        },
    }
    # the search's value can sit a bisection step off the limit: pass/fail is the test at
    # the limit itself
    for key, region in (("feature_width_mm", electrode), ("gap_mm", gaps)):
        out[key]["pass"] = not narrow_pieces(region, membrane, r)
    # the fabrication limits; the curvature says how clean the drawing is (a knife cuts a
    # sharp corner of a hand-drawn mask)
    out["pass"] = all(
        v["pass"] for k, v in out.items() if isinstance(v, dict) and k != "curvature_radius_mm"
    )
    return out


def clamped_lines(m, configuration: str) -> shapely.MultiLineString:
    """The clamped boundary parts of the membrane ``m`` (mm, ``configuration``): the frame
    the wires are taken to."""

    def placed(points) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        return (m.frame_map(pts) if configuration == "prestretched" else pts) * 1e3

    lines = []
    for part in m.parts:
        if not part.clamped:
            continue
        if part.edge >= 0:
            lines.append(shapely.LineString(placed(m.segment(part))))
        else:
            ring = m.outline if part.ring < 0 else m.holes[part.ring]
            lines.append(shapely.LineString(placed(ring.polygon.exterior.coords)))
    return shapely.MultiLineString(lines)


def terminals(cfg, configuration: str) -> shapely.Geometry:
    """The terminals an electrode island must touch (mm, ``configuration``): the clamped
    boundary parts of the membrane (``clamped_lines``), or those of ``design.terminals``
    (the ones the loop's wiring holds)."""
    m = cfg.membrane
    if not cfg.terminals:
        return clamped_lines(m, configuration)
    scale = np.asarray(m.prestretch) if configuration == "prestretched" else np.ones(2)
    return shapely.transform(terminal_curves(m, cfg.terminals), lambda p: p * scale * 1e3)


#: Mapping a prestretched mask back (``invert``): the residual (m) every point reaches,
#: the Newton iterations allowed and the finite-difference step (m) of the Jacobian.
INVERT_TOL = 1e-11
INVERT_ITERATIONS = 30
INVERT_STEP = 1e-8
#: Points of the edge (per metre) ``invert`` maps to find where a point beyond it belongs,
#: and the bisections along the edge that place it there (to 1e-13 of the edge's length).
EDGE_SAMPLES = 1e5
EDGE_BISECTIONS = 40
#: A point mapped back this far (m) off the membrane is off it, not on its edge.
ON_EDGE_M = 1e-9
#: Points put on the edge from this fraction of the mesh's element size beyond it are told
#: (a warning): nearer, they are the mesh's own: its image of a curved edge, between the
#: facets' chords (0.011 mm on a circle at 16 x 16, where a cell is 2.5 mm; 5.6e-6 m on
#: the pure-shear strip's necked edge at 60 x 60), not a mask drawn with another mesh (a
#: hole's edge 0.8-1.9 mm away between 16 x 16 and 40 x 40).
TOLD_BEYOND_CELLS = 0.02


def invert(mapping, x: np.ndarray, stretches, membrane=None, told_m: float = 0.0) -> np.ndarray:
    """The reference points ``X`` (m) with ``mapping(X) = x``: Newton's method from the
    frame's ``x / lambda``, the Jacobian by forward differences (``INVERT_STEP``; a step
    across a cell edge only slows the convergence). Collective like ``mapping``: every
    rank gets the same values, so all take the same branch.

    A point beyond the membrane as ``mapping`` places it (``membrane``: the reference
    configuration's shapely polygon, m) has no such ``X``: a mask drawn with another
    mesh's prestretch, whose free edges sit where that mesh put them (a hole on 16 x 16
    opens 0.8-1.9 mm less than on 40 x 40). Newton's method finds none (within a hole the
    nearest cell's displacement it extrapolates changes from step to step) or one off the
    membrane, an extrapolation's. It is put on the edge where the edge's image comes
    closest to it, the mask clipped by the membrane as painting through it would be,
    with a warning when one lies farther than ``told_m`` (m) beyond the edge's image.

    Raises:
        ValueError: a point within the membrane not mapped back to ``INVERT_TOL`` in
            ``INVERT_ITERATIONS`` (or any point, without ``membrane``).
    """
    x = np.asarray(x, dtype=float).reshape(-1, 2)
    X = x / np.asarray(stretches, dtype=float)
    n, h = len(x), INVERT_STEP
    r = np.zeros_like(x)
    for _ in range(INVERT_ITERATIONS):
        # the three evaluations in one (collective) call
        f = mapping(np.vstack([X, X + [h, 0.0], X + [0.0, h]]))
        r = f[:n] - x
        if np.max(np.abs(r), initial=0.0) <= INVERT_TOL:
            break
        jx, jy = (f[n : 2 * n] - f[:n]) / h, (f[2 * n :] - f[:n]) / h  # dx/dX, dx/dY
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        X = (
            X
            - np.c_[
                jy[:, 1] * r[:, 0] - jy[:, 0] * r[:, 1], jx[:, 0] * r[:, 1] - jx[:, 1] * r[:, 0]
            ]
            / det[:, None]
        )
    lost = np.max(np.abs(r), axis=1) > INVERT_TOL
    if membrane is not None:
        # off the membrane by more than round-off (the frame's vertices lie on its edge)
        lost |= shapely.distance(membrane, shapely.points(X)) > ON_EDGE_M
        moved = np.flatnonzero(lost)
        if len(moved):  # the same points on every rank: the mapping's calls stay collective
            X[moved], placed = _onto_edge(mapping, x[moved], membrane.boundary, told_m)
            lost[moved[placed]] = False
    if lost.any():
        raise ValueError(
            f"the mask's points not mapped back to the reference configuration: residual "
            f"{np.abs(r[lost]).max():.3g} m after {INVERT_ITERATIONS} Newton iterations"
        )
    return X


def _onto_edge(mapping, x: np.ndarray, edge, told_m: float) -> tuple[np.ndarray, np.ndarray]:
    """For points ``x`` (m) Newton did not map back: the point of ``edge`` (each ring of
    it, reference configuration) whose image is closest to each, and whether that places
    each: it lies beyond the membrane's image (outside the outline's, or inside a hole's;
    told when one lies farther than ``told_m`` (m) from it) or on the edge's image to
    ``INVERT_TOL`` (a mask's contour along a free hole, where Newton's iterates cycle
    through the hole's extrapolated displacements or end in it). Collective."""
    import logging

    rings = list(shapely.get_parts(edge))
    lengths = shapely.length(rings)
    samples = [np.linspace(0.0, L, max(int(L * EDGE_SAMPLES), 64)) for L in lengths]
    coords = [
        shapely.get_coordinates(shapely.line_interpolate_point(g, s))
        for g, s in zip(rings, samples, strict=True)
    ]
    images = np.split(mapping(np.vstack(coords)), np.cumsum([len(c) for c in coords])[:-1])
    drawn = [shapely.Polygon(im) for im in images]
    inside = shapely.contains_xy(drawn[0], x[:, 0], x[:, 1])
    for hole in drawn[1:]:
        inside &= ~shapely.contains_xy(hole, x[:, 0], x[:, 1])
    # the nearest sample's image, then bisection along its ring between its neighbours
    best = np.full(len(x), np.inf)
    ring = np.zeros(len(x), dtype=int)
    at = np.zeros(len(x))
    for k, (im, s) in enumerate(zip(images, samples, strict=True)):
        d = np.hypot(x[:, None, 0] - im[None, :, 0], x[:, None, 1] - im[None, :, 1])
        j = d.argmin(axis=1)
        closer = d[np.arange(len(x)), j] < best
        best[closer], ring[closer], at[closer] = d[np.arange(len(x)), j][closer], k, s[j][closer]
    ds = np.array([s[1] - s[0] for s in samples])[ring]
    lo, hi = at - ds, at + ds

    def placed(t: np.ndarray) -> np.ndarray:
        out = np.zeros((len(t), 2))
        for k, g in enumerate(rings):
            on = ring == k
            out[on] = shapely.get_coordinates(shapely.line_interpolate_point(g, t[on] % lengths[k]))
        return out

    for _ in range(EDGE_BISECTIONS):
        a, b = (2 * lo + hi) / 3, (lo + 2 * hi) / 3
        f = mapping(np.vstack([placed(a), placed(b)]))
        da = np.hypot(*(f[: len(x)] - x).T)
        db = np.hypot(*(f[len(x) :] - x).T)
        hi = np.where(da < db, b, hi)
        lo = np.where(da < db, lo, a)
    X = placed(0.5 * (lo + hi))
    off = np.hypot(*(mapping(X) - x).T)
    beyond = ~inside
    if beyond.any() and off[beyond].max() > told_m:
        logging.getLogger(__name__).warning(
            "warning: %d of the mask's points lie beyond the membrane as this mesh "
            "prestretches it (up to %.3g mm, at a free edge: drawn with another mesh?); "
            "put on its edge",
            int(beyond.sum()),
            off[beyond].max() * 1e3,
        )
    return X, beyond | (off <= INVERT_TOL)


def to_reference(electrode, configuration: str, cfg, mapping=None) -> shapely.Geometry:
    """A mask's electrode (mm, ``configuration``) in the reference configuration (m).

    A prestretched mask is drawn with the solved prestretch ``x = X + u_pre(X)``
    (``mask.prestretch_map``) and mapped back by its inverse: the frame's
    ``diag(lambda_x, lambda_y)^-1`` where that is the solved prestretch
    (``Config.homogeneous_prestretch``: exact to the solver's tolerance), else ``invert``
    of ``mapping`` (the collective map the mask was drawn with: free edges neck, a glued
    body barely stretches).

    Raises:
        ValueError: a prestretched mask of a membrane without ``mapping`` whose prestretch
            is not the frame's (``Config.homogeneous_prestretch``), or ``invert``'s.
    """
    from shapely import affinity

    if configuration == "reference" or cfg.homogeneous_prestretch:
        sx, sy = cfg.stretches if configuration == "prestretched" else (1.0, 1.0)
        return affinity.scale(electrode, 1e-3 / sx, 1e-3 / sy, origin=(0.0, 0.0))
    if mapping is None:
        raise ValueError("a prestretched mask of this membrane needs its solved prestretch")
    from dea_fenicsx.geometry.zones import membrane_polygon
    from dea_fenicsx.state.meshing import element_size

    membrane = membrane_polygon(cfg.membrane)
    told = TOLD_BEYOND_CELLS * element_size(cfg)

    def back(pts: np.ndarray) -> np.ndarray:
        # to a nanometre, as the mask is drawn (``mask.MM_DECIMALS``): the inverse's
        # round-off from one rank count to the next (1e-15 m) changed gmsh's mesh of it
        # (an intuitive mask: 746 against 744 cells)
        X = invert(mapping, pts * 1e-3, cfg.stretches, membrane, told)
        return np.round(X, MM_DECIMALS + 3)

    return shapely.transform(electrode, back)


def solved_map(cfg, comm):
    """The solved prestretch ``x = X + u_pre(X)`` (m, collective) of ``cfg``'s membrane on
    the optimisation mesh, as ``optimize`` draws its masks; None where it is the frame's
    (``Config.homogeneous_prestretch``: no solve needed)."""
    from dea_fenicsx.app import mask
    from dea_fenicsx.optim.analysis import Problem

    return (
        None if cfg.homogeneous_prestretch else mask.prestretch_map(Problem.build(cfg, comm).state)
    )


def _check(cfg, read_back: MaskPolygons) -> dict:
    """``check`` of a mask read back against the limits the loop holds
    (``design.feature_configuration``), in the mask's own configuration."""
    min_feature, min_area = cfg.feature_limits(read_back.configuration)
    return check(
        read_back, terminals(cfg, read_back.configuration), min_feature * 1e3, min_area * 1e6
    )


def score_file(cfg, path: Path, comm, mapping=None) -> dict:
    """``score_file_steps`` run (``optim.verify.solve_steps``)."""
    from dea_fenicsx.optim.verify import solve_steps

    return solve_steps(comm, score_file_steps(cfg, path, comm, mapping))


def score_file_steps(cfg, path: Path, comm, mapping=None) -> SharpSteps:
    """Read a mask DXF of one electrode, check it (``check`` against
    ``design.min_feature_mm`` and ``design.min_area_mm2``), map it back to the reference
    configuration (``to_reference``; ``mapping``: the solved prestretch it was drawn with,
    else ``solved_map``), mesh its polygons conformingly inside the membrane (its holes
    and bodies) and solve (collective; every rank reads the file). Sharp-check steps
    (``optim.verify.SharpSteps``).

    Returns:
        ``optim.verify.polygons_solve``'s record plus ``mask`` (the file's name),
        ``configuration`` and ``mask_check``.

    Raises:
        ValueError: the file is no mask of this configuration (``read``).
    """
    from dea_fenicsx.optim.verify import polygons_solve_steps

    read_back = read(path, cfg)
    mask_check = _check(cfg, read_back)
    if mapping is None and read_back.configuration == "prestretched":
        mapping = solved_map(cfg, comm)
    electrode = to_reference(read_back.electrode, read_back.configuration, cfg, mapping)
    out = yield from polygons_solve_steps(cfg, electrode)
    return {**out, "mask": Path(path).name, "mask_check": mask_check}


def score_electrodes_file(cfg, path: Path, comm, mapping=None) -> dict:
    """``score_electrodes_file_steps`` run (``optim.verify.solve_steps``)."""
    from dea_fenicsx.optim.verify import solve_steps

    return solve_steps(comm, score_electrodes_file_steps(cfg, path, comm, mapping))


def score_electrodes_file_steps(cfg, path: Path, comm, mapping=None) -> SharpSteps:
    """``score_file_steps`` of a mask DXF of several electrodes (``read_electrodes``): each
    electrode checked and mapped back, all meshed conformingly together and solved in every
    load case (``optim.verify.polygons_solve_electrodes``). Collective.

    Returns:
        ``polygons_solve_electrodes``'s record plus ``mask``, ``configuration`` and
        ``mask_check`` (each electrode's ``check``, by name).
    """
    from dea_fenicsx.optim.verify import polygons_solve_electrodes_steps

    read_back, configuration = read_electrodes(path, cfg)
    if mapping is None and configuration == "prestretched":
        mapping = solved_map(cfg, comm)
    polygons = {
        name: to_reference(m.electrode, configuration, cfg, mapping)
        for name, m in read_back.items()
    }
    checks = {name: _check(cfg, m) for name, m in read_back.items()}
    out = yield from polygons_solve_electrodes_steps(cfg, polygons)
    return {**out, "mask": Path(path).name, "configuration": configuration, "mask_check": checks}


def score_design(problem, out: Path, phi: np.ndarray, stem: str) -> dict:
    """``score_design_steps`` run (``optim.verify.solve_steps``)."""
    from dea_fenicsx.optim.verify import solve_steps

    return solve_steps(problem.state.comm, score_design_steps(problem, out, phi, stem))


def score_design_steps(problem, out: Path, phi: np.ndarray, stem: str) -> SharpSteps:
    """The sharp value of a design as it is fabricated: its mask (prestretched, drawn with
    the solved prestretch as ``report`` draws it) written to ``out/<stem>.dxf`` by rank 0,
    read back, mapped back with the same prestretch and solved (``score_file_steps``);
    several electrodes (a stack of level sets) alike (``score_electrodes_file_steps``).
    ``mask_check`` also holds ``repaired_mm2``: the area the drawing's repair changed
    (``mask.repair``), None when the drawn mask passed as it was. Collective; sharp-check
    steps (``optim.verify.SharpSteps``): the mask is drawn, written and read back before
    the mesh is asked for."""
    from dea_fenicsx.app import mask

    cfg, comm = problem.cfg, problem.state.comm
    mapping = mask.prestretch_map(problem.state)
    path = Path(out) / f"{stem}.dxf"
    if cfg.electrodes:
        drawn = mask.electrode_masks(problem.grid, phi, cfg, mapping=mapping)
        if comm.rank == 0:
            mask.write_electrodes_dxf(drawn, path)
        comm.barrier()
        scored = yield from score_electrodes_file_steps(cfg, path, comm, mapping)
        for name, m in drawn.items():  # the area the drawing's repair changed, if any
            scored["mask_check"][name]["repaired_mm2"] = m.repaired_mm2
        return scored
    drawn = mask.electrode_mask(problem.grid, phi, cfg, "prestretched", mapping=mapping)
    if comm.rank == 0:
        mask.write_dxf(drawn, path)
    comm.barrier()
    scored = yield from score_file_steps(cfg, path, comm, mapping)
    scored["mask_check"]["repaired_mm2"] = drawn.repaired_mm2
    return scored
