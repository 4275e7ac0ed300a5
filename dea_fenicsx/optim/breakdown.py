r"""The electric-breakdown constraint of the optimisation (issue 18, point 4; Remark 7).

The ratio :math:`r = E_t / (s\,E_B(\lambda))` of the true field to the allowed fraction
``breakdown.safety`` :math:`= s` of the breakdown strength (``state.margins``) must stay at
most 1 on the electrode. Its maximum is aggregated by a Kreisselmeier-Steinhauser mean over
the electrode,

.. math:: G = 1 + \frac{1}{p} \ln \frac{\int_D \chi\, e^{p (r - 1)}\, dA}{\int_D \chi\, dA},

:math:`p` = ``breakdown.aggregation``: a smooth measure below the largest value, which it
approaches as :math:`p` grows (within a few :math:`1/p` where the field is nearly uniform
over the electrode, as here; a bound from above, normalised by a cell area instead of the
electrode's, was loose by :math:`\ln(N)/p` for the :math:`N` cells of such a plateau). Its
design gradient is :math:`dG/dd = \partial G/\partial d - a^T \partial R/\partial d` with
the adjoint :math:`K a = \partial G/\partial w` (``Adjoint.design_gradient``), all by UFL
differentiation of the one expression. The optimiser (``optim.constraints``) holds the
first-order change of G within the margin left at the worst design voltage at every step,
and rejects a trial whose largest cell value exceeds 1 (``breakdown_ratio_max > safety``)
once a design within the margin was accepted.
"""

from __future__ import annotations

import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.transfer import GridTransfer
from dea_fenicsx.state import margins
from dea_fenicsx.state.options import JIT_OPTIONS


class BreakdownMeasure:
    """``G`` and its grid gradient on a state (see the module docstring)."""

    def __init__(self, adjoint: Adjoint, transfer: GridTransfer) -> None:
        st = adjoint.state
        self.adjoint, self.transfer, self.state = adjoint, transfer, st
        self.p = float(st.cfg.breakdown["aggregation"])
        ratio = margins.breakdown_ratio(st) / st.cfg.breakdown["safety"]
        integrand = st.chi * ufl.exp(self.p * (ratio - 1.0)) * st.dx
        self.integral = fem.form(integrand, jit_params=JIT_OPTIONS)
        self.d_state = fem.form(
            ufl.derivative(integrand, st.w, ufl.TestFunction(st.W)), jit_params=JIT_OPTIONS
        )
        self.d_design = fem.form(
            ufl.derivative(integrand, st.design, ufl.TestFunction(st.Q)), jit_params=JIT_OPTIONS
        )
        self.d_area = fem.form(
            ufl.derivative(st.chi * st.dx, st.design, ufl.TestFunction(st.Q)),
            jit_params=JIT_OPTIONS,
        )
        self.rhs = dolfinx.fem.petsc.create_vector(self.d_state)
        self.explicit = dolfinx.fem.petsc.create_vector(self.d_design)
        self.area_gradient = dolfinx.fem.petsc.create_vector(self.d_area)
        self.area = 0.0

    def value(self) -> tuple[float, float]:
        """``(G, I)``: the measure and its integral ``I = int chi exp(p (r - 1)) dA``."""
        st = self.state
        integral = st.comm.allreduce(fem.assemble_scalar(self.integral), op=MPI.SUM)
        self.area = st.area()
        return 1.0 + np.log(max(integral, 1e-300) / max(self.area, 1e-300)) / self.p, integral

    def grid_gradient(self, integral: float) -> np.ndarray:
        """``dG/dphi`` at the grid nodes, from the integral ``I`` of ``value`` (after it)."""
        st = self.state
        with self.rhs.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.rhs, self.d_state)
        self.rhs.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(self.rhs, st.bcs, scale=0.0)
        through_state = self.adjoint.design_gradient(self.rhs)
        with self.explicit.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.explicit, self.d_design)
        self.explicit.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        with self.area_gradient.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.area_gradient, self.d_area)
        self.area_gradient.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        total = (self.explicit.array + through_state) / integral
        total -= self.area_gradient.array / self.area
        return self.transfer.to_grid(total / self.p)
