"""The optimiser's stop rule: when J and the area have settled, the step cap after stalled
steps and what a stall of the retries leads to (see ``optimizer``'s module docstring)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.config import Config
from dea_fenicsx.optim.history import area_ok

# a settled cycle of designs (``StopRule.cycling``): at least this many falls of J per this
# many accepted iterations (a 2-cycle falls every other one, Case I's 5-cycle 2 in 5),
# with the best J of the window's last ``CYCLE_WINDOW`` no better than its first's
CYCLE_WINDOW = 20
CYCLE_FALLS = 5


@dataclass
class Ladder:
    """The step ladders' state of an optimisation loop: rejected trials in a row, stalls
    since the last clear improvement, and since the last accepted step whether a stall
    restart after a rejection and a ladder along the unregularised shape gradient came."""

    rejections: int = 0
    stalls: int = 0
    restarted: bool = False
    unregularised: bool = False
    cycles: int = 0
    cycle_start: int = 0

    @classmethod
    def restore(cls, data) -> Ladder:
        """The state written by ``counts`` into a checkpoint's ``data``."""
        return cls(
            int(data["rejections"]),
            int(data.get("stalls", 0)),
            bool(data.get("restarted", 0)),
            bool(data.get("unregularised", 0)),
            int(data.get("cycles", 0)),
            int(data.get("cycle_start", 0)),
        )

    def counts(self) -> dict[str, int]:
        """The state as integers, for a checkpoint."""
        return {k: int(v) for k, v in asdict(self).items()}

    def accepted(self) -> None:
        """A trial was accepted: the next rejection starts a new ladder."""
        self.rejections, self.restarted, self.unregularised = 0, False, False


class StopRule:
    """The stop tests of an optimisation on ``grid``; ``phase_start`` is the first
    iteration of the current phase (``Optimizer.phases``), ``refinement`` whether that
    phase continues a converged design with a narrower smoothing.

    ``carried``: the run starts from a coarser level's converged design
    (``optimization.levels``), which it has to improve or confirm at its resolution: no
    ``min_iter``, and a stall in its first phase ends it once the rows so far have settled
    (``stall_ends_phase``)."""

    def __init__(self, cfg: Config, grid: levelset.Grid) -> None:
        self.cfg = cfg
        self.grid = grid
        self.phase_start = 0
        self.refinement = False
        self.carried = False

    def enter(self, start: int, refinement: bool) -> None:
        """A phase begins at iteration ``start``."""
        self.phase_start, self.refinement = start, refinement

    def step_cap(self, stalls: int, cycles: int = 0) -> float:
        """The largest step (m): ``step_mm``, halved by every stall beyond ``stall_restarts``
        (since the last new best design), so that a design that keeps stalling without
        settling (restarts that each dip J and recover, an area that still drifts for small
        gains) moves less and less, and by each settled cycle of the phase (``cycles``,
        ``cycling``)."""
        opt = self.cfg.optimization
        return opt["step_mm"] * 1e-3 * 0.5 ** (max(0, stalls - opt["stall_restarts"]) + cycles)

    def stall_ends_phase(self, stalls: int, history: list[dict]) -> bool:
        """Whether a stalled step ends the current phase: the design has settled
        (``settled``; a restart from the full step then cost ~7 rejected state solves and
        did not change the Case I designs), or the restarts are used up and the step cap
        has fallen below the stall threshold (``step_tol`` grid spacings).

        In the first phase of a ``carried`` run the rows so far suffice when there are
        fewer than the window: its start had settled at the level below, and a restart
        from the full step (4 grid spacings at 160 x 160 for the default 0.5 mm) explores
        at the coarser level's scale. At Case I's finest level the restarts and the
        unregularised ladders after its first stall took 24 s of 52, in 60 rejected trials
        that moved the design by 0.002-0.008 mm."""
        threshold = self.cfg.optimization["step_tol"] * min(self.grid.dx, self.grid.dy)
        confirmed = self.carried and self.phase_start == 0
        return self.settled(history, confirmed) or self.step_cap(stalls) < threshold

    def after_stall(self, ladder: Ladder, history: list[dict], regularized: bool) -> str:
        """What a stall of the retries after a rejection leads to: ``"restart"`` from the
        full step; ``"unregularised"``, one ladder along the shape gradient without its H1
        regularisation, when a restart since the last accepted step has stalled already (a
        second one would repeat its trials: the same design, direction and steps) and the
        design has not settled (near a stationary point the regularised direction can point
        uphill for the exact gradient); ``"end"`` of the phase after that, or when
        ``stall_ends_phase``."""
        ends = self.stall_ends_phase(ladder.stalls, history)
        if ladder.restarted and not ends and not ladder.unregularised and regularized:
            return "unregularised"
        return "end" if ladder.restarted or ends else "restart"

    def cycling(self, history: list[dict], since: int = 0) -> bool:
        """Whether the designs of the phase are in a settled cycle: over the last
        ``stop_window`` accepted iterations (from iteration ``since`` on) J fell by more
        than ``rel_tol`` at least ``CYCLE_FALLS`` times per ``CYCLE_WINDOW`` (each fall a
        rise of the merit the non-monotone test let through against another state of the
        cycle), and the best J of the window's last ``CYCLE_WINDOW`` gained less than
        ``2 rel_tol`` on the best of its first.

        The step grows to its cap after every accepted step, so a cycle at the cap holds
        (Case I "equal" flipped between 6.55 and 6.63 mm from iteration 6 to 125, Case II
        "at-most" between two states 0.8 % apart for 160 iterations) while its best state
        creeps, and keeps the stop rule off; the optimiser halves the cap then
        (``step_cap``). A cycle that still gains is left alone: its large steps explore
        (breaking Case I's after 20 iterations settled 0.5 % lower, docs/decisions.md)."""
        opt = self.cfg.optimization
        window = opt["stop_window"]
        rows = history[max(self.phase_start, since, len(history) - window) :]
        if len(rows) < max(window, CYCLE_WINDOW):
            return False
        J = np.array([r["objective_mm"] for r in rows])
        falls = np.diff(J) < -opt["rel_tol"] * np.abs(J[:-1])
        count = np.count_nonzero(falls) * CYCLE_WINDOW / len(falls)
        gain = J[-CYCLE_WINDOW:].max() - J[:CYCLE_WINDOW].max()
        return bool(count >= CYCLE_FALLS and gain < 2 * opt["rel_tol"] * abs(J[-1]))

    def settled(self, history: list[dict], so_far: bool = False) -> bool:
        """Over the last ``stop_window`` iterations of the phase (``so_far``: or all of
        them when fewer, at least one) the area stayed within 1 % and J within ``2 rel_tol`` of
        their last values, and the area meets the constraint. A stall while the design
        still drifts (e.g. an "at-most" area still shrinking for small gains) restarts the
        step."""
        opt = self.cfg.optimization
        window = opt["stop_window"]
        rows = len(history) - self.phase_start
        if so_far:
            window = min(window, rows)
        if rows < max(window, 1):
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
        min_iter = 0 if self.carried else opt["min_iter"]
        if len(history) < max(min_iter, window + self.phase_start):
            return False
        J = np.array([r["objective_mm"] for r in history[-window:]])
        area = np.array([r["area_fraction"] for r in history[-window:]])
        spread = np.ptp(J) / max(abs(J[-1]), 1e-30)
        moved = np.ptp(area) / max(abs(area[-1]), 1e-30)
        return bool(spread < opt["rel_tol"] and moved < 0.01 and area_ok(area[-1], self.cfg))
