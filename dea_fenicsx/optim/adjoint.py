"""Adjoint sensitivity of the target-displacement objective w.r.t. the level-set grid.

With the state residual ``R(w, d) = 0`` (``d``: the design field on the mesh) and the
objective ``J(w) = -sum_i T_i . (u(p_i) - u_pre(p_i))``, the adjoint ``a`` solves
``K^T a = dJ/dw`` with the UFL tangent ``K = dR/dw`` at the converged state (homogeneous
Dirichlet rows on the frame), and

    dJ/dd = - a^T dR/dd,

assembled from ``ufl.derivative`` of the residual w.r.t. the design field. The chain rule
through the bilinear grid -> mesh interpolation gives the grid gradient (transfer.py).
"""

from __future__ import annotations

import dolfinx.fem.petsc
import numpy as np
from petsc4py import PETSc

from dea_fenicsx.linalg.tangent import FactorisedPC
from dea_fenicsx.optim.transfer import GridTransfer
from dea_fenicsx.state import MembraneState

# GMRES of adjoint solves preconditioned by a nearby factorisation: relative residual, and
# the iteration limit beyond which the tangent is factorised at the converged state instead
KRYLOV_RTOL = 1e-12
KRYLOV_MAX_IT = 30


class Adjoint:
    """Adjoint solves on the state's tangent, reusing its matrix and KSP (LU by default)."""

    def __init__(self, state: MembraneState) -> None:
        self.state = state
        self.ksp = state.snes.getKSP()
        self.rhs = state.w.vector.copy()
        self.sensitivity = dolfinx.fem.petsc.create_vector(state.sensitivity_form)
        # the tangent at the converged state, the operator of the preconditioned solves
        self.K = state.tangent_matrix()
        self.krylov = PETSc.KSP().create(state.comm)
        self.krylov.setType(PETSc.KSP.Type.GMRES)
        self.krylov.setOperators(self.K.mat)
        pc = self.krylov.getPC()
        pc.setType(PETSc.PC.Type.PYTHON)
        pc.setPythonContext(FactorisedPC(self.ksp))
        self.krylov.setTolerances(rtol=KRYLOV_RTOL, atol=0.0, max_it=KRYLOV_MAX_IT)
        # the previous design's adjoint is the initial guess (the right-hand side dJ/dw is
        # the same for every design)
        self.krylov.setInitialGuessNonzero(True)
        self.krylov_iterations = 0
        self.factorisations = 0

    def _objective_derivative(self, directions: np.ndarray | None = None) -> None:
        """``dJ/dw`` into ``self.rhs`` (zero on Dirichlet rows), for the state's target
        directions or ``directions`` (one row per target; zero rows leave a target out)."""
        st = self.state
        directions = st.directions if directions is None else directions
        with self.rhs.localForm() as local:
            local.set(0.0)
            g = local.getArray()
            st.targets.add_gradient(g, -directions)
        self.rhs.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(self.rhs, st.bcs, scale=0.0)

    def design_gradient(self, rhs: PETSc.Vec | None = None) -> np.ndarray:
        """``dJ/dd`` on the owned dofs of the design space (m per unit of ``d``); with
        ``rhs`` (``dG/dw`` of another functional G of the state, zero on the Dirichlet rows)
        the state part ``-a^T dR/dd`` of that functional's ``dG/dd`` instead.

        When the last factorised tangent was assembled at the same design and voltage within
        ``adjoint_reuse_rtol`` (relative) of the converged state (the Newton step of the
        warm solve, ``MembraneState.tangent_distance``), the adjoint is solved by
        GMRES on the tangent assembled at the converged state, preconditioned by that
        factorisation (an assembly and a few back-substitutions instead of a factorisation),
        to a relative residual of ``KRYLOV_RTOL``; otherwise, or if GMRES
        does not converge in ``KRYLOV_MAX_IT`` iterations, the tangent is assembled at the
        converged state and factorised. Either way the adjoint is that of the tangent at the
        converged state.
        """
        if rhs is None:
            self._objective_derivative()
            rhs = self.rhs
        self.solve(rhs)
        return self.sensitivity_of(0)

    def design_gradients(self, directions: np.ndarray) -> list[np.ndarray]:
        """``dJ/dd_i`` of every electrode's design field (see ``design_gradient``) for the
        objective of the targets ``directions``: one adjoint solve, one assembly each."""
        self._objective_derivative(directions)
        self.solve(self.rhs)
        return [self.sensitivity_of(i) for i in range(len(self.state.designs))]

    def solve(self, rhs: PETSc.Vec) -> None:
        """The adjoint ``K^T a = rhs`` into ``state.adjoint`` (see ``design_gradient``)."""
        st = self.state
        a = st.adjoint.vector
        solved = False
        if not np.isfinite(a.norm()):
            a.set(0.0)
        if st.tangent_is_current():
            st.assemble_tangent(self.K)
            self.krylov.solve(rhs, a)  # K is symmetric: this is the transposed solve
            self.krylov_iterations += self.krylov.getIterationNumber()
            solved = self.krylov.getConvergedReason() > 0
        if not solved:
            st.refresh_tangent()
            self.ksp.setOperators(st.A)
            if self.ksp.getPC().getType() == PETSc.PC.Type.FIELDSPLIT:
                # K is symmetric, and PETSc 3.18's transposed PCFIELDSPLIT Schur solve is
                # not the transpose of its solve here (a gradient 65 x too large on
                # small_case1; test_backend.py)
                self.ksp.solve(rhs, a)
            else:
                self.ksp.solveTranspose(rhs, a)
            self.factorisations += 1
        a.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def sensitivity_of(self, electrode: int) -> np.ndarray:
        """``-a^T dR/dd_i`` (owned dofs) of electrode ``i`` for the adjoint in
        ``state.adjoint``."""
        with self.sensitivity.localForm() as local:
            local.set(0.0)
            self.state.sensitivity_assemblers[electrode].vector(local.array)
        self.sensitivity.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return -self.sensitivity.array.copy()

    def grid_gradient(self, transfer: GridTransfer) -> np.ndarray:
        """``dJ/dphi`` at the grid nodes (shape of the grid), identical on every rank."""
        return transfer.to_grid(self.design_gradient())
