"""The optimiser's stop rule: when J and the area have settled, and the step cap after
stalled steps (see ``optimizer``'s module docstring)."""

from __future__ import annotations

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.config import Config
from dea_fenicsx.optim.history import area_ok


class StopRule:
    """The stop tests of an optimisation on ``grid``; ``phase_start`` is the first
    iteration of the current phase (``Optimizer.phases``), ``refinement`` whether that
    phase continues a converged design with a narrower smoothing."""

    def __init__(self, cfg: Config, grid: levelset.Grid) -> None:
        self.cfg = cfg
        self.grid = grid
        self.phase_start = 0
        self.refinement = False

    def enter(self, start: int, refinement: bool) -> None:
        """A phase begins at iteration ``start``."""
        self.phase_start, self.refinement = start, refinement

    def step_cap(self, stalls: int) -> float:
        """The largest step (m): ``step_mm``, halved by every stall beyond ``stall_restarts``
        (since the last new best design), so that a design that keeps stalling without
        settling (restarts that each dip J and recover, an area that still drifts for small
        gains) moves less and less."""
        opt = self.cfg.optimization
        return opt["step_mm"] * 1e-3 * 0.5 ** max(0, stalls - opt["stall_restarts"])

    def stall_ends_phase(self, stalls: int, history: list[dict]) -> bool:
        """Whether a stalled step ends the current phase: the design has settled
        (``settled``; a restart from the full step then cost ~7 rejected state solves and
        did not change the Case I designs), or the restarts are used up and the step cap
        has fallen below the stall threshold (``step_tol`` grid spacings)."""
        threshold = self.cfg.optimization["step_tol"] * min(self.grid.dx, self.grid.dy)
        return self.settled(history) or self.step_cap(stalls) < threshold

    def settled(self, history: list[dict]) -> bool:
        """Over the last ``stop_window`` iterations of the phase the area stayed within 1 %
        and J within ``2 rel_tol`` of their last values, and the area meets the constraint.
        A stall while the design still drifts (e.g. an "at-most" area still shrinking for
        small gains) restarts the step."""
        opt = self.cfg.optimization
        window = opt["stop_window"]
        if len(history) < window + self.phase_start:
            return False
        J = np.array([r["objective_mm"] for r in history[-window:]])
        area = np.array([r["area_fraction"] for r in history[-window:]])
        return bool(
            np.all(np.abs(J - J[-1]) <= 2 * opt["rel_tol"] * abs(J[-1]))
            and np.all(np.abs(area - area[-1]) <= 0.01 * abs(area[-1]))
            and area_ok(area[-1], self.cfg)
        )

    def converged(self, history: list[dict]) -> bool:
        """The stop rule: after ``min_iter`` iterations, over the last ``stop_window``
        iterations (of the current phase) J varied by less than ``rel_tol`` and the area by
        less than 1 % (relative to the last values), and the area meets the constraint. A
        refinement, whose start had converged, has converged once it has ``settled``."""
        opt = self.cfg.optimization
        if self.refinement:
            return self.settled(history)
        window = opt["stop_window"]
        if len(history) < max(opt["min_iter"], window + self.phase_start):
            return False
        J = np.array([r["objective_mm"] for r in history[-window:]])
        area = np.array([r["area_fraction"] for r in history[-window:]])
        spread = np.ptp(J) / max(abs(J[-1]), 1e-30)
        moved = np.ptp(area) / max(abs(area[-1]), 1e-30)
        return bool(spread < opt["rel_tol"] and moved < 0.01 and area_ok(area[-1], self.cfg))
