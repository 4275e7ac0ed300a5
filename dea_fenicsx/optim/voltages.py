r"""The design voltages of the objective: a weighted sum over voltages, and the voltage up
to which a design must keep a stable equilibrium (issue 18).

With ``optimization.voltages_kV`` :math:`= [V_1, \dots, V_n]` and ``voltage_weights``
:math:`[w_1, \dots, w_n]` (default :math:`1/n` each) the objective is

.. math:: J(\phi) = \sum_k w_k J_k(\phi), \qquad
          J_k = -\sum_i T_i\cdot(u_k(p_i) - u_{pre}(p_i)),

with :math:`u_k` the equilibrium at :math:`V_k`. Each state is an equilibrium of the one Gibbs
energy at its own voltage, so the states do not couple and the gradient is
:math:`\sum_k w_k\,dJ_k/d\phi`, each term the adjoint of the tangent at its own state. Each
voltage's state is warm-started from that voltage's state of the previous design (a design
step changes a state less than a voltage step). An empty list is the single
``loading.voltage_kV``, on exactly the single-voltage path.

``optimization.stable_up_to_kV`` :math:`V_s > 0` adds :math:`V_s` with weight 0: a design
is a failed trial, which the optimiser rejects (the step halves), when no state converges
at :math:`V_s` (from the previous design's state there: its branch may have ended below,
at a limit point), or when the state that converged is not stable: the smallest
eigenvalue of the condensed tangent (``state.stability.TangentSpectrum``) is not positive.
The second test matters: a warm start from the previous design's state at :math:`V_s` can
converge to an equilibrium beyond the design's own limit point (Case I: a design whose
branch ends at 7.66 kV converged at 7.7 kV). So every accepted design has a stable
equilibrium at :math:`V_s`. The state at :math:`V_s` costs a solve and an eigenvalue (one
factorisation), no adjoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dea_fenicsx.config import Config
from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.breakdown import MarginMeasure, breakdown_measure, tension_measure
from dea_fenicsx.state import SolveInfo, SolverDivergedError
from dea_fenicsx.state.stability import TangentSpectrum


@dataclass(frozen=True)
class DesignVoltage:
    """One voltage of the objective (V) and its weight (0: the stability check)."""

    voltage: float
    weight: float


def design_voltages(cfg: Config) -> list[DesignVoltage]:
    """The design voltages of a config, ascending (a continuation path of each design)."""
    opt = cfg.optimization
    kv = list(opt.get("voltages_kV") or [])
    if kv:
        weights = list(opt.get("voltage_weights") or []) or [1.0 / len(kv)] * len(kv)
        pairs = [(v * 1e3, float(w)) for v, w in zip(kv, weights, strict=True)]
    else:
        pairs = [(cfg.voltage, 1.0)]
    stable = opt.get("stable_up_to_kV", 0.0) * 1e3
    if stable > 0 and all(abs(v - stable) > 1e-6 for v, _ in pairs):
        pairs.append((stable, 0.0))
    return [DesignVoltage(v, w) for v, w in sorted(pairs)]


class VoltageSet:
    """Solves a design at every design voltage and sums the objective and its gradient."""

    def __init__(self, problem: Problem, adjoint: Adjoint) -> None:
        self.problem = problem
        self.adjoint = adjoint
        self.voltages = design_voltages(problem.cfg)
        # each voltage's last converged state (local dofs), the warm start of the next design
        self._states: list[np.ndarray | None] = [None] * len(self.voltages)
        self.objectives: list[float] = []  # J_k (m) of the last design solved
        self.spectrum: TangentSpectrum | None = None  # made at the first stability check
        # smallest tangent eigenvalue (N/m^3) at the stability voltage, last design checked
        self.stability_eigenvalue: float | None = None
        # the breakdown constraint (``optim.breakdown``): its measure, and the largest
        # breakdown_ratio_max / safety over the design voltages of the last design solved
        self.breakdown: MarginMeasure | None = None
        if problem.cfg.breakdown.get("constraint", False):
            self.breakdown = breakdown_measure(adjoint, problem.transfer)
        elif problem.cfg.tension.get("constraint", False):
            # the loss-of-tension margin takes the same place (one state constraint)
            self.breakdown = tension_measure(adjoint, problem.transfer)
        self.breakdown_max: float | None = None
        self.breakdown_gradient: np.ndarray | None = None

    @property
    def single(self) -> bool:
        """Whether the objective is the one voltage's (the single-voltage path)."""
        return len(self.voltages) == 1

    def solve(self, phi: np.ndarray, gradient: bool = True) -> tuple[SolveInfo, float, np.ndarray]:
        """Solve ``phi`` at every design voltage.

        Args:
            phi: Level set on the grid.
            gradient: Also the grid gradient (else zeros) and the stability voltage.

        Returns:
            The solve information (SNES iterations summed), the weighted objective (m) and its
            grid gradient (m per unit of phi).

        Raises:
            SolverDivergedError: at the first voltage where no state converges.
        """
        problem, state = self.problem, self.problem.state
        self.breakdown_max = None
        if self.single:
            info = problem.solve(phi, self.voltages[0].voltage)
            J = state.objective()
            self.objectives = [J]
            g = self.adjoint.grid_gradient(problem.transfer) if gradient else None
            g = g if g is not None else np.zeros(problem.grid.shape)
            if self.breakdown is not None:
                self._breakdown(gradient)
            return info, J, g
        problem.set_levelset(phi)
        J, g = 0.0, np.zeros(problem.grid.shape)
        its = steps = halvings = 0
        wall = 0.0
        self.objectives = []
        for k, dv in enumerate(self.voltages):
            if dv.weight == 0.0 and not gradient:
                continue
            warm = self._states[k] is not None
            if warm:
                state.w.x.array[:] = self._states[k]
                state.voltage = dv.voltage
            # from the previous design's state a failed Newton solve is a failed trial (the
            # step halves), not a ramp from the prestretch: near a limit point that ramp
            # would cost tens of solves per trial
            info = state.solve(dv.voltage, ramp=not warm)
            if dv.weight == 0.0:
                self._check_stable(dv.voltage, info)
            self._states[k] = state.w.x.array.copy()
            its, steps, halvings = (
                its + info.snes_iterations,
                steps + info.steps,
                halvings + info.halvings,
            )
            wall += info.wall_s
            Jk = state.objective()
            self.objectives.append(Jk)
            if dv.weight != 0.0:
                J += dv.weight * Jk
                if gradient:
                    g += dv.weight * self.adjoint.grid_gradient(problem.transfer)
                if self.breakdown is not None:
                    self._breakdown(gradient)
        return SolveInfo(self.voltages[-1].voltage, its, steps, halvings, wall), J, g

    def _check_stable(self, voltage: float, info: SolveInfo) -> None:
        """Raise ``SolverDivergedError`` unless the converged state at ``voltage`` is stable
        (smallest condensed tangent eigenvalue > 0)."""
        if self.spectrum is None:
            self.spectrum = TangentSpectrum(self.problem.state)
        mu = self.spectrum.smallest()
        self.stability_eigenvalue = mu
        if not mu > 0.0:
            raise SolverDivergedError(
                voltage,
                voltage,
                f"unstable equilibrium (smallest tangent eigenvalue {mu:.3g} N/m^3), below "
                "optimization.stable_up_to_kV",
                int(info.snes_iterations),
            )

    def _breakdown(self, gradient: bool) -> None:
        """The breakdown margin of the current state: ``breakdown_max`` (the largest
        ``breakdown_ratio_max / safety`` over the design voltages so far) and, at the worst
        voltage, the grid gradient of the KS mean ``G`` (``breakdown_gradient``)."""
        ratio = self.breakdown.ratio_max()
        if self.breakdown_max is not None and ratio <= self.breakdown_max:
            return
        self.breakdown_max = ratio
        if gradient:
            _, integral = self.breakdown.value()
            self.breakdown_gradient = self.breakdown.grid_gradient(integral)
