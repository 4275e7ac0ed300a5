r"""Level-set optimisation of the electrode pattern (paper Section IV, eq. 14-18).

Minimise :math:`J = -\sum_i T_i\cdot(u(p_i) - u_{pre}(p_i))` subject to the state equation
and :math:`|\Omega| = f|D|` (``area_constraint = "equal"``, eq. 14) or
:math:`|\Omega| \le f|D|` (``"at-most"``). With the scaled objective :math:`\tilde J = J/|J_0|`
(:math:`J_0` the intuitive design's) each iteration solves the state for the current level
set (warm start), evaluates :math:`\tilde J` and its exact grid gradient :math:`g` (adjoint),
reads off the shape-gradient density :math:`j` on the interface and moves the level set by
the Hamilton-Jacobi equation with a normal velocity :math:`V_n`. Several electrodes
(``[[electrodes]]``, issue 19) are the same loop on a list of level sets, one per electrode,
each with its own area and multiplier, the objective summed over load cases
(``objective``, ``trial``); the single electrode is the list of one.

``method = "projected"`` (default): a projected gradient flow with an exact multiplier. The
density :math:`j` (read off the mesh, noisy at the grid scale) is replaced by its
:math:`H^1` representer :math:`(I - \ell^2\Delta)^{-1} j` (``regularization_mm``), and
:math:`V_n = -s/(|s| + \delta)` with :math:`s = j + \lambda`, :math:`\lambda` found each
step by a safeguarded secant search on the sharp (marching-squares) area of the *advected*
level set, so that every trial design has area :math:`f|D|` (or at most, with
:math:`\lambda \ge 0`), as in the classic level-set codes of Allaire et al.; its first
trials are roots of the first-order area model :math:`dA = dt\int_\Gamma V_n\,dl` (no
advection), so that a step takes about two advections. The pseudo-time step grows by
``step_growth`` on accepted steps and halves on rejected ones; a step is accepted on a
non-monotone Armijo decrease of the Lagrangian (``acceptance``), which needs J alone: the
adjoint is solved for accepted designs only (one design voltage, no state constraint). A
step that has shrunk below ``step_tol`` restarts from the full step, up to
``stall_restarts`` times since the last new best design. "at-most" is a continuation: the
area is held at f until that run has settled, then the inequality (:math:`\lambda \ge 0`)
applies from its design, so the "at-most" design is at least as good as the "equal" one.
Once the last of these has settled, a final phase (``smoothing_continuation``) continues
from its design with a narrower Heaviside, the area held at that design's: the optimum of
the smoothed problem approaches the sharp electrode's.
:math:`V_n` vanishes at a KKT point (:math:`j = -\lambda` on the interface), so the
boundary motion goes to zero as the design converges; ``step_mm`` caps the motion of a
single step.

``method = "augmented-lagrangian"``: the paper's eq. (18), normalised velocity
:math:`V_n = -(j + \lambda + \xi c)`, :math:`\lambda_{k+1} = \lambda_k + \xi_k c_k`,
:math:`\xi_{k+1} = \min(\gamma \xi_k, \xi_{max})`, a step rejected when the Lagrangian
rises by more than ``reject_tol``.

Stops after ``max_iter`` iterations; ``converged`` once ``min_iter`` are done and over the
last ``stop_window`` iterations J varied by less than ``rel_tol`` (relative) with the area
within ``area_tol`` of f (at most that much above f in "at-most" mode), or on a stalled
step (boundary motion below ``step_tol`` grid spacings) once the last ``stop_window``
iterations have settled (J within ``2 rel_tol``, the area within 1 % of their last values,
the area in its band). A stall before that restarts from the full step, up to
``stall_restarts`` times since the last new best design. A stall of the retries after a
rejection (no reinitialisation) that follows another such stall with no step accepted in
between would repeat the same trials: one more ladder then follows the shape gradient
without its H1 regularisation (near a stationary point the regularised direction can
point uphill for the exact gradient), and a stall of that one ends the phase. Each
further stall halves the step cap, so that restarts that dip J, or an area that still
drifts, die out; a cap below the stall threshold ends the run too. A settled cycle of
accepted designs (J rising and falling by more than ``rel_tol`` while its best gains less
than ``2 rel_tol`` over ``stop_window`` iterations, ``StopRule.cycling``) halves the step
cap for the rest of the phase: the non-monotone test lets each fall through against
another state of the cycle, and a step regrown to the cap repeats it.
Every accepted iteration writes the loop state (``loopstate.LoopState``) as a checkpoint
atomically; ``resume`` continues from it. The parts of the loop and its state are described
in the package docstring (``dea_fenicsx.optim``).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.base import checkpoint
from dea_fenicsx.optim.acceptance import Acceptance
from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem, warn_if_unresolved
from dea_fenicsx.optim.designs import Designs
from dea_fenicsx.optim.history import (
    CHECKPOINT,
    CONVERGED_REASONS,
    FINAL_REASONS,
    HISTORY_CSV,
    SNAPSHOT_EVERY,
    LiveHistory,
    OptimizationResult,
    area_ok,
    resume_checkpoint,
)
from dea_fenicsx.optim.loopstate import Carry, Iterate, LoopState, fingerprint_json
from dea_fenicsx.optim.objective import objective_for
from dea_fenicsx.optim.phases import PhaseSchedule
from dea_fenicsx.optim.step import ProjectedStep
from dea_fenicsx.optim.stopping import StopRule
from dea_fenicsx.optim.trial import TrialStep
from dea_fenicsx.state import SolveInfo, SolverDivergedError

Callback = Callable[[dict, np.ndarray], None]


log = logging.getLogger(__name__)


class TrialRejected(SolverDivergedError):
    """A trial design the test rejected although its state was solved: a non-finite
    objective or gradient, the state's margin, or no decrease; the message says which."""

    def __init__(self, voltage: float, reason: str, iterations: int) -> None:
        super().__init__(voltage, voltage, reason, iterations)
        self.args = (reason,)


