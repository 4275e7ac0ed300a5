"""Fabrication masks of the electrode: closed polylines in millimetres, as SVG and DXF.

The electrodes are painted on the prestretched membrane (paper Section VI-B), so by default
the outline is mapped from the reference configuration by ``x = X + u_pre(X)``; for the
rigid-frame equibiaxial prestretch that is ``lambda_p X`` (see ``prestretch_map``). Outer
boundaries are counter-clockwise, holes separate clockwise closed polylines. A minimum
feature size removes electrode slivers and islands, and gaps and holes, narrower than it
(morphological opening then closing of the signed distance function).

DXF layers: ``ELECTRODE`` (outer boundaries), ``HOLES`` (holes), ``FRAME`` (the membrane's
outline, i.e. the inner edge of the frame), ``FRAME_HOLES`` (the membrane's holes, if any),
``TARGETS`` (small crosses at the target points) and, with glued bodies, ``BODIES`` (their
outlines, mapped like the electrode). A membrane other than today's square has its outline
and holes mapped like the electrode (with free edges the solved prestretched state places
them) and the electrode clipped to the mapped membrane.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

from dea_fenicsx import levelset
from dea_fenicsx.app import polylines
from dea_fenicsx.config import Config

log = logging.getLogger(__name__)

CONFIGURATIONS = ("prestretched", "reference")
#: The DXF header's custom property that records the mask's configuration: a frame with
#: free edges is the solved state's, whose extent the reader cannot tell from the outline.
CONFIGURATION_VAR = "DEA_CONFIGURATION"
#: The mask's coordinates (mm) are drawn to this many decimals (``electrode_mask``): the
#: solved map's round-off (1e-15 mm, one rank count or another) does not reach GEOS's
#: buffers of the mask's checks and repair, which made it a narrow gap at a frame corner on
#: two ranks only (pure-shear's intuitive mask at 20 x 20: sharp 0.93961 against 0.94031 mm).
MM_DECIMALS = 9
Mapping = Callable[[np.ndarray], np.ndarray]


def ring_area(r: np.ndarray) -> float:
    """Signed (shoelace) area of a closed ring ``(k, 2)``: positive counter-clockwise."""
    x, y = r[:, 0], r[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def signed_distance(phi: np.ndarray, grid: levelset.Grid) -> np.ndarray:
    """Signed distance (m) of the grid nodes to the marching-squares contour of ``phi``.

    The contour segments are sampled every 1/20 grid spacing and the nearest sample found
    with a k-d tree (error below 1/40 of a spacing). Unlike fast marching this has no
    first-order error next to the contour, which matters when a level set is shifted by
    less than a spacing. Contour pieces along the edge of the grid are not boundaries of
    features (the electrode runs up to the frame) and are left out.
    """
    from scipy.spatial import cKDTree

    phi = grid.check(phi)
    far = float(np.hypot(grid.x[-1] - grid.x[0], grid.y[-1] - grid.y[0]))
    rings = levelset.contours(phi, grid)
    a = np.vstack([r[:-1] for r in rings]) if rings else np.zeros((0, 2))
    b = np.vstack([r[1:] for r in rings]) if rings else np.zeros((0, 2))
    h = min(grid.dx, grid.dy)
    edge = np.zeros(len(a), dtype=bool)
    for k, (lo, hi) in enumerate(((grid.x[0], grid.x[-1]), (grid.y[0], grid.y[-1]))):
        for v in (lo, hi):
            edge |= (np.abs(a[:, k] - v) < 1e-9 * h) & (np.abs(b[:, k] - v) < 1e-9 * h)
    a, b = a[~edge], b[~edge]
    if len(a) == 0:
        return np.where(phi > 0, far, -far)
    n = np.maximum(1, np.ceil(20 * np.linalg.norm(b - a, axis=1) / h).astype(int))
    seg = np.repeat(np.arange(len(a)), n + 1)
    t = np.concatenate([np.linspace(0.0, 1.0, k + 1) for k in n])
    samples = a[seg] + t[:, None] * (b - a)[seg]
    dist, _ = cKDTree(samples).query(np.column_stack([grid.X.ravel(), grid.Y.ravel()]))
    return np.where(phi > 0, 1.0, -1.0) * dist.reshape(phi.shape)


def opening(phi: np.ndarray, grid: levelset.Grid, radius: float) -> np.ndarray:
    """Morphological opening of ``{phi > 0}`` by a disk of ``radius`` (m).

    The eroded set ``{d > r}`` (``d`` the exact signed distance) is dilated by ``r`` through
    its own signed distance ``d_E``. Nodes of the original set with
    ``g = d_E + r + tol < 0`` (``tol`` a quarter grid spacing) take the value ``g``; all other
    nodes keep ``phi``, so that the boundary stays exactly where it was wherever a disk of
    radius ``r`` fits inside, and nothing is added.
    """
    if radius <= 0 or not np.any(phi > 0):
        return phi
    tol = 0.25 * min(grid.dx, grid.dy)
    eroded = signed_distance(phi, grid) - radius
    if not np.any(eroded > 0):
        return np.minimum(phi, -tol)
    g = signed_distance(eroded, grid) + radius + tol
    return np.where((phi > 0) & (g < 0), g, phi)


def open_close(phi: np.ndarray, grid: levelset.Grid, radius: float) -> np.ndarray:
    """Remove features narrower than ``2 radius`` (m) from ``{phi > 0}``.

    Opening removes electrode islands and slivers; closing (the opening of the complement)
    fills holes and gaps. Parts of the boundary that no feature touches keep their place.
    """
    return -opening(-opening(phi, grid, radius), grid, radius)


@dataclass
class Mask:
    """An electrode outline in millimetres, in one configuration."""

    configuration: str
    outers: list[np.ndarray] = field(default_factory=list)  # closed, counter-clockwise
    holes: list[np.ndarray] = field(default_factory=list)  # closed, clockwise
    frame_half_mm: float = 20.0
    targets_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    min_feature_mm: float = 0.0
    # the membrane's outline, then its holes, closed, in the same configuration (mm)
    membrane_mm: list[np.ndarray] = field(default_factory=list)
    # the glued bodies' outlines, closed, counter-clockwise, in the same configuration (mm)
    bodies_mm: list[np.ndarray] = field(default_factory=list)
    # today's square: the frame drawn as the square of frame_half_mm (else membrane_mm)
    square_frame: bool = True
    # the keep-out and keep-in zones: (kind, closed ring (mm)) in the same configuration
    zones_mm: list[tuple[str, np.ndarray]] = field(default_factory=list)
    # the area (mm^2) ``polylines.repair`` changed (removed plus added); None: as drawn
    repaired_mm2: float | None = None
    # the electrode's name among several (``[[electrodes]]``), for the messages; "": one
    name: str = ""

    @property
    def what(self) -> str:
        """The mask as messages name it: ``mask (prestretched)``, or with the electrode's
        name among several, ``mask 'left' (prestretched)``."""
        named = f" {self.name!r}" if self.name else ""
        return f"mask{named} ({self.configuration})"

    @property
    def membrane_area_mm2(self) -> float:
        """The membrane's area in this configuration (mm^2): outline minus holes."""
        if not self.membrane_mm:
            return (2 * self.frame_half_mm) ** 2
        outline, *holes = self.membrane_mm
        return abs(ring_area(outline)) - sum(abs(ring_area(h)) for h in holes)

    @property
    def free_area_mm2(self) -> float:
        """The area the electrode's fraction is of (mm^2): the membrane's less its glued
        bodies' (never electrode), as the optimiser's and ``result.json``'s fractions."""
        return self.membrane_area_mm2 - sum(abs(ring_area(b)) for b in self.bodies_mm)

    @property
    def area_mm2(self) -> float:
        """Enclosed electrode area (mm^2): outer areas minus hole areas."""
        return sum(abs(ring_area(r)) for r in self.outers) - sum(
            abs(ring_area(r)) for r in self.holes
        )

    @property
    def rings(self) -> list[np.ndarray]:
        """All closed polylines, outer boundaries first."""
        return self.outers + self.holes


