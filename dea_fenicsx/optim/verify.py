"""Verification of a final design on a gmsh mesh that conforms to its electrode boundary.

The optimiser sees a smoothed electrode on a mesh independent of the design; here the zero
contour of the level set (cut to the membrane) becomes mesh edges (refined along them) and
the electrode is the sharp cell indicator of the ``electrode`` surfaces. Any membrane:
``meshes.conforming_mesh`` meshes the outline and holes with a facet group per boundary
part, so the state holds the clamped parts and leaves the free ones free.

Each sharp check is also written as steps (``SharpSteps``, the ``*_steps`` generators): it
yields the parameters of the one mesh it needs, is sent that mesh and returns its result.
``solve_steps`` runs one; ``solve_all`` makes the meshes of several side by side, each on
its own rank (``meshes.conforming_meshes``), then solves them in turn: a run's four sharp
checks take the gmsh time of two on two ranks.
"""

from __future__ import annotations

import time
from collections.abc import Generator, Sequence
from typing import Any

import numpy as np
from mpi4py import MPI

from dea_fenicsx import levelset
from dea_fenicsx.config import Config
from dea_fenicsx.meshes import ConformingMeshParams, MeshData, conforming_mesh, conforming_meshes
from dea_fenicsx.state import MembraneState, SolveInfo, SolverDivergedError, stability
from dea_fenicsx.state.meshing import element_size

SharpSteps = Generator[ConformingMeshParams, MeshData, Any]


class SharpSolveDivergedError(SolverDivergedError):
    """A sharp check's solve that diverged, told in its terms: the load case and voltage
    asked, and either the limit point where the sharp electrodes lose stability
    (``critical``, from ``stability.diagnose``) or SNES's failure.

    Attributes:
        load_case: The load case's name (None: one electrode).
        voltage: The voltage (V) asked: the load case's highest.
    """

    def __init__(self, err: SolverDivergedError, load_case: str | None, voltage: float):
        super().__init__(
            err.voltage_reached, err.voltage_tried, err.reason, err.iterations, err.critical
        )
        self.load_case, self.voltage = load_case, voltage
        asked = f"{voltage / 1e3:g} kV"
        where = f"load case {load_case}, {asked}" if load_case is not None else f"at {asked}"
        last = f"the last equilibrium is at {err.voltage_reached / 1e3:.4g} kV"
        if err.critical is not None:
            electrodes = "electrode loses" if load_case is None else "electrodes lose"
            why = (
                f"the sharp {electrodes} stability at about {err.critical / 1e3:.4g} kV (a limit "
                f"point, pull-in: the smallest tangent eigenvalue falls to 0 there; {last})"
            )
        else:
            why = (
                f"SNES diverged at {err.voltage_tried / 1e3:.4g} kV ({err.reason} after "
                f"{err.iterations} Newton iterations; {last}), where the stability check finds "
                "no limit point"
            )
        self.args = (f"{where}: {why}",)


def _sharp_solve(state: MembraneState, voltage: float, load_case: str | None) -> SolveInfo:
    """A sharp check's cold solve at ``voltage`` (V; the state's electrode voltages set).

    Raises:
        SharpSolveDivergedError: naming the load case and the voltage, a limit point as such.
    """
    try:
        return state.solve(voltage, warm=False)
    except SolverDivergedError as err:
        # the sharp electrode pulls a little harder than the smoothed one the optimiser
        # solved, so near its limit the sharp branch can end first: said as that, in the
        # user's terms, not as Newton's failure
        raise SharpSolveDivergedError(stability.diagnose(state, err), load_case, voltage) from None


def solve_steps(comm: MPI.Comm, steps: SharpSteps) -> Any:
    """The result of one sharp check's ``steps``, its mesh made by ``conforming_mesh``."""
    params = next(steps)
    try:
        steps.send(conforming_mesh(comm, params))
    except StopIteration as done:
        return done.value
    raise RuntimeError("a sharp check's steps ask for one mesh")


