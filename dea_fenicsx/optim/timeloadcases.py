r"""Several electrodes designed for their time response, over their load cases.

In load case :math:`k` every electrode :math:`e` follows the ``time.history`` waveform
scaled to its voltage :math:`V_{k,e}` (``TimeObjective.case_histories``); the membrane is
marched through it from the relaxed prestretch, and

.. math:: J = \sum_k w_k J_k(u_k(\cdot, t)),

:math:`J_k` the time objective (``at``, ``mean``, ``track``) of the case's targets. The
cases' marches do not couple: :math:`dJ/d\phi_e = \sum_k w_k\,dJ_k/d\phi_e`, each the
discrete adjoint of its own march backward in time, one backward walk per load case for
every electrode (``TimeAdjoint.gradients``). As for one electrode the gradient is computed
for accepted designs only; the forward states of every case are kept until then.
"""

from __future__ import annotations

import time

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.cases import domain_area, intuitive_electrodes
from dea_fenicsx.config import Config
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.verify import SharpSteps, conforming_electrodes_steps, wall_s
from dea_fenicsx.state import SolveInfo
from dea_fenicsx.state.timeadjoint import Snapshots, TimeAdjoint
from dea_fenicsx.state.timestep import march


def case_objective(cfg: Config, k: int, displacements: np.ndarray) -> tuple[float, np.ndarray]:
    """Load case ``k``'s J (m) of the directional displacements of every target (rows:
    times, 0 first) and ``dJ/d displacements`` (zero columns: the other cases' targets)."""
    mine = list(cfg.load_cases[k].targets)
    J, dJ_mine = cfg.time.value(displacements[:, mine])
    dJ = np.zeros_like(displacements)
    dJ[:, mine] = dJ_mine
    return J, dJ


def march_cases(state, cfg: Config, keep: bool = False) -> list[tuple]:
    """Every load case of the design on ``state``'s mesh marched through its histories:
    per case ``(response, J_k, dJ_k/d displacements, snapshots or None)``."""
    out = []
    times = cfg.time.times()
    for k in range(len(cfg.load_cases)):
        snaps = Snapshots(state) if keep else None
        response = march(
            state, cfg.time.case_histories(cfg, k), times, on_step=snaps, hold=cfg.time.hold
        )
        J, dJ = case_objective(cfg, k, np.array(response.displacements))
        out.append((response, J, dJ, snaps))
    return out