def clip_to_membrane(mask: Mask) -> None:
    """Cut the mask's electrode to its membrane (``membrane_mm``, same configuration):
    outer boundaries counter-clockwise, holes clockwise, as before."""
    from shapely.geometry.polygon import orient

    outline, *holes = mask.membrane_mm
    region = shapely.Polygon(outline, holes).buffer(0)
    electrode = shapely.Polygon()
    for r in mask.outers:
        electrode = electrode.union(shapely.Polygon(r).buffer(0))
    for r in mask.holes:
        electrode = electrode.difference(shapely.Polygon(r).buffer(0))
    cut = electrode.intersection(region)
    parts = [g for g in getattr(cut, "geoms", [cut]) if g.geom_type == "Polygon" and g.area > 0]
    mask.outers, mask.holes = [], []
    for poly in parts:
        poly = orient(poly, sign=1.0)
        mask.outers.append(np.asarray(poly.exterior.coords, dtype=float))
        mask.holes += [np.asarray(h.coords, dtype=float) for h in poly.interiors]


def membrane_ring(ring, spacing: float = 0.0) -> np.ndarray:
    """A ``geometry.Ring`` of the membrane as a closed polyline (m); circles as 256-gons.

    ``spacing`` > 0 splits longer edges (a free straight edge does not stay straight
    under the prestretch map)."""
    curve = ring.polygon.exterior
    if spacing > 0:
        curve = shapely.segmentize(curve, spacing)
    return np.asarray(curve.coords, dtype=float)


