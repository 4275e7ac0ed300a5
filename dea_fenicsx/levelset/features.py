r"""Features of the electrode a person must be able to fabricate: the morphological opening
and closing of a level set (the smallest width of an electrode and of a gap), its islands
and holes with their areas, which islands touch a terminal (are wired), and the clean-up
of a design that holds all three (``clean``).

Everything here lives on the design grid in the reference configuration and in metres;
the caller maps the sizes of the mask's configuration back (``optim.features``). The
connectivity is that of the marching-squares region of :func:`exact_area` and
:func:`polygons`: 4-neighbours, plus the diagonal of a saddle cell whose bilinear centre
value (the mean of its corners) is on the same side, so that an island here is one
polygon of the mask.

The API other layers use:

* :func:`opening`, :func:`closing`, :func:`open_close` (radius ``r``: features narrower
  than ``2 r`` removed), :func:`narrow_area` (the area open/close changes: 0 when the
  design has no feature narrower than ``2 r``);
* :func:`islands`, :func:`holes` (:class:`Components`: labels and areas),
  :func:`wired` (which islands reach a terminal, given the nodes' distance to it),
  :func:`wire_strip` (a strip from an island to its nearest terminal through the
  membrane);
* :func:`clean` and :func:`measure` (the record a run reports).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable

import numpy as np

from dea_fenicsx.levelset.geometry import cut_cell_areas, exact_area
from dea_fenicsx.levelset.grid import Grid
from dea_fenicsx.levelset.reinit import reinitialize

log = logging.getLogger(__name__)


def _band(grid: Grid, radius: float) -> float:
    """The narrow band of the reinitialisations of an opening (m): the dilation needs the
    eroded set's distance out to ``radius``, the closing after it the opened set's out to
    ``2 radius`` (three times faster than marching the whole 81 x 81 grid)."""
    return 2.0 * radius + 3.0 * grid.h


def opening(phi: np.ndarray, grid: Grid, radius: float, signed: bool = False) -> np.ndarray:
    """The morphological opening of ``{phi > 0}`` by a disk of ``radius`` (m): the union of
    the disks of that radius inside the electrode. Removes islands and slivers narrower
    than ``2 radius`` and rounds convex corners to ``radius``.

    Erosion and dilation of a signed distance are shifts, ``d - r`` and ``d_E + r``; each
    needs the signed distance of its own set again, hence two reinitialisations (fast
    marching; its contour moves by well under a tenth of a spacing). The grid's edge is no
    boundary of a feature (the electrode runs on under the frame to its contact): only
    the zero contour inside the grid counts.

    ``signed``: ``phi`` is a signed distance already (its first reinitialisation is
    skipped). Both reinitialisations march a narrow band (``_band``): beyond it the
    values are the band's, with the right sign.

    Returns:
        A signed distance (m) within the band, positive inside the opened set; ``phi``
        (reinitialised unless ``signed``) for ``radius = 0``; a design without electrode
        (at most ``-h``) if nothing survives.
    """
    band = _band(grid, radius)
    d = phi if signed else reinitialize(phi, grid, band=band)
    if radius <= 0.0 or not np.any(d > radius):
        return d if radius <= 0.0 else np.minimum(d, -grid.h)
    return reinitialize(d - radius, grid, band=band) + radius


def closing(phi: np.ndarray, grid: Grid, radius: float, signed: bool = False) -> np.ndarray:
    """The closing of ``{phi > 0}``: the opening of its complement. Fills holes and gaps
    narrower than ``2 radius`` (m)."""
    return -opening(-phi, grid, radius, signed)


def open_close(phi: np.ndarray, grid: Grid, radius: float, signed: bool = False) -> np.ndarray:
    """Opening, then closing, by ``radius`` (m): no electrode part and no gap or hole
    narrower than ``2 radius``, up to features the closing creates where two parts come
    within ``2 radius`` (the closing joins them, as a stencil's bridge would).

    The opening's result is the exact signed distance of the opened set outside it (the
    dilation's), which is all the closing's erosion of the complement reads: two
    reinitialisations in all for a ``signed`` input."""
    return closing(opening(phi, grid, radius, signed), grid, radius, signed=True)


def narrow_area(phi: np.ndarray, grid: Grid, radius: float) -> float:
    """The area (m^2) by which :func:`open_close` changes ``{phi > 0}`` (the symmetric
    difference, at the nodes' cells): 0 up to the reinitialisation's drift when no part
    and no gap is narrower than ``2 radius``. A measure for checks, not a width."""
    if radius <= 0.0:
        return 0.0
    oc = open_close(phi, grid, radius)
    grow = exact_area(np.minimum(oc, -phi), grid)
    shrink = exact_area(np.minimum(phi, -oc), grid)
    return grow + shrink


class Components:
    """The connected components of one side of a level set: ``labels`` (ny, nx), 0 off the
    side, ``1 .. count`` on it, and ``areas`` (m^2) indexed ``label - 1``.

    The areas are measured when first read: a clean-up that finds one island wired, or no
    hole, never needs them (a marching squares less).
    """

    def __init__(self, labels: np.ndarray, count: int, measure: Callable[[], np.ndarray]):
        self.labels = labels
        self.count = count
        self._measure = measure

    @functools.cached_property
    def areas(self) -> np.ndarray:
        """The components' areas (m^2), indexed ``label - 1``."""
        return self._measure() if self.count else np.zeros(0)


def _label(side: np.ndarray, joined: np.ndarray) -> np.ndarray:
    """Labels (0 off ``side``) of ``side``'s 4-connected nodes merged across the diagonals
    of the saddle cells ``joined`` (lower-left node indices, a boolean (ny-1, nx-1))."""
    from scipy import ndimage, sparse
    from scipy.sparse import csgraph

    labels, n = ndimage.label(side)
    if n == 0:
        return labels
    a, b = [], []
    c0, c1 = side[:-1, :-1], side[:-1, 1:]
    c2, c3 = side[1:, 1:], side[1:, :-1]
    for on, (pa, pb) in (
        (c0 & c2 & ~c1 & ~c3 & joined, (labels[:-1, :-1], labels[1:, 1:])),
        (c1 & c3 & ~c0 & ~c2 & joined, (labels[:-1, 1:], labels[1:, :-1])),
    ):
        a.append(pa[on])
        b.append(pb[on])
    a, b = np.concatenate(a), np.concatenate(b)
    if a.size == 0:
        return labels
    graph = sparse.coo_matrix((np.ones(a.size), (a - 1, b - 1)), shape=(n, n))
    _, merged = csgraph.connected_components(graph, directed=False)
    # relabel 1 .. count in the order of first appearance of the merged labels
    _, first = np.unique(merged, return_inverse=True)
    out = np.zeros_like(labels)
    out[labels > 0] = first[labels[labels > 0] - 1] + 1
    return out


def _centre_positive(phi: np.ndarray) -> np.ndarray:
    """The sign of the bilinear centre value of each cell (the saddles' resolution)."""
    return (phi[:-1, :-1] + phi[:-1, 1:] + phi[1:, 1:] + phi[1:, :-1]) > 0


def _areas(phi: np.ndarray, grid: Grid, labels: np.ndarray, count: int) -> np.ndarray:
    """The marching-squares area (m^2) of each labelled part of ``{phi > 0}`` (confined
    already), in one pass: a full cell counts for the label of its corners, a cut cell's
    part (``cut_cell_areas``) for the label of its first positive corner, a saddle read as
    two corners a triangle for each (the 64 holes of the holes start cost one marching
    squares, not 64)."""
    pos = phi > 0
    full = pos[:-1, :-1] & pos[:-1, 1:] & pos[1:, 1:] & pos[1:, :-1]
    out = np.bincount(labels[:-1, :-1][full], minlength=count + 1).astype(float)
    jy, jx, a, P, separate, corner = cut_cell_areas(phi)
    if a.size:
        L = np.stack(
            [labels[jy, jx], labels[jy, jx + 1], labels[jy + 1, jx + 1], labels[jy + 1, jx]],
            axis=1,
        )
        first = L[np.arange(a.size), np.argmax(P, axis=1)]
        np.add.at(out, first[~separate], a[~separate])
        np.add.at(out, L[separate][P[separate]], corner[separate][P[separate]])
    return out[1 : count + 1] * grid.cell_area


def islands(phi: np.ndarray, grid: Grid) -> Components:
    """The electrode's islands (the electrode cut to the membrane, ``Grid.confine``)."""
    phi = grid.confine(grid.check(phi))
    labels = _label(phi > 0, _centre_positive(phi))
    count = int(labels.max())
    return Components(labels, count, lambda: _areas(phi, grid, labels, count))


def holes(phi: np.ndarray, grid: Grid) -> Components:
    """The holes of the electrode: parts of the membrane without electrode that reach
    neither the grid's edge nor the outside of the membrane (a gap open to the frame or to
    a hole of the membrane is no hole of the electrode)."""
    phi = grid.confine(grid.check(phi))
    labels = _label(phi <= 0, ~_centre_positive(phi))
    edge = np.zeros_like(labels, dtype=bool)
    edge[[0, -1], :] = edge[:, [0, -1]] = True
    if grid.region is not None:
        edge |= grid.region <= 0
    open_labels = np.unique(labels[edge & (labels > 0)])
    labels = np.where(np.isin(labels, open_labels), 0, labels)
    kept = np.unique(labels[labels > 0])
    relabel = np.zeros(int(labels.max()) + 1, dtype=labels.dtype)
    relabel[kept] = np.arange(1, kept.size + 1)
    labels = relabel[labels]
    return Components(labels, kept.size, lambda: _areas(-phi, grid, labels, kept.size))


def wired(phi: np.ndarray, comps: Components, terminal: np.ndarray) -> np.ndarray:
    """Which islands touch a terminal (boolean, indexed ``label - 1``).

    ``terminal`` is each node's distance (m) to the terminals (0 on them). An island
    touches one where one of its nodes has ``phi >= terminal``: ``phi`` is a signed
    distance, so the disk of radius ``phi`` about the node lies in the electrode and
    reaches the terminal. On the frame's own nodes that is ``phi > 0``.
    """
    hit = (comps.labels > 0) & (phi >= terminal - 1e-12)
    out = np.zeros(comps.count, dtype=bool)
    out[np.unique(comps.labels[hit]) - 1] = True
    return out


def _strip_half(radius: float, grid: Grid) -> float:
    """Half the width (m) of a wiring strip: the opening's ``radius``, at least a spacing
    (``wired`` reads a node a spacing from the terminal as touching it where ``phi`` is
    at least that: a narrower strip to a clamp of an outline membrane, where the
    membrane's edge cuts ``phi`` to 0, would not count), and between 0.25 and 1.25
    spacings more (so that open/close keeps it and the area shift that follows leaves it
    wider than the minimum feature); a quarter spacing off the nodes: a strip along a row
    or column of nodes with its edges through nodes (``phi = 0`` to round-off) made the
    islands' labels, and the runs on one and two ranks, differ."""
    return (np.ceil(max(radius, grid.h) / grid.h + 0.5) - 0.25) * grid.h


def wire_strip(
    island: np.ndarray, grid: Grid, terminal: np.ndarray, half_width: float
) -> np.ndarray | None:
    """The signed distance (m) of a strip ``2 half_width`` wide from ``island`` (boolean
    nodes) to its nearest terminal along the shortest path through the membrane.

    The path is Dijkstra's on the nodes' 8-neighbour graph (edges their lengths), from
    every node of the island to the node nearest a terminal (``terminal`` within a
    spacing), counting that node's own distance to the terminal; only nodes of the
    membrane (``Grid.region`` >= 0) at least ``half_width`` clear of every excluded zone
    (keep-out zones, glued bodies) carry it, so that the strip is neither cut by a zone
    nor led through a hole of the membrane. The polyline of the path is simplified by
    half a spacing (the 8-neighbour staircase would wiggle the strip's edges).

    Returns:
        The strip's signed distance (m, positive inside; ``-inf`` outside the box three
        spacings around it), or None when no path exists.
    """
    import shapely
    from scipy import sparse
    from scipy.sparse import csgraph

    ok = np.ones(grid.shape, dtype=bool)
    if grid.region is not None:
        ok &= grid.region >= -1e-6 * grid.h  # the membrane, its edge nodes with it
    for b in grid.excluded:
        ok &= b >= half_width
    ok |= island
    ny, nx = grid.shape
    index = np.arange(ny * nx).reshape(grid.shape)
    rows, cols, lengths = [], [], []
    for sy, sx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = index[: ny - sy, max(0, -sx) : nx - max(0, sx)]
        b = index[sy:, max(0, sx) : nx + min(0, sx)]
        on = ok.ravel()[a] & ok.ravel()[b]
        rows.append(a[on])
        cols.append(b[on])
        lengths.append(np.full(int(on.sum()), np.hypot(sx * grid.dx, sy * grid.dy)))
    graph = sparse.coo_matrix(
        (np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))),
        shape=(ny * nx, ny * nx),
    ).tocsr()
    sources = index[island]
    dist, pred, start = csgraph.dijkstra(
        graph, directed=False, indices=sources, min_only=True, return_predecessors=True
    )
    near = ok & (terminal <= grid.h) & np.isfinite(dist.reshape(grid.shape))
    if not near.any():
        return None
    total = np.where(near, dist.reshape(grid.shape) + terminal, np.inf).ravel()
    # of the paths within a quarter spacing of the shortest (along a flat edge every
    # node of it starts one), the one that leaves the island nearest its centroid: the
    # first in the nodes' order moved with every step of the edge, and a strip
    # reattached a column over each iteration left the edge in grid-scale teeth
    tied = np.flatnonzero(total <= total.min() + 0.25 * grid.h)
    X, Y = grid.X.ravel(), grid.Y.ravel()
    cx, cy = X[sources].mean(), Y[sources].mean()
    node = int(tied[np.argmin(np.hypot(X[start[tied]] - cx, Y[start[tied]] - cy))])
    path = [node]
    while pred[node] >= 0:
        node = int(pred[node])
        path.append(node)
    xy = np.c_[X[path], Y[path]]
    log.debug(
        "wiring: an island joined to its nearest terminal by a strip %.3g mm long",
        1e3 * total[path[0]],
    )
    line = shapely.LineString(xy if len(xy) > 1 else np.r_[xy, xy])
    line = line.simplify(0.5 * grid.h)
    # the distance only near the strip (making the points of the whole grid took 70 ms
    # on the pure-shear strip's 241 x 241): beyond, -inf leaves phi as it is (where the strip
    # is below -3 h, so is every node next to the contour of a signed distance)
    x0, y0, x1, y1 = line.buffer(half_width + 3.0 * grid.h).bounds
    near = (grid.X >= x0) & (grid.X <= x1) & (grid.Y >= y0) & (grid.Y <= y1)
    out = np.full(grid.shape, -np.inf)
    out[near] = half_width - shapely.distance(shapely.points(grid.X[near], grid.Y[near]), line)
    return out