class TimeLoadCaseObjective:
    """Several electrodes' objective over the time responses of their load cases."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.cfg = problem.cfg
        self.deferred = True
        self.margin = None
        self._adjoint: TimeAdjoint | None = None  # compiled at the first gradient
        self.cases: list[tuple] = []  # march_cases of the design last solved

    def march(self, phis, keep: bool = False) -> tuple[SolveInfo, float]:
        """March every load case of ``phis`` (one level set per electrode): info and J."""
        t0 = time.perf_counter()
        self.problem.set_levelsets(list(phis))
        self.cases = march_cases(self.problem.state, self.cfg, keep)
        weights = [c.weight for c in self.cfg.load_cases]
        J = sum(w * c[1] for w, c in zip(weights, self.cases, strict=True))
        its = sum(int(sum(c[0].snes_iterations)) for c in self.cases)
        steps = len(self.cfg.time.times()) * len(self.cases)
        info = SolveInfo(self.problem.state.voltage, its, steps, 0, time.perf_counter() - t0)
        return info, J

    def solve(
        self, phis: list[np.ndarray], gradient: bool = True
    ) -> tuple[SolveInfo, float, list[np.ndarray]]:
        """Every load case of ``phis``: info, J (m) and, with ``gradient``, the grid gradient
        of each electrode (else zeros: ``gradient()`` for an accepted design)."""
        info, J = self.march(phis, keep=True)
        if gradient:
            return info, J, self.gradient()
        return info, J, [np.zeros(self.problem.grid.shape) for _ in phis]

    def gradient(self) -> list[np.ndarray]:
        """The grid gradient of each electrode of the design last solved."""
        if self._adjoint is None:
            self._adjoint = TimeAdjoint(self.problem.state)
        transfer = self.problem.transfer
        grads = [np.zeros(self.problem.grid.shape) for _ in self.cfg.electrodes]
        for case, (_, _, dJ, snaps) in zip(self.cfg.load_cases, self.cases, strict=True):
            if case.weight == 0.0:
                continue
            for g, ge in zip(grads, self._adjoint.gradients(snaps, weights=dJ), strict=True):
                g += case.weight * transfer.to_grid(ge)
        return grads

    def reference(self) -> tuple[float, dict]:
        """The intuitive designs' objective (m) and their record."""
        phis = np.stack(intuitive_electrodes(self.cfg, self.problem.grid))
        info, J = self.march(phis)
        return J, self.record(phis, "intuitive", info, J)

    def record(self, phis: np.ndarray, design: str, info: SolveInfo, J: float) -> dict:
        """The JSON record (mm, kV, s) of the design last marched: every load case."""
        cfg, grid = self.cfg, self.problem.grid
        spec = cfg.time
        area = domain_area(cfg, grid)
        # the gap a reference gap is at least once prestretched, as the equilibrium record's
        # (``LoadCaseObjective.record``): not lambda_x, which overstated it on a strip with
        # free sides (42.3 mm beside its mask's 29.2 mm)
        stretch = self.problem.gap_stretch() or cfg.gap_stretch
        return {
            "case": cfg.name,
            "design": design,
            "objective_mm": -J * 1e3,
            "load_cases": [
                _case_record(cfg, k, response, Jk)
                for k, (response, Jk, _, _) in enumerate(self.cases)
            ],
            "time_objective": {
                "history": spec.spec,
                "objective": spec.objective,
                "window_s": [spec.start, spec.end],
                "dt_s": float(spec.times()[0]),
                "hold_s": spec.hold,
            },
            "times_s": self.cases[0][0].times,
            "area_fractions": {
                e.name: levelset.exact_area(p, grid) / area
                for e, p in zip(cfg.electrodes, phis, strict=True)
            },
            "min_gap_mm": levelset.min_gap(list(phis)) * stretch * 1e3,
            "snes_iterations": int(info.snes_iterations),
            "wall_s": info.wall_s,
        }

    def columns(self) -> dict[str, float]:
        """Each load case's objective (mm) of the design last solved."""
        return {
            f"objective_{c.name}_mm": -case[1] * 1e3
            for c, case in zip(self.cfg.load_cases, self.cases, strict=True)
        }


def _case_record(cfg: Config, k: int, response, Jk: float) -> dict:
    """Load case ``k``'s record: voltages, weight, objective, its targets' displacements
    against time and at the end."""
    case = cfg.load_cases[k]
    disp = 1e3 * np.array(response.displacements)
    volts = zip(cfg.electrodes, case.voltages, strict=True)
    return {
        "name": case.name,
        "voltages_kV": {e.name: v / 1e3 for e, v in volts},
        "weight": case.weight,
        "objective_mm": -Jk * 1e3,
        "targets": [
            {
                "point_mm": [round(float(c) * 1e3, 12) for c in cfg.targets[i].point],
                "direction": [float(c) for c in cfg.targets[i].direction],
                "displacement_mm": float(disp[-1, i]),
                "displacements_mm": disp[:, i].tolist(),
            }
            for i in case.targets
        ],
    }


def conforming_march_electrodes_steps(cfg: Config, grid: levelset.Grid, phis) -> SharpSteps:
    """The time objective of sharp electrodes on one conforming mesh, every load case
    marched (``verify.conforming_electrodes_steps``)."""
    state = yield from conforming_electrodes_steps(cfg, grid, phis)
    t0 = time.perf_counter()
    cases = march_cases(state, cfg)
    weights = [c.weight for c in cfg.load_cases]
    names = [e.name for e in cfg.electrodes]
    return {
        "load_cases": [
            {"name": c.name, "objective_mm": -Jk * 1e3}
            for c, (_, Jk, _, _) in zip(cfg.load_cases, cases, strict=True)
        ],
        "objective_mm": -1e3 * sum(w * c[1] for w, c in zip(weights, cases, strict=True)),
        "electrode_area_fractions": {
            n: state.area(i) / cfg.membrane.area for i, n in enumerate(names)
        },
        "cells": state.ncells(),
        "dofs": state.ndofs(),
        "snes_iterations": sum(int(sum(c[0].snes_iterations)) for c in cases),
        "wall_s": wall_s(state, t0),
    }
