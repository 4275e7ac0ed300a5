"""Geometry of the zero contour: the exact area of the marching-squares region, the
contours and the polygons with holes.
"""

from __future__ import annotations

import numpy as np

from dea_fenicsx.base.roots import illinois
from dea_fenicsx.levelset.grid import Grid

_CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
_NEXT = np.array([1, 2, 3, 0])  # corner k + 1, the end of edge k
_PREV = np.array([3, 0, 1, 2])
# the crossing of edge k at the fraction t: (_EDGE_X + _EDGE_DX t, _EDGE_Y + _EDGE_DY t)
_EDGE_X, _EDGE_DX = np.array([0.0, 1.0, 1.0, 0.0]), np.array([1.0, 0.0, -1.0, 0.0])
_EDGE_Y, _EDGE_DY = np.array([0.0, 0.0, 1.0, 1.0]), np.array([0.0, 1.0, 0.0, -1.0])


# marching squares, shared with the reinitialisation's seeds
def _has_contour(phi: np.ndarray) -> bool:
    return bool(np.any(phi > 0)) and bool(np.any(phi <= 0))


def _cut_cells(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cells crossed by the zero contour (corners on both sides of ``phi > 0``).

    Returns:
        ``(jy, jx, F, P)``: lower-left node indices of the cut cells, corner values ``F``
        ``(m, 4)`` counter-clockwise from ``(x_jx, y_jy)`` and their signs ``P = F > 0``.
    """
    pos = phi > 0
    c0, c1, c2, c3 = pos[:-1, :-1], pos[:-1, 1:], pos[1:, 1:], pos[1:, :-1]
    cut = (c0 | c1 | c2 | c3) & ~(c0 & c1 & c2 & c3)
    jy, jx = np.nonzero(cut)
    nx = phi.shape[1]
    # the four corners in one gather of the flat array
    F = phi.ravel()[(jy * nx + jx)[:, None] + np.array([0, 1, nx + 1, nx])]
    return jy, jx, F, F > 0


def _edge_fractions(F: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crossing flags ``C`` and fractions ``t`` along the cell edges ``k -> k + 1``."""
    Fn = np.roll(F, -1, axis=1)
    C = P != np.roll(P, -1, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(C, F / (F - Fn), 0.0)
    return C, t


def _segments(
    grid: Grid, jy: np.ndarray, jx: np.ndarray, F: np.ndarray, P: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Marching-squares segments of the cut cells, endpoints ``A``, ``B`` of shape (m, 2, 2).

    Slot 1 repeats slot 0 unless the cell is a saddle; saddles are resolved by the sign of
    the bilinear value at the centre (mean of the corners), as in :func:`exact_area`.
    """
    m = F.shape[0]
    C, t = _edge_fractions(F, P)
    E = _CORNERS[None] + t[..., None] * (np.roll(_CORNERS, -1, axis=0) - _CORNERS)[None]
    E[..., 0] = grid.x[jx][:, None] + E[..., 0] * grid.dx
    E[..., 1] = grid.y[jy][:, None] + E[..., 1] * grid.dy
    order = np.argsort(~C, axis=1, kind="stable")  # crossing edges first
    r = np.arange(m)
    A = np.empty((m, 2, 2))
    B = np.empty((m, 2, 2))
    A[:, 0] = A[:, 1] = E[r, order[:, 0]]
    B[:, 0] = B[:, 1] = E[r, order[:, 1]]
    sad = C.all(axis=1)
    if np.any(sad):
        # connected (centre > 0) cuts off the negative corners k with (e_{k-1}, e_k), else
        # the positive ones: pairing (e0, e1), (e2, e3) iff corner 1 is cut off
        p01 = P[sad, 0] == (F[sad].mean(axis=1) > 0)
        Es = E[sad]
        w = p01[:, None]
        A[sad, 0] = np.where(w, Es[:, 0], Es[:, 3])
        B[sad, 0] = np.where(w, Es[:, 1], Es[:, 0])
        A[sad, 1] = np.where(w, Es[:, 2], Es[:, 1])
        B[sad, 1] = np.where(w, Es[:, 3], Es[:, 2])
    return A, B


def exact_area(phi: np.ndarray, grid: Grid) -> float:
    """Area of ``{phi > 0}`` reconstructed by marching squares (m^2).

    In each cell the contour crosses the edges where the linearly interpolated ``phi``
    vanishes and joins the crossings by straight segments; ambiguous (saddle) cells are
    resolved by the bilinear value at the cell centre (mean of the corners), as in
    :func:`contours`. The area is the exact area of that polygonal region, computed cell by
    cell by Green's theorem (``cut_cell_areas``, vectorised over the cut cells). With the grid's
    ``region``, of the electrode cut to the membrane (``Grid.confine``).
    """
    phi = grid.confine(grid.check(phi))
    pos = phi > 0
    full = int(np.count_nonzero(pos[:-1, :-1] & pos[:-1, 1:] & pos[1:, 1:] & pos[1:, :-1]))
    cut = cut_cell_areas(phi)
    return (full + float(np.sum(cut[2]))) * grid.cell_area


def cut_cell_areas(
    phi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The part of each cut cell inside ``{phi > 0}`` (in cells), as :func:`exact_area`
    sums it; the islands' areas (``features``) share it out by the corners.

    The part is the polygon of the cell's positive corners and the contour's crossings;
    its area is Green's half the integral of ``x dy - y dx`` around it, in cell units
    (a few array operations on the cut cells instead of the polygon's vertices): edges 0
    and 3 of the cell lie on the axes and add nothing, edges 1 and 2 their lengths inside
    the part, and each contour segment, from the crossing where the part ends (corner
    ``k`` inside, ``k + 1`` not) to the one where it begins, the cross product of its end
    points. A saddle read as one region (centre inside) has two segments, each from edge
    ``k`` to edge ``k + 1``; a saddle read as two corners is their two triangles.

    Returns:
        ``(jy, jx, a, P, separate, corner)``: the cut cells' lower-left nodes, their areas,
        the corners' signs ``P`` (m, 4), whether the cell is a saddle read as two corners,
        and for those the triangle at each positive corner (m, 4; they sum to ``a``).
    """
    jy, jx, F, P = _cut_cells(np.asarray(phi, dtype=float))  # corners from (x_i, y_j)
    if F.shape[0] == 0:
        empty = np.zeros((0, 4))
        return jy, jx, np.zeros(0), P, np.zeros(0, dtype=bool), empty
    Pn = P[:, _NEXT]
    ends = P & ~Pn  # the region ends on edge k -> k + 1
    begins = Pn & ~P  # and begins there
    cross = ends | begins
    t = np.divide(F, F - F[:, _NEXT], out=np.zeros_like(F), where=cross)
    ex, ey = _EDGE_X + _EDGE_DX * t, _EDGE_Y + _EDGE_DY * t  # the crossings
    inside = np.where(ends, t, np.where(begins, 1.0 - t, P & Pn))  # of each edge
    x0, y0 = np.einsum("ij,ij->i", ends, ex), np.einsum("ij,ij->i", ends, ey)
    x1, y1 = np.einsum("ij,ij->i", begins, ex), np.einsum("ij,ij->i", begins, ey)
    contour = x0 * y1 - y0 * x1  # one segment, from where the region ends to where it begins
    sad = cross.all(axis=1)
    separate = np.zeros(sad.shape, dtype=bool)
    corner = np.zeros(F.shape)
    if np.any(sad):
        xs, ys = ex[sad], ey[sad]
        contour[sad] = np.einsum("ij,ij->i", ends[sad], xs * ys[:, _NEXT] - ys * xs[:, _NEXT])
        # saddles read as two corners: legs t_k and 1 - t_{k-1} at each positive corner k
        separate[sad] = F[sad].mean(axis=1) <= 0  # as the contours read it (``_segments``)
        corner = np.where(P & separate[:, None], t * (1.0 - t[:, _PREV]), 0.0)
    a = np.where(separate, np.sum(corner, axis=1), inside[:, 1] + inside[:, 2] + contour)
    a *= 0.5
    corner *= 0.5
    return jy, jx, a, P, separate, corner


def _ring_area(r: np.ndarray) -> float:
    x, y = r[:, 0], r[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _closed(r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    if r.shape[0] and not np.array_equal(r[0], r[-1]):
        r = np.vstack([r, r[:1]])
    return r


def polygons(phi: np.ndarray, grid: Grid) -> list[tuple[np.ndarray, list[np.ndarray]]]:
    """The electrode ``{phi > 0}`` as polygons with holes (marching squares, contourpy).

    Returns:
        A list of ``(outer, holes)``: ``outer`` a closed ring ``(k, 2)`` in metres
        (first point repeated at the end, counter-clockwise), ``holes`` a list of closed
        clockwise rings. Where the electrode touches the edge of the grid, the rings run along
        that edge, so every ring is closed. With the grid's ``region``, the electrode cut
        to the membrane (``Grid.confine``), as :func:`exact_area` measures it.
    """
    import contourpy

    phi = grid.confine(grid.check(phi))
    if not np.any(phi > 0):
        return []
    upper = float(np.max(phi)) + 1.0
    gen = contourpy.contour_generator(
        grid.x, grid.y, phi, name="serial", fill_type=contourpy.FillType.OuterOffset
    )
    pts_list, offs_list = gen.filled(0.0, upper)
    out: list[tuple[np.ndarray, list[np.ndarray]]] = []
    for pts, offs in zip(pts_list, offs_list, strict=True):
        rings = [_closed(pts[offs[k] : offs[k + 1]]) for k in range(len(offs) - 1)]
        rings = [r for r in rings if r.shape[0] >= 4]
        if not rings:
            continue
        outer = rings[0] if _ring_area(rings[0]) > 0 else rings[0][::-1].copy()
        hs = [r if _ring_area(r) < 0 else r[::-1].copy() for r in rings[1:]]
        out.append((outer, hs))
    return out


def contours(phi: np.ndarray, grid: Grid) -> list[np.ndarray]:
    """Closed polylines ``(k, 2)`` (metres) bounding ``{phi > 0}``; even-odd fill gives the region.

    Outer boundaries run counter-clockwise and hole boundaries clockwise; every ring is
    closed (first point repeated), along the edge of the grid where the electrode touches it.
    The enclosed area equals :func:`exact_area` (same marching-squares reconstruction).
    """
    rings: list[np.ndarray] = []
    for outer, hs in polygons(phi, grid):
        rings.append(outer)
        rings.extend(hs)
    return rings


def shift_to_area(
    phi: np.ndarray, grid: Grid, area: float, tol: float, reach: float = 1.0
) -> np.ndarray:
    """``phi + c`` with the constant ``c`` for which :func:`exact_area` is ``area`` (m^2).

    The area grows with ``c`` (about the perimeter times ``c`` for a signed distance): a
    secant search (``base.roots.illinois``) on a bracket grown from ``c = 0``, to within ``tol``
    (m^2). The volume correction after a reinitialisation, whose contour moves by a
    fraction of a grid spacing. Without a contour, or without a bracket within ``reach``
    grid spacings, ``phi`` is returned unchanged.
    """
    phi = grid.check(phi)

    def error(c: float) -> float:
        return exact_area(phi + c, grid) - area

    lo, a_lo = 0.0, error(0.0)
    if abs(a_lo) <= tol or not _has_contour(phi):
        return phi
    h = min(grid.dx, grid.dy)
    width, hi, a_hi = 1e-3 * h, 0.0, a_lo
    while width <= reach * h:
        hi = -width if a_lo > 0 else width
        a_hi = error(hi)
        if np.sign(a_hi) != np.sign(a_lo):
            break
        width *= 4.0
    else:
        return phi
    c = illinois(error, lo, a_lo, hi, a_hi, tol)
    return phi + c