def _join(
    phi: np.ndarray,
    grid: Grid,
    isl: Components,
    drop: np.ndarray,
    terminal: np.ndarray,
    radius: float,
) -> np.ndarray | None:
    """``phi`` with the largest island not in ``drop`` joined to its nearest terminal
    (``wire_strip``) and the notches the strip's junctions leave narrower than
    ``2 radius`` closed (only the nodes the closing fills, as ``clean``'s open/close);
    None when no path leads from it. A design that cannot be driven is no design: the
    other islands then go with the unwired ones (docs/decisions.md)."""
    keep = int(np.argmax(np.where(drop, -np.inf, isl.areas)))
    strip = wire_strip(isl.labels == keep + 1, grid, terminal, _strip_half(radius, grid))
    if strip is None:
        return None
    return _notches_closed(np.maximum(phi, grid.confine(strip)), grid, radius)


def _notches_closed(phi: np.ndarray, grid: Grid, radius: float) -> np.ndarray:
    """``phi`` with the notches narrower than ``2 radius`` that a strip's junctions leave
    closed: only the nodes the closing fills take its values, as ``clean``'s open/close."""
    if radius <= 0.0:
        return phi
    closed = closing(phi, grid, radius)
    filled = (closed > 0) & (phi <= 0) & (np.abs(phi) > 0.05 * grid.h)
    return np.where(filled, closed, phi)


