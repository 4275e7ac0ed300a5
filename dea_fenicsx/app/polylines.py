"""Clean mask polylines: no grid-scale zig-zag, a vertex count a cutter handles.

The marching-squares contour of a level set carries the grid: vertices on every grid edge
it crosses and, where the level set is rough, a zig-zag at the grid spacing ``h``. A
stencil cutter (plotter, laser) follows every vertex, so each free run of a ring (the
part off the membrane's edge) is

1. resampled at ``h / 2`` along its length,
2. smoothed by Taubin's low-pass filter (``TAUBIN_PASSES`` pairs of a shrinking and an
   inflating umbrella step, ``lambda = 0.5``, ``mu = -0.53``): a zig-zag of wavelength
   ``2 h`` keeps ``0.765`` of its amplitude per pair (``TAUBIN_PASSES = 16``: 1.4 %),
   a wavelength of ``h`` none, while a curve of radius ``R`` >> ``h`` keeps its place (the
   two steps nearly cancel: no shrinkage, unlike plain Laplacian smoothing),
3. simplified (Douglas-Peucker) to within ``SIMPLIFY * h`` of the smoothed curve.

Vertices on the membrane's edge (the frame) are put onto it exactly (``snap``) and stay
there, so an electrode that runs up to the frame touches it exactly (collinear ones are
dropped); a run whose smoothed ring would cross itself keeps its simplified unsmoothed
vertices. The snap matters: the mapped contour's vertices on the frame lie off it by
round-off (1e-14 mm), and one that lies inside leaves a sliver of gap between the
electrode and the frame, so that the contact of a contour with the frame at an acute angle
reads back as a wedge of electrode, a neck at every radius (Case I at 1 mm: 2e-4 mm).

A cleaned mask that still has a part or gap under the minimum feature, or an island or
hole under the minimum area (``narrow_pieces``: the mask check's test, which lives here
so that the drawing can make it), is repaired (``repair``), and one with a corner that
curves at less than half the minimum feature has its polylines there cleaned at that
radius (``round_corners``); one that passes both is left as it is.
"""

from __future__ import annotations

import logging
from functools import reduce

import numpy as np
import shapely

log = logging.getLogger(__name__)

TAUBIN_PASSES = 16
TAUBIN = (0.5, -0.53)
#: The simplification tolerance in grid spacings (mask configuration).
SIMPLIFY = 0.02
#: A piece an opening by ``r`` removes is a narrow feature when it reaches further than
#: ``REACH r`` (plus the drawing's ``TOUCH_MM``) from what the opening keeps
#: (``app.maskcheck``'s module docstring).
REACH = 1.0
#: The points of a piece's boundary the reach test tries first (``_reaching``).
SAMPLE = 4096
#: An island touches a terminal when it comes this close to it (mm): the mask's vertices
#: on the frame lie on it to round-off. Reading a mask puts the electrode's vertices this
#: close to the membrane's edge onto it (``app.maskcheck.snapped``); the curvature of
#: vertices this close is the frame's corner, not the drawing's (``round_corners`` and the
#: mask check leave them out).
TOUCH_MM = 1e-3
#: The cleanings of ``round_corners``, each at a coarser spacing.
ROUND_PASSES = 4
#: A change of ``open_close`` thinner than this fraction of the radius is the polygonal
#: disks' approximation of a curve, left out.
THIN = 0.02
#: The grid, a fraction of the radius, ``open_close``'s drawing with its changes is
#: snap-rounded to and ``repair`` compares the drawing with it on. Where a change's edge
#: runs along the drawing's, the floating overlay nodes the two copies a round-off apart
#: and draws, or not, by round-off, a needle out and back along them (1e-15 mm wide), a
#: sliver between them or a hole touching the outline along them, which the repair then
#: cleans a seam around or drops (a design of one rank or two: 1.3e-2 mm^2 of repair
#: apart); on the grid the two copies are one edge. The thinnest change ``open_close``
#: makes is 1e-7 mm wide at 1 mm.
SNAP = 1e-9


def _resample(run: np.ndarray, step: float, closed: bool) -> np.ndarray:
    """Points every ``step`` (about) along a polyline, its end points kept."""
    seg = np.linalg.norm(np.diff(run, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(3 if closed else 1, int(np.ceil(s[-1] / step)))
    t = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(t, s, run[:, 0]), np.interp(t, s, run[:, 1])])


