"""Off-screen pyvista pictures of the actuated membrane and its electrode pattern."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import ufl
from dolfinx import plot

from dea_fenicsx.post import nodal
from dea_fenicsx.state import MembraneState


def gather_p1(state: MembraneState, fields: dict) -> tuple | None:
    """Gather the P1 mesh and nodal fields on rank 0 (owned cells only).

    Args:
        state: The state (its mesh is distributed).
        fields: name -> UFL expression, interpolated into P1 before gathering.

    Returns:
        On rank 0 ``(points (n, 3), cells (m, k), vtk_cell_type, k, {name: values (n, c)})``;
        None on the other ranks.
    """
    arrays = {name: nodal(state, expr, name) for name, expr in fields.items()}
    V = next(iter(arrays.values())).function_space
    topology, cell_types, geometry = plot.create_vtk_mesh(V)
    tdim = state.mesh.topology.dim
    n_owned = state.mesh.topology.index_map(tdim).size_local
    k = topology[0]
    cells = topology.reshape(-1, k + 1)[:n_owned, 1:]
    values = {name: f.x.array.reshape(len(geometry), -1) for name, f in arrays.items()}
    gathered = state.comm.gather((geometry, cells, values), root=0)
    if state.comm.rank != 0:
        return None
    points, conn, vals, offset = [], [], {n: [] for n in fields}, 0
    for geo, cel, val in gathered:
        points.append(geo)
        conn.append(cel + offset)
        offset += len(geo)
        for n in fields:
            vals[n].append(val[n])
    merged = {n: np.concatenate(v) for n, v in vals.items()}
    return np.concatenate(points), np.concatenate(conn), int(cell_types[0]), k, merged


def deformed_membrane_png(state: MembraneState, path: Path, title: str = "") -> Path | None:
    """PNG of the actuated membrane (mm) coloured by the first target's directional
    voltage-induced displacement, with the deformed electrode boundary and the targets.

    Collective: every rank must call it; rank 0 writes the file.
    """
    import pyvista as pv

    u, _ = ufl.split(state.w)
    T = state.directions[0]
    u_pre = state.w_pre
    pre = state.w.copy()
    pre.x.array[:] = u_pre
    u0, _ = ufl.split(pre)
    induced = ufl.dot(u - u0, ufl.as_vector([float(T[0]), float(T[1])]))
    data = gather_p1(state, {"u": u, "induced": induced, "chi": state.chi})
    points_ref = np.array([t.point for t in state.cfg.targets])
    targets = points_ref + state.targets.values(state.w.x.array)
    if state.comm.rank != 0:
        return None
    points, cells, cell_type, k, vals = data
    x = points.copy()
    x[:, :2] += vals["u"][:, :2]
    x *= 1e3
    vtk_cells = np.hstack([np.full((len(cells), 1), k), cells]).ravel()
    grid = pv.UnstructuredGrid(vtk_cells, np.full(len(cells), cell_type), x)
    grid.point_data["U_T (mm)"] = vals["induced"][:, 0] * 1e3
    grid.point_data["chi"] = vals["chi"][:, 0]
    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=(900, 800))
    plotter.add_mesh(grid, scalars="U_T (mm)", cmap="viridis", show_edges=False)
    boundary = grid.contour([0.5], scalars="chi")
    if boundary.n_points:
        plotter.add_mesh(boundary, color="red", line_width=3)
    targets = np.hstack([targets * 1e3, np.zeros((len(targets), 1))])
    tp = pv.PolyData(targets)
    plotter.add_mesh(tp, color="white", point_size=14, render_points_as_spheres=True)
    scale = 0.15 * state.cfg.side * 1e3 * state.cfg.prestretch
    dirs = np.array([[*t.direction, 0.0] for t in state.cfg.targets])
    plotter.add_arrows(targets, dirs, mag=scale, color="white")
    plotter.add_text(title, font_size=12)
    plotter.view_xy()
    plotter.enable_parallel_projection()
    path = Path(path)
    plotter.screenshot(str(path))
    plotter.close()
    return path
