"""Warm solves of the membrane state by chord steps accelerated by Anderson mixing."""

from __future__ import annotations

import logging
from typing import Protocol

import dolfinx.fem.petsc
import numpy as np
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

# chord steps at the predictor's rate that must reach the tolerance for the warm solve to
# begin with them instead of a Newton step (a factorisation costs 10-20 chord steps)
CHORD_FIRST_STEPS = 3


class ChordSolver(Protocol):
    """What the iteration uses of a state's solver (``StateSolver``)."""

    comm: MPI.Comm
    w: fem.Function
    bcs: list
    x: PETSc.Vec  # the iterate
    b: PETSc.Vec  # the residual
    dw: PETSc.Vec  # the step (and scratch)
    A: PETSc.Mat
    snes: PETSc.SNES
    warm_snes: PETSc.SNES

    def assemble_residual(self, snes, x: PETSc.Vec, b: PETSc.Vec) -> None: ...

    def assemble_jacobian(self, snes, x: PETSc.Vec, A: PETSc.Mat, P: PETSc.Mat) -> None: ...


def chord_first(before: float, after: float, atol: float) -> bool:
    """Whether chord steps on the predictor's factorisation should come before a Newton
    step: the predictor took ``|R|`` from ``before`` to ``after``, and
    ``CHORD_FIRST_STEPS`` chord steps contracting at that rate reach ``atol``."""
    if not (np.isfinite(before) and after < before):
        return False
    return after * (after / before) ** CHORD_FIRST_STEPS <= atol


def anderson_steps(
    solver: ChordSolver,
    memory: int,
    predicted: float = np.inf,
    atol: float | None = None,
    rtol: float = 0.0,
) -> tuple[bool, int, str]:
    """The iteration of ``StateSolver.anderson_solve`` on ``solver.x``, from the current
    ``w``: a Newton step, then chord steps accelerated by Anderson mixing of the last
    ``memory`` differences; ``predicted``: ``|R|`` before the predictor step that led to
    ``w`` (inf: none), for ``chord_first``; ``atol`` and ``rtol``: the tolerance on
    ``|R|``, the larger of ``atol`` (default: the warm SNES's) and ``rtol`` times the first
    ``|R|``.

    Returns:
        ``(converged, steps, reason)`` like ``StateSolver.snes_solve``.
    """
    _, warm_atol, _, max_it = solver.warm_snes.getTolerances()
    atol = warm_atol if atol is None else atol
    ksp = solver.snes.getKSP()
    x, r, step = solver.x, solver.b, solver.dw
    solver.w.vector.copy(x)
    dolfinx.fem.petsc.set_bc(x, solver.bcs)
    solver.assemble_residual(None, x, r)
    norm = r.norm()
    atol = max(atol, rtol * norm)
    its = 0
    mixing = _Mixing(solver.comm, memory)
    norms: list[float] = []  # |R| since the last factorisation
    lagging = chord_first(predicted, norm, atol)  # on the predictor's factorisation
    while not norm <= atol:  # also entered by a NaN residual (past the limit point)
        if not np.isfinite(norm):
            return False, its, "DIVERGED_FNORM_NAN"
        if its >= max_it:
            return False, its, "DIVERGED_MAX_IT"
        norms.append(norm)
        # the predictor's factorisation no longer contracts fast: the design change was
        # larger than its first step told
        stale = lagging and len(norms) > 1 and norm > 0.1 * norms[-2]
        first = len(norms) == 1 and not lagging
        if first or stale or (len(norms) > 5 and norm > 0.1 * norms[-6]):
            lagging = False
            # a Newton step: first (unless lagging), or when the chord steps lost the
            # factorisation (less than 10 x in 5 steps, as after a large design change)
            mixing.restart()
            solver.assemble_jacobian(None, x, solver.A, solver.A)
            ksp.setOperators(solver.A)
            norms = [norm]
        ksp.solve(r, step)
        if ksp.getConvergedReason() < 0:
            return False, its, "DIVERGED_LINEAR_SOLVE"
        f = step.copy()
        f.scale(-1.0)
        mixing.update(x, f)
        its += 1
        solver.assemble_residual(None, x, r)
        norm = r.norm()
        logging.getLogger(__name__).debug("accelerated chord step %d: |R| = %.3e N", its, norm)
    return True, its, "CONVERGED_FNORM_ABS"


class _Mixing:
    """Anderson mixing of the chord steps since the last Newton step: the last ``memory``
    differences of iterates and steps, and the Gram matrix of the steps' differences."""

    def __init__(self, comm: MPI.Comm, memory: int) -> None:
        self.comm = comm
        self.memory = memory
        self.history: list[tuple[PETSc.Vec, PETSc.Vec]] = []  # (dX, dF) pairs, newest last
        self.gram = np.zeros((0, 0))  # dF_i . dF_j of the history
        self.x_old: PETSc.Vec | None = None  # the last step's iterate
        self.f_old: PETSc.Vec | None = None  # and the step

    def restart(self) -> None:
        """The next step is a Newton step: a new factorisation, no history."""
        self.f_old = None

    def update(self, x: PETSc.Vec, f: PETSc.Vec) -> None:
        """Move ``x`` by the step ``f`` (its new iterate), mixed with the history unless
        ``f`` is a Newton step."""
        if self.f_old is None:
            self.history.clear()
            self.gram = np.zeros((0, 0))
            self.x_old, self.f_old = x.copy(), f
            x.axpy(1.0, f)
            return
        dX, dF = self.x_old, self.f_old  # their storage becomes the differences
        dX.aypx(-1.0, x)  # x_k - x_{k-1}
        dF.aypx(-1.0, f)  # f_k - f_{k-1}
        history = self.history
        history.append((dX, dF))
        if len(history) > self.memory:
            history.pop(0)
            self.gram = self.gram[1:, 1:]
        self.x_old, self.f_old = x.copy(), f
        # the new difference's products with the kept ones and f's with each: local
        # products and one reduction (the older Gram entries are kept)
        new_df = dF.getArray(readonly=True)
        f_local = f.getArray(readonly=True)
        local = [new_df @ b.getArray(readonly=True) for _, b in history]
        local += [b.getArray(readonly=True) @ f_local for _, b in history]
        dots = self.comm.allreduce(np.array(local), op=MPI.SUM)
        k = len(history)
        grown = np.empty((k, k))
        grown[:-1, :-1] = self.gram
        grown[-1, :] = grown[:, -1] = dots[:k]
        self.gram, rhs = grown, dots[k:]
        gamma = np.linalg.lstsq(self.gram, rhs, rcond=1e-12)[0]
        x.axpy(1.0, f)
        for g, (dx_j, df_j) in zip(gamma, history, strict=True):
            x.axpy(-g, dx_j)
            x.axpy(-g, df_j)
