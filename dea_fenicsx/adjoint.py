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


class Adjoint:
    """Adjoint solves on the state's tangent, reusing its matrix and KSP (LU by default)."""

    def __init__(self, state: MembraneState) -> None:
        self.state = state
        self.ksp = state.snes.getKSP()
        self.rhs = state.w.vector.copy()
        self.sensitivity = dolfinx.fem.petsc.create_vector(state.sensitivity_form)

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
        tangent is the one at the solution (``MembraneState.tangent_is_current``: same
        design and voltage, assembled within ``adjoint_reuse_rtol`` of the converged state);
        otherwise the tangent is assembled at the current state and factorised.
        """
        st = self.state
        if not st.tangent_is_current():
            st._assemble_jacobian(None, st.w.vector, st.A, st.A)
            self.ksp.setOperators(st.A)
        self._objective_derivative()
        self.ksp.solveTranspose(self.rhs, st.adjoint.vector)
        st.adjoint.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with self.sensitivity.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.sensitivity, st.sensitivity_form)
        self.sensitivity.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return -self.sensitivity.array.copy()

    def grid_gradient(self, transfer: GridTransfer) -> np.ndarray:
        """``dJ/dphi`` at the grid nodes (shape of the grid), identical on every rank."""
        return transfer.to_grid(self.design_gradient())