def _rejoin(
    phi: np.ndarray,
    grid: Grid,
    isl: Components,
    join: np.ndarray,
    wired_islands: np.ndarray,
    terminal: np.ndarray,
    radius: float,
) -> np.ndarray | None:
    """``phi`` with the islands ``join`` (boolean, indexed ``label - 1``) each joined by a
    strip (``wire_strip``) to the nearest of the ``wired_islands`` or a terminal, the
    notches closed (``_notches_closed``); None when no path leads from any. The wired islands
    are terminals here: their nodes at distance 0, the others at their distance to the
    nearest such node."""
    from scipy import ndimage

    wired_part = np.isin(isl.labels, np.flatnonzero(wired_islands) + 1)
    to_wired = ndimage.distance_transform_edt(~wired_part, sampling=(grid.dy, grid.dx))
    target = np.minimum(terminal, to_wired)
    half = _strip_half(radius, grid)
    out, joined = phi, False
    for label in np.flatnonzero(join)[np.argsort(-isl.areas[join])] + 1:
        strip = wire_strip(isl.labels == label, grid, target, half)
        if strip is not None:
            out, joined = np.maximum(out, grid.confine(strip)), True
    return _notches_closed(out, grid, radius) if joined else None


def _push(phi: np.ndarray, where: np.ndarray, sign: float, h: float) -> np.ndarray:
    """``phi`` with the nodes ``where`` moved to the side ``sign`` (their magnitudes kept,
    at least ``1e-3 h``, so that the next reinitialisation puts the contour near them)."""
    return np.where(where, sign * np.maximum(np.abs(phi), 1e-3 * h), phi)


