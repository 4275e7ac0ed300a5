"""Derived fields of a converged state and their XDMF output for ParaView."""

from __future__ import annotations

from pathlib import Path

import dolfinx.io
import ufl
from dolfinx import fem

from dea_fenicsx.state import MembraneState


def nodal(state: MembraneState, expr, name: str) -> fem.Function:
    """Interpolate a scalar or vector UFL expression into degree-1 Lagrange on the mesh."""
    cell = state.mesh.ufl_cell()
    shape = ufl.shape(expr)
    if shape:
        element = ufl.VectorElement("Lagrange", cell, 1, dim=shape[0])
    else:
        element = ufl.FiniteElement("Lagrange", cell, 1)
    V = fem.FunctionSpace(state.mesh, element)
    f = fem.Function(V, name=name)
    f.interpolate(fem.Expression(expr, V.element.interpolation_points()))
    return f


def write_xdmf(state: MembraneState, path: Path) -> Path:
    """Write the total displacement ``u_mm`` (mm), ``lambda3`` and ``chi`` as XDMF.

    The mesh is the reference configuration (m); ``u_mm`` includes the prestretch so that
    ParaView's Warp By Vector (scale 1e-3) shows the actuated membrane.
    """
    u, lam3 = ufl.split(state.w)
    fields = [
        nodal(state, 1e3 * u, "u_mm"),
        nodal(state, lam3, "lambda3"),
        nodal(state, state.chi, "chi"),
    ]
    path = Path(path)
    with dolfinx.io.XDMFFile(state.comm, str(path), "w") as xdmf:
        xdmf.write_mesh(state.mesh)
        for f in fields:
            xdmf.write_function(f)
    return path