@dataclass
class Evaluation:
    """A trial design that passed the acceptance test: its solve, J (m), sharp area
    fractions, area error and scaled gradients."""

    info: SolveInfo
    J: float
    fracs: list[float]
    c: float
    gJ: list[np.ndarray]


@dataclass
class Outputs:
    """Where a run reports: the checkpoint (rank 0), the live history, the callback and
    the snapshot interval."""

    checkpoint: Path | None
    live: LiveHistory | None
    callback: Callback | None
    snapshot_every: int


class Optimizer:
    """The optimisation loop on a compiled ``Problem``, for one electrode or several.

    It composes its parts: ``objective`` (J and its gradients, ``objective``),
    ``projection`` (the projected step of one level set, ``step``), ``trials`` (the step of
    every electrode, ``trial``), ``acceptance`` (``acceptance``), ``stop`` (the stop rule,
    ``stopping``), ``phases`` (the phase schedule, ``phases``) and ``objective.margin`` (a
    state constraint, ``constraints``). What changes from one iteration to the next is one
    ``LoopState``.
    """

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.cfg, self.grid = problem.cfg, problem.grid
        self.adjoint = Adjoint(problem.state)
        self.objective = objective_for(problem, self.adjoint)
        stretch = problem.gap_stretch() if self.cfg.electrodes else None
        self.designs = Designs(self.cfg, self.grid, stretch)
        self.projection = ProjectedStep(self.cfg, self.grid)
        self.trials = TrialStep(self.projection, self.designs)
        self.acceptance = Acceptance(self.projection)
        self.stop = StopRule(self.cfg, self.grid)
        self.phases = PhaseSchedule(
            self.cfg, self.grid, self.projection, self.stop, problem.state.eps, self.trials.features
        )
        self._writer = checkpoint.BackgroundWriter(keep=True)
        self._fingerprint = fingerprint_json(self.cfg)  # the checkpoints' "config"
        self.loop: LoopState | None = None  # the last run's loop state (``levels`` carries it)
        self._clock = 0.0  # start of the current iteration (wall time)

    def intuitive(self) -> np.ndarray:
        """The intuitive design (stacked with several electrodes)."""
        return self.designs.intuitive()

    def run(
        self,
        phi0: np.ndarray | None = None,
        out: Path | None = None,
        resume: bool = False,
        max_iter: int | None = None,
        callback: Callback | None = None,
        snapshot_every: int = SNAPSHOT_EVERY,
        should_stop: Callable[[], bool] | None = None,
        carry: Carry | None = None,
    ) -> OptimizationResult:
        """Optimise from ``phi0`` and return the history.

        Args:
            phi0: Initial design on the grid (stacked with several electrodes; default:
                the holes pattern, or the intuitive designs of several electrodes).
            out: Folder for ``checkpoint.npz``; rank 0 writes it atomically every iteration.
            resume: Continue from ``out/checkpoint.npz`` if it exists.
            max_iter: Override of ``optimization.max_iter``.
            callback: Called with each accepted history row and its design (a progress
                bar, a user's own output), after the row's state solve.
            snapshot_every: Keep the design every k iterations (animation).
            should_stop: Asked before each iteration (collectively); True ends the run
                with reason "interrupted" and its checkpoint, from which a resume carries on.
            carry: The area multipliers, step (m), density scale and objective scale a new
                run starts with (default: ``lagrange_init``, ``step_mm``, the first
                iteration's and the intuitive design's): a coarser level's (``levels``),
                whose design the run confirms by a shorter stop rule (``StopRule.carried``).

        The result's ``phi`` has the shape of ``phi0``; with several electrodes each row
        also has ``area_<name>``, ``multiplier_<name>`` and ``objective_<load case>_mm``
        (kept in the checkpoint), and ``intuitive`` is the intuitive designs' record (None
        where ``carry`` brought the objective's scale: no solve of them).
        """
        max_iter = self.cfg.optimization["max_iter"] if max_iter is None else max_iter
        rank0 = out is not None and self.problem.state.comm.rank == 0
        path = Path(out) / CHECKPOINT if out is not None else None
        try:
            loop = self.loop = self._start(phi0, path if resume else None, carry)
            if loop.result.reason in FINAL_REASONS:
                return loop.result  # a finished run: nothing to continue
            if loop.jref is None:
                self._reference(loop)
            live = LiveHistory(Path(out) / HISTORY_CSV, loop.result.history) if rank0 else None
            io = Outputs(path if rank0 else None, live, callback, snapshot_every)
            self._clock = time.perf_counter()
            while loop.iteration < max_iter:
                if should_stop is not None and should_stop():
                    loop.result.reason = "interrupted"
                    break
                if self._iteration(loop, io):
                    break
            else:
                loop.result.reason = "maximum iterations"
            return self._finish(loop, io)
        finally:
            # what follows a run (the records of the final and the intuitive designs) is
            # solved at the configured smoothing, as ``solve``, ``sweep`` and ``report`` do
            self.phases.smooth(self.cfg.smoothing)

    def _start(
        self,
        phi0: np.ndarray | None,
        path: Path | None,
        carry: Carry | None = None,
    ) -> LoopState:
        """The loop state of a new run from ``phi0`` (with the multipliers and step of
        ``carry``), or read from the checkpoint ``path`` (if given and there, else its
        previous generation: ``resume_checkpoint``); a finished run's result is complete."""
        opt, designs = self.cfg.optimization, self.designs
        result = OptimizationResult(phi=None, grid=self.grid)
        phi = designs.initial(phi0)
        data = None
        if path is not None:
            shape = designs.outside(phi).shape
            data = resume_checkpoint(path, self.cfg, shape, self.problem.state.comm)
        self.stop.carried = carry is not None
        if data is None:
            self.projection.scale = None if carry is None else carry.scale
            self.phases.apply(0, 0)
            if carry is None:  # a carried design is on a finer mesh than the one it left
                warn_if_unresolved(self.problem, phi)
            result.phi = designs.outside(phi)
            lam, step = np.full(designs.n, float(opt["lagrange_init"])), opt["step_mm"] * 1e-3
            if carry is not None:
                lam, step = np.array(carry.lam, dtype=float), min(carry.step, step)
            return LoopState(
                phi=phi,
                lam=lam,
                xi=opt["penalty_init"] * (not self.projection.projected),
                step=step,
                targets=np.array(designs.fractions, dtype=float),
                result=result,
                jref=None if carry is None else carry.jref,
            )
        loop = LoopState.restore(data, result, designs.inside)
        self.phases.apply(loop.phase, loop.phase_start)
        self.projection.scale = loop.scale
        result.phi = designs.outside(loop.phi)
        if loop.prev is not None and result.reason in FINAL_REASONS:
            # the result is the finished run's final design
            result.converged = result.reason in CONVERGED_REASONS
            result.phi = result.final_design(designs.outside(loop.prev.phi))
        else:
            result.reason = ""  # the run goes on: it ends for its own reason
        return loop

    def _reference(self, loop: LoopState) -> None:
        """J is scaled by the intuitive design's objective: L then reads "relative to the
        intuitive design", whatever the initial pattern (symmetric holes give J = 0)."""
        J, loop.result.intuitive = self.objective.reference()
        loop.jref = max(abs(J), 1e-9)

    def _iteration(self, loop: LoopState, io: Outputs) -> bool:
        """One trial design of ``loop``: accepted (a history row) or rejected (a retry).

        Returns:
            Whether the run ends (``loop.result.reason`` says why).
        """
        k = loop.iteration
        if loop.prev is not None and not loop.recent:
            self._begin_phase(loop)
        trial = self._evaluate(loop)
        if isinstance(trial, SolverDivergedError):
            return self._rejected(loop, k, trial)
        self._record(loop, k, trial, io)
        if self._advance(loop, k, trial):
            return True
        # written while the next iteration runs (fsync of a growing archive)
        self._checkpoint(loop, io.checkpoint, background=True)
        return False

    def _begin_phase(self, loop: LoopState) -> None:
        """A phase with another smoothing begins at the accepted design itself, holding
        its areas, and its best design is the best by its own objective."""
        prev, result = loop.prev, loop.result
        loop.phi, loop.lam, loop.motion, loop.dropped = prev.phi, prev.lam, 0.0, 0.0
        loop.targets = np.array([self.projection.area_fraction(p) for p in prev.phi])
        result.best_iteration, result.best_phi, result.best_objective_mm = -1, None, -np.inf

    def _evaluate(self, loop: LoopState) -> Evaluation | SolverDivergedError:
        """Solve the trial ``loop.phi`` and test it; the failure if it is rejected (a
        failed solve, a NaN or Inf, e.g. from a singular tangent, or no decrease)."""
        objective, jref, margin = self.objective, loop.jref, self.objective.margin
        try:
            info, J, g = objective.solve(loop.phi, gradient=not objective.deferred)
        except SolverDivergedError as err:
            return err
        fracs, c, gJ = self._measure(loop.phi, g, jref)
        ok = bool(np.isfinite(J) and np.all(np.isfinite(fracs)) and _finite(gJ))
        why = "non-finite objective or gradient"
        if ok and loop.prev is not None:
            ok = margin is None or margin.admits(loop.feasible)
            why = "beyond the state's margin"
            if ok:
                ok = self.acceptance.accept(
                    loop.prev, loop.phi, J / jref, c, loop.lam, loop.recent, jref
                )
                why = f"no decrease of the Lagrangian (objective {-J * 1e3:.6g} mm)"
        if ok and objective.deferred:
            # the adjoint of an accepted design only: a rejected one needs J alone
            gJ = [x / jref for x in objective.gradient()]
            ok, why = _finite(gJ), "non-finite gradient"
        if not ok:
            return TrialRejected(self.problem.state.voltage, why, int(info.snes_iterations))
        return Evaluation(info, J, fracs, c, gJ)

    def _measure(
        self, phis: list[np.ndarray], g: list[np.ndarray], jref: float
    ) -> tuple[list[float], float, list[np.ndarray]]:
        """The sharp area fractions of a design, its area error ``(area - f |D|) / |D|``
        (smoothed for the augmented Lagrangian) and its gradients scaled by ``jref``."""
        p, f = self.projection, self.cfg.area_fraction
        fracs = [p.area_fraction(x) for x in phis]
        c = sum(fracs) - f
        if not p.projected:
            c = levelset.smoothed_area(phis[0], self.grid, p.smoothing) / p.domain_area - f
        return fracs, c, [x / jref for x in g]

    def _rejected(self, loop: LoopState, k: int, failure: SolverDivergedError) -> bool:
        """A rejected trial: retry with half the step from the accepted design (no
        reinitialisation: its change of phi does not shrink with the step, and may be what
        failed the test); a stall restarts the ladder (``_restart``).

        Returns:
            Whether the run ends.
        """
        if loop.prev is None:
            # nothing accepted yet: no design to fall back on
            failure.args = (f"{failure} (initial design, iteration {k})",)
            raise failure
        loop.ladder.rejections += 1
        loop.result.rejected += 1
        # why the run halves its step (run.log): a stop at "step below tolerance" after
        # rejections is read from these
        log.debug(
            "iteration %d: trial at a step of %.3g mm rejected: %s", k, loop.step * 1e3, failure
        )
        if loop.dropped > 0.0 and not loop.rejoin:
            # the clean-up dropped a part the step cut off at a neck and left unwired: at
            # any step the neck would go again (a stall, docs/quality.md), so the same
            # step is tried with the part joined back at the minimum width
            loop.rejoin = True
        else:
            loop.step *= 0.5
        self._trial(loop, k, reinit=False)
        if self._stalled(loop) and self._restart(loop, k):
            return True
        if loop.ladder.rejections > self.cfg.optimization["max_rejections"]:
            loop.result.reason = "too many rejected steps"
            return True
        return False

    def _restart(self, loop: LoopState, k: int) -> bool:
        """After a stall of the retries (a stall of the first-order model, not necessarily
        an optimum): again from the largest step (the non-monotone test may take it), or
        along the unregularised gradient, or the next phase (``StopRule.after_stall``).

        Returns:
            Whether the run ends.
        """
        ladder, prev = loop.ladder, loop.prev
        action = self.stop.after_stall(ladder, loop.result.history, self.projection.regularized)
        if action == "unregularised":
            density = self.trials.densities(prev.phi, prev.gradient, regularize=False)
            loop.prev = dataclasses.replace(prev, density=density)
            ladder.unregularised = True
        else:
            if action == "end":
                if not self.phases.next(loop, k):
                    loop.result.reason = "step below tolerance"
                    return True
                ladder.stalls = ladder.cycles = 0
            ladder.stalls += 1
        ladder.rejections, ladder.restarted = 0, True
        loop.step = self.stop.step_cap(ladder.stalls, ladder.cycles)
        self._trial(loop, k, reinit=False)
        return False

    def _record(self, loop: LoopState, k: int, ev: Evaluation, io: Outputs) -> None:
        """The accepted trial's history row, its outputs and the best design."""
        opt, result, margin = self.cfg.optimization, loop.result, self.objective.margin
        loop.ladder.accepted()
        if margin is not None:
            loop.feasible = margin.within()
        row = {
            "iteration": k,
            "objective_mm": -ev.J * 1e3,
            "area_fraction": float(sum(ev.fracs)),
            "lagrange_multiplier": float(loop.lam[0]),
            "penalty": loop.xi,
            "move_mm": loop.motion * 1e3,
            "smoothing_mm": self.projection.smoothing * 1e3,
            "snes_iterations": int(ev.info.snes_iterations),
            "step_s": time.perf_counter() - self._clock,
            **self.designs.columns(ev.fracs, loop.lam),
            **self.objective.columns(),
        }
        self._clock = time.perf_counter()
        result.history.append(row)
        if io.live is not None:
            io.live.append(row)
        phi = self.designs.outside(loop.phi)
        if io.callback is not None:
            io.callback(row, phi)
        if k % io.snapshot_every == 0:
            result.snapshots.append(phi.copy())
            result.snapshot_iterations.append(k)
        best_before = result.best_objective_mm
        # the best within the margin of a state constraint, each electrode at its area
        if (margin is None or loop.feasible) and self.designs.within(ev.fracs):
            result.keep_if_best(row, phi, self.cfg)
        if result.best_objective_mm > best_before + opt["rel_tol"] * abs(best_before):
            loop.ladder.stalls = 0  # restarts are counted since the last clear improvement

    def _advance(self, loop: LoopState, k: int, ev: Evaluation) -> bool:
        """From the accepted trial: the iterate, the grown step, the stop rule and the
        next trial (a stalled one restarts from the step cap or ends the phase).

        Returns:
            Whether the run ends.
        """
        opt, ladder, p = self.cfg.optimization, loop.ladder, self.projection
        J = ev.J / loop.jref
        densities = self.trials.densities(loop.phi, ev.gJ)
        loop.prev = Iterate(loop.phi, J, ev.c, ev.gJ, densities, loop.lam, loop.xi)
        margin = self.objective.margin
        if p.projected and margin is not None:
            step = margin.linearize(lambda g: p.density(loop.phi[0], g, own_scale=True))
            loop.constraint = step if step is not None else loop.constraint
        loop.recent = self.acceptance.remember(loop.recent, J, loop.phi)
        growth = opt["step_growth"] if p.projected else 1.25
        history = loop.result.history
        if p.projected and self.stop.cycling(history, ladder.cycle_start):
            # a settled cycle of designs at the step cap: halve it for the rest of the phase
            ladder.cycles, ladder.cycle_start = ladder.cycles + 1, len(history)
        loop.step = min(loop.step * growth, self.stop.step_cap(ladder.stalls, ladder.cycles))
        if self.stop.converged(loop.result.history):
            if not self.phases.next(loop, k + 1):
                loop.result.reason = "converged"
                return True
            ladder.stalls, ladder.cycles, loop.step = 0, 0, opt["step_mm"] * 1e-3
        loop.rejoin = False  # the next iteration's parts go as the clean-up says
        self._trial(loop, k + 1)
        if not p.projected:
            loop.xi = min(loop.xi * opt["penalty_growth"], opt["penalty_max"])
        if self._stalled(loop):
            if self.stop.stall_ends_phase(ladder.stalls, loop.result.history):
                if not self.phases.next(loop, k + 1):
                    loop.result.reason = "step below tolerance"
                    return True
                ladder.stalls = ladder.cycles = 0
            ladder.stalls += 1
            loop.step = self.stop.step_cap(ladder.stalls, ladder.cycles)
            self._trial(loop, k + 1)
        return False

    def _trial(self, loop: LoopState, k: int, reinit: bool = True) -> None:
        """The next design of ``loop`` for iteration ``k`` from its accepted iterate."""
        loop.phi, loop.lam, loop.motion = self.trials.trial(
            loop.prev, loop.step, k, loop.targets, loop.constraint, reinit, loop.rejoin
        )
        loop.dropped = self.trials.dropped

    def _stalled(self, loop: LoopState) -> bool:
        """Whether the step to ``loop.phi`` has stalled: a boundary motion below
        ``step_tol`` grid spacings (projected flow)."""
        h = min(self.grid.dx, self.grid.dy)
        return self.projection.projected and loop.motion < self.cfg.optimization["step_tol"] * h

    def _finish(self, loop: LoopState, io: Outputs) -> OptimizationResult:
        """The result: the best design that meets the area constraint, else the last
        accepted one; the checkpoint keeps the loop state (the next design to evaluate), so
        that a resume with a larger max_iter carries on."""
        result, prev = loop.result, loop.prev
        result.converged = result.reason in CONVERGED_REASONS and (
            prev is not None and area_ok(result.history[-1]["area_fraction"], self.cfg)
        )
        last = prev.phi if prev is not None else loop.phi
        result.phi = result.final_design(self.designs.outside(last))
        self._checkpoint(loop, io.checkpoint)
        return result

    def _checkpoint(self, loop: LoopState, path: Path | None, background: bool = False) -> None:
        """Write ``loop`` to ``path`` (atomically; nothing without a path); ``background``:
        in a thread, else after any pending write, before returning."""
        if path is None:
            return
        loop.scale = self.projection.scale
        self._writer.write_npz(path, **loop.arrays(self._fingerprint, self.designs.outside))
        if not background:
            self._writer.wait()


def _finite(arrays: list[np.ndarray]) -> bool:
    """Whether every value of ``arrays`` is finite."""
    return all(bool(np.all(np.isfinite(a))) for a in arrays)
