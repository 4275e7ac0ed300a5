"""Pictures of a design and its actuated membrane: pyvista (off screen) and matplotlib.

Collective functions (``gather_p1``, ``membrane_view``, ``deformed_membrane_png``) must be
called on every rank; they gather the distributed fields on rank 0. The drawing functions
(``comparison_png``, ``fields_png``, ``pattern_png``) work on gathered, plain numpy data
and are called on rank 0 only; the run's course (``history.png``, the animation) is
``app.evolution``'s.

Lengths are drawn in millimetres; the deformed pictures show the actuated membrane
``x = X + u`` (prestretch included), whose frame is the prestretched square.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import ufl
from dolfinx import plot

from dea_fenicsx.app.post import FIELD_MAPS, nodal, prestretched_split
from dea_fenicsx.state import MembraneState

ELECTRODE_COLOUR = "#c8a028"
MEMBRANE_COLOUR = "#e8eef4"


def gather_p1(state: MembraneState, fields: dict, cell_fields: dict | None = None) -> tuple | None:
    """Gather the P1 mesh and nodal fields on rank 0 (owned cells only).

    Args:
        state: The state (its mesh is distributed).
        fields: name -> UFL expression, interpolated into P1 before gathering.
        cell_fields: name -> DG0 ``fem.Function``, gathered as one value per cell.

    Returns:
        On rank 0 ``(points (n, 3), cells (m, k), vtk_cell_type, k, {name: values (n, c)},
        {name: cell values (m,)})``; None on the other ranks.
    """
    cell_fields = cell_fields or {}
    arrays = {name: nodal(state, expr, name) for name, expr in fields.items()}
    V = next(iter(arrays.values())).function_space
    topology, cell_types, geometry = plot.create_vtk_mesh(V)
    tdim = state.mesh.topology.dim
    n_owned = state.mesh.topology.index_map(tdim).size_local
    k = topology[0]
    cells = topology.reshape(-1, k + 1)[:n_owned, 1:]
    values = {name: f.x.array.reshape(len(geometry), -1) for name, f in arrays.items()}
    cvalues = {}
    for name, f in cell_fields.items():
        dofs = f.function_space.dofmap.list.array.reshape(-1)[:n_owned]
        cvalues[name] = f.x.array[dofs]
    gathered = state.comm.gather((geometry, cells, values, cvalues), root=0)
    if state.comm.rank != 0:
        return None
    points, conn, vals, offset = [], [], {n: [] for n in fields}, 0
    cvals = {n: [] for n in cell_fields}
    for geo, cel, val, cval in gathered:
        points.append(geo)
        conn.append(cel + offset)
        offset += len(geo)
        for n in fields:
            vals[n].append(val[n])
        for n in cell_fields:
            cvals[n].append(cval[n])
    points, conn = np.concatenate(points), np.concatenate(conn)
    merged = {n: np.concatenate(v) for n, v in vals.items()}
    cmerged = {n: np.concatenate(v) for n, v in cvals.items()}
    if len(gathered) > 1:
        # vertices shared by several ranks appear once each: merge them (continuous fields)
        scale = max(float(np.abs(points).max()), 1e-300)
        key = np.round(points / scale * 1e9).astype(np.int64)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        points, conn = points[first], inverse.reshape(-1)[conn]
        merged = {n: v[first] for n, v in merged.items()}
    return points, conn, int(cell_types[0]), k, merged, cmerged


@dataclass
class MembraneView:
    """Gathered plain data of one actuated membrane (rank 0), lengths in mm."""

    title: str
    x: np.ndarray  # (n, 3) actuated positions (mm)
    cells: np.ndarray  # (m, k) vertex indices
    cell_type: int  # VTK cell type
    colour: np.ndarray  # (n,) the colour field (mm)
    colour_label: str
    chi: np.ndarray  # (n,) electrode indicator
    targets: np.ndarray  # (M, 2) actuated target positions (mm)
    targets_pre: np.ndarray  # (M, 2) prestretched target positions (mm)
    directions: np.ndarray  # (M, 2)
    half_mm: float  # half side of the prestretched membrane (mm)
    cell_data: dict = field(default_factory=dict)
    outlines: list = field(default_factory=list)  # (n,) indicator of each of several electrodes
    body: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # (m,) glued

    def body_outline(self) -> np.ndarray:
        """The glued bodies' outlines, actuated (mm): ``cells_outline`` of their cells."""
        return cells_outline(self.x, self.cells, self.body)

    def triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """Triangles (for matplotlib) and the cell of each triangle."""
        k = self.cells.shape[1]
        if k == 3:
            return self.cells, np.arange(len(self.cells))
        # VTK quadrilaterals are counter-clockwise: split along the 0-2 diagonal
        c = self.cells
        tri = np.vstack([c[:, [0, 1, 2]], c[:, [0, 2, 3]]])
        return tri, np.concatenate([np.arange(len(c))] * 2)


