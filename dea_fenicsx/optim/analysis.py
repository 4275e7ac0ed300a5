"""One electrode design analysed: mesh, state, grid transfer, and the result record.

``Problem`` wires config -> mesh -> state -> transfer once (forms are compiled here and
nowhere else), so that the optimiser, the sweeps and the CLI solve many designs with the
same compiled objects.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from dea_fenicsx import levelset
from dea_fenicsx.cases import area_fraction, intuitive_levelset, membrane_grid
from dea_fenicsx.config import Config, Target
from dea_fenicsx.meshes import MembraneMeshParams, MeshData, square_membrane
from dea_fenicsx.optim.features import FeatureFilter
from dea_fenicsx.optim.transfer import GridTransfer
from dea_fenicsx.state import MembraneState, SolveInfo, SolverDivergedError, margins, stability
from dea_fenicsx.state.meshing import element_size, outline_mesh

#: The mesh resolves a design when the electrode area it integrates (the smoothed indicator
#: of the level set's values at its nodes) is the level set's own (marching squares) to
#: this fraction of the membrane: Case I's holes lattice on the 81 x 81 grid is 0.4 % off at
#: 40 x 40 and 1.5 % at 20 x 20, 10-12 % at 16, 14 and 12 x 12, where holes fall between the
#: nodes (and at 12 x 12 the design does not move: the gradient misses them too); the
#: two-triangle mesh 7.5 % at 30 x 30, a circle's gmsh mesh 8 % at 20 (grid 41).
RESOLVED_AREA = 0.05


def mesh_params(cfg: Config) -> MembraneMeshParams:
    """Mesh parameters of a configuration.

    gmsh meshes embed the targets as vertices; structured meshes need not (point values
    are exact anywhere, see ``state.PointFunctional``).
    """
    return MembraneMeshParams(
        length=cfg.side,
        n=cfg.mesh_n,
        cell_type=cfg.cell_type,
        structured=cfg.structured,
        diagonal=cfg.diagonal,
        targets=() if cfg.structured else tuple(t.point for t in cfg.targets),
    )


def design_grid(cfg: Config) -> levelset.Grid:
    """The level-set grid over the membrane (``cases.membrane_grid``)."""
    return membrane_grid(cfg)


@dataclass
class Problem:
    """Compiled state problem plus the grid and its transfer to the mesh."""

    cfg: Config
    mesh_data: MeshData
    state: MembraneState
    grid: levelset.Grid
    transfer: GridTransfer

    @classmethod
    def build(cls, cfg: Config, comm: MPI.Comm = MPI.COMM_WORLD) -> Problem:
        """Mesh, spaces, forms and solver for a configuration."""
        if cfg.is_default_square:
            data = square_membrane(comm, mesh_params(cfg))
        else:
            data = outline_mesh(cfg, comm)
        state = MembraneState(cfg, data)
        grid = design_grid(cfg)
        return cls(cfg, data, state, grid, GridTransfer(grid.x, grid.y, state.Q))

    def gap_stretch(self) -> float | None:
        """The stretch that closes a reference gap in the prestretched configuration: None
        (the frame's, ``Config.reference_gap``) where the whole outline is clamped, else the
        solved prestretch's smallest principal stretch (``margins.smallest_prestretch``: a
        free edge necks). Collective; the value is kept."""
        m = self.cfg.membrane
        if all(p.clamped for p in m.parts if not p.is_hole) and not m.holes:
            return None
        if not hasattr(self, "_gap_stretch"):
            self._gap_stretch = margins.smallest_prestretch(self.state)
        return self._gap_stretch

    def set_levelset(self, phi: np.ndarray) -> None:
        """Project a grid level set onto the mesh design field, held by the grid's zones
        (``Grid.hold``: whatever the design, no electrode in a keep-out zone)."""
        self.transfer.to_mesh(self.grid.hold(phi, 0), self.state.design.x.array)

    def set_levelsets(self, phis) -> None:
        """Project one grid level set per electrode onto the mesh design fields."""
        if len(phis) != len(self.state.designs):
            raise ValueError(f"{len(phis)} level sets for {len(self.state.designs)} electrodes")
        for e, (phi, design) in enumerate(zip(phis, self.state.designs, strict=True)):
            self.transfer.to_mesh(self.grid.hold(phi, e), design.x.array)

    def solve(self, phi: np.ndarray, voltage: float | None = None, warm: bool = True) -> SolveInfo:
        """Solve the state for a level-set design at ``voltage`` (V)."""
        self.set_levelset(phi)
        return self.state.solve(voltage, warm=warm)

    def intuitive(self) -> np.ndarray:
        """The case's intuitive design on the grid."""
        return intuitive_levelset(self.cfg, self.grid.X, self.grid.Y)

    def record(self, phi: np.ndarray, design: str, info: SolveInfo, wall_s: float) -> dict:
        """The ``solve`` JSON record (mm, kV) of the current state."""
        st = self.state
        directional = st.directional_displacements()
        targets = [target_record(t, d) for t, d in zip(self.cfg.targets, directional, strict=True)]
        bodies = {"springs": st.springs()} if self.cfg.bodies else {}
        return {
            "case": self.cfg.name,
            "design": design,
            "voltage_kV": st.voltage / 1e3,
            "targets": targets,
            **bodies,
            "objective_mm": float(np.sum(directional)) * 1e3,
            "mean_displacement_mm": float(np.mean(directional)) * 1e3,
            "area_fraction": area_fraction(self.cfg, self.grid, phi),
            "features": FeatureFilter(self.cfg, self.grid).record(phi),
            "snes_iterations": int(info.snes_iterations),
            **margins.evaluate(st),
            "dofs": st.ndofs(),
            "cells": st.ncells(),
            "wall_s": wall_s,
        }


