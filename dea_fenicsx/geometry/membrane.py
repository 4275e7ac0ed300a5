"""The membrane description: outline, holes, clamped and free boundary parts, prestretch.

Everything is in the reference configuration, SI (metres), origin at the membrane's centre
for the built-in shapes. Circles stay exact circles (their area, the point test and the
distance are closed forms); shapely serves the polygons and checks the validity of every
outline. The description is the only place that knows where the membrane is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

#: The sides of a rectangle, in the order of its counter-clockwise outline from (-w/2, -h/2).
SIDES = ("bottom", "right", "top", "left")
SHAPES = ("square", "rectangle", "circle", "polygon")
# segments of a circle's polygon in shapely's validity checks (not in its area or point test)
_QUAD_SEGS = 64


class GeometryError(ValueError):
    """A membrane description that is not a valid region.

    ``part`` says what is wrong: ``"shape"``, ``"outline"``, ``"holes"``, ``"clamped"``,
    ``"prestretch"`` or ``"dxf"`` (the configuration names its key from it).
    """

    def __init__(self, message: str, part: str = "outline"):
        super().__init__(message)
        self.part = part


@dataclass(frozen=True)
class Ring:
    """A closed boundary curve: a circle (``center``, ``radius``) or a polygon (``points``)."""

    points: tuple[tuple[float, float], ...] = ()
    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0

    @property
    def is_circle(self) -> bool:
        """Whether the ring is an exact circle."""
        return not self.points

    @property
    def area(self) -> float:
        """Enclosed area (m^2), exact for circles."""
        if self.is_circle:
            return math.pi * self.radius**2
        return float(self.polygon.area)

    @property
    def polygon(self) -> shapely.Polygon:
        """The shapely polygon (for circles, 256 segments: validity checks only)."""
        if self.is_circle:
            return shapely.Point(self.center).buffer(self.radius, quad_segs=_QUAD_SEGS)
        return shapely.Polygon(self.points)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (k, 2) lies strictly inside (bool (k,))."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if self.is_circle:
            return np.hypot(p[:, 0] - self.center[0], p[:, 1] - self.center[1]) < self.radius
        return shapely.contains_xy(self.polygon, p[:, 0], p[:, 1])

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of each point (k, 2) to the ring's curve (m)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if self.is_circle:
            r = np.hypot(p[:, 0] - self.center[0], p[:, 1] - self.center[1])
            return np.abs(r - self.radius)
        return shapely.distance(self.polygon.exterior, shapely.points(p))


@dataclass(frozen=True)
class BoundaryPart:
    """A named part of the boundary: one side or edge of the outline, a circle or a hole.

    ``ring`` is -1 for the outline, ``k`` for hole ``k``; ``edge`` the index of the
    outline's segment (from vertex ``edge`` to ``edge + 1``), -1 for a whole ring.
    """

    name: str
    ring: int
    edge: int
    clamped: bool

    @property
    def is_hole(self) -> bool:
        """Whether the part bounds a hole."""
        return self.ring >= 0


@dataclass(frozen=True)
class Membrane:
    """A membrane: outline, holes, which boundary parts are clamped, and the prestretch.

    Build one with :func:`square`, :func:`rectangle`, :func:`circle` or :func:`polygon`
    (they validate); ``clamped`` holds the names of the clamped parts (see ``parts``).
    """

    shape: str
    outline: Ring
    holes: tuple[Ring, ...] = ()
    clamped: tuple[str, ...] = ()
    prestretch: tuple[float, float] = (1.0, 1.0)

    # -- boundary parts --------------------------------------------------------------
    def outer_names(self) -> tuple[str, ...]:
        """Names of the outline's parts: the sides, ``edge<i>`` or ``outer`` (a circle)."""
        if self.outline.is_circle:
            return ("outer",)
        if self.shape in ("square", "rectangle"):
            return SIDES
        return tuple(f"edge{i}" for i in range(len(self.outline.points)))

    @property
    def parts(self) -> tuple[BoundaryPart, ...]:
        """Every boundary part, the outline's first, then one per hole (``hole<k>``)."""
        circle = self.outline.is_circle
        out = [
            BoundaryPart(name, -1, -1 if circle else i, name in self.clamped)
            for i, name in enumerate(self.outer_names())
        ]
        out += [
            BoundaryPart(f"hole{k}", k, -1, f"hole{k}" in self.clamped)
            for k in range(len(self.holes))
        ]
        return tuple(out)

    def segment(self, part: BoundaryPart) -> np.ndarray:
        """End points (2, 2) of an outline part that is a segment."""
        if part.edge < 0:
            raise ValueError(f"boundary part {part.name!r} is a whole ring, not a segment")
        pts = self.outline.points
        return np.array([pts[part.edge], pts[(part.edge + 1) % len(pts)]])

    # -- queries ---------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Bounding box ``(xmin, ymin, xmax, ymax)`` of the outline (m)."""
        o = self.outline
        if o.is_circle:
            (cx, cy), r = o.center, o.radius
            return (cx - r, cy - r, cx + r, cy + r)
        p = np.asarray(o.points)
        return (*p.min(axis=0).tolist(), *p.max(axis=0).tolist())

    @property
    def area(self) -> float:
        """Membrane area (m^2): outline minus holes, exact for circles."""
        return self.outline.area - sum(h.area for h in self.holes)

    def contains(self, points) -> np.ndarray:
        """Whether each point (k, 2) lies strictly inside the membrane (not in a hole)."""
        inside = self.outline.contains(points)
        for h in self.holes:
            inside &= ~h.contains(points)
        return inside

    def distance_to_boundary(self, points) -> np.ndarray:
        """Distance (m) of each point (k, 2) to the nearest boundary curve, holes included."""
        d = self.outline.distance(points)
        for h in self.holes:
            d = np.minimum(d, h.distance(points))
        return d

    @property
    def framed_half(self) -> float:
        """Half side (m) of the square about the origin that holds the bounding box under
        the frame's map (the pictures' extent in the prestretched configuration)."""
        x0, y0, x1, y1 = self.bounds
        lx, ly = self.prestretch
        return max(lx * max(abs(x0), abs(x1)), ly * max(abs(y0), abs(y1)))

    def frame_map(self, points) -> np.ndarray:
        """The frame's placement ``x = diag(lambda_x, lambda_y) X`` of reference points."""
        return np.asarray(points, dtype=float).reshape(-1, 2) * np.asarray(self.prestretch)


