"""Membrane outlines in DXF (millimetres) on a named layer (default ``FRAME``): the dialect
of the mask writer (``dea_fenicsx.app.mask``: R2010, closed LWPOLYLINEs), and what a CAD
program draws.

On the layer, the closed curve of largest area is the outline; the others are holes. A
drawing's units are its ``$INSUNITS`` (``mm_per_unit``: unitless read as mm). A
closed curve is a closed LWPOLYLINE or POLYLINE (its arcs, the bulges, cut into chords
within ``FLATTEN_MM``), a CIRCLE (a hole: a circle, as ``center_mm`` and ``radius_mm``
give one), a closed ELLIPSE or SPLINE (chords); LINEs, ARCs and open polylines whose ends
meet within ``JOIN_MM`` are joined into closed curves, and a piece that closes none is
refused, naming it (a hole left out unseen would be a membrane the lab did not build).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import shapely

from dea_fenicsx.geometry.membrane import (
    GeometryError,
    Membrane,
    Ring,
    hole_ring,
    make,
    ring_of_points,
)

#: Layer of the membrane's outline and holes, as the mask writer names the frame.
LAYER = "FRAME"
#: The largest distance (mm) of the chords of an arc, ellipse or spline from the curve: a
#: laser cutter's resolution (a 5 mm radius in chords of 0.2 mm; each chord's ends are
#: mesh nodes, so a finer cut refines the mesh along the curve for no shape a lab can cut)
FLATTEN_MM = 1e-2
#: Ends of lines, arcs and open polylines this close (mm) are one point of a closed curve.
JOIN_MM = 1e-6
#: ``$INSUNITS`` codes read as millimetres as they are: unitless and millimetres.
MM_UNITS = (0, 4)
#: ``$INSUNITS`` of metres: ezdxf's default for a new drawing, so a drawing in millimetres
#: often says metres; it is read in metres only where its curves span less than this
#: many units (a membrane under a metre; in millimetres it would be under 1 mm).
METRES, METRE_SPAN = 6, 1.0
#: The curves read; the others (text, dimensions, hatches) are not the membrane's.
CURVES = ("LWPOLYLINE", "POLYLINE", "LINE", "ARC", "CIRCLE", "ELLIPSE", "SPLINE")
# segments of a circle written as a polyline
_CIRCLE_SEGMENTS = 256


def _ring_mm(ring: Ring) -> list[tuple[float, float]]:
    if ring.is_circle:
        t = 2 * np.pi * np.arange(_CIRCLE_SEGMENTS) / _CIRCLE_SEGMENTS
        pts = np.c_[
            ring.center[0] + ring.radius * np.cos(t), ring.center[1] + ring.radius * np.sin(t)
        ]
    else:
        pts = np.asarray(ring.points)
    return [(float(x), float(y)) for x, y in pts * 1e3]


def write_outline(membrane: Membrane, path: Path, layer: str = LAYER) -> Path:
    """Write the outline and holes as closed polylines (mm) on ``layer``."""
    import ezdxf

    doc = ezdxf.new("R2010", setup=False)
    doc.units = ezdxf.units.MM
    doc.header["$MEASUREMENT"] = 1
    doc.layers.add(layer, color=8)
    msp = doc.modelspace()
    for ring in (membrane.outline, *membrane.holes):
        msp.add_lwpolyline(_ring_mm(ring), close=True, dxfattribs={"layer": layer})
    path = Path(path)
    doc.saveas(path)
    return path


def _points(e, flatten: float) -> np.ndarray:
    """The curve of a DXF entity as points (k, 2) in its drawing's units, its arcs cut into
    chords within ``flatten`` of them; a polyline without arcs its vertices exactly."""
    from ezdxf import path as dxfpath

    if e.dxftype() == "LWPOLYLINE" and not e.has_arc:
        pts = np.array([(p[0], p[1]) for p in e.get_points("xy")], dtype=float)
        return np.vstack([pts, pts[:1]]) if e.closed else pts
    try:
        path = dxfpath.make_path(e)
    except TypeError as err:  # a polyface or polygon mesh: no curve
        raise GeometryError(f"a {e.dxftype()} of the DXF file is no curve: {err}", "dxf") from None
    # a segment's end is the next one's start: flattened, each such point comes twice
    return _distinct(np.array([(v.x, v.y) for v in path.flattening(flatten)]))


def _distinct(pts: np.ndarray) -> np.ndarray:
    """``pts`` without a point within ``JOIN_MM`` of the one before it."""
    step = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    return pts[np.r_[True, step > JOIN_MM]]


def _closed(pts: np.ndarray) -> bool:
    return len(pts) > 3 and np.hypot(*(pts[0] - pts[-1])) <= JOIN_MM


def _shared_ends(pieces: list[tuple[str, np.ndarray]]) -> list[np.ndarray]:
    """The pieces' points with ends within ``JOIN_MM`` of an earlier end put on it: two ends
    4e-16 apart (-30.000000000000004 and -30 of a drawing scaled) were noded into a segment
    of that length, a third branch at the joint, and the curve was not merged (open)."""
    out = [np.array(p, dtype=float) for _, p in pieces]
    ends = [(k, i) for k in range(len(out)) for i in (0, -1)]
    for n, (k, i) in enumerate(ends):
        for m, j in ends[:n]:
            if np.hypot(*(out[k][i] - out[m][j])) <= JOIN_MM:
                out[k][i] = out[m][j]
                break
    return out


def _joined(pieces: list[tuple[str, np.ndarray]], path: Path, layer: str) -> list[np.ndarray]:
    """The closed curves (mm, first point repeated) the open ``pieces`` (type, points) make
    end to end; a piece in none is refused, naming its type and ends."""
    lines = shapely.union_all([shapely.LineString(p) for p in _shared_ends(pieces)])
    joined = shapely.line_merge(shapely.snap(lines, lines, JOIN_MM))
    rings, loose = [], []
    for line in shapely.get_parts(joined):
        pts = _distinct(np.asarray(line.coords))
        if np.hypot(*(pts[0] - pts[-1])) <= JOIN_MM:  # the join put the first point last
            pts[-1] = pts[0]
        (rings if _closed(pts) else loose).append(pts)
    if loose:
        ends = ", ".join(f"({x:.6g}, {y:.6g}) mm" for x, y in (loose[0][0], loose[0][-1]))
        kinds = ", ".join(sorted({kind for kind, _ in pieces}))
        raise GeometryError(
            f"the DXF file '{path}' has an open curve on layer '{layer}' (of its {kinds} "
            f"pieces) from {ends}: close it (each outline and hole one closed curve) or move "
            "it to another layer",
            "dxf",
        )
    return rings


def mm_per_unit(doc, span: float) -> float:
    """Millimetres per drawing unit of a DXF: its ``$INSUNITS`` (inches 25.4, feet, cm,
    ...); unitless and millimetres 1, and metres 1 too where the curves span at least
    ``METRE_SPAN`` units (``span``: a drawing in mm that kept ezdxf's default)."""
    import ezdxf

    code = doc.units
    if code in MM_UNITS or (code == METRES and span >= METRE_SPAN):
        return 1.0
    try:
        factor = ezdxf.units.conversion_factor(code, ezdxf.units.MM)
    except (KeyError, IndexError, ValueError):  # a code ezdxf does not know: as written
        return 1.0
    return float(f"{factor:.9g}")  # ezdxf's inch is 25.400000000101603 mm


def _span(entities) -> float:
    """The largest extent along x or y of ``entities`` (drawing units; 0: none)."""
    from ezdxf import bbox

    box = bbox.extents(entities, fast=True)
    return float(max(box.size.x, box.size.y)) if box.has_data else 0.0


def read_rings(path: Path, layer: str = LAYER) -> list[np.ndarray | Ring]:
    """The closed curves on ``layer``, largest area first: points (k, 2) in metres, or a
    CIRCLE's ``Ring`` (centre and radius, m).

    Raises:
        GeometryError: the file cannot be read as DXF, has no closed curve on the layer, or
            has an open one there.
    """
    import ezdxf

    try:
        doc = ezdxf.readfile(str(path))
    except (OSError, ezdxf.DXFError) as err:
        raise GeometryError(f"the DXF file '{path}' must be readable DXF: {err}", "dxf") from None
    curves = list(doc.modelspace().query(" ".join(CURVES)))
    on = [e for e in curves if e.dxf.layer == layer]
    # the drawing's units: the arcs cut within FLATTEN_MM in millimetres, not in its units
    factor = mm_per_unit(doc, _span(on))
    if factor != 1.0:
        logging.getLogger(__name__).info(
            "%s: drawn in %s ($INSUNITS %d): %g mm a unit",
            path,
            ezdxf.units.unit_name(doc.units),
            doc.units,
            factor,
        )
    m = 1e-3 * factor
    rings: list[np.ndarray | Ring] = []
    pieces = []
    for e in on:
        if e.dxftype() == "CIRCLE":
            c, r = e.dxf.center, e.dxf.radius
            rings.append(Ring(center=(c[0] * m, c[1] * m), radius=r * m))
            continue
        pts = _points(e, FLATTEN_MM / factor)
        if _closed(pts):
            rings.append(pts[:-1] * m)
        elif len(pts) > 1:
            pieces.append((e.dxftype(), pts))
    rings += [ring[:-1] * m for ring in _joined(pieces, path, layer)] if pieces else []
    if not rings:
        seen = ", ".join(sorted({e.dxf.layer for e in curves})) or "none"
        raise GeometryError(
            f"the DXF file '{path}' has no closed polyline on layer '{layer}' "
            f"(layers with curves: {seen}); the outline must be one (membrane.dxf_layer "
            "names the layer)",
            "dxf",
        )

    def area(ring) -> float:
        if isinstance(ring, Ring):
            return ring.area
        return shapely.Polygon(ring).area if len(ring) > 2 else 0.0

    return sorted(rings, key=lambda r: -area(r))


def read_outline(path: Path, layer: str = LAYER, holes=(), **kw) -> Membrane:
    """A polygon membrane from a DXF: its holes and ``holes`` (``kw``: ``clamped``,
    ``prestretch`` of ``make``)."""
    outer, *inner = read_rings(path, layer)
    if isinstance(outer, Ring):  # a polygon's outline: the circle's polygon, as written
        outer = np.asarray(_ring_mm(outer)) * 1e-3
    outline = ring_of_points(outer, f"the outline on DXF layer '{layer}'", "dxf")
    rings = [h if isinstance(h, Ring) else hole_ring({"points": h}) for h in inner]
    rings += list(holes)
    return make("polygon", outline, rings, **kw)
