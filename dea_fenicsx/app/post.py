"""Derived fields of a converged state (paper Fig. 8) and their XDMF output for ParaView.

All derived quantities are UFL expressions of the state (``state.F``, ``state.E``,
``state.chi``) and of the UFL nominal stress ``forms.nominal_stress``; dolfinx interpolates
them. Definitions (plane-stress membrane, ``C = F^T F``):

- in-plane principal nominal strains ``lambda_{1,2} - 1``, where ``lambda_{1,2}^2`` are the
  eigenvalues of the in-plane block of ``C`` (closed form of a symmetric 2 x 2 tensor) of the
  deformation from the prestretched state, ``F F_pre^-1`` (the paper's Fig. 8 takes the
  prestretched configuration as the reference: what the voltage does);
- thickness strain ``lambda3 / lambda3_pre - 1``, from the prestretched state too;
- in-plane principal nominal stresses ``s_i = J sigma_i / lambda_i`` with the in-plane
  principal Cauchy stresses ``sigma_i`` of ``sigma = P F^T / J`` (``P`` the nominal stress;
  ``state.margins.principal_nominal_stresses``).
  For an isotropic energy ``s_i = dW/dlambda_i``: the principal values of the Biot stress,
  i.e. force per reference length and thickness along a principal direction;
- true electric field ``chi E / lambda3`` (nominal field ``E = Phi / H``, zero outside the
  electrode), and its ratio to the stretch-dependent breakdown strength ``E_B``
  (``state.margins``).
"""

from __future__ import annotations

from pathlib import Path

import dolfinx.geometry
import dolfinx.io
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from dea_fenicsx import forms
from dea_fenicsx.state import MembraneState, margins

# name -> (label with unit, factor from SI to that unit)
FIELD_MAPS = {
    "strain_max": ("max. principal nominal strain (-)", 1.0),
    "strain_min": ("min. principal nominal strain (-)", 1.0),
    "thickness_strain": ("thickness strain (-)", 1.0),
    "stress_max_kPa": ("max. principal nominal stress (kPa)", 1e-3),
    "stress_min_kPa": ("min. principal nominal stress (kPa)", 1e-3),
    "true_field_MV_m": ("true electric field (MV/m)", 1e-6),
    "breakdown_ratio": ("true field / breakdown strength E_B (-)", 1.0),
}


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


def cellwise(state: MembraneState, expr, name: str) -> fem.Function:
    """Interpolate a scalar UFL expression into DG0 (its value at each cell's midpoint)."""
    V = fem.FunctionSpace(state.mesh, ("DG", 0))
    f = fem.Function(V, name=name)
    f.interpolate(fem.Expression(expr, V.element.interpolation_points()))
    return f


def prestretched_split(state: MembraneState):
    """UFL ``(u_pre, lambda3_pre)`` of the stored prestretched state (a copy of it)."""
    if state.w_pre is None:
        raise RuntimeError("the prestretched state is not solved yet")
    pre = fem.Function(state.W)
    pre.x.array[:] = state.w_pre
    return ufl.split(pre), pre


def field_expressions(state: MembraneState) -> dict:
    """UFL expressions of the Fig. 8 fields (SI), keyed as ``FIELD_MAPS``."""
    _, lam3 = ufl.split(state.w)
    (u_pre, lam3_pre), _ = prestretched_split(state)
    F2 = forms.in_plane(state.F)
    F_rel = F2 * ufl.inv(forms.in_plane(forms.deformation_gradient(u_pre, lam3_pre)))
    r_max, r_min = (ufl.sqrt(c) for c in margins.eig2(F_rel.T * F_rel))
    s_max, s_min = margins.principal_nominal_stresses(state)
    return {
        "strain_max": r_max - 1.0,
        "strain_min": r_min - 1.0,
        "thickness_strain": lam3 / lam3_pre - 1.0,
        "stress_max_kPa": s_max,
        "stress_min_kPa": s_min,
        "true_field_MV_m": state.field_chi * state.E / lam3,
        "breakdown_ratio": margins.breakdown_ratio(state),
    }


def field_maps(state: MembraneState) -> dict[str, fem.Function]:
    """The Fig. 8 fields as DG0 functions, in the units of their names (``FIELD_MAPS``).

    Collective.
    """
    out = {}
    for name, expr in field_expressions(state).items():
        out[name] = cellwise(state, FIELD_MAPS[name][1] * expr, name)
    return out


