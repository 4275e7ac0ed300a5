"""Verification of a final design on a gmsh mesh that conforms to its electrode boundary.

The optimiser sees a smoothed electrode on a mesh independent of the design; here the zero
contour of the level set becomes mesh edges (refined along them) and the electrode is the
sharp cell indicator of the ``electrode`` surfaces.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from mpi4py import MPI

from dea_fenicsx import levelset
from dea_fenicsx.config import Config, ConfigError
from dea_fenicsx.meshes import conforming_membrane
from dea_fenicsx.optim.analysis import mesh_params
from dea_fenicsx.optim.transfer import bilinear_matrix
from dea_fenicsx.state import MembraneState


def _conforming_params(cfg: Config, refinement: float):
    """The gmsh parameters of a conforming mesh: the targets embedded (a point shared by
    several targets once), refined to ``refinement`` h along the electrode boundaries.

    Raises:
        ConfigError: for a membrane other than today's square, or with bodies (not meshed
            conformingly yet).
    """
    if cfg.bodies:
        raise ConfigError(
            "the conforming-mesh check (sharp electrode) of a membrane with glued bodies "
            "([[bodies]]) is not supported yet (issue 30): optimize with --no-verify, sweep with "
            "--smoothed"
        )
    if not cfg.is_default_membrane:
        raise ConfigError(
            f"the conforming-mesh check (sharp electrode) of {cfg.membrane.shape} membranes is "
            "not supported yet (issue 30): run with --no-verify"
        )
    return replace(
        mesh_params(cfg),
        structured=False,
        targets=tuple(dict.fromkeys(t.point for t in cfg.targets)),
        boundary_refinement=refinement,
        boundary_width=2 * cfg.side / cfg.mesh_n,
    )


def conforming_solve(
    cfg: Config,
    grid: levelset.Grid,
    phi: np.ndarray,
    refinement: float = 0.5,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> dict:
    """Solve a design with a sharp electrode on a conforming, boundary-refined mesh.

    Returns:
        ``targets`` (directional voltage-induced displacements, mm), ``objective_mm``,
        ``electrode_area_fraction`` (of the mesh), ``cells``, ``dofs``, ``wall_s``.
    """
    t0 = time.perf_counter()
    params = _conforming_params(cfg, refinement)

    def inside(points: np.ndarray) -> np.ndarray:
        return bilinear_matrix(grid.x, grid.y, np.asarray(points)[:, :2]) @ phi.ravel() > 0

    data = conforming_membrane(comm, params, levelset.contours(phi, grid), inside)
    state = MembraneState(cfg, data, electrode="cells")
    if "electrode" in data.names:
        dofs = state.Q.dofmap.list.array.reshape(-1)[data.cells("electrode")]
        state.design.x.array[dofs] = 1.0
    state.design.x.scatter_forward()
    info = state.solve(warm=False)
    directional = state.directional_displacements() * 1e3
    return {
        "targets_mm": [float(d) for d in directional],
        "objective_mm": float(np.sum(directional)),
        "electrode_area_fraction": state.area() / cfg.side**2,
        "cells": state.ncells(),
        "dofs": state.ndofs(),
        "snes_iterations": info.snes_iterations,
        "wall_s": time.perf_counter() - t0,
    }


def conforming_electrodes(
    cfg: Config,
    grid: levelset.Grid,
    phis,
    refinement: float = 0.5,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> MembraneState:
    """The state of a design of several electrodes (``cfg.electrodes``) on one gmsh mesh
    conforming to every electrode's boundary, a sharp cell indicator per electrode
    (``electrode_<name>`` groups), not yet solved."""
    params = _conforming_params(cfg, refinement)
    names = [e.name for e in cfg.electrodes]

    def label(xy: np.ndarray) -> np.ndarray:
        B = bilinear_matrix(grid.x, grid.y, np.asarray(xy)[:, :2])
        values = np.stack([B @ p.ravel() for p in phis])
        # the electrode whose level set is positive (they do not overlap), else 0
        return np.where(values.max(axis=0) > 0, values.argmax(axis=0) + 1, 0)

    rings = [r for p in phis for r in levelset.contours(p, grid)]
    data = conforming_membrane(comm, params, rings, label, electrodes=names)
    state = MembraneState(cfg, data, electrode="cells")
    cell_dofs = state.Q.dofmap.list.array.reshape(-1)
    for name, design in zip(names, state.designs, strict=True):
        if f"electrode_{name}" in data.names:
            design.x.array[cell_dofs[data.cells(f"electrode_{name}")]] = 1.0
        design.x.scatter_forward()
    return state


def conforming_solve_electrodes(cfg: Config, grid: levelset.Grid, phis, **options) -> dict:
    """``conforming_solve`` of a design of several electrodes: the state of
    ``conforming_electrodes`` (``options``: its ``refinement`` and ``comm``), a cold solve
    per load case.

    Returns:
        ``load_cases`` (name, ``targets_mm``, ``objective_mm`` each), the weighted
        ``objective_mm``, ``electrode_area_fractions`` (of the mesh), ``cells``, ``dofs``,
        ``wall_s``.
    """
    t0 = time.perf_counter()
    state = conforming_electrodes(cfg, grid, phis, **options)
    names = [e.name for e in cfg.electrodes]
    directions = np.array([t.direction for t in cfg.targets])
    cases, total, its = [], 0.0, 0
    for case in cfg.load_cases:
        info = state.solve(state.set_electrode_voltages(case.voltages), warm=False)
        its += info.snes_iterations
        d = np.sum(state.target_displacements() * directions, axis=1)[list(case.targets)] * 1e3
        cases.append(
            {"name": case.name, "targets_mm": [float(v) for v in d], "objective_mm": float(d.sum())}
        )
        total += case.weight * float(d.sum())
    return {
        "load_cases": cases,
        "objective_mm": total,
        "electrode_area_fractions": {n: state.area(i) / cfg.side**2 for i, n in enumerate(names)},
        "cells": state.ncells(),
        "dofs": state.ndofs(),
        "snes_iterations": its,
        "wall_s": time.perf_counter() - t0,
    }
