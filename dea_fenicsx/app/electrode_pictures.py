"""Pictures of designs with several electrodes, each in its own colour (rank 0 draws).

``pattern_png``: the patterns (e.g. intuitive and optimised) in the prestretched
configuration, with the load cases' targets; ``deformed_png``: the actuated membrane of every
load case, the electrodes in their colours (the driven ones solid, the others pale) and the
end points' motion; ``workspace_png``: the end-point positions reached over a voltage grid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dea_fenicsx.app.mask import ELECTRODE_COLOURS, Mask
from dea_fenicsx.app.render import (
    MEMBRANE_COLOUR,
    PAINTABLE,
    _figure,
    _targets_on,
    body_cells,
    cells_outline,
    draw_membrane,
    gather_p1,
)


def colour(i: int) -> str:
    """The colour of electrode ``i``."""
    return ELECTRODE_COLOURS[i % len(ELECTRODE_COLOURS)]


def _draw_masks(ax, masks: dict[str, Mask]) -> None:
    from matplotlib.patches import Patch, PathPatch
    from matplotlib.path import Path as MPath

    first = next(iter(masks.values()))
    a = first.frame_half_mm
    # its outline, holes, bodies and zones (every mask has the same), as pattern.png draws
    draw_membrane(ax, first)
    handles = []
    for i, (name, m) in enumerate(masks.items()):
        if m.rings:
            verts = np.vstack(m.rings)
            codes = np.concatenate(
                [
                    [MPath.MOVETO] + [MPath.LINETO] * (len(r) - 2) + [MPath.CLOSEPOLY]
                    for r in m.rings
                ]
            )
            ax.add_patch(PathPatch(MPath(verts, codes), fc=colour(i), ec="k", lw=0.5))
        handles.append(Patch(fc=colour(i), ec="k", label=f"{name}: {m.area_mm2:.0f} mm²"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.8)
    ax.set_xlim(-1.04 * a, 1.04 * a)
    ax.set_ylim(-1.04 * a, 1.04 * a)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")


def pattern_png(
    designs: list[tuple[str, dict[str, Mask]]], points_mm, directions, path: Path, title: str = ""
) -> Path:
    """One panel per ``(label, masks by electrode)``, with the targets. Rank 0."""
    fig = _figure(4.8 * len(designs), 5.0)
    axes = fig.subplots(1, len(designs), squeeze=False)[0]
    for ax, (label, masks) in zip(axes, designs, strict=True):
        _draw_masks(ax, masks)
        a = next(iter(masks.values())).frame_half_mm
        _targets_on(ax, np.asarray(points_mm), np.asarray(directions), 0.2 * a)
        ax.set_title(label, fontsize=10)
    axes[0].set_ylabel("y (mm)")
    if title:
        fig.suptitle(title, fontsize=12)
    path = Path(path)
    fig.savefig(path)
    return path


def gather_actuated(state, case, points) -> dict | None:
    """The actuated mesh of the current state with each electrode's indicator (gathered on
    rank 0, mm), and the target points' prestretched and actuated positions. Collective."""
    import ufl

    u, _ = ufl.split(state.w)
    fields = {"u": u, **{f"chi{i}": c for i, c in enumerate(state.indicators)}}
    data = gather_p1(state, fields, body_cells(state))
    moved = state.targets.values(state.w.x.array)
    if state.comm.rank != 0:
        return None
    pts, cells, _, _, vals, cvals = data
    x = pts[:, :2] + vals["u"][:, :2]
    body = cvals[PAINTABLE] == 0.0 if PAINTABLE in cvals else np.zeros(len(cells), dtype=bool)
    chis = [vals[f"chi{i}"][:, 0] for i in range(len(state.indicators))]
    ref = np.asarray(points)
    return {
        "x": x * 1e3,
        "cells": cells,
        "chis": chis,
        "driven": [v > 0 for v in case.voltages],
        "pre": (ref + state.u_pre_targets) * 1e3,
        "actuated": (ref + moved) * 1e3,
        "targets": list(case.targets),
        "name": case.name,
        "half_mm": state.cfg.membrane.framed_half * 1e3,
        "bodies": cells_outline(x * 1e3, cells, body),
    }


def deformed_png(panels: list[dict], names: list[str], path: Path, title: str = "") -> Path:
    """The actuated membrane of each load case (``gather_actuated`` panels), the glued
    bodies outlined in black. Rank 0."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgba
    from matplotlib.tri import Triangulation

    fig = _figure(4.8 * len(panels), 5.0)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, p in zip(axes, panels, strict=True):
        cells = p["cells"]
        if cells.shape[1] == 4:  # quadrilaterals: two triangles each
            cells = np.vstack([cells[:, [0, 1, 2]], cells[:, [0, 2, 3]]])
        tri = Triangulation(p["x"][:, 0], p["x"][:, 1], cells)
        ax.tricontourf(tri, np.zeros(len(p["x"])), levels=[-1.0, 1.0], colors=[MEMBRANE_COLOUR])
        for i, chi in enumerate(p["chis"]):
            if np.max(chi) > 0.5:
                rgba = to_rgba(colour(i), 1.0 if p["driven"][i] else 0.35)
                ax.tricontourf(tri, chi, levels=[0.5, 2.0], colors=[rgba])
        ax.add_collection(LineCollection(p["bodies"], colors="black", linewidths=1.2))
        for k in p["targets"]:
            (x0, y0), (x1, y1) = p["pre"][k], p["actuated"][k]
            ax.annotate("", (x1, y1), (x0, y0), arrowprops={"arrowstyle": "->", "color": "k"})
            ax.plot([x0], [y0], "ko", ms=3)
        driven = ", ".join(n for n, d in zip(names, p["driven"], strict=True) if d) or "none"
        ax.set_title(f"load case {p['name']}: {driven} driven", fontsize=10)
        a = 1.08 * p["half_mm"]
        ax.set_xlim(-a, a)
        ax.set_ylim(-a, a)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("y (mm)")
    if title:
        fig.suptitle(title, fontsize=12)
    path = Path(path)
    fig.savefig(path)
    return path


def workspace_png(curves: list[tuple[str, np.ndarray, float]], path: Path, title: str = "") -> Path:
    """End-point positions (mm) over the voltage grid, one ``(label, positions (n+1, n+1, 2),
    area mm^2)`` per design: the grid lines and the boundary of the workspace. Rank 0."""
    fig = _figure(5.6, 5.2)
    ax = fig.subplots()
    for k, (label, pos, area) in enumerate(curves):
        c = f"C{k}"
        for row in pos:
            ax.plot(row[:, 0], row[:, 1], color=c, lw=0.4, alpha=0.5)
        for col in pos.transpose(1, 0, 2):
            ax.plot(col[:, 0], col[:, 1], color=c, lw=0.4, alpha=0.5)
        ring = np.vstack([pos[0, :], pos[1:, -1], pos[-1, -2::-1], pos[-2:0:-1, 0]])
        ax.fill(ring[:, 0], ring[:, 1], color=c, alpha=0.15)
        ax.plot(*np.vstack([ring, ring[:1]]).T, color=c, lw=1.5, label=f"{label}: {area:.2f} mm²")
    ax.plot([0], [0], "k+", ms=10)
    ax.set_aspect("equal")
    ax.set_xlabel("end point x displacement (mm)")
    ax.set_ylabel("end point y displacement (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    if title:
        ax.set_title(title, fontsize=11)
    path = Path(path)
    fig.savefig(path)
    return path