def cells_outline(x: np.ndarray, cells: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """The edges (k, 2, 2) between the ``chosen`` cells (a mask of ``cells``, (m, k) vertex
    indices in the cell's order) and the others or the mesh's edge, at the points ``x``."""
    if not chosen.any():
        return np.zeros((0, 2, 2))
    c = cells[chosen]
    k = c.shape[1]
    edges = np.sort(np.vstack([c[:, [i, (i + 1) % k]] for i in range(k)]), axis=1)
    unique, count = np.unique(edges, axis=0, return_counts=True)
    return x[unique[count == 1]][:, :, :2]


def body_cells(state: MembraneState) -> dict:
    """The DG0 field whose zeros are the glued bodies' cells, as a ``gather_p1`` cell field
    (``PAINTABLE``; none without bodies)."""
    bodies = state.fields.bodies
    return {} if bodies is None else {PAINTABLE: bodies.paintable}


def colour_field(state: MembraneState):
    """The displacement shown as colour: ``T . (u - u_pre)`` when all targets share one
    direction, else ``|u - u_pre|``; returns ``(UFL expression (m), label)``."""
    u, _ = ufl.split(state.w)
    (u_pre, _), _ = prestretched_split(state)
    du = u - u_pre
    T = state.directions
    if np.allclose(T, T[0], atol=1e-12):
        t = ufl.as_vector([float(T[0][0]), float(T[0][1])])
        return ufl.dot(du, t), "U_T = T.(u - u_pre) (mm)"
    return ufl.sqrt(ufl.dot(du, du)), "|u - u_pre| (mm)"


#: The bodies' cells among a view's gathered cell fields (``StateBodies.paintable``).
PAINTABLE = "_paintable"


def membrane_view(
    state: MembraneState, title: str = "", cell_fields: dict | None = None
) -> MembraneView | None:
    """Gather the actuated membrane of the current state on rank 0 (None elsewhere); with
    several electrodes each one's indicator too (``outlines``: ``state.chi`` weighs each by
    its voltage, so an electrode off in a load case had no outline, and one level of their
    sum or largest breaks up in a gap narrower than a cell, where both are above a half).

    Collective.
    """
    u, _ = ufl.split(state.w)
    colour, label = colour_field(state)
    fields = {"u": u, "colour": colour, "chi": state.chi}
    several = len(state.indicators) > 1
    if several:
        fields.update({f"chi{i}": c for i, c in enumerate(state.indicators)})
    data = gather_p1(state, fields, {**(cell_fields or {}), **body_cells(state)})
    points_ref = np.array([t.point for t in state.cfg.targets])
    targets = points_ref + state.targets.values(state.w.x.array)
    targets_pre = points_ref + state.u_pre_targets
    if state.comm.rank != 0:
        return None
    points, cells, cell_type, _, vals, cvals = data
    paintable = cvals.pop(PAINTABLE, None)
    x = points.copy()
    x[:, :2] += vals["u"][:, :2]
    return MembraneView(
        title=title,
        x=x * 1e3,
        cells=cells,
        cell_type=cell_type,
        colour=vals["colour"][:, 0] * 1e3,
        colour_label=label,
        chi=vals["chi"][:, 0],
        outlines=[vals[f"chi{i}"][:, 0] for i in range(len(state.indicators))] if several else [],
        targets=targets * 1e3,
        targets_pre=targets_pre * 1e3,
        directions=np.array(state.directions, dtype=float),
        half_mm=state.cfg.membrane.framed_half * 1e3,
        cell_data=cvals,
        body=np.zeros(len(cells), dtype=bool) if paintable is None else paintable == 0.0,
    )


def _pv_grid(view: MembraneView):
    import pyvista as pv

    k = view.cells.shape[1]
    vtk_cells = np.hstack([np.full((len(view.cells), 1), k), view.cells]).ravel()
    grid = pv.UnstructuredGrid(vtk_cells, np.full(len(view.cells), view.cell_type), view.x)
    grid.point_data[view.colour_label] = view.colour
    grid.point_data["chi"] = view.chi
    return grid


def _quiet_vtk() -> None:
    """Off-screen rendering: no VTK warnings about a missing X display on stderr."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    try:
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    except ImportError:  # pragma: no cover - older VTK
        pass


def render_panel(view: MembraneView, clim: tuple[float, float], size: int = 800) -> np.ndarray:
    """pyvista (off screen) picture of one actuated membrane, as an RGB array. Rank 0.

    The colour field on the actuated membrane, the actuated electrode boundary (chi = 1/2,
    red), the glued bodies' outlines (black), the targets (white: actuated, black:
    prestretched position) and their directions (white arrows); the view spans ``1.05 x``
    the prestretched membrane.
    """
    import pyvista as pv

    _quiet_vtk()
    plotter = pv.Plotter(off_screen=True, window_size=(size, size), border=False)
    plotter.set_background("white")
    grid = _pv_grid(view)
    plotter.add_mesh(
        grid, scalars=view.colour_label, cmap="viridis", clim=clim, show_scalar_bar=False
    )
    boundary = grid.contour([0.5], scalars="chi")
    if boundary.n_points:
        plotter.add_mesh(boundary, color="red", line_width=3)
    outline = view.body_outline()
    if len(outline):  # the glued bodies, outlined in black
        ends = np.concatenate([outline, np.full((len(outline), 2, 1), 0.01)], axis=2)
        plotter.add_mesh(
            pv.line_segments_from_points(ends.reshape(-1, 3)), color="black", line_width=3
        )
    z = np.zeros((len(view.targets), 1))
    pre = pv.PolyData(np.hstack([view.targets_pre, z + 0.02]))
    plotter.add_mesh(pre, color="black", point_size=10, render_points_as_spheres=True)
    act = np.hstack([view.targets, z + 0.04])
    plotter.add_mesh(pv.PolyData(act), color="white", point_size=14, render_points_as_spheres=True)
    plotter.add_arrows(act, np.hstack([view.directions, z]), mag=0.18 * view.half_mm, color="white")
    plotter.enable_parallel_projection()
    plotter.camera_position = [(0.0, 0.0, 10 * view.half_mm), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)]
    plotter.camera.parallel_scale = 1.05 * view.half_mm
    image = plotter.screenshot(return_img=True)
    plotter.close()
    return np.asarray(image)


def shared_clim(views: list[MembraneView]) -> tuple[float, float]:
    """One colour range covering the colour fields of all views."""
    lo = min(float(v.colour.min()) for v in views)
    hi = max(float(v.colour.max()) for v in views)
    return lo, hi if hi > lo else lo + 1e-9


def comparison_png(
    views: list[MembraneView],
    path: Path,
    clim: tuple[float, float] | None = None,
    size: int = 700,
    title: str = "",
) -> Path:
    """Actuated membranes side by side on one colour scale (paper Fig. 4-7 e/f). Rank 0.

    Each panel is a pyvista rendering (``render_panel``); matplotlib adds the titles, the
    axes in mm and one shared colour bar.
    """
    from matplotlib import cm, colors

    clim = shared_clim(views) if clim is None else clim
    n = len(views)
    fig = _figure(4.6 * n + 0.9, 5.0)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, view in zip(axes, views, strict=True):
        image = render_panel(view, clim, size)
        e = 1.05 * view.half_mm
        ax.imshow(image, extent=(-e, e, -e, e), interpolation="antialiased")
        ax.set_title(view.title, fontsize=10)
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("y (mm)")
    sm = cm.ScalarMappable(norm=colors.Normalize(*clim), cmap="viridis")
    fig.colorbar(sm, ax=list(axes), shrink=0.85, label=views[0].colour_label)
    if title:
        fig.suptitle(title, fontsize=12)
    path = Path(path)
    fig.savefig(path)
    return path


def deformed_membrane_png(state: MembraneState, path: Path, title: str = "") -> Path | None:
    """PNG of the actuated membrane coloured by the directional voltage-induced displacement,
    with the deformed electrode boundary and the targets. Collective; rank 0 writes."""
    view = membrane_view(state, title)
    if state.comm.rank != 0:
        return None
    return comparison_png([view], path)


# --------------------------------------------------------------------------------------
# matplotlib pictures (rank 0)
# --------------------------------------------------------------------------------------


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=100, layout="constrained")


def _targets_on(ax, points_mm: np.ndarray, directions: np.ndarray, length: float) -> None:
    ax.plot(points_mm[:, 0], points_mm[:, 1], "o", ms=5, mfc="white", mec="red", zorder=5)
    ax.quiver(
        points_mm[:, 0],
        points_mm[:, 1],
        directions[:, 0] * length,
        directions[:, 1] * length,
        angles="xy",
        scale_units="xy",
        scale=1,
        color="red",
        width=0.008,
        zorder=6,
    )


def fields_png(view: MembraneView, path: Path, title: str = "") -> Path:
    """The Fig. 8 maps (six panels of ``FIELD_MAPS``) on the actuated membrane, the
    electrodes outlined in white, the glued bodies in black. Rank 0."""
    from matplotlib.collections import LineCollection
    from matplotlib.tri import Triangulation

    tri, cell_of = view.triangles()
    t = Triangulation(view.x[:, 0], view.x[:, 1], tri)
    names = [n for n in FIELD_MAPS if n in view.cell_data]
    ncol = 3
    nrow = int(np.ceil(len(names) / ncol))
    fig = _figure(4.2 * ncol, 3.7 * nrow + 0.3)
    axes = fig.subplots(nrow, ncol, squeeze=False)
    for ax, name in zip(axes.ravel(), names, strict=False):
        values = view.cell_data[name][cell_of]
        cmap = "inferno" if name.startswith("true_field") else "viridis"
        pc = ax.tripcolor(t, facecolors=values, cmap=cmap, shading="flat", rasterized=True)
        for chi in view.outlines or [view.chi]:
            ax.tricontour(t, chi, levels=[0.5], colors="white", linewidths=0.8)
        ax.add_collection(LineCollection(view.body_outline(), colors="black", linewidths=1.0))
        fig.colorbar(pc, ax=ax, shrink=0.85)
        ax.set_title(FIELD_MAPS[name][0], fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlim(-view.half_mm, view.half_mm)
        ax.set_ylim(-view.half_mm, view.half_mm)
        ax.tick_params(labelsize=8)
    for ax in axes.ravel()[len(names) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("x (mm)", fontsize=9)
    for ax in axes[:, 0]:
        ax.set_ylabel("y (mm)", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=12)
    path = Path(path)
    fig.savefig(path)
    return path


def draw_bodies(ax, mask) -> None:
    """The glued bodies of a ``mask.Mask`` (mm), grey and hatched: never electroded."""
    from matplotlib.patches import Polygon

    for ring in mask.bodies_mm:
        ax.add_patch(Polygon(ring[:-1], closed=True, fc="0.6", ec="0.2", lw=0.8, hatch="//"))


def draw_membrane(ax, mask) -> None:
    """The membrane of a ``mask.Mask`` (mm): its own outline with its holes left out (the
    square of ``frame_half_mm`` without them), its glued bodies, and its keep-out (red)
    and keep-in (blue) zones dashed."""
    from matplotlib.patches import PathPatch, Rectangle
    from matplotlib.path import Path as MPath

    a = mask.frame_half_mm
    if mask.membrane_mm:
        verts = np.vstack(mask.membrane_mm)
        codes = np.concatenate(
            [
                [MPath.MOVETO] + [MPath.LINETO] * (len(r) - 2) + [MPath.CLOSEPOLY]
                for r in mask.membrane_mm
            ]
        )
        ax.add_patch(PathPatch(MPath(verts, codes), fc=MEMBRANE_COLOUR, ec="0.3", lw=1.0))
    else:
        ax.add_patch(Rectangle((-a, -a), 2 * a, 2 * a, fc=MEMBRANE_COLOUR, ec="0.3", lw=1.0))
    draw_bodies(ax, mask)
    for kind, ring in mask.zones_mm:
        colour = "tab:red" if kind == "keep_out" else "tab:blue"
        ax.plot(*ring.T, ls="--", lw=1.0, color=colour, zorder=3)


def _draw_mask(ax, mask, targets: bool = True) -> None:
    """Electrode of a ``mask.Mask`` (mm) filled on the membrane (``draw_membrane``)."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MPath

    a = mask.frame_half_mm
    draw_membrane(ax, mask)
    rings = mask.rings
    if rings:
        verts = np.vstack(rings)
        codes = np.concatenate(
            [[MPath.MOVETO] + [MPath.LINETO] * (len(r) - 2) + [MPath.CLOSEPOLY] for r in rings]
        )
        ax.add_patch(PathPatch(MPath(verts, codes), fc=ELECTRODE_COLOUR, ec="k", lw=0.6))
    ax.set_xlim(-1.04 * a, 1.04 * a)
    ax.set_ylim(-1.04 * a, 1.04 * a)
    ax.set_aspect("equal")


def pattern_png(masks: list, directions: np.ndarray, path: Path, title: str = "") -> Path:
    """The electrode pattern, one panel per ``mask.Mask`` (e.g. reference and prestretched
    configuration, each in its own millimetres), with targets and directions. Rank 0."""
    fig = _figure(4.6 * len(masks), 4.9)
    axes = fig.subplots(1, len(masks), squeeze=False)[0]
    for ax, m in zip(axes, masks, strict=True):
        _draw_mask(ax, m)
        _targets_on(ax, m.targets_mm, directions, 0.2 * m.frame_half_mm)
        frac = m.area_mm2 / m.free_area_mm2
        ax.set_title(
            f"{m.configuration} configuration\narea {m.area_mm2:.1f} mm² (fraction {frac:.3f})",
            fontsize=10,
        )
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    if title:
        fig.suptitle(title, fontsize=12)
    path = Path(path)
    fig.savefig(path)
    return path