def homogeneous_map(prestretch: float) -> Mapping:
    """``x = lambda_p X``: the prestretched configuration of the framed membrane."""
    return lambda X: prestretch * np.asarray(X)


#: A reference point lies on a clamped part of the membrane's edge when it is this close
#: to it (a fraction of the membrane's size): the contour's and the outline's vertices
#: there lie on it to round-off.
ON_CLAMP = 1e-9


def prestretch_map(state) -> Mapping:
    """``x = X + u_pre(X)`` with the solved prestretched displacement of ``state``.

    Where that is the frame's map (``Config.homogeneous_prestretch``), the frame's
    ``diag(lambda_x, lambda_y) X`` itself, without a solve: the solved field is it to the
    solver's tolerance, with a round-off that differs from one rank count to the next, and the
    drawing's repair (``polylines.repair``) takes some of its decisions at round-off (a
    3-iteration Case I design at 10 x 10: 1e-3 mm^2 of mask apart, one rank or two).
    Else collective: the returned function must be called on all ranks with the same points.
    Points on a clamped part of the edge (``ON_CLAMP``) are placed by the frame's
    ``diag(lambda_x, lambda_y) X``, the clamp's own boundary condition, exactly: the
    solved field's evaluation there errs by round-off (1e-14 mm), which put the mask's
    frame beside the electrode's contact vertices on it and drew a sliver of gap along the
    frame, a neck of electrode to the check (the plate's electrode A: 1.2e-4 mm). Points
    found in no cell (round-off at the edge, or just off a curved edge) use the frame's
    map too when every boundary part is clamped, else the solved displacement of their
    closest cell (a free edge is not where the frame is).
    """
    from dolfinx import fem

    from dea_fenicsx.app.post import point_values
    from dea_fenicsx.geometry import terminal_curves

    frame = np.asarray(state.cfg.stretches)
    if state.cfg.homogeneous_prestretch:
        return lambda X: np.asarray(X, dtype=float) * frame
    state.reference_prestretch()  # a march's at t = 0 for a viscoelastic membrane
    u_pre = fem.Function(state.V)
    u_pre.x.array[:] = state.w_pre[state.V_to_W]
    membrane = state.cfg.membrane
    free = not all(p.clamped for p in membrane.parts)
    clamps = terminal_curves(membrane)
    x0, y0, x1, y1 = membrane.bounds
    tol = ON_CLAMP * max(x1 - x0, y1 - y0)

    def mapping(X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        u = point_values(u_pre, X, nearest=free)[:, :2]
        x = X + u
        bad = ~np.all(np.isfinite(x), axis=1)
        if not clamps.is_empty and len(X):
            bad |= shapely.distance(shapely.points(X.reshape(-1, 2)), clamps) <= tol
        x[bad] = X[bad] * frame  # the frame's diag(lambda_x, lambda_y) X
        return x

    return mapping


def electrode_mask(
    grid: levelset.Grid,
    phi: np.ndarray,
    cfg: Config,
    configuration: str = "prestretched",
    min_feature_mm: float = 0.0,
    mapping: Mapping | None = None,
    clean: bool = True,
    name: str = "",
) -> Mask:
    """The electrode ``{phi > 0}`` as closed polylines (mm) in ``configuration``.

    Args:
        grid, phi: The design (reference configuration, m).
        cfg: The configuration (prestretch, membrane size, targets).
        configuration: ``"prestretched"`` (default; where the electrode is painted) or
            ``"reference"``.
        min_feature_mm: Minimum feature size (mm, in the mask's configuration): electrode
            parts and gaps narrower than it are removed; islands and holes of smaller area
            than a disk of that diameter are dropped. 0 keeps the design as is.
        mapping: Reference (m) -> prestretched (m) point map; default ``lambda_p X``. A
            collective mapping (``prestretch_map``) must be used on all ranks.
        clean: No grid-scale zig-zag (``polylines.clean_mask``), and, where the drawing has
            a part, gap, island or hole under the loop's limits (``Config.feature_limits``),
            repaired (``polylines.repair``); False: the contour's vertices.
        name: The electrode's name among several (``Mask.name``: its messages say it).
    """
    if clean:  # the polylines drawn, then cleaned
        drawn = electrode_mask(grid, phi, cfg, configuration, min_feature_mm, mapping, False, name)
        return _cleaned(drawn, grid, cfg)
    if configuration not in CONFIGURATIONS:
        raise ValueError(f"configuration must be one of {CONFIGURATIONS}, not {configuration!r}")
    if min_feature_mm < 0:
        raise ValueError(f"minimum feature size must be >= 0 mm, got {min_feature_mm}")
    pre = configuration == "prestretched"
    scale = cfg.prestretch if pre else 1.0
    square_frame, solved = cfg.is_default_membrane, pre and mapping is not None
    if not pre:
        mapping = homogeneous_map(1.0)
    elif mapping is None:  # the frame's diag(lambda_x, lambda_y) X
        mapping = homogeneous_map(scale) if square_frame else cfg.membrane.frame_map
    # a feature of the mask's configuration is at least this wide in the reference one
    radius_ref = 0.5 * min_feature_mm * 1e-3 / (min(cfg.stretches) if pre else 1.0)
    if radius_ref > 0:
        phi = open_close(phi, grid, radius_ref)
    min_area = np.pi * (0.5 * min_feature_mm) ** 2
    polys = levelset.polygons(phi, grid)
    # an outline membrane's edges every grid spacing, so that they follow the map
    spacing = 0.0 if square_frame else min(grid.dx, grid.dy)
    membrane = [membrane_ring(r, spacing) for r in (cfg.membrane.outline, *cfg.membrane.holes)]
    bodies, inside = _body_rings(cfg, spacing, solved)
    zones = [membrane_ring(z.ring, min(grid.dx, grid.dy)) for z in cfg.zones]
    # one call of the (possibly collective) mapping for all points
    targets = np.array([t.point for t in cfg.targets]).reshape(-1, 2)
    # an outline membrane's targets move with it (its free edges, the solved state)
    rings = [r for outer, hs in polys for r in [outer, *hs]] + membrane + inside + zones
    rings += [] if square_frame else [targets]
    sizes = [len(r) for r in rings]
    pts = np.vstack(rings) if rings else np.zeros((0, 2))
    mapped = np.round(mapping(pts) * 1e3, MM_DECIMALS) if len(pts) else pts
    mapped_rings = np.split(mapped, np.cumsum(sizes)[:-1]) if rings else []
    if not square_frame:
        targets_mm = mapped_rings.pop()
    zones_mm = _pop_last(mapped_rings, len(zones))
    out = Mask(
        configuration=configuration,
        frame_half_mm=cfg.half * scale * 1e3,
        targets_mm=targets * scale * 1e3 if square_frame else targets_mm,
        min_feature_mm=min_feature_mm,
        square_frame=square_frame,
        name=name,
    )
    out.bodies_mm = _bodies_mm(bodies, inside, _pop_last(mapped_rings, len(bodies)))
    _set_membrane(out, mapped_rings[len(mapped_rings) - len(membrane) :])
    out.zones_mm = [(z.kind, r) for z, r in zip(cfg.zones, zones_mm, strict=True)]
    _add_electrode(out, polys, mapped_rings, min_area)
    if not square_frame:
        clip_to_membrane(out)
    return out


def _body_rings(cfg: Config, spacing: float, solved: bool) -> tuple[list, list]:
    """The glued bodies' outlines (m) and the points whose displacement places them: with
    the ``solved`` prestretch a circle's points moved inwards by twice the sagitta of the
    mesh's chords of it (``h^2 / 8 R``, at most ``R / 4``), in the body's own cells. On the
    true circle, between the mesh's vertices, they lay in the membrane's cells and took its
    stretch: a puck of radius 4 mm at 18 x 18 was drawn scalloped by 0.75 mm."""
    x0, y0, x1, y1 = cfg.membrane.bounds
    h = max(x1 - x0, y1 - y0) / cfg.mesh_n  # ``state.meshing.element_size``
    bodies, inside = [], []
    for b in cfg.bodies:
        ring = membrane_ring(b.ring, spacing)
        bodies.append(ring)
        if not (solved and b.ring.is_circle):
            inside.append(ring)  # a polygon's vertices are the mesh's: its edges its own
            continue
        c, r = np.asarray(b.ring.center, dtype=float), b.ring.radius
        depth = min(h**2 / (4 * r), 0.25 * r)
        inside.append(c + (ring - c) * (1.0 - depth / r))
    return bodies, inside


def _bodies_mm(bodies: list, inside: list, mapped: list) -> list[np.ndarray]:
    """The bodies' outlines placed (mm): each point moved by its ``inside`` point's mapped
    displacement (the mapped points themselves where they are the outline's),
    counter-clockwise."""
    out = [
        m if i is b else b * 1e3 + (m - i * 1e3)
        for b, i, m in zip(bodies, inside, mapped, strict=True)
    ]
    return [b if ring_area(b) > 0 else b[::-1] for b in out]


def _cleaned(drawn: Mask, grid: levelset.Grid, cfg: Config) -> Mask:
    """``drawn`` cleaned at the grid spacing of its configuration (``polylines.clean_mask``)
    and, where it has a part, gap, island or hole under the loop's limits
    (``Config.feature_limits``), repaired (``polylines.repair``)."""
    stretch = min(cfg.stretches) if drawn.configuration == "prestretched" else 1.0
    cleaned = polylines.clean_mask(drawn, min(grid.dx, grid.dy) * 1e3 * stretch)
    min_feature, min_area = cfg.feature_limits(drawn.configuration)
    return polylines.repair(cleaned, min_feature * 1e3, min_area * 1e6)


def _set_membrane(out: Mask, rings: list[np.ndarray]) -> None:
    """The mask's membrane from its mapped outline and holes (``rings``, in that order)."""
    outline, *holes = rings
    if out.square_frame:  # the square the DXF's FRAME draws, not its corners mapped with
        # round-off: the electrode's vertices on the frame are snapped onto this edge
        a = out.frame_half_mm
        outline = np.array([(-a, -a), (a, -a), (a, a), (-a, a), (-a, -a)])
    else:  # the view's half width: the mapped membrane's extent
        out.frame_half_mm = float(np.max(np.abs(np.vstack([outline, *holes]))))
    # counter-clockwise outline, clockwise holes: a nonzero fill leaves the holes out
    out.membrane_mm = [outline if ring_area(outline) > 0 else outline[::-1]] + [
        h if ring_area(h) < 0 else h[::-1] for h in holes
    ]


def _pop_last(rings: list[np.ndarray], k: int) -> list[np.ndarray]:
    """The last ``k`` of ``rings``, removed from it (none for ``k = 0``)."""
    last = rings[len(rings) - k :] if k else []
    del rings[len(rings) - k :]
    return last


def _add_electrode(out: Mask, polys, mapped_rings: list[np.ndarray], min_area: float) -> None:
    """The mapped rings of ``polys`` (outer then holes each, in that order at the start of
    ``mapped_rings``) as the mask's outers (counter-clockwise) and holes (clockwise),
    those of an area below ``min_area`` (mm^2) dropped."""
    k = 0
    dropped = 0
    for _, hs in polys:
        outer = mapped_rings[k]
        holes = mapped_rings[k + 1 : k + 1 + len(hs)]
        k += 1 + len(hs)
        if min_area > 0 and abs(ring_area(outer)) < min_area:
            dropped += 1
            continue
        outer = outer if ring_area(outer) > 0 else outer[::-1]
        out.outers.append(outer)
        for h in holes:
            if min_area > 0 and abs(ring_area(h)) < min_area:
                dropped += 1
                continue
            out.holes.append(h if ring_area(h) < 0 else h[::-1])
    if dropped:
        log.debug("mask: dropped %d contours smaller than %g mm", dropped, out.min_feature_mm)


def _svg_frame(mask: Mask, margin: float) -> str:
    """The SVG element of the membrane's edge: the frame's square, or the membrane's
    outline and holes (``id="frame"``, unfilled)."""
    a = mask.frame_half_mm
    style = f'fill="none" stroke="#888" stroke-width="{0.004 * a:.4f}"'
    if mask.square_frame:
        return (
            f'  <rect id="frame" x="{margin:.4f}" y="{margin:.4f}" width="{2 * a:.4f}" '
            f'height="{2 * a:.4f}" {style} />\n'
        )
    d = " ".join(
        "M " + " L ".join(f"{x + a + margin:.4f},{a + margin - y:.4f}" for x, y in r[:-1]) + " Z"
        for r in mask.membrane_mm
    )
    return f'  <path id="frame" d="{d}" {style} />\n'


def write_svg(mask: Mask, path: Path) -> Path:
    """SVG in millimetres (y up, as in the design), even-odd filled electrode, frame outline."""
    a = mask.frame_half_mm
    margin = 0.05 * a
    size = 2 * (a + margin)

    def coords(r: np.ndarray) -> str:
        # SVG's y axis points down: flip, origin at the top-left corner of the view box
        pts = [f"{x + a + margin:.4f},{a + margin - y:.4f}" for x, y in r[:-1]]
        return "M " + " L ".join(pts) + " Z"

    d = " ".join(coords(r) for r in mask.rings)
    cross = 0.02 * a
    marks = "".join(
        f'<path d="M {x + a + margin - cross:.4f},{a + margin - y:.4f} h {2 * cross:.4f} '
        f'M {x + a + margin:.4f},{a + margin - y - cross:.4f} v {2 * cross:.4f}" />'
        for x, y in mask.targets_mm
    )
    svg = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{size:.4f}mm" height="{size:.4f}mm" '
        f'viewBox="0 0 {size:.4f} {size:.4f}">\n'
        f"  <title>electrode mask, {mask.configuration} configuration, mm; "
        f"area {mask.area_mm2:.3f} mm^2</title>\n"
        f"{_svg_frame(mask, margin)}"
        f'  <path id="electrode" d="{d}" fill="black" fill-rule="evenodd" stroke="none" />\n'
        f'  <g id="targets" stroke="red" stroke-width="{0.004 * a:.4f}" fill="none">{marks}</g>\n'
        "</svg>\n"
    )
    path = Path(path)
    path.write_text(svg)
    return path