def clean(
    phi: np.ndarray,
    grid: Grid,
    radius: float = 0.0,
    min_area: float = 0.0,
    terminal: np.ndarray | None = None,
    signed: bool = False,
    rejoin: bool = False,
    record: dict | None = None,
) -> np.ndarray:
    """A design that can be fabricated: opened and closed by ``radius`` (m), islands and
    holes smaller than ``min_area`` (m^2) removed and filled, and with ``terminal`` (the
    nodes' distance to the terminals, m) every island that reaches none dropped; when
    none reaches one, the largest is first joined to its nearest terminal by a strip
    (``wire_strip``, at least the minimum feature wide) and the others dropped;
    ``signed``: ``phi`` is a signed distance already. An opening that would leave no
    electrode at all is not applied, nor the wiring of an island no path leads from (the
    design is reported, not erased). ``rejoin``: each unwired island (not below
    ``min_area``), while a wired one is left, is joined to the nearest wired island or
    terminal by a strip (``_rejoin``) instead of dropped: a part a step pinched off at a
    neck gets the neck back at the strip's width. ``record`` (a dict) receives
    ``unwired_dropped``, the area (m^2) of the unwired islands dropped.

    Returns:
        A signed distance (m) where anything changed, else ``phi`` itself; the area is
        *not* held (the caller restores it).
    """
    changed = False
    if radius > 0.0:
        # only the nodes open/close moves to the other side take its values: elsewhere
        # the contour stays where it was, not where four reinitialisations drifted it
        # (~0.01 spacings each, which a settled design would see as a moving area); and
        # not the nodes within a twentieth of a spacing of the contour, which that drift
        # alone flips (a flip by round-off made resumed runs differ by 1e-6)
        oc = open_close(phi, grid, radius, signed)
        flipped = ((oc > 0) != (phi > 0)) & (np.abs(phi) > 0.05 * grid.h)
        if flipped.any() and np.any(oc > 0):
            phi, changed = np.where(flipped, oc, phi), True
    if min_area > 0.0:
        hs = holes(phi, grid)
        small = np.flatnonzero(hs.areas < min_area) + 1
        if small.size:
            phi, changed = _push(phi, np.isin(hs.labels, small), 1.0, grid.h), True
    isl = islands(phi, grid) if min_area > 0.0 or terminal is not None else None
    # one island, wired (or no wiring): never dropped, the whole electrode (nor its area read)
    if isl is not None and not (
        isl.count == 1 and (terminal is None or wired(phi, isl, terminal)[0])
    ):
        drop = isl.areas < min_area
        if terminal is not None:
            unwired = ~wired(phi, isl, terminal)
            if not np.any(~drop & ~unwired) and np.any(~drop):
                joined = _join(phi, grid, isl, drop, terminal, radius)
                if joined is not None:
                    phi, changed = joined, True
                    isl = islands(phi, grid)
                    drop = isl.areas < min_area
                    unwired = ~wired(phi, isl, terminal)
            if rejoin and np.any(~drop & ~unwired) and np.any(~drop & unwired):
                rejoined = _rejoin(phi, grid, isl, ~drop & unwired, ~unwired, terminal, radius)
                if rejoined is not None:
                    phi, changed = rejoined, True
                    isl = islands(phi, grid)
                    drop = isl.areas < min_area
                    unwired = ~wired(phi, isl, terminal)
            # unwired islands go once a wired one is left: a design with none wired (no
            # path to a terminal) is reported, not erased
            if np.any(~drop & ~unwired):
                if record is not None:
                    record["unwired_dropped"] = float(isl.areas[unwired & ~drop].sum())
                drop |= unwired
        if drop.all() and drop.size:
            drop[np.argmax(isl.areas)] = False  # never the whole electrode
        if drop.any():
            where = np.isin(isl.labels, np.flatnonzero(drop) + 1)
            phi, changed = _push(phi, where, -1.0, grid.h), True
    return reinitialize(phi, grid) if changed else phi


def measure(phi: np.ndarray, grid: Grid, terminal: np.ndarray | None, radius: float = 0.0) -> dict:
    """The features of a design (SI): islands and holes (count, smallest area), the
    unwired islands (count, total area; none without ``terminal``) and, for ``radius``
    > 0, the ``narrow_area`` of open/close by it."""
    isl, hs = islands(phi, grid), holes(phi, grid)
    unwired = ~wired(phi, isl, terminal) if terminal is not None else np.zeros(isl.count, bool)
    return {
        "islands": isl.count,
        "smallest_island": float(isl.areas.min()) if isl.count else 0.0,
        "holes": hs.count,
        "smallest_hole": float(hs.areas.min()) if hs.count else 0.0,
        "unwired_islands": int(unwired.sum()),
        "unwired_area": float(isl.areas[unwired].sum()),
        "narrow_area": narrow_area(phi, grid, radius),
    }