def _taubin(points: np.ndarray, closed: bool) -> np.ndarray:
    """Taubin's lambda|mu smoothing; the end points of an open run fixed."""
    p = points.copy()
    for _ in range(TAUBIN_PASSES):
        for factor in TAUBIN:
            if closed:  # the closing point repeats the first: smooth the cycle without it
                q = p[:-1]
                lap = 0.5 * (np.roll(q, 1, axis=0) + np.roll(q, -1, axis=0)) - q
                q = q + factor * lap
                p = np.vstack([q, q[:1]])
            else:
                lap = 0.5 * (p[:-2] + p[2:]) - p[1:-1]
                p[1:-1] += factor * lap
    return p


def _simplify(points: np.ndarray, tol: float) -> np.ndarray:
    """Douglas-Peucker within ``tol``, end points kept."""
    line = shapely.simplify(shapely.LineString(points), tol, preserve_topology=False)
    return np.asarray(line.coords)


def on_edge(points: np.ndarray, edge, tol: float) -> np.ndarray:
    """Whether each point (k, 2) lies within ``tol`` of ``edge`` (a shapely geometry: the
    membrane's boundary)."""
    return shapely.distance(shapely.points(points), edge) <= tol


def snap(ring: np.ndarray, edge, tol: float) -> np.ndarray:
    """``ring`` (k, 2) with its vertices within ``tol`` of ``edge`` moved onto it (the
    nearest point of ``edge``; exact on an axis-parallel edge, as the frame's square).

    Each vertex goes onto its nearest ring of ``edge`` (the outline or a hole), located
    along that ring alone: the distance along the whole of an outline-and-holes edge puts
    a hole's first vertex at the outline's length, which is the outline's last vertex.
    """
    near = np.flatnonzero(on_edge(ring, edge, tol))
    if near.size == 0:
        return ring
    out = ring.copy()
    points = shapely.points(ring[near])
    parts = shapely.get_parts(edge)
    nearest = np.array([shapely.distance(points, part) for part in parts]).argmin(axis=0)
    for j, part in enumerate(parts):
        on = nearest == j
        where = shapely.line_locate_point(part, points[on])
        out[near[on]] = shapely.get_coordinates(shapely.line_interpolate_point(part, where))
    return out


def snap_simple(ring: np.ndarray, edge, tol: float) -> np.ndarray:
    """``snap`` of a closed ring, unless the snapped ring crosses itself: on a curved edge
    (a hole's many short chords) two vertices within round-off of it on either side of a
    chord's end can swap places when snapped, and the ring is kept as it was then."""
    snapped = snap(ring, edge, tol)
    return snapped if shapely.LinearRing(snapped).is_simple else ring


