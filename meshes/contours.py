"""Polylines made meshable: checked as point arrays, closed rings opened, snapped to the
frame, thinned to a minimum vertex spacing, and polygons too small to mesh told apart.
"""

from __future__ import annotations

import numpy as np


def as_points(points, what: str) -> np.ndarray:
    """``points`` as a (k, 2) array of finite coordinates (ValueError naming ``what``)."""
    arr = np.asarray(points, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{what} must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contains non-finite coordinates")
    return arr


def prepare_contour(
    points, half: float, min_spacing: float, bounds: tuple[float, ...] | None = None
) -> np.ndarray | None:
    """Open polygon (k, 2) from a closed polyline: snapped to the frame, thinned.

    ``half`` sets the length scale of the closing and snapping tolerances; the frame is
    the square ``[-half, half]^2``, or the axis-parallel box ``bounds`` ``(xmin, ymin,
    xmax, ymax)`` when given (``()``: no frame to snap to, e.g. a circle).
    """
    p = as_points(points, "contour").copy()
    if len(p) > 1 and np.linalg.norm(p[0] - p[-1]) < 1e-12 * half:
        p = p[:-1]
    # only round-off: level-set contours already end exactly on the frame, and snapping a
    # nearby interior point onto it would make the polygon touch itself
    snap = 1e-9 * half
    box = (-half, -half, half, half) if bounds is None else tuple(bounds)
    for d in range(2) if box else ():
        for edge in (box[d], box[d + 2]):
            p[np.abs(p[:, d] - edge) < snap, d] = edge
    kept = [p[0]] if len(p) else []
    for q in p[1:]:
        if np.linalg.norm(q - kept[-1]) >= min_spacing:
            kept.append(q)
    while len(kept) > 2 and np.linalg.norm(kept[-1] - kept[0]) < min_spacing:
        kept.pop()
    return np.array(kept) if len(kept) >= 3 else None


def has_area(poly: np.ndarray, min_spacing: float) -> bool:
    """Whether a polygon has three vertices and an area of ``min_spacing**2`` at least."""
    if len(poly) < 3:
        return False
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) >= min_spacing**2
