"""Where the electrode may not go and where it must: keep-out and keep-in zones.

A zone is a circle or a polygon (``Ring``) in the reference configuration (SI, metres):
``keep_out`` (a clamp, a contact tab: never electroded) or ``keep_in`` (a sensor's window,
a contact pad: always electroded). The level set is held by them (``levelset.Grid``'s
``excluded`` and ``forced`` bounds, built from :func:`bounds`); this module knows the
zones' geometry, their validity against the membrane and the area they leave free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from dea_fenicsx.geometry.membrane import GeometryError, Membrane, Ring, ring_of_points

#: The kinds of zone, as the configuration names them (``design.keep_out``, ``keep_in``).
KINDS = ("keep_out", "keep_in")


@dataclass(frozen=True)
class Zone:
    """A keep-out or keep-in zone of the electrode."""

    kind: str
    ring: Ring
    # the electrode a keep-in zone belongs to (several electrodes); "": the one electrode
    electrode: str = ""

    def signed_distance(self, points) -> np.ndarray:
        """Signed distance (m) of each point (k, 2) to the zone's curve, positive inside."""
        inside = self.ring.contains(points)
        return np.where(inside, 1.0, -1.0) * self.ring.distance(points)


def make(kind: str, k: int, table: dict) -> Zone:
    """Zone ``k`` of a kind from ``{"center": (x, y), "radius": r}`` or ``{"points": [...]}``
    (m), validated like a hole (a simple polygon, a positive radius)."""
    what = f"{kind.replace('_', '-')} zone {k}"
    if "points" in table:
        return Zone(kind, ring_of_points(table["points"], f"the outline of {what}", kind))
    r = float(table["radius"])
    if not (np.isfinite(r) and r > 0):
        raise GeometryError(f"the radius {r!r} of {what} must be positive", kind)
    cx, cy = table["center"]
    return Zone(kind, Ring(center=(float(cx), float(cy)), radius=r))


def membrane_polygon(m: Membrane) -> shapely.Polygon:
    """The membrane as one shapely polygon (outline minus holes; circles as polygons)."""
    return shapely.Polygon(
        m.outline.polygon.exterior.coords, [h.polygon.exterior.coords for h in m.holes]
    )


def check(m: Membrane, zones: tuple[Zone, ...]) -> None:
    """Refuse zones that cannot be met (``GeometryError``, ``part`` the zone's kind).

    A keep-in zone must lie in the membrane (outside it or over a hole it cannot be
    electroded) and must not overlap or touch a keep-out zone (no electrode can be both);
    a keep-out zone must meet the membrane (one outside it or within a hole keeps nothing
    clear: a zone put where it was not meant).
    """
    membrane = membrane_polygon(m)
    keep_out = [(k, z) for k, z in enumerate(z for z in zones if z.kind == "keep_out")]
    for k, z in keep_out:
        if not z.ring.polygon.intersects(membrane):
            raise GeometryError(
                f"keep-out zone {k} must meet the membrane (it lies outside it or within a "
                "hole, where it keeps nothing clear)",
                "keep_out",
            )
    for k, z in enumerate(z for z in zones if z.kind == "keep_in"):
        poly = z.ring.polygon
        if not poly.within(membrane):
            raise GeometryError(
                f"keep-in zone {k} must lie inside the membrane (not outside it, across its "
                "boundary or over a hole): the electrode cannot cover it",
                "keep_in",
            )
        for j, out in keep_out:
            if poly.intersects(out.ring.polygon):
                raise GeometryError(
                    f"keep-in zone {k} overlaps or touches keep-out zone {j}: no electrode "
                    "can be both",
                    "keep_in",
                )


def areas(m: Membrane, zones: tuple[Zone, ...], margin: float = 0.0) -> tuple[float, float]:
    """The electrode area (m^2) the zones force and the largest they allow.

    Forced: the keep-in zones grown by ``margin`` (the level set covers them with it),
    within the membrane. Allowed: the membrane minus the keep-out zones grown by
    ``margin`` (the electrode keeps that clear of them).
    """
    membrane = membrane_polygon(m)
    grown = [z.ring.polygon.buffer(margin) if margin > 0 else z.ring.polygon for z in zones]
    out = [p for p, z in zip(grown, zones, strict=True) if z.kind == "keep_out"]
    inside = [p for p, z in zip(grown, zones, strict=True) if z.kind == "keep_in"]
    forced = shapely.union_all(inside).intersection(membrane).area if inside else 0.0
    allowed = membrane.difference(shapely.union_all(out)).area if out else membrane.area
    return float(forced), float(allowed)


def bounds(
    zones: tuple[Zone, ...], points: np.ndarray, margin: float, electrodes: tuple[str, ...] = ()
) -> tuple[list[np.ndarray], list[np.ndarray], list[int]]:
    """The bounds of a level set at ``points`` (k, 2) that hold the zones.

    Returns:
        ``(excluded, forced, forced_for)``: upper bounds ``-(d + margin)`` of the keep-out
        zones (``phi <= -margin`` in the zone: every electrode keeps ``margin`` clear of
        it), lower bounds ``d + margin`` of the keep-in zones (``phi >= margin`` in it),
        ``d`` the zone's signed distance, and the index in ``electrodes`` of the electrode
        each keep-in zone is for (-1: the one electrode). With ``margin`` the Heaviside
        half width, the smoothed electrode is exactly 0 in a keep-out zone and 1 in a
        keep-in zone.
    """
    excluded = [-(z.signed_distance(points) + margin) for z in zones if z.kind == "keep_out"]
    keep_in = [z for z in zones if z.kind == "keep_in"]
    forced = [z.signed_distance(points) + margin for z in keep_in]
    owners = [electrodes.index(z.electrode) if z.electrode else -1 for z in keep_in]
    return excluded, forced, owners


def from_dict(data: dict) -> Zone:
    """A zone of ``dataclasses.asdict(zone)`` read back from JSON."""
    r = data["ring"]
    points = tuple((float(x), float(y)) for x, y in r.get("points", ()))
    ring = Ring(points, tuple(map(float, r["center"])), float(r["radius"]))
    return Zone(data["kind"], ring, str(data.get("electrode", "")))