def _write_dxf(path: Path, layers, frame: Mask) -> Path:
    """DXF (R2010, millimetres): ``layers`` of ``(name, colour, closed rings)``, the
    layer ``BODIES`` (with bodies), then ``FRAME`` (the membrane's outline), ``FRAME_HOLES``
    (its holes, if any) and ``TARGETS`` (crosses) of ``frame``; the header's
    ``CONFIGURATION_VAR`` records ``frame``'s configuration."""
    import ezdxf

    doc = ezdxf.new("R2010", setup=False)
    doc.units = ezdxf.units.MM
    doc.header["$MEASUREMENT"] = 1
    doc.header.custom_vars.append(CONFIGURATION_VAR, frame.configuration)
    bodies = [("BODIES", 2, frame.bodies_mm)] if frame.bodies_mm else []
    layers = [*layers, *bodies]
    a = frame.frame_half_mm
    if frame.square_frame:
        edges = [("FRAME", 8, [np.array([(-a, -a), (a, -a), (a, a), (-a, a), (-a, -a)])])]
    else:
        outline, *holes = frame.membrane_mm
        edges = [("FRAME", 8, [outline])] + ([("FRAME_HOLES", 9, holes)] if holes else [])
    for name, colour, _ in [*layers, *edges]:
        doc.layers.add(name, color=colour)
    doc.layers.add("TARGETS", color=3)
    msp = doc.modelspace()
    for layer, _, rings in [*layers, *edges]:
        for r in rings:
            msp.add_lwpolyline(r[:-1].tolist(), close=True, dxfattribs={"layer": layer})
    c = 0.02 * a
    for x, y in frame.targets_mm:
        msp.add_line((x - c, y), (x + c, y), dxfattribs={"layer": "TARGETS"})
        msp.add_line((x, y - c), (x, y + c), dxfattribs={"layer": "TARGETS"})
    path = Path(path)
    doc.saveas(path)
    return path


