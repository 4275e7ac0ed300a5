"""The mask as it is cut: a ``mask.dxf`` read back, its polygons, and what a fabricator
checks on them (``result.json["mask_check"]``).

Reading: the closed polylines of the layers ``ELECTRODE`` and ``HOLES`` are combined by
the even-odd rule (an island inside a hole is electrode again), the ``FRAME`` polyline is
the membrane's edge and tells the mask's configuration (its half side is ``side / 2`` in
the reference configuration, ``lambda_p side / 2`` prestretched).

Widths (millimetres, in the mask's configuration). A set has no feature narrower than
``2 r`` when its morphological opening by a disk of radius ``r`` (shapely: ``buffer(-r)``
then ``buffer(r)``) removes no more than corner rounding: every connected piece of the
set minus its opening lies within ``REACH * r`` of what the opening keeps. A convex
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
from functools import reduce
from pathlib import Path

import numpy as np
import shapely

from dea_fenicsx.geometry import terminal_curves

REACH = 1.0
#: An island touches a terminal when it comes this close to it (mm): the mask's vertices
#: on the frame lie on it to round-off.
TOUCH_MM = 1e-3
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


def rings_polygon(rings) -> shapely.MultiPolygon:
    """The region of closed rings (k, 2) by the even-odd rule (as SVG's fill draws it)."""
    polys = [shapely.make_valid(shapely.Polygon(r)) for r in rings if len(r) >= 4]
    region = reduce(shapely.symmetric_difference, polys, shapely.Polygon())
    parts = [g for g in getattr(region, "geoms", [region]) if isinstance(g, shapely.Polygon)]
    return shapely.MultiPolygon([p for p in parts if not p.is_empty])


def read(path: Path, reference_half_mm: float, stretch: float) -> MaskPolygons:
    """The electrode and membrane of a mask DXF (one electrode: layers ``ELECTRODE``,
    ``HOLES``, ``FRAME``); its configuration from the frame's half side against the
    reference ``reference_half_mm`` and the prestretch ``stretch``.

    Raises:
        ValueError: no closed FRAME polyline, or a frame of neither configuration's size.
    """
    import ezdxf

    rings, frame = [], None
    for e in ezdxf.readfile(str(path)).modelspace().query("LWPOLYLINE"):
        if not e.closed or e.dxf.layer not in ("ELECTRODE", "HOLES", "FRAME"):
            continue
        pts = np.array([(p[0], p[1]) for p in e.get_points("xy")])
        ring = np.vstack([pts, pts[:1]])
        if e.dxf.layer == "FRAME":
            frame = ring
        else:
            rings.append(ring)
    if frame is None:
        raise ValueError(f"{path}: no closed polyline on layer FRAME (the membrane's edge)")
    half = 0.5 * float(np.ptp(frame[:, 0]))
    sizes = {"reference": reference_half_mm, "prestretched": stretch * reference_half_mm}
    found = [c for c, a in sizes.items() if abs(half - a) <= 1e-6 * a]
    if not found:
        raise ValueError(
            f"{path}: the frame's half side {half:.6g} mm is neither the reference "
            f"{sizes['reference']:.6g} mm nor the prestretched {sizes['prestretched']:.6g} mm "
            "of this configuration"
        )
    return MaskPolygons(rings_polygon(rings), shapely.Polygon(frame), found[-1])


def _outside(membrane: shapely.Polygon, r: float) -> shapely.Geometry:
    """A band around the membrane, wider than an opening by ``r`` reaches."""
    return membrane.buffer(2 * r + 1.0, join_style="mitre").difference(membrane)


def narrow_pieces(region, membrane: shapely.Polygon, r: float) -> list[float]:
    """Areas of the pieces of ``region`` that an opening by ``r`` removes beyond corner
    rounding (module docstring): empty when no feature of ``region`` is narrower than
    ``2 r``."""
    if region.is_empty or r <= 0:
        return []
    opened = region.union(_outside(membrane, r)).buffer(-r).buffer(r)
    lost = region.difference(opened)
    # the polygonal disks (16 segments a quarter) leave slivers of the band in the frame's
    # corners, within 2 r (1 - cos(pi / 64)) of its edge: not a part the opening kept
    inner = membrane.buffer(-2 * r * (1 - np.cos(np.pi / 64)), join_style="mitre")
    kept = opened.intersection(inner)
    tiny = 1e-12 * membrane.area  # round-off slivers
    out = []
    for piece in getattr(lost, "geoms", [lost]):
        if piece.is_empty or piece.area <= tiny:
            continue
        if kept.area <= tiny:
            out.append(piece.area)
            continue
        points = shapely.get_coordinates(shapely.segmentize(piece.boundary, r / 8))
        if float(np.max(shapely.distance(shapely.points(points), kept))) > REACH * r:
            out.append(piece.area)
    return out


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
    membrane's edge (``polylines.turning_curvature``: the turning angle at a vertex over
    the mean length of its two segments; the vertices on the frame, where a contour meets
    it at an angle, left out); None without such vertices."""
    from dea_fenicsx.app import polylines

    edge = membrane.boundary
    kappa = []
    for poly in electrode.geoms:
        for ring in (poly.exterior, *poly.interiors):
            pts = np.asarray(ring.coords)
            free = ~polylines.on_edge(pts[:-1], edge, TOUCH_MM)
            kappa.append(polylines.turning_curvature(pts)[free])
    largest = max((float(k.max()) for k in kappa if k.size), default=0.0)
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


def terminals(cfg, configuration: str) -> shapely.Geometry:
    """The terminals an electrode island must touch (mm, ``configuration``): the clamped
    boundary parts of the membrane (the frame the wires are taken to), or those of
    ``design.terminals`` (the ones the loop's wiring holds)."""
    m = cfg.membrane

    def placed(points) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        return (m.frame_map(pts) if configuration == "prestretched" else pts) * 1e3

    if cfg.terminals:
        return shapely.transform(terminal_curves(m, cfg.terminals), placed)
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


def to_reference(mask: MaskPolygons, cfg) -> shapely.Geometry:
    """The mask's electrode in the reference configuration (m).

    A prestretched mask is mapped back by the frame's ``diag(lambda_x, lambda_y)^-1``: the
    masks are drawn with the solved prestretch ``x = X + u_pre(X)`` (``mask.prestretch_map``),
    which on the rigidly framed square is that homogeneous stretch (exact in the finite
    elements too: degree 1 holds linear fields), so the map back is exact to the solver's
    tolerance.
    """
    from shapely import affinity

    sx, sy = cfg.stretches if mask.configuration == "prestretched" else (1.0, 1.0)
    return affinity.scale(mask.electrode, 1e-3 / sx, 1e-3 / sy, origin=(0.0, 0.0))


def score_file(cfg, path: Path, comm) -> dict:
    """Read a mask DXF, check it (``check`` against ``design.min_feature_mm`` and
    ``design.min_area_mm2``), mesh its polygons conformingly and solve (collective; every
    rank reads the file).

    Returns:
        ``optim.verify.polygons_solve``'s record plus ``mask`` (the file's name),
        ``configuration`` and ``mask_check``.

    Raises:
        ValueError: the file is no mask of this configuration (``read``).
    """
    from dea_fenicsx.optim.verify import polygons_solve

    read_back = read(path, cfg.half * 1e3, cfg.prestretch)
    # the limits the loop holds (``design.feature_configuration``), in the mask's own
    min_feature, min_area = cfg.feature_limits(read_back.configuration)
    mask_check = check(
        read_back, terminals(cfg, read_back.configuration), min_feature * 1e3, min_area * 1e6
    )
    out = polygons_solve(cfg, to_reference(read_back, cfg), comm=comm)
    return {**out, "mask": Path(path).name, "mask_check": mask_check}


def score_design(problem, out: Path, phi: np.ndarray, stem: str) -> dict:
    """The sharp value of a design as it is fabricated: its mask (prestretched, as
    ``report`` draws it) written to ``out/<stem>.dxf`` by rank 0, read back and solved
    (``score_file``). Collective.

    Raises:
        ConfigError: a membrane other than the square (no masks, no conforming mesh yet).
    """
    from dea_fenicsx.app import mask
    from dea_fenicsx.config import ConfigError

    cfg, comm = problem.cfg, problem.state.comm
    if not cfg.is_default_square:
        what = "membrane with glued bodies" if cfg.is_default_membrane else "membrane"
        if not cfg.is_default_membrane:
            what = f"{cfg.membrane.shape} {what}"
        raise ConfigError(f"the mask of a {what} is not scored yet (issue 30): no sharp value")
    drawn = mask.electrode_mask(
        problem.grid, phi, cfg, "prestretched", mapping=mask.prestretch_map(problem.state)
    )
    path = Path(out) / f"{stem}.dxf"
    if comm.rank == 0:
        mask.write_dxf(drawn, path)
    comm.barrier()
    return score_file(cfg, path, comm)
