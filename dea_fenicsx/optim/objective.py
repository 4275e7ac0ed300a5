"""The objective of the optimisation loop and its gradients, for one electrode or several.

Both objectives have the interface the loop calls:

- ``solve(phis, gradient)``: the state(s) of a design (a list of level sets), the objective
  J (m) and its grid gradient per electrode;
- ``deferred``: whether ``solve`` leaves the gradient to ``gradient()``, called for accepted
  designs only (the acceptance test needs J alone: a rejected trial costs the state solve);
- ``reference()``: the intuitive design's objective, the scale of J, and its record;
- ``columns()``: the history's own columns of the last design solved;
- ``margin``: the state constraint (``constraints.MarginConstraint``) or None.

``VoltageObjective``: one electrode over its design voltages (``voltages.VoltageSet``:
one voltage, or a robust objective, the stability voltage, the breakdown or tension
margin). ``LoadCaseObjective``: several electrodes over their load cases
(``loadcases.LoadCaseSet``). ``timeobjective.TimeResponseObjective``: one electrode's
response at a time or over a window of a voltage history (``[time]``);
``timeloadcases.TimeLoadCaseObjective``: several electrodes' over their load cases.
"""

from __future__ import annotations

import time

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.cases import domain_area, intuitive_electrodes
from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.constraints import MarginConstraint
from dea_fenicsx.optim.features import FeatureFilter
from dea_fenicsx.optim.loadcases import LoadCaseSet
from dea_fenicsx.optim.timeloadcases import TimeLoadCaseObjective
from dea_fenicsx.optim.timeobjective import TimeResponseObjective
from dea_fenicsx.optim.voltages import VoltageSet
from dea_fenicsx.state import SolveInfo, SolverDivergedError


def objective_for(
    problem: Problem, adjoint: Adjoint
) -> VoltageObjective | LoadCaseObjective | TimeResponseObjective | TimeLoadCaseObjective:
    """The objective of ``problem``'s config: its load cases with ``[[electrodes]]``, its
    time response with ``[time]``."""
    if problem.cfg.time is not None:
        if problem.cfg.electrodes:
            return TimeLoadCaseObjective(problem)
        return TimeResponseObjective(problem)
    if problem.cfg.electrodes:
        return LoadCaseObjective(problem, adjoint)
    return VoltageObjective(problem, adjoint)


def _reference_failed(err: SolverDivergedError) -> SolverDivergedError:
    err.args = (f"{err} (intuitive design, the reference of the objective)",)
    return err


class VoltageObjective:
    """One electrode's objective over its design voltages."""

    def __init__(self, problem: Problem, adjoint: Adjoint) -> None:
        self.problem = problem
        self.adjoint = adjoint
        self.voltages = VoltageSet(problem, adjoint)
        # on the single-voltage path without a state constraint the acceptance test needs
        # J alone: the adjoint waits for it
        self.deferred = self.voltages.single and self.voltages.breakdown is None
        self.margin = MarginConstraint(self.voltages) if self.voltages.breakdown else None

    def solve(
        self, phis: list[np.ndarray], gradient: bool = True
    ) -> tuple[SolveInfo, float, list[np.ndarray]]:
        """The design voltages' solves of ``phis`` (one level set): info, J, gradients."""
        info, J, g = self.voltages.solve(phis[0], gradient)
        return info, J, [g]

    def gradient(self) -> list[np.ndarray]:
        """The grid gradient of the design last solved (``deferred``)."""
        return [self.adjoint.grid_gradient(self.problem.transfer)]

    def reference(self) -> tuple[float, dict]:
        """The intuitive design's objective (m; the robust objective's own value with
        several voltages) and its record."""
        problem = self.problem
        t0 = time.perf_counter()
        try:
            info = problem.solve(problem.intuitive())
        except SolverDivergedError as err:
            raise _reference_failed(err) from None
        record = problem.record(problem.intuitive(), "intuitive", info, time.perf_counter() - t0)
        J = problem.state.objective()
        if not self.voltages.single:
            J = self.voltages.solve(problem.intuitive(), gradient=False)[1]
        return J, record

    def columns(self) -> dict[str, float]:
        """No columns of its own."""
        return {}


class LoadCaseObjective:
    """Several electrodes' objective over their load cases."""

    def __init__(self, problem: Problem, adjoint: Adjoint) -> None:
        self.problem = problem
        self.cfg = problem.cfg
        self.cases = LoadCaseSet(problem, adjoint)
        self.deferred = False
        self.margin = None

    def solve(
        self, phis: list[np.ndarray], gradient: bool = True
    ) -> tuple[SolveInfo, float, list[np.ndarray]]:
        """Every load case of ``phis``: solve information, J (m) and gradients."""
        return self.cases.solve(list(phis), gradient)

    def reference(self) -> tuple[float, dict]:
        """The intuitive designs' objective (m) and their record."""
        t0 = time.perf_counter()
        intuitive = np.stack(
            intuitive_electrodes(self.cfg, self.problem.grid, stretch=self.problem.gap_stretch())
        )
        try:
            info, J, _ = self.solve(list(intuitive), gradient=False)
        except SolverDivergedError as err:
            raise _reference_failed(err) from None
        return J, self.record(intuitive, "intuitive", info, time.perf_counter() - t0)

    def columns(self) -> dict[str, float]:
        """Each load case's objective (mm) of the design last solved."""
        return {
            f"objective_{c.name}_mm": -Jk * 1e3
            for c, Jk in zip(self.cfg.load_cases, self.cases.objectives, strict=True)
        }

    def record(
        self, phis: np.ndarray, design: str, info, wall_s: float, cases: LoadCaseSet | None = None
    ) -> dict:
        """The JSON record (mm, kV) of the design last solved by ``cases`` (default the
        objective's): every load case."""
        cfg, grid = self.cfg, self.problem.grid
        cases = self.cases if cases is None else cases
        J = sum(c.weight * Jk for c, Jk in zip(cfg.load_cases, cases.objectives, strict=True))
        area = domain_area(cfg, grid)  # the membrane's, relative to which f is
        # what a reference gap is at least once prestretched: the solved prestretch's
        # smallest stretch where a part is free, else the frame's (``Config.gap_stretch``:
        # its smaller one, 1 with glued bodies)
        stretch = self.problem.gap_stretch() or cfg.gap_stretch
        return {
            "case": cfg.name,
            "design": design,
            "objective_mm": -J * 1e3,
            "load_cases": cases.records(),
            "area_fractions": {
                e.name: levelset.exact_area(p, grid) / area
                for e, p in zip(cfg.electrodes, phis, strict=True)
            },
            "min_gap_mm": levelset.min_gap(list(phis)) * stretch * 1e3,
            "features": {
                e.name: FeatureFilter(cfg, grid).record(p)
                for e, p in zip(cfg.electrodes, phis, strict=True)
            },
            "snes_iterations": int(info.snes_iterations),
            "dofs": cases.problem.state.ndofs(),
            "cells": cases.problem.state.ncells(),
            "wall_s": wall_s,
        }