def write_dxf(mask: Mask, path: Path) -> Path:
    """DXF (R2010, millimetres) of the closed polylines on layers ELECTRODE and HOLES."""
    return _write_dxf(path, [("ELECTRODE", 7, mask.outers), ("HOLES", 1, mask.holes)], mask)


def write_masks(mask: Mask, folder: Path, stem: str = "mask") -> list[Path]:
    """``stem.svg`` and ``stem.dxf`` in ``folder`` (call on one rank)."""
    folder = Path(folder)
    return [write_svg(mask, folder / f"{stem}.svg"), write_dxf(mask, folder / f"{stem}.dxf")]


# -- several electrodes ------------------------------------------------------------------
#: Fill colours of several electrodes (pattern pictures and SVG groups), in their order.
ELECTRODE_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")


def electrode_masks(
    grid: levelset.Grid,
    phis,
    cfg: Config,
    configuration: str = "prestretched",
    min_feature_mm: float = 0.0,
    mapping: Mapping | None = None,
) -> dict[str, Mask]:
    """``electrode_mask`` of each electrode of ``cfg.electrodes``, by name."""
    return {
        e.name: electrode_mask(grid, phi, cfg, configuration, min_feature_mm, mapping, name=e.name)
        for e, phi in zip(cfg.electrodes, phis, strict=True)
    }