def target_record(t: Target, d: float) -> dict:
    """A target's entry of a JSON record: its point (a body's: the centroid), direction
    and ``displacement_mm``, its term in the objective (m -> mm; a rotation target's is its
    rotation in degrees, also ``rotation_deg``), with ``body`` for a body's target."""
    out = {
        "point_mm": [round(float(c) * 1e3, 12) for c in t.point],
        "direction": [float(c) for c in t.direction],
        "displacement_mm": float(d) * 1e3,
    }
    if t.body:
        out["body"] = t.body
    if t.rotation:
        out["rotation_deg"] = out["displacement_mm"]
    return out


def describe_target(entry: dict) -> str:
    """A target's entry of a record (``target_record``) in words, for the command line."""
    if "rotation_deg" in entry:
        return f"body {entry['body']} rotation: {entry['rotation_deg']:.4f} deg"
    where = f"body {entry['body']}" if "body" in entry else f"target {entry['point_mm']} mm"
    direction = [round(c, 4) for c in entry["direction"]]
    return f"{where} along {direction}: {entry['displacement_mm']:.4f} mm"


def describe_springs(record: dict) -> list[str]:
    """The springs of a record (``state.springs``) in words, one line each."""
    return [
        f"spring on body {s['body']}: force {s['spring_force_magnitude_N']:.4g} N, work against "
        f"it {s['spring_work_J'] * 1e3:.4g} mJ"
        for s in record.get("springs", ())
    ]


def analyse(
    cfg: Config,
    phi: np.ndarray | None = None,
    design: str = "intuitive",
    voltage: float | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> tuple[Problem, dict]:
    """Build the problem, solve one design (default: the intuitive one) and report it."""
    t0 = time.perf_counter()
    problem = Problem.build(cfg, comm)
    if phi is None:
        phi = problem.intuitive()
    elif phi.shape != problem.grid.shape:
        raise ValueError(f"level set of shape {phi.shape} does not match grid {problem.grid.shape}")
    try:
        info = problem.solve(phi, voltage)
    except SolverDivergedError as err:
        # past the critical voltage: said as a loss of stability, not as Newton's failure
        raise stability.diagnose(problem.state, err) from None
    return problem, problem.record(phi, design, info, time.perf_counter() - t0)


def warn_if_unresolved(problem: Problem, phis: list[np.ndarray]) -> bool:
    """Warn (rank 0) where the mesh does not resolve the design ``phis`` (one level set per
    electrode): the electrode area the state integrates differs from the level set's by more
    than ``RESOLVED_AREA`` of the membrane. Collective; sets the mesh's design fields.

    Returns:
        Whether it warned.
    """
    cfg, grid, state = problem.cfg, problem.grid, problem.state
    problem.set_levelsets(phis)
    membrane = cfg.membrane.area
    seen = [state.area(e) / membrane for e in range(len(phis))]
    own = [levelset.exact_area(grid.hold(p, e), grid) / membrane for e, p in enumerate(phis)]
    off = [e for e in range(len(phis)) if abs(seen[e] - own[e]) > RESOLVED_AREA]
    if off and state.comm.rank == 0:
        e = off[0]
        name = f" {cfg.electrodes[e].name!r}" if cfg.electrodes else ""
        matched = 2 * cfg.mesh_n + 1
        # a grid already that coarse is no way out (a 50 x 24 mm strip at --mesh 16 --grid
        # 33 was told '--grid 33'): its features are two spacings wide, the mesh must refine
        advice = (
            f"a finer mesh, or a grid of 2 mesh.n + 1 nodes (--grid {matched})"
            if cfg.grid_n > matched
            else f"a finer mesh (the grid's {cfg.grid_n} nodes are already at most 2 mesh.n + 1)"
        )
        logging.getLogger(__name__).warning(
            "warning: the mesh (mesh.n = %d, %.3g mm elements) does not resolve the "
            "design: it integrates an electrode%s area fraction of %.3f where the level "
            "set's own is %.3f (features of the level-set grid's %.3g mm fall between its "
            "nodes, and their gradient with them: the design may not move); %s",
            cfg.mesh_n,
            element_size(cfg) * 1e3,
            name,
            seen[e],
            own[e],
            min(grid.dx, grid.dy) * 1e3,
            advice,
        )
    return bool(off)