def solve_all(comm: MPI.Comm, checks: Sequence[SharpSteps]) -> list:
    """The results of several sharp checks (``SharpSteps``): each one's preparation in turn
    (a mask written and read back, ...), their meshes made side by side
    (``conforming_meshes``: the i-th on rank ``i % size``), then each solved in turn.
    Collective, every rank with the same checks in the same order.

    Returns:
        Per check its result, or the exception that stopped it (the same on every rank:
        the preparations and solves are collective, gmsh's errors broadcast), so that one
        failed check leaves the others.
    """
    started, params = [], []
    for steps in checks:
        try:
            params.append(next(steps))
            started.append(steps)
        except Exception as exc:  # noqa: BLE001 (returned in the check's place)
            started.append(exc)
    meshes = iter(conforming_meshes(comm, params))
    out = []
    for steps in started:
        data = steps if isinstance(steps, Exception) else next(meshes)
        if isinstance(data, Exception):
            out.append(data)
            continue
        try:
            steps.send(data)
            out.append(RuntimeError("a sharp check's steps ask for one mesh"))
        except StopIteration as done:
            out.append(done.value)
        except Exception as exc:  # noqa: BLE001 (returned in the check's place)
            out.append(exc)
    return out


def conforming_params(
    cfg: Config, electrodes, refinement: float = 0.5, names=()
) -> ConformingMeshParams:
    """The gmsh parameters of a conforming mesh of ``cfg.membrane``: the electrodes' rings
    (one list per electrode, even-odd), the targets embedded (a point shared by several
    targets once), refined to ``refinement`` h along the electrode boundaries within 2 h.
    The cells are curved (``mesh.degree``) only where a boundary is a circle. The glued
    bodies are their own cell groups (their material, loads and targets as on the
    optimisation mesh, never electrode); only point targets are embedded."""
    m = cfg.membrane
    rings = (m.outline, *m.holes, *(b.ring for b in cfg.bodies))
    curved = any(r.is_circle for r in rings)
    size = element_size(cfg)
    return ConformingMeshParams(
        m,
        size,
        electrodes=electrodes,
        names=names,
        targets=tuple(dict.fromkeys(t.point for t in cfg.targets if not t.body)),
        boundary_refinement=refinement,
        boundary_width=2 * size,
        cell_type=cfg.cell_type,
        degree=cfg.degree if curved else 1,
        bodies=tuple(b.ring for b in cfg.bodies),
    )


def _free_area(cfg: Config) -> float:
    """The area (m^2) the sharp electrodes' fractions are of: the membrane's less its bodies'
    (never electrode), as the optimiser's area fractions are."""
    return cfg.membrane.area - sum(b.area for b in cfg.bodies)


def _sharp_state(cfg: Config, data: MeshData, names: list[str]) -> MembraneState:
    """The state on a conforming mesh with the sharp cell indicator of each electrode's
    group (``electrode``, or ``electrode_<name>`` with ``names``), not yet solved."""
    state = MembraneState(cfg, data, electrode="cells")
    cell_dofs = state.Q.dofmap.list.array.reshape(-1)
    groups = [f"electrode_{n}" for n in names] if names else ["electrode"]
    for group, design in zip(groups, state.designs, strict=True):
        if group in data.names:
            design.x.array[cell_dofs[data.cells(group)]] = 1.0
        design.x.scatter_forward()
    return state


def wall_s(state: MembraneState, t0: float) -> float:
    """The wall time (s) of a sharp check: its mesh's (``MeshData.info``) and its solves'
    since ``t0`` (not the other checks' meshes made beside it)."""
    return state.mesh_data.info.get("wall_s", 0.0) + time.perf_counter() - t0


def _cold_record(cfg: Config, state: MembraneState) -> dict:
    """A cold solve of a sharp-electrode ``state`` and its record (mm; the area fraction of
    the free membrane)."""
    t0 = time.perf_counter()
    info = _sharp_solve(state, cfg.voltage, None)
    directional = state.directional_displacements() * 1e3
    return {
        "targets_mm": [float(d) for d in directional],
        "objective_mm": float(np.sum(directional)),
        "electrode_area_fraction": state.area() / _free_area(cfg),
        "cells": state.ncells(),
        "dofs": state.ndofs(),
        "snes_iterations": info.snes_iterations,
        "wall_s": wall_s(state, t0),
    }