# -- constructors and validation ---------------------------------------------------------
def ring_of_points(points, what: str, part: str = "outline") -> Ring:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or not np.all(np.isfinite(p)):
        raise GeometryError(f"{what} must be a list of [x, y] points (finite numbers)", part)
    tol = 1e-9 * np.ptp(p) if p.size else 0.0
    if len(p) > 1 and np.abs(p[0] - p[-1]).max() <= tol:
        p = p[:-1]  # a closed list: the repeated first point is not an edge
    # a doubled vertex would be an edge of no length (gmsh cannot draw it); not dropped,
    # since the edges' indices (``clamped``) count the points as written
    same = np.flatnonzero(np.abs(np.diff(p, axis=0)).max(axis=1) <= tol) if len(p) > 1 else []
    if len(same):
        k = int(same[0])
        raise GeometryError(
            f"{what} must not repeat a point: points {k} and {k + 1} are the same (an edge "
            "of no length); remove one",
            part,
        )
    if len(p) < 3:
        raise GeometryError(f"{what} must have at least 3 distinct points, got {len(p)}", part)
    ring = Ring(points=tuple((float(x), float(y)) for x, y in p))
    poly = ring.polygon
    if not poly.is_valid:
        raise GeometryError(f"{what} must be a simple polygon; it intersects itself", part)
    if poly.area <= 0.0:
        raise GeometryError(f"{what} must enclose an area", part)
    return ring


def _check_holes(outline: Ring, holes: tuple[Ring, ...]) -> None:
    outer = outline.polygon
    for k, h in enumerate(holes):
        hp = h.polygon
        if not hp.intersects(outer):
            raise GeometryError(f"hole {k} must lie inside the outline; it lies outside", "holes")
        if not hp.within(outer) or hp.intersects(outer.exterior):
            raise GeometryError(
                f"hole {k} must lie inside the outline; it crosses or touches it", "holes"
            )
        for j in range(k):
            if hp.intersects(holes[j].polygon):
                raise GeometryError(f"hole {k} must not overlap or touch hole {j}", "holes")


