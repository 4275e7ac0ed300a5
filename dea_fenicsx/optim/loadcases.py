r"""Several electrodes and load cases: the objective and its gradient per electrode.

With electrodes :math:`\Omega_1, \dots, \Omega_n` (level sets :math:`\phi_e`) and load cases
:math:`k` (electrode voltages :math:`V_{k,e}`, weight :math:`w_k`, targets
:math:`(p_i, T_i)_{i \in I_k}`) the objective is

.. math:: J = \sum_k w_k J_k, \qquad J_k = -\sum_{i \in I_k} T_i\cdot(u_k(p_i) - u_{pre}(p_i)),

with :math:`u_k` the equilibrium of the Gibbs energy whose electrical part is
:math:`\sum_e \chi_e W_e(F, V_{k,e}/H)` (``MembraneState.set_electrode_voltages``). The
load cases' states do not couple, so :math:`dJ/d\phi_e = \sum_k w_k\,dJ_k/d\phi_e`, each
term from the adjoint of the tangent at its own state, one adjoint solve per load case for
every electrode. Each load case's state is warm-started from its own state of the
previous design (a design step changes it less than switching load case does); a failed
warm solve is a failed trial (the optimiser halves its step), as in ``optim.voltages``.
"""

from __future__ import annotations

import numpy as np

from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem, target_record
from dea_fenicsx.state import SolveInfo, margins


class LoadCaseSet:
    """Solves a design of several electrodes in every load case and sums the objective."""

    def __init__(self, problem: Problem, adjoint: Adjoint) -> None:
        self.problem = problem
        self.adjoint = adjoint
        cfg = problem.cfg
        self.cases = cfg.load_cases
        all_directions = np.array([t.direction for t in cfg.targets])
        # each load case's target directions over all targets (zero rows: not its targets)
        self.directions = []
        for case in self.cases:
            d = np.zeros_like(all_directions)
            d[list(case.targets)] = all_directions[list(case.targets)]
            self.directions.append(d)
        self._states: list[np.ndarray | None] = [None] * len(self.cases)
        self._voltages = [0.0] * len(self.cases)
        self.objectives: list[float] = []  # J_k (m) of the last design solved
        self.displacements: list[np.ndarray] = []  # each case's directional displacements
        self.springs: list[list[dict]] = []  # each case's springs (``state.springs``)

    def solve_case(self, k: int) -> SolveInfo:
        """Solve load case ``k`` for the design on the mesh (warm from its last state)."""
        state = self.problem.state
        voltage = state.set_electrode_voltages(self.cases[k].voltages)
        warm = self._states[k] is not None
        if warm:
            state.w.x.array[:] = self._states[k]
            state.voltage = self._voltages[k]
        info = state.solve(voltage, warm=warm, ramp=not warm)
        self._states[k] = state.w.x.array.copy()
        self._voltages[k] = voltage
        return info

    def case_displacements(self, k: int) -> np.ndarray:
        """``T_i . (u(p_i) - u_pre(p_i))`` (m) of load case ``k``'s targets, current state."""
        d = self.problem.state.target_displacements()
        return np.sum(d * self.directions[k], axis=1)[list(self.cases[k].targets)]

    def solve(
        self, phis: list[np.ndarray], gradient: bool = True
    ) -> tuple[SolveInfo, float, list[np.ndarray]]:
        """Solve the design ``phis`` (one level set per electrode) in every load case.

        Returns:
            The solve information (SNES iterations summed), the weighted objective (m) and its
            grid gradient for each electrode (m per unit of phi; zeros without ``gradient``).

        Raises:
            SolverDivergedError: at the first load case where no state converges.
        """
        problem = self.problem
        problem.set_levelsets(phis)
        J = 0.0
        grads = [np.zeros(problem.grid.shape) for _ in phis]
        its = steps = halvings = 0
        wall = 0.0
        self.objectives, self.displacements, self.springs = [], [], []
        for k, case in enumerate(self.cases):
            info = self.solve_case(k)
            its, steps, halvings = (
                its + info.snes_iterations,
                steps + info.steps,
                halvings + info.halvings,
            )
            wall += info.wall_s
            directional = self.case_displacements(k)
            self.displacements.append(directional)
            self.springs.append(problem.state.springs())
            Jk = -float(np.sum(directional))
            self.objectives.append(Jk)
            J += case.weight * Jk
            if gradient and case.weight != 0.0:
                case_grads = self.adjoint.design_gradients(self.directions[k])
                for g, gk in zip(grads, case_grads, strict=True):
                    g += case.weight * problem.transfer.to_grid(gk)
        voltage = max(self._voltages)
        return SolveInfo(voltage, its, steps, halvings, wall), J, grads

    def records(self) -> list[dict]:
        """Each load case of the last design solved: voltages (kV), objective and targets
        (mm), and its margins (``state.margins.evaluate``: breakdown, smallest principal
        stress), for ``result.json``. Collective: each case's state is put back in turn,
        the last one solved left as it was."""
        cfg, state = self.problem.cfg, self.problem.state
        out = []
        for k, case in enumerate(self.cases):
            state.set_electrode_voltages(case.voltages)
            state.set_state(self._states[k], self._voltages[k])
            targets = [
                target_record(cfg.targets[i], d)
                for i, d in zip(case.targets, self.displacements[k], strict=True)
            ]
            bodies = {"springs": self.springs[k]} if cfg.bodies else {}
            out.append(
                {
                    "name": case.name,
                    "voltages_kV": {
                        e.name: v / 1e3 for e, v in zip(cfg.electrodes, case.voltages, strict=True)
                    },
                    "weight": case.weight,
                    "objective_mm": -self.objectives[k] * 1e3,
                    "targets": targets,
                    **bodies,
                    **margins.evaluate(state),
                }
            )
        return out
