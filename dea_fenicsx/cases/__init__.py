"""Built-in cases and their intuitive electrode designs as signed distance functions."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dea_fenicsx.config import Config


def excluded_zones(cfg: Config) -> tuple:
    """The zones of the membrane no electrode may enter (``geometry.zones.Zone``s of kind
    ``keep_out``): the configured keep-out zones and the glued bodies (never electroded),
    held alike on the level-set grid (``membrane_grid``)."""
    from dea_fenicsx.geometry import zones

    bodies = tuple(zones.Zone("keep_out", b.ring) for b in cfg.bodies)
    return tuple(z for z in cfg.zones if z.kind == "keep_out") + bodies


def membrane_grid(cfg: Config):
    """The level-set grid: ``levelset.grid`` nodes across the square of side ``cfg.side``
    about the centre of the membrane's bounding box; for a membrane other than today's
    square, with the membrane's signed distance as its ``region`` (the electrode is
    confined to the membrane: never outside it or in a hole); the keep-out zones and the
    glued bodies as its ``excluded`` bounds and the keep-in zones as its ``forced`` ones
    (``Grid.hold``): one mechanism keeps the electrode off both, in the optimisation, the
    final design, its masks and its pictures."""
    from dea_fenicsx import levelset
    from dea_fenicsx.geometry import zones

    if cfg.is_default_membrane:
        box, region = levelset.Grid.square(cfg.half, cfg.grid_n), None
    else:
        m = cfg.membrane
        x0, y0, x1, y1 = m.bounds
        cx, cy, half = 0.5 * (x0 + x1), 0.5 * (y0 + y1), cfg.half
        box = levelset.Grid.over(cx - half, cx + half, cy - half, cy + half, cfg.grid_n, cfg.grid_n)
    points = np.c_[box.X.ravel(), box.Y.ravel()]
    if not cfg.is_default_membrane:
        sign = np.where(m.contains(points), 1.0, -1.0)
        region = (sign * m.distance_to_boundary(points)).reshape(box.shape)
    held = excluded_zones(cfg) + tuple(z for z in cfg.zones if z.kind == "keep_in")
    if region is None and not held:
        return box
    # the zones and bodies hold the level set with the Heaviside half width as margin: the
    # smoothed electrode the state sees is exactly 0 in a keep-out zone or on a body and 1
    # in a keep-in zone, so smoothed and sharp areas leave them out alike
    names = tuple(e.name for e in cfg.electrodes)
    excluded, forced, owners = zones.bounds(held, points, cfg.smoothing, names)
    return levelset.Grid(
        box.x,
        box.y,
        region,
        excluded=tuple(b.reshape(box.shape) for b in excluded),
        forced=tuple(b.reshape(box.shape) for b in forced),
        forced_for=tuple(owners),
    )


def domain_area(cfg: Config, grid) -> float:
    """The area (m^2) area fractions are relative to: the square's ``side^2``, or the free
    membrane's area on the grid (the marching-squares area of its ``region`` less the
    glued bodies, never electroded, so that the whole free membrane electroded is a
    fraction of 1; keep-out zones do not change what a fraction counts)."""
    from dea_fenicsx import levelset

    if grid.region is None and not cfg.bodies:
        return cfg.side**2
    bare = levelset.Grid(grid.x, grid.y, grid.region)
    free = np.full(grid.shape, 2 * cfg.side) if grid.region is None else grid.region
    points = np.c_[grid.X.ravel(), grid.Y.ravel()]
    for b in cfg.bodies:
        # the intersection with each body's outside: min of the signed distances
        outside = np.where(b.ring.contains(points), -1.0, 1.0) * b.ring.distance(points)
        free = np.minimum(free, outside.reshape(grid.shape))
    return levelset.exact_area(free, bare)


def terminal_distance(cfg: Config, grid) -> np.ndarray:
    """Each grid node's distance (m) to the terminals of ``cfg`` (``design.terminals``, or
    the clamped frame), the input of ``levelset.features.wired``."""
    import shapely

    from dea_fenicsx import geometry

    curves = geometry.terminal_curves(cfg.membrane, cfg.terminals)
    points = shapely.points(np.c_[grid.X.ravel(), grid.Y.ravel()])
    d = shapely.distance(points, curves).reshape(grid.shape)
    if grid.region is None:
        # the square's frame runs through the edge nodes: exactly 0 there, not round-off
        d[np.isclose(d, 0.0, rtol=0.0, atol=1e-9 * grid.h)] = 0.0
    return d


def area_fraction(cfg: Config, grid, phi: np.ndarray) -> float:
    """The sharp area fraction of a level set's electrode in the membrane."""
    from dea_fenicsx import levelset

    return levelset.exact_area(phi, grid) / domain_area(cfg, grid)