def _runs(ring: np.ndarray, pinned: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges ``[i, j]`` (j may pass the ring's end, wrapping) of the free runs: from
    a pinned vertex over free ones to the next pinned vertex."""
    n = len(ring) - 1
    fixed = np.flatnonzero(pinned[:n])
    # a segment from one pinned vertex to the next (along the frame, or a straight cut of
    # a corner) stays as it is
    nxt = np.r_[fixed[1:], fixed[0] + n]
    return [(int(a), int(b)) for a, b in zip(fixed, nxt, strict=True) if b - a > 1]


def _clean_run(run: np.ndarray, h: float, closed: bool) -> np.ndarray:
    """Steps 1-3 of the module docstring on one run (closed: a whole free ring)."""
    smooth = _taubin(_resample(run, 0.5 * h, closed), closed)
    return _simplify(smooth, SIMPLIFY * h)


def clean_ring(ring: np.ndarray, h: float, edge, only=None) -> np.ndarray:
    """A closed ring (k, 2) cleaned (module docstring); ``h`` the grid spacing and
    ``edge`` the membrane's boundary (shapely), in the ring's units and configuration;
    ``only`` (a shapely geometry): the vertices outside it are kept as they are too."""
    if len(ring) < 4:
        return ring
    tol = 1e-6 * h  # the contour's vertices on the edge lie on it to round-off
    ring = snap_simple(ring, edge, tol)

    def pin(points: np.ndarray) -> np.ndarray:
        pinned = on_edge(points, edge, tol)
        if only is not None:
            pinned |= ~shapely.intersects_xy(only, points[:, 0], points[:, 1])
        return pinned

    pinned = pin(ring)
    n = len(ring) - 1
    if not pinned[:n].any():
        out = _clean_run(ring, h, closed=True)
    else:
        start = int(np.flatnonzero(pinned[:n])[0])
        rolled = np.vstack([ring[start:n], ring[:start], ring[start : start + 1]])
        pinned = pin(rolled)
        pieces = [rolled[:1]]
        last = 0
        for a, b in _runs(rolled, pinned):
            pieces.append(rolled[last + 1 : a + 1])  # the frame's vertices up to the run
            pieces.append(_clean_run(rolled[a : b + 1], h, closed=False)[1:])
            last = b
        pieces.append(rolled[last + 1 :])
        out = np.vstack(pieces)
    if len(out) < 4 or not shapely.LinearRing(out).is_simple:
        return _simplify(ring, SIMPLIFY * h)
    # the contour's vertices along the frame's straight edges: only their ends are needed
    return _simplify(out, 1e-6 * h)


def clean_mask(mask, h: float, only=None):
    """A copy of a ``mask.Mask`` with its electrode's rings cleaned (``clean_ring``; ``h``
    the grid spacing in its configuration, mm), the membrane's edge pinned, and with
    ``only`` the vertices outside that geometry."""
    from dataclasses import replace

    edge = shapely.MultiLineString([shapely.LineString(r) for r in mask.membrane_mm])
    return replace(
        mask,
        outers=[clean_ring(r, h, edge, only) for r in mask.outers],
        holes=[clean_ring(r, h, edge, only) for r in mask.holes],
    )


def turning_curvature(ring: np.ndarray) -> np.ndarray:
    """The curvature (1/length) a closed ring (k, 2) draws at each vertex: ``1 / R`` of
    the largest arc tangent to both segments there within half the shorter one, ``R =
    (min(l1, l2) / 2) / tan(delta / 2)`` for the turning angle ``delta`` (on a finely
    resampled curve the turning angle over the segment length; a square corner between
    segments of 0.6 mm gets 0.3 mm, whatever their lengths)."""
    p = ring[:-1]
    a, b = p - np.roll(p, 1, axis=0), np.roll(p, -1, axis=0) - p
    turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1))
    shorter = np.minimum(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1))
    return 2 * np.tan(0.5 * np.abs(turn)) / shorter


def free_curvature(ring: np.ndarray, edge) -> np.ndarray:
    """``turning_curvature`` of a closed ring (k, 2) at each vertex, 0 at the vertices on
    the membrane's ``edge`` (where a contour meets the frame at an angle: no corner of the
    drawing). The mask check's measure and ``round_corners``' test."""
    kappa = turning_curvature(ring)
    kappa[on_edge(ring[:-1], edge, TOUCH_MM)] = 0.0
    return kappa


def outside_band(membrane: shapely.Polygon, r: float) -> shapely.Geometry:
    """A band around the membrane, wider than an opening by ``r`` reaches."""
    return membrane.buffer(2 * r + 1.0, join_style="mitre").difference(membrane)


def narrow_pieces(region, membrane: shapely.Polygon, r: float) -> list[float]:
    """Areas of the pieces of ``region`` that an opening by ``r`` removes beyond corner
    rounding (``app.maskcheck``'s module docstring; the outside of ``membrane`` counted
    in): empty when no feature of ``region`` is narrower than ``2 r``."""
    if region.is_empty or r <= 0:
        return []
    # made valid (GEOS's buffer can self-intersect: a pure-shear mask at 4 mm)
    opened = _opening(region.union(outside_band(membrane, r)), r)
    lost = region.difference(opened)
    # the polygonal disks (16 segments a quarter) leave slivers of the band in the frame's
    # corners, within 2 r (1 - cos(pi / 64)) of its edge: not a part the opening kept
    inner = membrane.buffer(-2 * r * (1 - np.cos(np.pi / 64)), join_style="mitre")
    kept = opened.intersection(inner)
    pieces = shapely.get_parts(lost)
    areas = shapely.area(pieces)
    tiny = 1e-12 * membrane.area  # round-off slivers
    pieces, areas = pieces[areas > tiny], areas[areas > tiny]
    if kept.area <= tiny:
        return areas.tolist()
    return areas[_reaching(shapely.boundary(pieces), kept, r)].tolist()


def _reaching(boundaries: np.ndarray, kept, r: float) -> np.ndarray:
    """Per boundary of ``boundaries``, whether one of its points lies farther than ``REACH
    r`` from ``kept``, on points ``r / 8`` apart; first on ``SAMPLE`` points along it (a long
    piece a small radius cuts off has millions at ``r / 8``: minutes of distances), which
    settle it when one of them reaches that far. The reach holds the drawing's own
    tolerance ``TOUCH_MM`` beside ``REACH r``: a vertex on a hole's edge 2.2e-4 mm from the
    edge polygon's vertex left a wedge the opening cut off at every radius up to 1e-3 mm
    (a width of 1.3e-4 mm beside a check that passed at 1 mm)."""
    reach, fine = REACH * r + TOUCH_MM, r / 8
    # kept as the prepared first argument of dwithin (a facet index): each point's query
    # is logarithmic in kept's vertices, not linear (13 s of a circle's mask check)
    shapely.prepare(kept)
    coarse = shapely.length(boundaries) / SAMPLE
    out = np.zeros(len(boundaries), dtype=bool)
    long = coarse > fine
    out[long] = _beyond(boundaries[long], coarse[long], kept, reach)
    out[~out] = _beyond(boundaries[~out], fine, kept, reach)
    return out


def _beyond(lines: np.ndarray, spacing, kept, reach: float) -> np.ndarray:
    """Per line of ``lines``, whether one of its points ``spacing`` apart (its vertices and
    those ``shapely.segmentize`` adds) lies farther than ``reach`` from ``kept``."""
    points, line = shapely.get_coordinates(shapely.segmentize(lines, spacing), return_index=True)
    far = ~shapely.dwithin(kept, shapely.points(points), reach)
    return np.bincount(line[far], minlength=len(lines)) > 0


def _opened(region, membrane: shapely.Polygon, r: float):
    """The opening of ``region`` by a round disk of radius ``r``, the outside of the
    membrane counted in (a part bounded by the frame keeps its contact), in the membrane."""
    grown = region.union(outside_band(membrane, r))
    return _opening(grown, r).intersection(membrane)


def _opening(grown, r: float):
    """``grown`` eroded and dilated by ``r``, within ``grown`` itself as an opening is:
    GEOS's negative buffer can drop a ring (a pure-shear mask's gaps lost the electrode, its
    hole, and the dilation covered it: the repair removed the whole electrode)."""
    return shapely.make_valid(grown.buffer(-r).buffer(r)).intersection(grown)


def polygons(region) -> list[shapely.Polygon]:
    """The polygons of a shapely geometry (a polygon, a collection of them or others)."""
    return [g for g in getattr(region, "geoms", [region]) if g.geom_type == "Polygon"]


def open_close(electrode, membrane: shapely.Polygon, r: float):
    """The electrode (a shapely region inside ``membrane``) without parts or gaps narrower
    than ``2 r``: opened, then closed (the opening of the gaps), by round disks of radius
    ``r``, the outside of the membrane counted as electrode, then as gap, as
    ``narrow_pieces`` counts it. A neck, a piece the opening removes between two parts it
    keeps, is first widened by ``r`` on each side: cut, it would leave a part the loop's
    design wires through it unwired."""
    first = _opened(electrode, membrane, r)
    kept = polygons(first)
    tol = 1e-6 * r
    necks = [
        q.buffer(r)
        for q in polygons(electrode.difference(first))
        if sum(q.distance(k) <= tol for k in kept) >= 2
    ]
    if necks:
        electrode = electrode.union(shapely.union_all(necks)).intersection(membrane)
    opened = _opened(electrode, membrane, r)
    fixed = membrane.difference(_opened(membrane.difference(opened), membrane, r))
    # the polygonal disks draw a curve of a radius above r up to r (1 - cos(pi / 64)) off
    # its place: a change thinner than THIN r is that, not a feature, and keeps the drawing
    # (and its contacts with the frame) where it was, unless it touches a feature's change
    # (left out there, it would leave a crack or a spike between the two)
    pieces = polygons(electrode.symmetric_difference(fixed))
    thick = [q.buffer(-THIN * r).is_empty is False for q in pieces]
    features = shapely.union_all([q for q, t in zip(pieces, thick, strict=True) if t])
    changed = [q for q, t in zip(pieces, thick, strict=True) if t or q.distance(features) <= tol]
    out = electrode
    if changed:  # the result rounded (SNAP), not the overlay: the shared edges of its two
        # inputs would be noded on the grid at vertices there or not by round-off
        out = shapely.set_precision(
            electrode.symmetric_difference(shapely.union_all(changed)), SNAP * r
        )
    # the seams' intersection points: vertices a round-off apart, a kink of no length
    try:
        return shapely.remove_repeated_points(out, THIN * r)
    except shapely.errors.GEOSException:  # a ring of them, a sliver, collapses (GEOS refuses)
        return _without_repeats(out, THIN * r)


def _ring_without_repeats(ring, tol: float) -> np.ndarray | None:
    """A ring's vertices without those within ``tol`` of the one kept before them; None
    if fewer than three are left (a sliver of round-off: GEOS refuses such a ring)."""
    pts = np.asarray(ring.coords)[:-1]
    keep = [0]
    for i in range(1, len(pts)):
        if np.hypot(*(pts[i] - pts[keep[-1]])) >= tol:
            keep.append(i)
    if len(keep) > 1 and np.hypot(*(pts[keep[-1]] - pts[0])) < tol:
        keep.pop()
    return None if len(keep) < 3 else np.vstack([pts[keep], pts[:1]])


def _without_repeats(region, tol: float):
    """``region``'s polygons with their vertices a round-off apart merged
    (``_ring_without_repeats``), the rings that collapse to a sliver dropped."""
    out = []
    for p in polygons(region):
        shell = _ring_without_repeats(p.exterior, tol)
        if shell is None:
            continue
        holes = [h for h in (_ring_without_repeats(q, tol) for q in p.interiors) if h is not None]
        out.append(shapely.make_valid(shapely.Polygon(shell, holes)))
    return shapely.union_all(out) if out else shapely.Polygon()


def rings_polygon(rings) -> shapely.MultiPolygon:
    """The region of closed rings (k, 2) by the even-odd rule (as SVG's fill draws it: an
    island in a hole is in)."""
    polys = [shapely.make_valid(shapely.Polygon(r)) for r in rings if len(r) >= 4]
    region = reduce(shapely.symmetric_difference, polys, shapely.Polygon())
    return shapely.MultiPolygon([p for p in polygons(region) if not p.is_empty])


def _narrows(region, membrane: shapely.Polygon, r: float) -> bool:
    """Whether ``region`` (in ``membrane``) or its gaps have a feature narrower than ``2 r``
    (``narrow_pieces``)."""
    gaps = membrane.difference(region)
    return bool(narrow_pieces(region, membrane, r) or narrow_pieces(gaps, membrane, r))


def _sharp_corners(mask, radius: float, edge) -> np.ndarray:
    """The vertices (k, 2) of ``mask``'s rings that curve at less than ``radius`` (mm;
    ``free_curvature``), off the membrane's ``edge``."""
    rings = [ring for ring in mask.rings if len(ring) >= 4]
    sharp = [ring[:-1][free_curvature(ring, edge) * radius > 1.0] for ring in rings]
    return np.vstack([np.zeros((0, 2)), *sharp])


