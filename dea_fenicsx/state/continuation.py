"""The load path of the membrane state: the frame's prestretch by continuation, then the
voltage, warm-started from the last state or by continuation with step halving."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np
from dolfinx import fem

from dea_fenicsx.config import Config
from dea_fenicsx.state.errors import SolveInfo, SolverDivergedError
from dea_fenicsx.state.fields import StateFields
from dea_fenicsx.state.solvers import StateSolver

log = logging.getLogger(__name__)

#: A clamped frame's prestretch: Newton steps within this relative distance of the last
#: factorised tangent are chord steps (``solver.lag_rtol`` elsewhere).
PRESTRETCH_LAG = 0.5


class LoadPath:
    """The voltage reached, the prestretched reference state and the last converged state,
    and the continuations that reach a voltage with a ``StateSolver``."""

    def __init__(
        self,
        cfg: Config,
        fields: StateFields,
        solver: StateSolver,
        u_frame: fem.Function,
        on_prestretch: Callable[[np.ndarray], None],
    ) -> None:
        """Start unloaded (no prestretch solved yet).

        Args:
            cfg: Validated configuration (prestretch, voltage and their steps).
            fields: The state's spaces and forms.
            solver: The state's solver.
            u_frame: The frame's displacement (the Dirichlet values), set along the path.
            on_prestretch: Called with the prestretched state's local values once solved
                (the reference of the voltage-induced displacements).
        """
        self.cfg = cfg
        self.fields = fields
        self.solver = solver
        self.w = fields.w
        self.u_frame = u_frame
        self._on_prestretch = on_prestretch
        self.voltage = 0.0
        self.w_pre: np.ndarray | None = None
        self._last_converged = self.w.x.array.copy()

    def _store(self) -> None:
        self._last_converged[:] = self.w.x.array

    def _restore(self) -> None:
        self.w.x.array[:] = self._last_converged

    def set_state(self, values: np.ndarray, voltage: float) -> None:
        """Put back a converged state: the local values of ``w`` and their voltage (V)."""
        self.w.x.array[:] = values
        self.voltage = float(voltage)
        self.fields.set_field(self.voltage)
        self._store()

    def _homogeneous_guess(self, sx: float, sy: float) -> None:
        """The frame's homogeneous state: u = (diag(sx, sy) - I) X, lambda3 = 1 / (sx sy)
        (the Dirichlet values; the initial guess of the free parts)."""
        self.u_frame.interpolate(lambda X: np.vstack([(sx - 1) * X[0], (sy - 1) * X[1]]))
        self.w.x.array[self.fields.V_to_W] = self.u_frame.x.array
        # sx**-2 when equibiaxial: the square's guess to the bit, as before [lambda_x, lambda_y]
        self.w.x.array[self.fields.L_to_W] = sx**-2 if sx == sy else 1 / (sx * sy)

    def _stretched_guess(self, before: tuple[float, float], after: tuple[float, float]) -> None:
        """The current state's placement stretched by ``after / before``: the frame's values
        on the clamped parts, the solved shape elsewhere; lambda3 scaled to keep J."""
        rx, ry = after[0] / before[0], after[1] / before[1]
        X = self.fields.V.tabulate_dof_coordinates()[:, :2]
        x = X + self.w.x.array[self.fields.V_to_W].reshape(-1, 2)
        self.u_frame.interpolate(
            lambda Y: np.vstack([(after[0] - 1) * Y[0], (after[1] - 1) * Y[1]])
        )
        self.w.x.array[self.fields.V_to_W] = (x * [rx, ry] - X).ravel()
        self.w.x.array[self.fields.L_to_W] /= rx * ry

    def solve_prestretch(self) -> SolveInfo:
        """Apply the frame's prestretch ``diag(lambda_x, lambda_y)`` by continuation at zero
        voltage: both stretches ramped from 1 together in ``prestretch_steps`` steps, each
        halved on failure up to ``max_halvings`` times.

        With every part clamped and nothing glued (``Config.homogeneous_prestretch``) each
        step starts from the homogeneous state (the solution without a field), so the ramp
        is one step (halved on failure); with free parts or glued bodies each starts from
        the last converged state, stretched. The converged state is stored as the
        reference of voltage-induced displacements.
        """
        t0 = time.perf_counter()
        self.fields.set_field(0.0)
        self.voltage = 0.0
        lx, ly = self.cfg.stretches
        # the homogeneous state is the solution: each step starts from it, whatever the one
        # before reached, so the steps before the last are not solved. Not with a glued
        # body, which it stretches as the membrane: Newton from there at the default 1000 x
        # diverged in a window of stretches (prestretches 2.4 to 2.6 at 2.38, 2.3 and 2.7
        # solved; every halving restarted there), the steps from the last state stretched
        # reach the same stable states (docs/decisions.md, "Glued bodies")
        homogeneous = self.cfg.homogeneous_prestretch
        its = steps = halvings = 0
        t, dt = 0.0, 1.0 if homogeneous else 1.0 / self.cfg.prestretch_steps
        reached: tuple[float, float] | None = None  # stretches of the last converged state
        while t < 1.0:
            trial = min(t + dt, 1.0)
            stretch = (1 + (lx - 1) * trial, 1 + (ly - 1) * trial)
            self.fields.set_load_factor(trial)
            if homogeneous or reached is None:
                self._homogeneous_guess(*stretch)
            else:
                self._stretched_guess(reached, stretch)
            # every part clamped, nothing glued: the homogeneous state is the solution but
            # for lambda3 (its guess the incompressible one), which chord steps on the first
            # factorisation converge (Case I: 7.6e-6 N after the Newton step at a distance
            # of 0.09, 1.3e-12 N after one chord step). After a failure, halved Newton steps:
            # the chord steps of ``solver.lag_rtol`` reuse the tangent on every small step,
            # and on a nearly incompressible membrane with free edges (the VHB preset's
            # bulk modulus 1000 G0) they contract so slowly that no step reached snes_atol
            # within snes_max_it (a 44 x 30 mm strip at [1.8, 2.4]: stuck at [1.2, 1.36])
            lag = PRESTRETCH_LAG if homogeneous and halvings == 0 else 0.0 if halvings else None
            ok, n, reason = self.solver.snes_solve(lag_rtol=lag)
            its += n
            steps += 1
            if ok:
                t, reached = trial, stretch
                self._store()
                continue
            halvings += 1
            if halvings > self.cfg.max_halvings:
                sx, sy = stretch
                shown = f"{sx:.3g}" if sx == sy else f"[{sx:.3g}, {sy:.3g}]"
                raise SolverDivergedError(0.0, 0.0, f"prestretch {shown}: {reason}", n)
            dt /= 2
            if reached is not None:
                self._restore()
        self.fields.set_load_factor(1.0)
        self._store()
        self.set_reference()
        return SolveInfo(0.0, its, steps, halvings, time.perf_counter() - t0)

    def set_reference(self) -> None:
        """The current state (at zero voltage) is the prestretched reference of the
        voltage-induced displacements (after ``solve_prestretch``, or a held prestretch)."""
        self.w_pre = self.w.x.array.copy()
        self._on_prestretch(self.w.x.array)

    def solve(
        self, voltage: float | None = None, warm: bool = True, ramp: bool = True
    ) -> SolveInfo:
        """Solve at ``voltage`` (V; default: the configured one), see ``MembraneState.solve``.

        Raises:
            SolverDivergedError: naming the voltage reached; the state is the last converged.
        """
        if self.fields.viscous is not None:
            # the equilibrium of a viscoelastic membrane: held long enough, every branch has
            # relaxed to the state (C_v = C) and carries no stress, so the equilibrium branch
            # alone holds the load (a time march sets the branches back on)
            self.fields.viscous.switch.value = 0.0
        t0 = time.perf_counter()
        target = self.cfg.voltage if voltage is None else float(voltage)
        if self.w_pre is None:
            self.solve_prestretch()
        its = 0
        if warm and self.voltage > 0:
            ok, its = self._warm(target)
            if ok:
                self.voltage = target
                self._store()
                return SolveInfo(target, its, 1, 0, time.perf_counter() - t0)
            if not ramp:
                self._restore()
                self.fields.set_field(self.voltage)
                raise SolverDivergedError(self.voltage, target, "warm-started solve failed", its)
        steps, halvings, its = self._ramp(target, its)
        return SolveInfo(target, its, steps, halvings, time.perf_counter() - t0)

    def solve_at(self, target: float) -> int:
        """A warm solve at ``target`` (V) from the current state, at any voltage (0 too): the
        step of a time history, whose internal variables keep the state off the prestretched
        one. If the direct solve fails, the voltage goes from the last converged one to
        ``target`` in steps halved on failure (up to ``max_halvings``): the same equations
        (the internal variables are fixed during the solve), reached by continuation.

        Returns:
            The nonlinear iterations taken.

        Raises:
            SolverDivergedError: the state is put back to the last converged one.
        """
        target = float(target)
        ok, its = self._warm(target)
        dv = (target - self.voltage) / 2
        halvings = 0
        while not ok:
            self._restore()
            trial = target if abs(target - self.voltage) <= abs(dv) else self.voltage + dv
            ok, n = self._warm(trial)
            its += n
            if ok and trial != target:
                self.voltage = trial
                self._store()
                ok = False  # on towards the target
                continue
            if not ok:
                halvings += 1
                if halvings > self.cfg.max_halvings:
                    self._restore()
                    self.fields.set_field(self.voltage)
                    reason = "time step: warm solve failed"
                    raise SolverDivergedError(self.voltage, trial, reason, its)
                dv /= 2
        self.voltage = target
        self._store()
        return its

    def _warm(self, target: float) -> tuple[bool, int]:
        """A direct solve at ``target`` from the current state: whether it converged and the
        nonlinear iterations taken."""
        solver = self.solver
        self._store()
        self.fields.set_field(target)
        predicted = solver.option("predictor") and solver.predict()
        anderson = solver.option("warm_anderson")
        if anderson > 0:
            ok, its, _ = solver.anderson_solve(anderson)
        else:
            ok, its, _ = solver.snes_solve(solver.warm_snes)
        if not ok and (predicted or anderson > 0):
            # the predictor can overshoot, the chord steps stall: Newton from w itself
            self._restore()
            ok, n, _ = solver.snes_solve(solver.warm_snes)
            its += n
        return ok, its

    def _ramp_step(self, trial: float, last: bool) -> tuple[bool, int, str]:
        """A continuation step to ``trial`` (V) from the stored state, as a warm solve:
        after the first step (whose factorisation may be another state's) the predictor,
        then the Newton step and accelerated chord steps (``warm_anderson``), to the SNES's
        own ``atol`` or ``rtol`` at the ``last`` step (a cold solve's tolerance), to the warm
        one before it; Newton (``snes_solve``) from the stored state where they fail, or throughout
        with ``warm_anderson = 0``. The same states as a Newton ramp to the tolerance, with
        a factorisation or two per step instead of two or three."""
        solver = self.solver
        self.fields.set_field(trial)
        anderson = solver.option("warm_anderson")
        its = 0
        if anderson > 0:
            if self.voltage > 0 and solver.option("predictor"):
                solver.predict()
            rtol, atol, _, _ = solver.snes.getTolerances()
            if last:
                ok, its, reason = solver.anderson_solve(anderson, atol, rtol)
            else:
                ok, its, reason = solver.anderson_solve(anderson)
            if ok:
                return ok, its, reason
            self._restore()
        ok, n, reason = solver.snes_solve()
        return ok, its + n, reason

    def _ramp(self, target: float, its: int) -> tuple[int, int, int]:
        """The voltage continuation from the prestretched state to ``target``: its steps,
        halvings and the nonlinear iterations (``its`` and theirs)."""
        self.w.x.array[:] = self.w_pre
        self.voltage = 0.0
        self.fields.set_field(0.0)  # a target of 0 V ends here: no ramp step sets the field
        self._store()
        dv = target / self.cfg.voltage_steps
        steps = halvings = 0
        while self.voltage < target:
            trial = min(self.voltage + dv, target)
            ok, n, reason = self._ramp_step(trial, trial == target)
            its += n
            steps += 1
            if ok:
                self.voltage = trial
                self._store()
                continue
            self._restore()
            halvings += 1
            if halvings > self.cfg.max_halvings:
                self.fields.set_field(self.voltage)
                log.debug("%s after %d Newton iterations at %g V", reason, n, trial)
                raise SolverDivergedError(self.voltage, trial, reason, n)
            dv /= 2
        return steps, halvings, its
