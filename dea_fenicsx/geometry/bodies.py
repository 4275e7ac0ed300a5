"""Bodies glued to the membrane: a region of the reference membrane (circle or polygon)
with its own, stiffer material, never electroded, and the loads it carries (a linear
spring and a dead force on its mean displacement). SI units (metres, pascals, newtons).

A body is described in the reference configuration, like the membrane: a glued plate
(1000 x the membrane's shear modulus by default) barely stretches with the prestretch, so
its reference outline is also its size on the prestretched membrane to ~0.1 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from dea_fenicsx.geometry.membrane import GeometryError, Membrane, Ring


@dataclass(frozen=True)
class Body:
    """One glued body.

    ``shear_modulus`` (Pa) scales the membrane's material: the body's constants are the
    membrane's times ``shear_modulus / mu`` (bulk modulus the same way). ``spring`` (N/m,
    0: none) pulls the body's mean displacement back to where it was on the prestretched
    membrane, along the unit ``direction`` or isotropically (``direction`` None);
    ``force`` (N) is a dead force on the body's mean displacement.
    """

    name: str
    ring: Ring
    shear_modulus: float
    spring: float = 0.0
    direction: tuple[float, float] | None = None
    force: tuple[float, float] = (0.0, 0.0)

    @property
    def area(self) -> float:
        """Reference area (m^2), exact for circles."""
        return self.ring.area

    @property
    def centroid(self) -> tuple[float, float]:
        """Reference centroid (m): the point a body target is drawn at."""
        if self.ring.is_circle:
            return self.ring.center
        c = self.ring.polygon.centroid
        return (float(c.x), float(c.y))


def membrane_region(membrane: Membrane) -> shapely.Polygon:
    """The membrane's region (outline minus holes) as a shapely polygon."""
    region = membrane.outline.polygon
    for hole in membrane.holes:
        region = region.difference(hole.polygon)
    return region


def check_bodies(membrane: Membrane, bodies: tuple[Body, ...]) -> None:
    """Every body strictly inside the membrane (off its boundary and holes), apart from
    the others, with a positive modulus and a non-negative spring.

    Raises:
        GeometryError: with ``part`` ``"bodies[i]"`` naming the first body at fault.
    """
    region = membrane_region(membrane)
    boundary = region.boundary
    names: set[str] = set()
    for i, b in enumerate(bodies):
        part = f"bodies[{i}]"
        poly = b.ring.polygon
        if b.name in names:
            raise GeometryError(f"body name {b.name!r} is used twice", f"{part}.name")
        names.add(b.name)
        if not region.contains(poly) or poly.distance(boundary) <= 0.0:
            where = "over a hole" if membrane.outline.polygon.contains(poly) else "outside"
            raise GeometryError(
                f"body {b.name!r} must lie strictly inside the membrane, off its boundary "
                f"and its holes; it lies {where} or touches the boundary",
                part,
            )
        for j, other in enumerate(bodies[:i]):
            if poly.intersects(other.ring.polygon):
                raise GeometryError(
                    f"body {b.name!r} overlaps body {other.name!r} (bodies[{j}])", part
                )
        if not (math.isfinite(b.shear_modulus) and b.shear_modulus > 0.0):
            raise GeometryError(f"body {b.name!r}: the shear modulus must be > 0", part)
        if not (math.isfinite(b.spring) and b.spring >= 0.0):
            raise GeometryError(f"body {b.name!r}: the spring must be >= 0", part)


def body_at(bodies: tuple[Body, ...], points) -> np.ndarray:
    """Index of the body each point (k, 2) lies in or on (-1: in none), int (k,)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    found = np.full(len(p), -1, dtype=int)
    for i, b in enumerate(bodies):
        poly = b.ring.polygon
        inside = b.ring.contains(p) | shapely.intersects_xy(poly.boundary, p[:, 0], p[:, 1])
        found[(found < 0) & inside] = i
    return found


def body_from_dict(data: dict) -> Body:
    """Inverse of ``dataclasses.asdict`` of a ``Body`` (``config.json``)."""
    r = data["ring"]
    ring = Ring(
        tuple(tuple(map(float, p)) for p in r["points"]),
        tuple(map(float, r["center"])),
        float(r["radius"]),
    )
    direction = data.get("direction")
    return Body(
        name=str(data["name"]),
        ring=ring,
        shear_modulus=float(data["shear_modulus"]),
        spring=float(data.get("spring", 0.0)),
        direction=None if direction is None else (float(direction[0]), float(direction[1])),
        force=tuple(map(float, data.get("force", (0.0, 0.0)))),
    )