def write_xdmf(
    state: MembraneState, path: Path, maps: dict[str, fem.Function] | None = None
) -> Path:
    """Write ``u_mm`` (mm), ``u_induced_mm``, ``lambda3`` and ``chi`` (and the Fig. 8 maps);
    with several electrodes also ``chi_<name>``, each electrode's indicator (``chi`` is their
    sum weighted by the squared voltage ratios, the electrical energy's).

    The mesh is the reference configuration (m); ``u_mm`` is the total displacement
    including the prestretch, so that ParaView's Warp By Vector (scale 1e-3) shows the
    actuated membrane; ``u_induced_mm = u - u_pre`` is the voltage-induced part.
    ``lambda3`` and the field maps are cell data (DG0); the others are point data (P1).
    ``maps``: the Fig. 8 maps to add (``field_maps`` of this state: the caller's, which
    it draws too). Collective.
    """
    u, lam3 = ufl.split(state.w)
    out = [nodal(state, 1e3 * u, "u_mm")]
    if state.w_pre is not None:
        (u_pre, _), _ = prestretched_split(state)
        out.append(nodal(state, 1e3 * (u - u_pre), "u_induced_mm"))
    out += [cellwise(state, lam3, "lambda3"), nodal(state, state.chi, "chi")]
    if len(state.indicators) > 1:  # several electrodes: each one's indicator too
        names = [e.name for e in state.cfg.electrodes]
        out += [nodal(state, c, f"chi_{n}") for n, c in zip(names, state.indicators, strict=True)]
    if maps:
        out += list(maps.values())
    path = Path(path)
    with dolfinx.io.XDMFFile(state.comm, str(path), "w") as xdmf:
        xdmf.write_mesh(state.mesh)
        for f in out:
            xdmf.write_function(f)
    return path


def point_values(f: fem.Function, points: np.ndarray, nearest: bool = False) -> np.ndarray:
    """Values of ``f`` at points ``(n, 2)`` (m) of the reference configuration, on all ranks.

    Each point is evaluated on the lowest rank owning a cell that contains it. Points found
    in no cell are NaN, or with ``nearest`` the values of the closest cell's polynomial
    there (points just off a curved boundary, which the mesh's chords cut off). Collective.
    """
    mesh = f.function_space.mesh
    comm = mesh.comm
    tdim = mesh.topology.dim
    n = len(points)
    vs = int(np.prod(f.ufl_shape)) if f.ufl_shape else 1
    p3 = np.zeros((n, 3))
    p3[:, :2] = points
    owned = np.arange(mesh.topology.index_map(tdim).size_local, dtype=np.int32)
    tree = dolfinx.geometry.BoundingBoxTree(mesh, tdim, owned)
    cand = dolfinx.geometry.compute_collisions(tree, p3)
    coll = dolfinx.geometry.compute_colliding_cells(mesh, cand, p3)
    found = np.array([len(coll.links(i)) > 0 for i in range(n)], dtype=bool)
    rank = np.where(found, comm.rank, comm.size).astype(np.int64)
    owner = np.empty_like(rank)
    comm.Allreduce(rank, owner, op=MPI.MIN)
    mine = np.flatnonzero(owner == comm.rank)
    local = np.zeros((n, vs))
    if len(mine):
        cells = np.array([coll.links(i)[0] for i in mine], dtype=np.int32)
        local[mine] = f.eval(p3[mine], cells).reshape(len(mine), vs)
    missing = np.flatnonzero(owner == comm.size)
    if nearest and comm.allreduce(len(missing), op=MPI.MAX):
        _nearest_values(f, p3, missing, owned, local)
    total = np.empty_like(local)
    comm.Allreduce(local, total, op=MPI.SUM)
    if not nearest:
        total[missing] = np.nan
    return total


def _nearest_values(f: fem.Function, p3, missing: np.ndarray, owned, local: np.ndarray) -> None:
    """``local[missing]`` from each point's closest owned cell, on the rank (the lowest of
    equals) whose closest cell is closest. Collective."""
    mesh = f.function_space.mesh
    comm, tdim = mesh.comm, mesh.topology.dim
    pts = p3[missing]
    dist = np.full(len(missing), np.inf)
    cells = np.zeros(len(missing), dtype=np.int32)
    if len(owned):
        tree = dolfinx.geometry.BoundingBoxTree(mesh, tdim, owned)
        mid = dolfinx.geometry.create_midpoint_tree(mesh, tdim, owned)
        cells = np.asarray(dolfinx.geometry.compute_closest_entity(tree, mid, mesh, pts))
        dist = dolfinx.geometry.squared_distance(mesh, tdim, cells, pts)
    best = np.empty_like(dist)
    comm.Allreduce(dist, best, op=MPI.MIN)
    rank = np.where(dist == best, comm.rank, comm.size).astype(np.int64)
    chosen = np.empty_like(rank)
    comm.Allreduce(rank, chosen, op=MPI.MIN)
    mine = np.flatnonzero(chosen == comm.rank)
    if len(mine):
        values = f.eval(pts[mine], cells[mine]).reshape(len(mine), -1)
        local[missing[mine]] = values
