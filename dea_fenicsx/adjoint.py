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

from dea_fenicsx.state import MembraneState
from dea_fenicsx.transfer import GridTransfer

REFINE_RTOL = 1e-9
MAX_REFINEMENTS = 4


class Adjoint:
    """Adjoint solves on the state's tangent, reusing its matrix and KSP (LU by default)."""

    def __init__(self, state: MembraneState) -> None:
        self.state = state
        self.ksp = state.snes.getKSP()
        self.rhs = state.w.vector.copy()
        self.sensitivity = dolfinx.fem.petsc.create_vector(state.sensitivity_form)
        self._action = state.w.vector.copy()
        self._correction = state.w.vector.copy()
        self.refinements = 0

    def _objective_derivative(self) -> None:
        """``dJ/dw`` into ``self.rhs`` (zero on Dirichlet rows)."""
        st = self.state
        with self.rhs.localForm() as local:
            local.set(0.0)
            g = local.getArray()
            st.targets.add_gradient(g, -st.directions)
        self.rhs.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(self.rhs, st.bcs, scale=0.0)

    def design_gradient(self) -> np.ndarray:
        """``dJ/dd`` on the owned dofs of the design space (m per unit of ``d``).

        The transposed solve reuses the factorisation of the last Newton step when that
        tangent was assembled at the same design and voltage within ``adjoint_reuse_rtol``
        (relative) of the converged state (``MembraneState.tangent_distance``), and then
        refines the solution with the exact tangent action at the converged state until the
        correction is below ``REFINE_RTOL``; otherwise the tangent is assembled at the
        current state and factorised. Either way the adjoint is that of the tangent at the
        converged state.
        """
        st = self.state
        dist = st.tangent_distance()
        if not dist <= st._option("adjoint_reuse_rtol"):
            st._assemble_jacobian(None, st.w.vector, st.A, st.A)
            self.ksp.setOperators(st.A)
            dist = 0.0
        self._objective_derivative()
        a = st.adjoint.vector
        self.ksp.solveTranspose(self.rhs, a)
        a.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        for _ in range(MAX_REFINEMENTS if dist > 0 else 0):
            # r = b - K(w)^T a with the exact action; a += K_near^-T r
            with self._action.localForm() as local:
                local.set(0.0)
            dolfinx.fem.petsc.assemble_vector(self._action, st.tangent_action_form)
            self._action.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
            dolfinx.fem.petsc.set_bc(self._action, st.bcs, scale=0.0)
            self._action.aypx(-1.0, self.rhs)
            self.ksp.solveTranspose(self._action, self._correction)
            a.axpy(1.0, self._correction)
            a.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            self.refinements += 1
            if self._correction.norm() <= REFINE_RTOL * a.norm():
                break
        with self.sensitivity.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.sensitivity, st.sensitivity_form)
        self.sensitivity.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return -self.sensitivity.array.copy()

    def grid_gradient(self, transfer: GridTransfer) -> np.ndarray:
        """``dJ/dphi`` at the grid nodes (shape of the grid), identical on every rank."""
        return transfer.to_grid(self.design_gradient())