def rings_state_steps(cfg: Config, electrodes, names=(), refinement: float = 0.5) -> SharpSteps:
    """The state of sharp electrodes given as closed rings (m, reference configuration;
    one list per electrode, even-odd: a level set's contours or a mask's outlines and
    holes) on a gmsh mesh of ``cfg.membrane`` conforming to them (its outline, holes and
    glued bodies), boundary-refined; the cells of each electrode (``electrode``, or
    ``electrode_<name>`` with ``names``) sharp, not yet solved. The one builder of every
    sharp check: a design's contours and a mask's polygons, any membrane."""
    data = yield conforming_params(cfg, electrodes, refinement, names)
    return _sharp_state(cfg, data, list(names))


def polygon_rings(polygons) -> list[np.ndarray]:
    """The closed rings (k, 2) of a shapely (Multi)Polygon: each part's exterior and
    interiors, whose even-odd fill is the region."""
    parts = list(getattr(polygons, "geoms", [polygons]))
    return [np.asarray(r.coords) for p in parts for r in (p.exterior, *p.interiors)]


def conforming_state_steps(
    cfg: Config, grid: levelset.Grid, phi: np.ndarray, refinement: float = 0.5
) -> SharpSteps:
    """The state of a design with a sharp electrode on a conforming, boundary-refined mesh
    (the ``electrode`` cells), not yet solved."""
    return (yield from rings_state_steps(cfg, [levelset.contours(phi, grid)], (), refinement))