def round_corners(mask, radius: float):
    """A ``mask.Mask`` whose polylines curve at ``radius`` (mm) at the least off the
    membrane's edge, as far as ``ROUND_PASSES`` cleanings take them, where its drawing has
    a sharper corner (``turning_curvature``, the mask check's measure): the polylines
    within two spacings of such corners cleaned (``clean_mask``) at a spacing of
    ``radius``, then 1.5, 2 and 2.5 times that, while corners are left and no part or gap
    becomes narrower than ``2 radius``; ``repaired_mm2`` records the area changed. Else
    the mask itself. The grid's cleaning leaves a wiring strip's corners (a path on the
    grid) at 0.30 mm on the pure-shear strip: 30-35 degrees of turn per 0.2 mm segment."""
    from dataclasses import replace

    if radius <= 0:
        return mask
    outline, *frame_holes = mask.membrane_mm
    membrane = shapely.Polygon(outline, frame_holes)
    out = mask
    for k in range(ROUND_PASSES):
        corners = _sharp_corners(out, radius, membrane.boundary)
        if not len(corners):
            break
        h = radius * (1.0 + 0.5 * k)
        smooth = clean_mask(out, h, only=shapely.multipoints(corners).buffer(2 * h))
        if _narrows(rings_polygon(smooth.rings), membrane, radius):
            break
        out = smooth
    if out is mask:
        return mask
    changed = float(rings_polygon(mask.rings).symmetric_difference(rings_polygon(out.rings)).area)
    changed += mask.repaired_mm2 or 0.0
    log.info(
        "%s: corners rounded to %g mm, %.3g mm^2 changed",
        mask.what,
        radius,
        changed,
    )
    return replace(out, repaired_mm2=changed)


