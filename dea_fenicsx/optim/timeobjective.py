r"""The objective over the time response of a viscoelastic membrane (``[time]``).

Each design is marched through the voltage history from the relaxed, prestretched
membrane (``state.timestep.march``), and

.. math:: J = -\sum_n c_n \sum_i T_i\cdot u_n(p_i)

with the weights :math:`c_n` of ``config.timeobjective.TimeObjective.weights`` (the time
``time_s``, or the trapezoidal mean over ``window_s``), or the RMS error to a trajectory
(``track``); ``TimeObjective.value`` gives J and its derivative by each displacement.
Its gradient is the discrete adjoint backward in time through the internal variables
(``state.timeadjoint``), computed for accepted designs only (``deferred``): the forward
march keeps its states (``Snapshots``), the memory of ``N`` displacement and
internal-variable fields.
"""

from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI

from dea_fenicsx import levelset
from dea_fenicsx.config import Config
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.verify import SharpSteps, conforming_state_steps, solve_steps, wall_s
from dea_fenicsx.state import SolveInfo
from dea_fenicsx.state.timeadjoint import Snapshots, TimeAdjoint
from dea_fenicsx.state.timestep import TimeResponse, march


class TimeResponseObjective:
    """One electrode's objective at a time, or over a window, of its response."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.spec = problem.cfg.time
        self.times = self.spec.times()
        self._dJ: np.ndarray | None = None  # dJ/d(displacements) of the design last solved
        self.deferred = True
        self.margin = None
        self._adjoint: TimeAdjoint | None = None  # compiled at the first gradient
        self._snapshots: Snapshots | None = None
        self.response: TimeResponse | None = None  # of the design last solved

    def march(self, phi: np.ndarray, keep: bool = False) -> tuple[SolveInfo, float]:
        """March the level set ``phi`` through the history: solve information and J (m);
        ``keep``: the states for ``gradient``."""
        t0 = time.perf_counter()
        st = self.problem.state
        self.problem.set_levelset(phi)
        self._snapshots = Snapshots(st) if keep else None
        spec = self.spec
        self.response = march(st, spec.history, self.times, on_step=self._snapshots, hold=spec.hold)
        disp = np.array(self.response.displacements)  # (times, targets), m
        J, self._dJ = self.spec.value(disp)
        its = int(sum(self.response.snes_iterations))
        return SolveInfo(st.voltage, its, len(self.times), 0, time.perf_counter() - t0), J

    def solve(
        self, phis: list[np.ndarray], gradient: bool = True
    ) -> tuple[SolveInfo, float, list[np.ndarray]]:
        """The march of ``phis`` (one level set): info, J and, with ``gradient``, its grid
        gradient (else zeros: the loop asks ``gradient()`` for an accepted design)."""
        info, J = self.march(phis[0], keep=True)
        return info, J, self.gradient() if gradient else [np.zeros(self.problem.grid.shape)]

    def gradient(self) -> list[np.ndarray]:
        """The grid gradient of the design last solved."""
        if self._adjoint is None:
            self._adjoint = TimeAdjoint(self.problem.state)
        g = self._adjoint.gradient(self._snapshots, weights=self._dJ)
        return [self.problem.transfer.to_grid(g)]

    def reference(self) -> tuple[float, dict]:
        """The intuitive design's objective (m) and its record."""
        phi = self.problem.intuitive()
        info, J = self.march(phi)
        return J, self.record(phi, "intuitive", info, J)

    def record(self, phi: np.ndarray, design: str, info: SolveInfo, J: float) -> dict:
        """The ``solve`` record of the design last marched, with its time objective and
        response (mm, s, kV)."""
        problem, spec, response = self.problem, self.spec, self.response
        rec = problem.record(phi, design, info, info.wall_s)
        rec.update(
            objective_mm=-J * 1e3,
            time_objective={
                "history": spec.spec,
                "objective": spec.objective,
                "window_s": [spec.start, spec.end],
                "dt_s": float(self.times[0]),
                "hold_s": spec.hold,  # None: fully relaxed
            },
            times_s=response.times,
            displacements_mm=(1e3 * np.array(response.displacements)).T.tolist(),
        )
        return rec

    def columns(self) -> dict[str, float]:
        """No columns of its own."""
        return {}


def conforming_march_steps(cfg: Config, grid: levelset.Grid, phi: np.ndarray) -> SharpSteps:
    """The time objective of a design with a sharp electrode on a conforming mesh
    (``verify.conforming_state_steps``), marched through the history.

    Returns:
        ``objective_mm`` (the time objective), ``targets_mm`` (at the end of the march),
        ``electrode_area_fraction`` (of the mesh), ``cells``, ``dofs``, ``snes_iterations``,
        ``wall_s``.
    """
    state = yield from conforming_state_steps(cfg, grid, phi)
    t0 = time.perf_counter()
    response = march(state, cfg.time.history, cfg.time.times(), hold=cfg.time.hold)
    disp = np.array(response.displacements)
    return {
        "targets_mm": [1e3 * float(d) for d in disp[-1]],
        "objective_mm": -1e3 * cfg.time.value(disp)[0],
        "electrode_area_fraction": state.area() / cfg.membrane.area,
        "cells": state.ncells(),
        "dofs": state.ndofs(),
        "snes_iterations": int(sum(response.snes_iterations)),
        "wall_s": wall_s(state, t0),
    }


def conforming_march(
    cfg: Config, grid: levelset.Grid, phi: np.ndarray, comm: MPI.Comm = MPI.COMM_WORLD
) -> dict:
    """``conforming_march_steps`` run (``verify.solve_steps``)."""
    return solve_steps(comm, conforming_march_steps(cfg, grid, phi))