def _design_levelset(d, cfg: Config, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    px, py = d.point
    if d.kind == "half-plane":
        nx, ny = d.normal
        return -((X - px) * nx + (Y - py) * ny)
    if d.kind == "outside-disk":
        return np.hypot(X - px, Y - py) - d.radius
    # full electrode: distance to the square of side ``cfg.side`` about the bounding box's
    # centre (the grid's), positive inside: the whole membrane, off-centre ones too
    x0, y0, x1, y1 = cfg.membrane.bounds
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return cfg.half - np.maximum(np.abs(X - cx), np.abs(Y - cy))


def intuitive_levelset(cfg: Config, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Signed distance (m, positive inside the electrode) of the case's intuitive design.

    ``half-plane``: electrode where ``(X - p) . n < 0`` (Cases I and II);
    ``outside-disk``: electrode outside the disk ``|X - p| < r`` (Case III);
    ``full``: the whole membrane.

    Args:
        cfg: Validated configuration (``cfg.intuitive`` describes the design).
        X: x coordinates (m) where phi is wanted, any shape.
        Y: y coordinates (m), same shape.
    """
    return _design_levelset(cfg.intuitive, cfg, X, Y)


#: Grid spacings added to the gap between the level sets of two electrodes: the
#: marching-squares chords of the exported outlines cut across cells (up to ~0.2 spacings
#: closer than the bilinear zero sets, measured on perturbed positioner designs), and a
#: reinitialised level set is 1-Lipschitz only to a few per cent.
GAP_MARGIN = 1 / 3


def design_gap(cfg: Config, grid, stretch: float | None = None) -> float:
    """The gap (m, reference configuration) kept between electrodes' level sets on
    ``grid``: ``design.min_gap_mm`` (prestretched) mapped back, plus ``GAP_MARGIN`` grid
    spacings, so that the exported mask holds ``min_gap_mm``.

    ``stretch``: the smallest principal stretch of the solved prestretched state (a
    membrane with free parts, ``state.margins.smallest_prestretch``); None: the frame's
    (``Config.reference_gap``).
    """
    reference = cfg.reference_gap if stretch is None else cfg.min_gap / stretch
    return reference + GAP_MARGIN * min(grid.dx, grid.dy)


def intuitive_electrodes(
    cfg: Config, grid, rtol: float = 1e-6, stretch: float | None = None
) -> list[np.ndarray]:
    """The intuitive designs of several electrodes (``cfg.electrodes``) on the grid.

    Each electrode's own intuitive design, the conflicts of every pair split evenly with the
    gap between them (``levelset.separate``, ``design_gap`` of ``stretch``), each design
    then moved along
    its family (a half-plane along its normal, a disk's radius) until its sharp area is its
    ``f`` again (a few Gauss-Seidel sweeps of bisections, to ``rtol`` relative area error).

    Raises:
        ValueError: if an electrode's area cannot be reached.
    """
    from dea_fenicsx import levelset

    base = [_design_levelset(e.intuitive, cfg, grid.X, grid.Y) for e in cfg.electrodes]
    # the family: the electrode grows with t (a half-plane's offset, minus a disk's radius)
    offsets = [0.0] * len(base)
    span = float(np.hypot(cfg.side, cfg.side))
    gap = design_gap(cfg, grid, stretch)

    def designs(ts):
        out = levelset.separate([b + t for b, t in zip(base, ts, strict=True)], gap)
        # held by the zones: each covers its own keep-in zones and keeps the gap from the
        # others' (the pairs stay apart: an electrode grows only into its own zones)
        return [grid.hold(p, e, gap) for e, p in enumerate(out)]

    for _ in range(8):
        moved = False
        for i, e in enumerate(cfg.electrodes):
            target = e.area_fraction * domain_area(cfg, grid)

            def area(t, i=i):
                ts = list(offsets)
                ts[i] = t
                return levelset.exact_area(designs(ts)[i], grid)

            if abs(area(offsets[i]) - target) <= rtol * target:
                continue
            mid = _bisect_area(area, target, span, rtol)
            if mid is None:
                raise ValueError(
                    f"electrode {e.name}: no intuitive design of area {e.area_fraction}"
                )
            offsets[i], moved = mid, True
        if not moved:
            break
    return designs(offsets)


def _bisect_area(
    area: Callable[[float], float], target: float, span: float, rtol: float
) -> float | None:
    """The offset in ``[-span, span]`` at which ``area`` (growing with it) is ``target`` to
    ``rtol``, or None where it never reaches it.

    The sharp area of a held, separated design can jump between two adjacent offsets (by
    1.7e-4 of the membrane where the contour meets a glued disk's hold on a CAD outline):
    once the bracket is 1e-12 of the span (40 halvings, far below a grid spacing) the
    nearer side of the jump is the design.
    """
    lo, hi = -span, span
    a_lo, a_hi = area(lo), area(hi)
    if not a_lo <= target <= a_hi:
        return None
    while hi - lo > 1e-12 * span:
        mid = 0.5 * (lo + hi)
        a = area(mid)
        if abs(a - target) <= rtol * target:
            return mid
        lo, a_lo, hi, a_hi = (mid, a, hi, a_hi) if a < target else (lo, a_lo, mid, a)
    return lo if target - a_lo <= a_hi - target else hi


def intuitive_same_area(cfg: Config, grid, rtol: float = 1e-6) -> np.ndarray:
    """The intuitive design moved so that its sharp area is ``f |D|`` (signed distance, m).

    ``half-plane``: the line shifted along its normal; ``outside-disk``: the radius changed.
    The offset or radius is found by bisection on ``levelset.exact_area`` (monotone in it)
    to ``rtol`` relative area error.

    Args:
        cfg: Validated configuration.
        grid: The level-set grid (``levelset.Grid``) on which the area is measured.
        rtol: Relative tolerance on the area.

    Raises:
        ValueError: for ``design.intuitive = 'full'`` (the whole membrane, no family to move).
    """
    from dea_fenicsx import levelset

    d = cfg.intuitive
    X, Y = grid.X, grid.Y
    target = cfg.area_fraction * domain_area(cfg, grid)
    px, py = d.point
    if d.kind == "half-plane":
        nx, ny = d.normal
        s = (X - px) * nx + (Y - py) * ny  # the electrode is s < offset: area grows with it

        def family(t: float) -> np.ndarray:
            return -(s - t)

        lo, hi, grows = float(s.min()), float(s.max()), True
    elif d.kind == "outside-disk":
        r = np.hypot(X - px, Y - py)  # the electrode is r > radius: area shrinks with it

        def family(t: float) -> np.ndarray:
            return r - t

        lo, hi, grows = 0.0, float(r.max()), False
    else:
        raise ValueError(
            f"design.intuitive = '{d.kind}' has no same-area counterpart (the full electrode "
            "cannot be moved to the area fraction f); use 'half-plane' or 'outside-disk'"
        )
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        area = levelset.exact_area(family(mid), grid)
        if abs(area - target) <= rtol * target:
            break
        if (area < target) == grows:
            lo = mid
        else:
            hi = mid
    else:
        raise ValueError(f"no {d.kind} design of area fraction {cfg.area_fraction} on the grid")
    return family(mid)