def conforming_state(
    cfg: Config,
    grid: levelset.Grid,
    phi: np.ndarray,
    refinement: float = 0.5,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> MembraneState:
    """``conforming_state_steps`` run (``solve_steps``)."""
    return solve_steps(comm, conforming_state_steps(cfg, grid, phi, refinement))


def conforming_solve_steps(
    cfg: Config, grid: levelset.Grid, phi: np.ndarray, refinement: float = 0.5
) -> SharpSteps:
    """Solve a design with a sharp electrode on a conforming, boundary-refined mesh.

    Returns:
        ``targets`` (directional voltage-induced displacements, mm), ``objective_mm``,
        ``electrode_area_fraction`` (of the mesh), ``cells``, ``dofs``, ``wall_s``.
    """
    return _cold_record(cfg, (yield from conforming_state_steps(cfg, grid, phi, refinement)))


def conforming_solve(
    cfg: Config,
    grid: levelset.Grid,
    phi: np.ndarray,
    refinement: float = 0.5,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> dict:
    """``conforming_solve_steps`` run (``solve_steps``)."""
    return solve_steps(comm, conforming_solve_steps(cfg, grid, phi, refinement))


def conforming_electrodes_steps(
    cfg: Config, grid: levelset.Grid, phis, refinement: float = 0.5
) -> SharpSteps:
    """The state of a design of several electrodes (``cfg.electrodes``) on one gmsh mesh
    conforming to every electrode's boundary, a sharp cell indicator per electrode
    (``electrode_<name>`` groups), not yet solved."""
    names = [e.name for e in cfg.electrodes]
    rings = [levelset.contours(p, grid) for p in phis]
    return (yield from rings_state_steps(cfg, rings, names, refinement))


def conforming_electrodes(
    cfg: Config,
    grid: levelset.Grid,
    phis,
    refinement: float = 0.5,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> MembraneState:
    """``conforming_electrodes_steps`` run (``solve_steps``)."""
    return solve_steps(comm, conforming_electrodes_steps(cfg, grid, phis, refinement))


def conforming_solve_electrodes_steps(
    cfg: Config, grid: levelset.Grid, phis, refinement: float = 0.5
) -> SharpSteps:
    """``conforming_solve`` of a design of several electrodes: the state of
    ``conforming_electrodes``, a cold solve per load case.

    Returns:
        ``load_cases`` (name, ``targets_mm``, ``objective_mm`` each, ``springs`` with
        bodies as ``state.springs``), the weighted
        ``objective_mm``, ``electrode_area_fractions`` (of the mesh), ``cells``, ``dofs``,
        ``wall_s``.
    """
    state = yield from conforming_electrodes_steps(cfg, grid, phis, refinement)
    return _load_cases_record(cfg, state)


def conforming_solve_electrodes(
    cfg: Config,
    grid: levelset.Grid,
    phis,
    refinement: float = 0.5,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> dict:
    """``conforming_solve_electrodes_steps`` run (``solve_steps``)."""
    return solve_steps(comm, conforming_solve_electrodes_steps(cfg, grid, phis, refinement))


def _load_cases_record(cfg: Config, state: MembraneState) -> dict:
    """A cold solve per load case of a state of several sharp electrodes and their record
    (``conforming_solve_electrodes``)."""
    t0 = time.perf_counter()
    names = [e.name for e in cfg.electrodes]
    directions = np.array([t.direction for t in cfg.targets])
    cases, total, its = [], 0.0, 0
    for case in cfg.load_cases:
        info = _sharp_solve(state, state.set_electrode_voltages(case.voltages), case.name)
        its += info.snes_iterations
        d = np.sum(state.target_displacements() * directions, axis=1)[list(case.targets)] * 1e3
        record = {"name": case.name, "targets_mm": [float(v) for v in d]}
        record["objective_mm"] = float(d.sum())
        if cfg.bodies:  # each spring's force and work, as the smoothed record has them
            record["springs"] = state.springs()
        cases.append(record)
        total += case.weight * float(d.sum())
    return {
        "load_cases": cases,
        "objective_mm": total,
        "electrode_area_fractions": {
            n: state.area(i) / _free_area(cfg) for i, n in enumerate(names)
        },
        "cells": state.ncells(),
        "dofs": state.ndofs(),
        "snes_iterations": its,
        "wall_s": wall_s(state, t0),
    }


def polygons_solve_electrodes_steps(
    cfg: Config, polygons: dict, refinement: float = 0.5
) -> SharpSteps:
    """``conforming_solve_electrodes`` of electrodes given as polygons (``polygons``: a
    shapely (Multi)Polygon per electrode of ``cfg.electrodes``, by name, reference
    configuration, m; e.g. a mask read back), the same on every rank.

    Returns:
        ``conforming_solve_electrodes``'s record.
    """
    names = [e.name for e in cfg.electrodes]
    rings = [polygon_rings(polygons[n]) for n in names]
    return _load_cases_record(cfg, (yield from rings_state_steps(cfg, rings, names, refinement)))


def polygons_solve_electrodes(
    cfg: Config, polygons: dict, refinement: float = 0.5, comm: MPI.Comm = MPI.COMM_WORLD
) -> dict:
    """``polygons_solve_electrodes_steps`` run (``solve_steps``)."""
    return solve_steps(comm, polygons_solve_electrodes_steps(cfg, polygons, refinement))


def polygons_solve_steps(cfg: Config, polygons, refinement: float = 0.5) -> SharpSteps:
    """``conforming_solve`` of an electrode given as polygons (a shapely (Multi)Polygon in
    the reference configuration, m; e.g. a mask read back): their rings are the mesh's
    electrode boundaries (even-odd: holes too). The same polygons on every rank (the mesh is
    built from its rank's).

    Returns:
        ``conforming_solve``'s record.
    """
    rings = [polygon_rings(polygons)]
    return _cold_record(cfg, (yield from rings_state_steps(cfg, rings, (), refinement)))


def polygons_solve(
    cfg: Config, polygons, refinement: float = 0.5, comm: MPI.Comm = MPI.COMM_WORLD
) -> dict:
    """``polygons_solve_steps`` run (``solve_steps``)."""
    return solve_steps(comm, polygons_solve_steps(cfg, polygons, refinement))
