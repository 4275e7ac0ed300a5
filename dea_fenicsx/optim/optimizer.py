r"""Level-set optimisation of the electrode pattern (paper Section IV, eq. 14-18).

Minimise :math:`J = -\sum_i T_i\cdot(u(p_i) - u_{pre}(p_i))` subject to the state equation
and :math:`|\Omega| = f|D|` (``area_constraint = "equal"``, eq. 14) or
:math:`|\Omega| \le f|D|` (``"at-most"``). With the scaled objective :math:`\tilde J = J/|J_0|`
(:math:`J_0` the intuitive design's) each iteration solves the state for the current level
set (warm start), evaluates :math:`\tilde J` and its exact grid gradient :math:`g` (adjoint),
reads off the shape-gradient density :math:`j` on the interface and moves the level set by
the Hamilton-Jacobi equation with a normal velocity :math:`V_n`.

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
non-monotone Armijo decrease of the Lagrangian (``accept``), which needs J alone: the
adjoint is solved for accepted designs only (one design voltage, no state constraint). A
step that has shrunk below ``step_tol`` restarts from the full step, up to
``stall_restarts`` times since the last new best design. "at-most" is a continuation: the
area is held at f until that run has settled, then the inequality (:math:`\lambda \ge 0`)
applies from its design, so the "at-most" design is at least as good as the "equal" one.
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
step (boundary motion below ``step_tol`` grid spacings) once the ``stall_restarts`` are
used up and the last ``stop_window`` iterations have settled (J within ``2 rel_tol``, the
area within 1 % of their last values, the area in its band). While the design has not
settled, each further stall halves the step cap, so that restarts that dip J, or an area
that still drifts, die out; a cap below the stall threshold ends the run too.
Every iteration writes a checkpoint atomically; ``resume`` continues from it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.base import checkpoint
from dea_fenicsx.base.roots import illinois
from dea_fenicsx.config import Config
from dea_fenicsx.optim import constraints
from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.history import (
    CHECKPOINT,
    CONVERGED_REASONS,
    FINAL_REASONS,
    HISTORY_CSV,
    HISTORY_FIELDS,
    Iterate,
    LiveHistory,
    OptimizationResult,
    area_ok,
    checkpoint_arrays,
    initial_design,
    read_checkpoint,
)
from dea_fenicsx.optim.stopping import StopRule
from dea_fenicsx.optim.voltages import VoltageSet
from dea_fenicsx.state import SolverDivergedError

# level sets whose sharp area ``Optimizer.area_fraction`` remembers
AREA_CACHE = 4


class Optimizer:
    """The optimisation loop on a compiled ``Problem``."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.cfg = problem.cfg
        self.grid = problem.grid
        self.adjoint = Adjoint(problem.state)
        self.voltages = VoltageSet(problem, self.adjoint)
        self._writer = checkpoint.BackgroundWriter()
        self.domain_area = self.cfg.side**2
        self.scale: float | None = None
        self.projected = self.cfg.optimization["method"] == "projected"
        # "at-most" is a continuation: the area held at f first (the paper's equality),
        # then, once that has settled, the inequality (lam >= 0) from its design, so that
        # the area only shrinks where that gains (a flow that may shrink from the start
        # settles in a worse optimum); ``at_most`` is the current phase's constraint
        self.inequality = self.cfg.optimization["area_constraint"] == "at-most"
        self.at_most = False
        self.stop = StopRule(self.cfg, self.grid)  # phase_start: first iteration of the phase
        self.feasible = False  # the last accepted design is within its breakdown margin
        self.step_constraint: constraints.StepConstraint | None = None  # ``optim.constraints``
        # (scaled objective, smoothed area fraction) of the last accepted iterates: the
        # non-monotone reference of the projected method's acceptance test
        self.recent: list[tuple[float, float]] = []
        # ``area_fraction``'s last values: (array, copy of its values, area fraction)
        self._areas: list[tuple[np.ndarray, np.ndarray, float]] = []

    def area_fraction(self, phi: np.ndarray) -> float:
        """Sharp (marching-squares) area fraction of a level set: the painted electrode's.

        The last few values are kept: a step asks for the area of the same array several
        times (the iterate's at its evaluation and again in the multiplier search, the
        projected design's before its reinitialisation). A value is reused for the same
        array object with the same values as then (compared with a copy: an equality test
        costs a few per cent of the marching squares).
        """
        for ref, copy, value in self._areas:
            if ref is phi and np.array_equal(copy, phi):
                return value
        value = levelset.exact_area(phi, self.grid) / self.domain_area
        self._areas = [(phi, np.array(phi, dtype=float), value), *self._areas[: AREA_CACHE - 1]]
        return value

    def _evaluate(self, phi: np.ndarray, jref: float, J: float, g: np.ndarray):
        """Objective ``J`` (m), area fraction, scaled constraint and the grid gradient ``g``
        of ``J`` scaled by ``jref``."""
        frac = self.area_fraction(phi)
        gJ = g / jref
        c = frac - self.cfg.area_fraction
        if not self.projected:
            c = levelset.smoothed_area(phi, self.grid, self.cfg.smoothing) / self.domain_area
            c -= self.cfg.area_fraction
        return J, frac, c, gJ

    def density(self, phi: np.ndarray, gJ: np.ndarray, own_scale: bool = False) -> np.ndarray:
        """Shape-gradient density of the scaled objective, ``j / j_0``, extended off the
        interface.

        ``j`` is read off the exact grid gradient as ``dJ/dphi_ij / (dA/dphi_ij)`` (the
        area's density is 1) in the interface band and extended along the normals; ``j_0``
        is a fixed scale (95th percentile of ``|j|`` at the first iteration), so that the
        multiplier and the penalty are dimensionless.
        """
        dA = levelset.smoothed_area_gradient(phi, self.grid, self.cfg.smoothing)
        band = dA > 0.25 * dA.max()
        j = np.where(band, gJ / np.where(band, dA, 1.0), 0.0) * self.domain_area
        if self.scale is None:
            # floor: below 1e-3 (0.1 % of J per unit area fraction) there is no usable
            # sensitivity (e.g. an interface band finer than the mesh), and L would be noise
            self.scale = max(float(np.percentile(np.abs(j[band]), 95)), 1e-3)
        # ``own_scale``: a constraint's density, scaled by its own 95th percentile
        scale = max(float(np.percentile(np.abs(j[band]), 95)), 1e-30) if own_scale else self.scale
        extended = levelset.extend_velocity(j / scale, phi, self.grid, band=band)
        if not self.projected:
            return extended
        # the density read off the mesh is noisy at the grid scale (the mesh is coarser than
        # the grid): its H1 representer moves the boundary along a descent direction without
        # the speckle that noise leaves far from the targets
        length = self.cfg.optimization["regularization_mm"] * 1e-3
        return levelset.regularize(extended, self.grid, length)

    def lagrangian(self, J: float, c: float, lam: float, xi: float, jref: float) -> float:
        """``L = J / (|J_ref| j_0) + lam c + xi/2 c^2``, the augmented-Lagrangian merit."""
        return J / (jref * self.scale) + lam * c + 0.5 * xi * c * c

    def move(self, phi: np.ndarray, vn: np.ndarray, step: float) -> np.ndarray:
        """Advance the level set for a pseudo-time ``step``: a point moves by ``|V_n| step``.

        The sub-steps respect the CFL number.
        """
        opt = self.cfg.optimization
        h = min(self.grid.dx, self.grid.dy)
        vmax = float(np.abs(vn).max())
        substeps = max(opt["substeps"], int(np.ceil(step * vmax / (opt["cfl"] * h))))
        return levelset.evolve(phi, vn, self.grid, steps=substeps, dt=step / substeps)

    def speed(self, s: np.ndarray) -> np.ndarray:
        """The projected flow's normal velocity ``-s / (|s| + delta)`` for the density
        ``s = j / j_0 + lam``.

        Saturated, so that every boundary point with a clear sensitivity moves at about the
        step (also far from the targets, where ``|j|`` is small: thin features there are
        cleared instead of frozen), and linear in ``s`` for ``|s| << delta``: the motion
        vanishes at a KKT point. ``|V_n| < 1``, so the step is the largest motion.
        """
        delta = self.cfg.optimization["speed_saturation"]
        return -s / (np.abs(s) + delta)

    def area_model(
        self, phi: np.ndarray, density: np.ndarray, dt: float
    ) -> Callable[[float], float]:
        r"""The first-order area change of the step ``V_n(lam)`` for ``dt``, as a function of
        ``lam`` (area fraction): no advection.

        The area's shape derivative is the boundary integral of the normal speed,
        :math:`dA = dt \int_\Gamma V_n\,dl`, and its grid version is
        ``sum(dA_s/dphi * dphi)`` with ``dphi = dt V_n |grad phi|`` (the HJ update; ``dA_s/dphi``
        the smoothed area's nodal gradient, whose sum over the band is the perimeter for a
        signed distance). Monotone (decreasing) in ``lam``, like the area it models.
        """
        gA = levelset.smoothed_area_gradient(phi, self.grid, self.cfg.smoothing)
        band = gA > 0.0
        gy, gx = np.gradient(phi, self.grid.dy, self.grid.dx)
        weight = gA[band] * np.hypot(gx[band], gy[band]) * (dt / self.domain_area)
        s = density[band]

        def change(lam: float) -> float:
            return float(np.sum(weight * self.speed(s + lam)))

        return change

    def saturation(self, density: np.ndarray) -> float:
        """A multiplier beyond which (``|lam|``) every speed ``V_n`` is saturated to within
        1e-3 of -+1: further trials there cannot change the area."""
        return float(np.max(np.abs(density))) + 1e3 * self.cfg.optimization["speed_saturation"]

    def _model_root(
        self, change: Callable[[float], float], rhs: float, lam0: float, bound: float
    ) -> float:
        """The ``lam`` in ``[-bound, bound]`` where ``change(lam) = rhs`` (``change``
        decreasing), searched from ``lam0``; the end of the search closest to it where the
        model cannot reach ``rhs``."""
        tol = 1e-6 * self.cfg.optimization["area_tol"] * self.cfg.area_fraction

        def f(lam: float) -> float:
            return change(lam) - rhs

        lo = min(max(lam0, -bound), bound)
        f_lo = f(lo)
        if abs(f_lo) <= tol:
            return lo
        width = max(0.5, 0.5 * abs(lo))
        for _ in range(60):
            hi = min(max(lo + width if f_lo > 0 else lo - width, -bound), bound)
            if hi == lo:
                break  # saturated: the model cannot reach rhs
            f_hi = f(hi)
            if np.sign(f_hi) != np.sign(f_lo):
                return illinois(f, lo, f_lo, hi, f_hi, tol, max_iter=100)
            lo, f_lo, width = hi, f_hi, 2.0 * width
        return lo

    def project(
        self,
        phi: np.ndarray,
        density: np.ndarray,
        dt: float,
        lam0: float,
        target: float | None = None,
        after_move: Callable[[np.ndarray], np.ndarray] | None = None,
        speed_cap: np.ndarray | None = None,
    ) -> tuple[np.ndarray, float, float]:
        """The step ``V_n = -(density + lam)`` for ``dt`` with the multiplier that holds the area.

        ``target`` is the area fraction to hold (default ``area_fraction``); ``speed_cap``
        bounds ``V_n`` from above node by node, and ``after_move`` maps each moved level set
        before its area is measured (several electrodes: no growth where another electrode
        is in contact, and kept out of the others, ``optim.multi``).

        ``lam`` solves ``area(move(phi, V_n(lam))) = f |D|`` (safeguarded secant search,
        Illinois variant); in "at-most" mode ``lam = 0`` whenever the unconstrained step
        keeps the area at most ``f |D|``, else ``lam > 0``. The area is monotone in ``lam``
        (a larger multiplier shrinks the electrode everywhere). The first trial is the root
        of the first-order area model (``area_model``, no advection), the second the root
        of that model shifted by the first trial's error, which brackets the multiplier
        closely; the bracket grows from there if it does not. If no multiplier reaches f (a
        step too short to restore the area), the one of the closest area is taken.

        Returns:
            The moved level set, the multiplier and the largest boundary motion (m).
        """
        target = self.cfg.area_fraction if target is None else target
        tol = 1e-3 * self.cfg.optimization["area_tol"] * target
        change = self.area_model(phi, density, dt)
        bound = self.saturation(density)
        error0 = self.area_fraction(phi) - target  # the error of the current design

        def trial(lam: float) -> tuple[np.ndarray, float, float]:
            vn = self.speed(density + lam)
            if speed_cap is not None:
                vn = np.minimum(vn, speed_cap)
            moved = self.move(phi, vn, dt)
            if after_move is not None:
                moved = after_move(moved)
            return moved, self.area_fraction(moved) - target, dt * float(np.abs(vn).max())

        best = last = None

        def keep(lam, out):
            nonlocal best, last
            last = out
            if best is None or abs(out[1]) < abs(best[1][1]):
                best = (lam, out)
            return out[1]

        lam1 = self._model_root(change, -error0, lam0, bound)
        if self.at_most and lam1 <= 0.0:
            lo, a_lo = 0.0, keep(0.0, trial(0.0))
            if a_lo <= 0.0:
                return best[1][0], 0.0, best[1][2]
        else:
            lo = max(lam1, 0.0) if self.at_most else lam1
            a_lo = keep(lo, trial(lo))
        if abs(a_lo) <= tol:
            return best[1][0], best[0], best[1][2]
        # the model shifted by its error at ``lo``: close to the root, on either side
        hi = self._model_root(change, change(lo) - a_lo, lo, bound)
        if self.at_most:
            hi = max(hi, 0.0)
        width = abs(hi - lo) if hi != lo else max(0.5, 0.5 * abs(lo))
        # grow a bracket: the area falls as lam rises
        a_hi = a_lo
        for _ in range(20):
            if hi == lo:
                hi = min(max(lo + width if a_lo > 0 else lo - width, -bound), bound)
                if self.at_most and hi < 0.0:
                    hi = 0.0
                if hi == lo:
                    break  # every speed saturated: the area cannot move further
            a_hi = keep(hi, trial(hi))
            if np.sign(a_hi) != np.sign(a_lo) or abs(a_hi) <= tol:
                break
            if self.at_most and hi == 0.0:
                # the unconstrained step keeps the area below f: the constraint is inactive
                return last[0], 0.0, last[2]
            lo, a_lo, width = hi, a_hi, 2.0 * width
            hi = lo
        if np.sign(a_hi) == np.sign(a_lo) and abs(a_hi) > tol:
            lam, out = best  # f cannot be reached by this step: the closest area
            return out[0], lam, out[2]
        illinois(lambda lam: keep(lam, trial(lam)), lo, a_lo, hi, a_hi, tol)
        lam, out = best
        return out[0], lam, out[2]

    def trial(
        self, it: Iterate, step: float, k: int, reinit: bool = True
    ) -> tuple[np.ndarray, float, float]:
        """The design to evaluate at iteration ``k`` from the accepted iterate ``it``.

        Returns:
            The level set (reinitialised every ``reinit_every`` iterations, unless ``reinit``
            is false: a retry), the multiplier it is recorded with and the largest boundary
            motion of the step (m).
        """
        opt = self.cfg.optimization
        if self.projected and self.step_constraint is not None:
            phi, lam, motion = constraints.project_within(
                self.project, it.phi, it.density, step, it.lam, self.step_constraint
            )
        elif self.projected:
            phi, lam, motion = self.project(it.phi, it.density, step, it.lam)
        else:
            vn = -(it.density + it.lam + it.xi * it.constraint)
            vmax = np.abs(vn).max()
            vn = vn / vmax if vmax > 0 else vn
            phi, motion = self.move(it.phi, vn, step), step
            lam = it.lam + it.xi * it.constraint
        if k % opt["reinit_every"] == 0 and reinit:
            held = self.area_fraction(phi)
            phi = levelset.reinitialize(phi, self.grid)
            # the reinitialisation moves the contour by a fraction of a grid spacing; where
            # that changed the area by more than its tolerance (coarse grids, topology
            # changes), the constant shift that restores the projection's area (shifting at
            # every iteration made some designs zigzag between two states)
            f = self.cfg.area_fraction
            if self.projected and abs(self.area_fraction(phi) - held) > opt["area_tol"] * f:
                tol = 1e-3 * opt["area_tol"] * f * self.domain_area
                phi = levelset.shift_to_area(phi, self.grid, held * self.domain_area, tol)
        return phi, lam, motion

    def accept(
        self, it: Iterate, phi: np.ndarray, J: float, c: float, jref: float, lam: float
    ) -> bool:
        """The acceptance test of a trial design with scaled objective ``J``.

        Projected: Armijo's sufficient decrease of the Lagrangian
        ``L = J + lam A_s / |D|`` (``lam`` the trial's multiplier, ``A_s`` the smoothed area
        the densities are taken against): ``L - L_k <= c dL``, with ``dL`` the first-order
        change ``(g + lam dA_s) . (phi - phi_k)`` predicted by the exact grid gradients. The
        sharp area is held by the projection, so ``L`` differs from J only through the
        smoothed area's departure from it; ``dL <= 0`` by construction of ``V_n``.
        Augmented Lagrangian: ``L`` rose by at most ``reject_tol`` (relative to ``|L|``,
        floored by ``1 / j_0``: ``L`` can pass through zero). Both: a trial out of its
        breakdown margin after a design within it is rejected (``breakdown.constraint``).
        """
        opt = self.cfg.optimization
        over = self.voltages.breakdown_max
        if self.feasible and over is not None and over > 1.0:
            return False  # out of the breakdown margin, from a design within it
        if self.projected:
            eps, area = self.cfg.smoothing, self.domain_area
            gA = levelset.smoothed_area_gradient(it.phi, self.grid, eps) / area
            pred = float(np.sum((it.gradient + lam * gA) * (phi - it.phi)))
            merit = J + lam * levelset.smoothed_area(phi, self.grid, eps) / area
            reference = max(j + lam * a for j, a in self.recent)
            return merit - reference <= opt["armijo"] * min(pred, 0.0)
        L_prev = self.lagrangian(it.objective * jref, it.constraint, it.lam, it.xi, jref)
        L = self.lagrangian(J * jref, c, it.lam, it.xi, jref)
        tol = opt["reject_tol"] * max(abs(L_prev), 1.0 / self.scale)
        return bool(np.isfinite(L)) and L <= L_prev + tol

    def run(
        self,
        phi0: np.ndarray | None = None,
        out: Path | None = None,
        resume: bool = False,
        max_iter: int | None = None,
        callback: Callable[[dict, np.ndarray], None] | None = None,
        snapshot_every: int = 5,
        should_stop: Callable[[], bool] | None = None,
    ) -> OptimizationResult:
        """Optimise from ``phi0`` (default: the holes pattern) and return the history.

        Args:
            phi0: Initial level set on the grid.
            out: Folder for ``checkpoint.npz``; rank 0 writes it atomically every iteration.
            resume: Continue from ``out/checkpoint.npz`` if it exists.
            max_iter: Override of ``optimization.max_iter``.
            callback: Called with each accepted history row and its level set (a progress
                bar, a user's own output), after the row's state solve.
            snapshot_every: Keep the level set every k iterations (animation).
            should_stop: Asked before each iteration (collectively); True ends the run
                with reason "interrupted" and its checkpoint, from which a resume carries on.
        """
        opt = self.cfg.optimization
        max_iter = opt["max_iter"] if max_iter is None else max_iter
        comm = self.problem.state.comm
        h = min(self.grid.dx, self.grid.dy)
        phi = initial_design(self.cfg, self.grid) if phi0 is None else phi0.copy()
        lam, xi = opt["lagrange_init"], opt["penalty_init"] * (not self.projected)
        step = opt["step_mm"] * 1e-3  # pseudo-time step = largest boundary motion (|V_n| <= 1)
        motion, rejections, stalls, jref = 0.0, 0, 0, None
        result = OptimizationResult(phi=phi, grid=self.grid)
        ckpt = Path(out) / CHECKPOINT if out is not None else None
        prev: Iterate | None = None  # the last accepted iterate
        if resume and ckpt is not None and ckpt.exists():
            data = read_checkpoint(ckpt, self.cfg, self.grid.shape)
            phi = data["phi"]
            lam, xi, step, jref = (float(data[k]) for k in ("lam", "xi", "step", "jref"))
            motion = float(data.get("motion", 0.0))
            rejections = int(data["rejections"])
            stalls = int(data.get("stalls", 0))
            if int(data.get("phase_start", -1)) >= 0:
                self.at_most, self.stop.phase_start = True, int(data["phase_start"])
            for values in data["history"]:
                row = dict(zip(HISTORY_FIELDS, values.tolist(), strict=True))
                row["iteration"] = int(row["iteration"])
                row["snes_iterations"] = int(row["snes_iterations"])
                result.history.append(row)
            result.snapshots = list(data["snapshots"])
            result.rejected = int(data.get("rejected", 0))
            if int(data.get("best_iteration", -1)) >= 0:
                result.best_iteration = int(data["best_iteration"])
                result.best_phi = data["best_phi"]
                result.best_objective_mm = float(data["best_objective_mm"])
            if "prev_phi" in data:
                self.scale = float(data["scale"])
                self.recent = [tuple(r) for r in data["recent"].tolist()]
                prev = Iterate(
                    data["prev_phi"],
                    float(data["prev_J"]),
                    float(data["prev_c"]),
                    data["prev_g"],
                    data["prev_v"],
                    *(float(v) for v in data["prev_lx"]),
                )
                if str(data.get("reason", "")) in FINAL_REASONS:
                    # a finished run: nothing to continue, the result is its final design
                    result.reason = str(data["reason"])
                    result.converged = result.reason in CONVERGED_REASONS
                    result.phi = result.final_design(prev.phi)
                    return result
        if jref is None:
            # J is scaled by the intuitive design's objective: L then reads "relative to the
            # intuitive design", whatever the initial pattern (symmetric holes give J = 0)
            t0 = time.perf_counter()
            try:
                info = self.problem.solve(self.problem.intuitive())
            except SolverDivergedError as err:
                err.args = (f"{err} (intuitive design, the reference of the objective)",)
                raise
            result.intuitive = self.problem.record(
                self.problem.intuitive(), "intuitive", info, time.perf_counter() - t0
            )
            jref = self.problem.state.objective()
            if not self.voltages.single:
                # the robust objective's own value for the intuitive design
                jref = self.voltages.solve(self.problem.intuitive(), gradient=False)[1]
            jref = max(abs(jref), 1e-9)
        live = None
        if out is not None and comm.rank == 0:
            live = LiveHistory(Path(out) / HISTORY_CSV, result.history)
        # on the single-voltage path without a state constraint the acceptance test needs
        # J alone: the adjoint waits for it (a rejected trial costs the state solve only)
        deferred = self.voltages.single and self.voltages.breakdown is None
        t_iter = time.perf_counter()
        while len(result.history) < max_iter:
            if should_stop is not None and should_stop():
                result.reason = "interrupted"
                break
            k = len(result.history)
            failure = None
            try:
                info, J, g = self.voltages.solve(phi, gradient=not deferred)
                ok = True
            except SolverDivergedError as err:
                ok, failure = False, err
            if ok:
                J, frac, c, gJ = self._evaluate(phi, jref, J, g)
                # a NaN or Inf (e.g. from a singular tangent) is a failed step, never a value
                ok = bool(np.isfinite(J) and np.isfinite(frac) and np.all(np.isfinite(gJ)))
            if ok and prev is not None:
                ok = self.accept(prev, phi, J / jref, c, jref, lam)
            if ok and deferred:
                # the adjoint of an accepted design only: a rejected one needs J alone
                gJ = self.adjoint.grid_gradient(self.problem.transfer) / jref
                ok = bool(np.all(np.isfinite(gJ)))
            if not ok and failure is None:
                failure = SolverDivergedError(
                    self.problem.state.voltage,
                    self.problem.state.voltage,
                    "non-finite objective or gradient",
                    int(info.snes_iterations),
                )
            if not ok:
                if prev is None:
                    # nothing accepted yet: no design to fall back on
                    failure.args = (f"{failure} (initial design, iteration {k})",)
                    raise failure
                rejections += 1
                result.rejected += 1
                step *= 0.5
                # no reinitialisation on a retry: its change of phi does not shrink with
                # the step, and may be what failed the test
                phi, lam, motion = self.trial(prev, step, k, reinit=False)
                if self.projected and motion < opt["step_tol"] * h:
                    # a stall of the first-order model, not necessarily an optimum: start
                    # again from the largest step (the non-monotone test may take it)
                    if self.stop.stall_ends_phase(stalls, result.history):
                        if not self._next_phase(k):
                            result.reason = "step below tolerance"
                            break
                        stalls = 0
                    stalls, rejections = stalls + 1, 0
                    step = self.stop.step_cap(stalls)
                    phi, lam, motion = self.trial(prev, step, k, reinit=False)
                if rejections > opt["max_rejections"]:
                    result.reason = "too many rejected steps"
                    break
                continue
            rejections = 0
            over = self.voltages.breakdown_max
            self.feasible = over is not None and over <= 1.0
            row = {
                "iteration": k,
                "objective_mm": -J * 1e3,
                "area_fraction": frac,
                "lagrange_multiplier": lam,
                "penalty": xi,
                "move_mm": motion * 1e3,
                "snes_iterations": int(info.snes_iterations),
                "step_s": time.perf_counter() - t_iter,
            }
            t_iter = time.perf_counter()
            result.history.append(row)
            if live is not None:
                live.append(row)
            if callback is not None:
                callback(row, phi)
            if k % snapshot_every == 0:
                result.snapshots.append(phi.copy())
            best_before = result.best_objective_mm
            if self.voltages.breakdown is None or self.feasible:  # the best within the margin
                result.keep_if_best(row, phi, self.cfg)
            if result.best_objective_mm > best_before + opt["rel_tol"] * abs(best_before):
                stalls = 0  # restarts are counted since the last clear improvement
            prev = Iterate(phi, J / jref, c, gJ, self.density(phi, gJ), lam, xi)
            if self.projected and self.voltages.breakdown_gradient is not None:
                gC, over = self.voltages.breakdown_gradient, self.voltages.breakdown_max
                jC = self.density(phi, gC, own_scale=True)
                self.step_constraint = constraints.StepConstraint(
                    gC, jC, 1 - constraints.MARGIN - over
                )
            area_s = levelset.smoothed_area(phi, self.grid, self.cfg.smoothing)
            self.recent = [*self.recent, (J / jref, area_s / self.domain_area)]
            self.recent = self.recent[-opt["nonmonotone"] :]
            growth = opt["step_growth"] if self.projected else 1.25
            step = min(step * growth, self.stop.step_cap(stalls))
            if self.stop.converged(result.history):
                if not self._next_phase(k + 1):
                    result.reason = "converged"
                    break
                stalls, step = 0, opt["step_mm"] * 1e-3
            phi, lam, motion = self.trial(prev, step, k + 1)
            if not self.projected:
                xi = min(xi * opt["penalty_growth"], opt["penalty_max"])
            if self.projected and motion < opt["step_tol"] * h:
                if self.stop.stall_ends_phase(stalls, result.history):
                    if not self._next_phase(k + 1):
                        result.reason = "step below tolerance"
                        break
                    stalls = 0
                stalls += 1
                step = self.stop.step_cap(stalls)
                phi, lam, motion = self.trial(prev, step, k + 1)
            if ckpt is not None and comm.rank == 0:
                # written while the next iteration runs (fsync of a growing archive)
                self._checkpoint(
                    ckpt,
                    phi,
                    lam,
                    xi,
                    step,
                    jref,
                    rejections,
                    stalls,
                    motion,
                    result,
                    prev,
                    background=True,
                )
        else:
            result.reason = "maximum iterations"
        result.converged = result.reason in CONVERGED_REASONS and (
            prev is not None and area_ok(result.history[-1]["area_fraction"], self.cfg)
        )
        # the result is the best design that meets the area constraint, else the last
        # accepted one; the checkpoint keeps the loop state (the next design to evaluate),
        # so that a resume with a larger max_iter carries on
        result.phi = result.final_design(prev.phi if prev is not None else phi)
        if ckpt is not None and comm.rank == 0:
            self._checkpoint(
                ckpt, phi, lam, xi, step, jref or 1.0, rejections, stalls, motion, result, prev
            )
        return result

    def _next_phase(self, k: int) -> bool:
        """At the end of the first phase of an "at-most" run, start the second.

        Returns:
            Whether a phase began at iteration ``k`` (the run goes on).
        """
        if not self.projected or not self.inequality or self.at_most:
            return False
        self.at_most, self.stop.phase_start = True, k
        return True

    def _checkpoint(
        self,
        path: Path,
        phi: np.ndarray,
        lam: float,
        xi: float,
        step: float,
        jref: float,
        rejections: int,
        stalls: int,
        motion: float,
        result: OptimizationResult,
        prev: Iterate | None,
        background: bool = False,
    ) -> None:
        """Write the loop state to ``path`` (atomically); ``background``: in a thread, else
        after any pending write, before returning."""
        loop = {"lam": lam, "xi": xi, "step": step, "jref": jref, "motion": motion}
        counts = {"rejections": rejections, "stalls": stalls}
        phase_start = self.stop.phase_start if self.at_most else -1
        arrays = checkpoint_arrays(
            self.cfg, phi, loop, counts, phase_start, result, prev, self.scale, self.recent
        )
        self._writer.write_npz(path, **arrays)
        if not background:
            self._writer.wait()


def optimize(cfg: Config, **kwargs) -> OptimizationResult:
    """Build the problem for ``cfg`` and run the optimiser (see ``Optimizer.run``)."""
    return Optimizer(Problem.build(cfg)).run(**kwargs)