def _check_prestretch(prestretch) -> tuple[float, float]:
    lx, ly = (prestretch, prestretch) if np.ndim(prestretch) == 0 else prestretch
    for lam in (lx, ly):
        if not (math.isfinite(lam) and 1.0 <= lam <= 10.0):
            raise GeometryError(f"the prestretch {lam!r} must lie in [1, 10]", "prestretch")
    return float(lx), float(ly)


def make(
    shape: str,
    outline: Ring,
    holes=(),
    clamped=("outer",),
    prestretch=1.0,
) -> Membrane:
    """A validated membrane (``clamped``: selectors, see :func:`select`)."""
    if shape not in SHAPES:
        raise GeometryError(f"shape {shape!r} must be one of {list(SHAPES)}", "shape")
    holes = tuple(holes)
    _check_holes(outline, holes)
    draft = Membrane(shape, outline, holes, (), _check_prestretch(prestretch))
    names = select(draft, clamped)
    if not names:
        raise GeometryError(
            "at least one boundary part must be clamped (else the membrane moves rigidly)",
            "clamped",
        )
    return Membrane(shape, outline, holes, names, draft.prestretch)


def select(membrane: Membrane, selectors) -> tuple[str, ...]:
    """Names of the boundary parts that ``selectors`` pick, in the order of ``parts``.

    A selector is a part's name (``"top"``, ``"edge2"``, ``"hole0"``), ``"outer"`` (every
    part of the outline) or ``"holes"`` (every hole), an outline edge index (polygons), or
    a box ``{"box": (xmin, ymin, xmax, ymax)}`` (m) picking the parts inside it.
    """
    parts = membrane.parts
    names = [p.name for p in parts]
    picked: set[str] = set()
    for sel in selectors:
        if isinstance(sel, dict):
            found = _in_box(membrane, sel.get("box"))
            if not found:
                raise GeometryError(
                    f"the box {sel.get('box')} must hold a whole boundary part; it holds none",
                    "clamped",
                )
            picked |= found
        elif isinstance(sel, int) and not isinstance(sel, bool):
            if membrane.shape != "polygon" or not 0 <= sel < len(membrane.outline.points):
                count = len(membrane.outline.points) if membrane.shape == "polygon" else 0
                raise GeometryError(
                    f"edge index {sel} must lie in [0, {count - 1}] (polygon outlines only)"
                    if count
                    else f"edge index {sel} is only allowed with a polygon outline; use {names}",
                    "clamped",
                )
            picked.add(f"edge{sel}")
        elif sel == "outer":
            picked |= {p.name for p in parts if not p.is_hole}
        elif sel == "holes":
            picked |= {p.name for p in parts if p.is_hole}
        elif isinstance(sel, str) and sel in names:
            picked.add(sel)
        else:
            allowed = ", ".join(["outer", "holes", *names])
            raise GeometryError(f"{sel!r} names no boundary part; allowed: {allowed}", "clamped")
    return tuple(n for n in names if n in picked)


def _in_box(membrane: Membrane, box) -> set[str]:
    ok = np.ndim(box) == 1 and len(box) == 4 and all(math.isfinite(float(b)) for b in box)
    if not ok or box[0] >= box[2] or box[1] >= box[3]:
        raise GeometryError(
            f"a box {box!r} must be [xmin, ymin, xmax, ymax] with min < max", "clamped"
        )
    region = shapely.box(*box)
    found = set()
    for part in membrane.parts:
        if part.edge >= 0:
            curve = shapely.LineString(membrane.segment(part))
        else:
            ring = membrane.holes[part.ring] if part.is_hole else membrane.outline
            curve = ring.polygon.exterior
        if region.covers(curve):
            found.add(part.name)
    return found


def rectangle(width: float, height: float, **kw) -> Membrane:
    """A rectangle ``[-w/2, w/2] x [-h/2, h/2]`` (sides ``bottom right top left``)."""
    for name, v in (("width", width), ("height", height)):
        if not (math.isfinite(v) and v > 0):
            raise GeometryError(f"the {name} {v!r} must be positive")
    a, b = width / 2, height / 2
    ring = Ring(points=((-a, -b), (a, -b), (a, b), (-a, b)))
    return make(kw.pop("shape", "rectangle"), ring, **kw)