def write_electrodes_svg(masks: dict[str, Mask], path: Path) -> Path:
    """SVG (mm) with one group ``electrode_<name>`` per electrode, each its own colour."""
    first = next(iter(masks.values()))
    a = first.frame_half_mm
    margin = 0.05 * a
    size = 2 * (a + margin)

    def coords(r: np.ndarray) -> str:
        pts = [f"{x + a + margin:.4f},{a + margin - y:.4f}" for x, y in r[:-1]]
        return "M " + " L ".join(pts) + " Z"

    groups = "".join(
        f'  <g id="electrode_{name}" fill="{ELECTRODE_COLOURS[i % len(ELECTRODE_COLOURS)]}">'
        f'<path d="{" ".join(coords(r) for r in m.rings)}" fill-rule="evenodd" stroke="none" />'
        "</g>\n"
        for i, (name, m) in enumerate(masks.items())
    )
    svg = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{size:.4f}mm" height="{size:.4f}mm" '
        f'viewBox="0 0 {size:.4f} {size:.4f}">\n'
        f"  <title>electrode masks ({', '.join(masks)}), {first.configuration} "
        "configuration, mm</title>\n"
        f"{_svg_frame(first, margin)}"
        f"{groups}</svg>\n"
    )
    path = Path(path)
    path.write_text(svg)
    return path


def write_electrodes_dxf(masks: dict[str, Mask], path: Path) -> Path:
    """DXF (R2010, mm): layers ``ELECTRODE_<name>`` and ``HOLES_<name>`` per electrode,
    ``FRAME`` and ``TARGETS``."""
    layers = []
    for i, (name, m) in enumerate(masks.items()):
        layers += [(f"ELECTRODE_{name}", 5 + i, m.outers), (f"HOLES_{name}", 1, m.holes)]
    return _write_dxf(path, layers, next(iter(masks.values())))