def repair(mask, min_feature_mm: float, min_area_mm2: float):
    """A ``mask.Mask`` with no part or gap narrower than ``min_feature_mm`` and no island or hole
    below ``min_area_mm2`` (its configuration's mm), where its drawing has one; else the
    mask with its corners sharper than half the feature rounded (``round_corners``), or
    the mask itself.

    The loop holds the limits on its grid, but below a grid spacing (1 mm prestretched is
    a third of a millimetre in the reference configuration of a prestretch of 3) the
    contour's interpolation and the smoothing can draw a neck or a strip the grid does
    not hold. Such a mask (``narrow_pieces``, the test ``app.maskcheck`` makes,
    or an area below the limit) is opened and closed by the radius
    (``open_close``: a neck the loop's grid connects is widened, not cut), and
    its islands and holes below ``min_area_mm2`` dropped; the result is cleaned
    (``clean_mask``) at the radius as the drawing is at the grid spacing, for the seams
    where a repaired piece meets the drawing, unless the cleaning narrows a part again.
    ``repaired_mm2`` records the area changed.
    """
    from dataclasses import replace

    from shapely.geometry.polygon import orient

    r = 0.5 * min_feature_mm
    outline, *frame_holes = mask.membrane_mm
    membrane = shapely.Polygon(outline, frame_holes)
    electrode = rings_polygon(mask.rings)

    def small(region) -> bool:
        areas = [p.area for p in polygons(region)]
        areas += [shapely.Polygon(h).area for p in polygons(region) for h in p.interiors]
        return min(areas, default=np.inf) < min_area_mm2

    if not _narrows(electrode, membrane, r) and not small(electrode):
        return round_corners(mask, r)
    fixed = open_close(electrode, membrane, r) if r > 0 else electrode
    # on open_close's grid (SNAP) the edges kept are the drawing's own: no slivers between
    # the two (a floating overlay of them fails on a circle's design: non-noded intersection)
    grid = SNAP * r if r > 0 else None
    kept = [  # the islands, and their holes, of at least the area
        orient(
            shapely.Polygon(
                p.exterior, [h for h in p.interiors if shapely.Polygon(h).area >= min_area_mm2]
            )
        )
        for p in polygons(fixed)
        if p.area >= min_area_mm2
    ]
    lost = shapely.symmetric_difference(electrode, shapely.MultiPolygon(kept), grid_size=grid)
    changed = float(lost.area)
    # a piece at the check's limit (REACH) is found or not by round-off (one rank or two:
    # 4e-16 mm^2 of area): one the repair leaves as it is keeps the drawing as it is
    if changed <= 1e-12 * membrane.area:
        return round_corners(mask, r)
    edge = shapely.MultiLineString([shapely.LineString(ring) for ring in mask.membrane_mm])
    # the grid moved a vertex on the frame off it by up to 0.71 of its spacing
    on_frame = lambda ring: snap_simple(np.asarray(ring.coords), edge, SNAP * r)  # noqa: E731
    out = replace(
        mask,
        outers=[on_frame(p.exterior) for p in kept],
        holes=[on_frame(q) for p in kept for q in p.interiors],
    )
    if r > 0:
        # the seams where a repaired piece meets the drawing are kinks over a hundredth of a
        # millimetre (a curvature radius of 0.04 mm on generated3): the polylines near the
        # changes cleaned at the repair's own scale, as the drawing was at the grid's,
        # unless that narrows a part again
        seams = lost.buffer(2 * r)
        smooth = clean_mask(out, r, only=seams)
        if not _narrows(rings_polygon(smooth.rings), membrane, r):
            out = smooth
    drawn = rings_polygon(out.rings)
    changed = float(shapely.symmetric_difference(electrode, drawn, grid_size=grid).area)
    out = replace(out, repaired_mm2=changed)
    log.info(
        "%s: repaired, %.3g mm^2 changed (limits %g mm, %g mm^2)",
        mask.what,
        out.repaired_mm2,
        min_feature_mm,
        min_area_mm2,
    )
    return out