def square(side: float, **kw) -> Membrane:
    """The square ``[-L/2, L/2]^2``: today's membrane."""
    return rectangle(side, side, shape="square", **kw)


def circle(radius: float, center=(0.0, 0.0), **kw) -> Membrane:
    """A disk of ``radius`` about ``center`` (one boundary part, ``outer``)."""
    if not (math.isfinite(radius) and radius > 0):
        raise GeometryError(f"the radius {radius!r} must be positive")
    c = (float(center[0]), float(center[1]))
    return make("circle", Ring(center=c, radius=float(radius)), **kw)


def polygon(points, **kw) -> Membrane:
    """A simple polygon (edges ``edge<i>`` from vertex i to i + 1, in the given order)."""
    return make("polygon", ring_of_points(points, "the outline"), **kw)


def hole_ring(hole: dict) -> Ring:
    """A hole from ``{"center": (x, y), "radius": r}`` or ``{"points": [[x, y], ...]}``."""
    if "points" in hole:
        return ring_of_points(hole["points"], "a hole's outline", "holes")
    r = float(hole["radius"])
    if not (math.isfinite(r) and r > 0):
        raise GeometryError(f"a hole's radius {r!r} must be positive", "holes")
    cx, cy = hole["center"]
    return Ring(center=(float(cx), float(cy)), radius=r)


def from_dict(data: dict) -> Membrane:
    """The membrane of ``dataclasses.asdict(membrane)`` read back from JSON (validated)."""

    def ring(r: dict) -> Ring:
        points = tuple((float(x), float(y)) for x, y in r.get("points", ()))
        return Ring(points, tuple(map(float, r["center"])), float(r["radius"]))

    return make(
        data["shape"],
        ring(data["outline"]),
        tuple(ring(h) for h in data["holes"]),
        clamped=list(data["clamped"]),
        prestretch=list(data["prestretch"]),
    )


def _curve(membrane: Membrane, part: BoundaryPart):
    """A boundary part as a shapely curve (a segment, a circle's or a hole's ring)."""
    if part.edge >= 0:
        return shapely.LineString(membrane.segment(part))
    ring = membrane.holes[part.ring] if part.is_hole else membrane.outline
    return ring.polygon.exterior


def terminal_curves(membrane: Membrane, terminals=()):
    """The parts of the clamped boundary an electrode may be wired at (a shapely geometry).

    ``terminals``: tables ``{"side": selector}`` (a name or index of :func:`select`: the
    part must be clamped) or ``{"box": (xmin, ymin, xmax, ymax)}`` (m: the clamped
    boundary inside the box); none: the whole clamped boundary (the frame).

    Raises:
        GeometryError: (part ``"terminals"``) for a free side, or a box that holds no
            clamped boundary.
    """
    parts = {p.name: p for p in membrane.parts}
    clamped = [_curve(membrane, p) for p in membrane.parts if p.clamped]
    frame = shapely.union_all(clamped)
    if not terminals:
        return frame
    pieces = []
    for t in terminals:
        if "box" in t:
            box = t["box"]
            if not (box[0] < box[2] and box[1] < box[3]):
                raise GeometryError(f"a box {list(box)} must have min < max", "terminals")
            piece = frame.intersection(shapely.box(*box))
            if piece.length == 0.0:
                raise GeometryError(
                    f"the box {list(box)} must hold a part of the clamped boundary (a "
                    "contact on the frame); it lies off it",
                    "terminals",
                )
            pieces.append(piece)
            continue
        try:
            names = select(membrane, [t["side"]])
        except GeometryError as err:
            raise GeometryError(str(err), "terminals") from None
        free = [n for n in names if not parts[n].clamped]
        if free:
            raise GeometryError(
                f"{t['side']!r} is not clamped ({', '.join(free)} free): the electrode is "
                f"wired at the frame; clamped: {', '.join(membrane.clamped)}",
                "terminals",
            )
        pieces += [_curve(membrane, parts[n]) for n in names]
    return shapely.union_all(pieces)
