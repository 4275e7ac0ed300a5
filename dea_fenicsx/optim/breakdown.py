r"""The electric-breakdown constraint of the optimisation (issue 18, point 4; Remark 7).

The ratio :math:`r = E_t / (s\,E_B(\lambda))` of the true field to the allowed fraction
``breakdown.safety`` :math:`= s` of the breakdown strength (``state.margins``) must stay at
most 1 on the electrode. Its maximum is aggregated by a Kreisselmeier-Steinhauser measure
over the electrode,

.. math:: G = 1 + \frac{1}{p} \ln \frac{1}{h^2} \int_D \chi\, e^{p (r - 1)}\, dA,

:math:`h^2` the mean cell area and :math:`p` = ``breakdown.aggregation``: the integral over
the cell where :math:`r` peaks is about :math:`h^2 e^{p(r_{max} - 1)}`, so :math:`G` is a
smooth bound of the largest cell value from above, within :math:`\ln(N)/p` for :math:`N`
cells near the peak. Its design gradient is
:math:`dG/dd = \partial G/\partial d - a^T \partial R/\partial d` with the adjoint
:math:`K a = \partial G/\partial w` (``Adjoint.design_gradient``), all by UFL
differentiation of the one expression. The optimiser adds the penalty
:math:`\rho \max(0, G - 1)^2` (``breakdown.penalty_mm`` :math:`= \rho`) to the objective at
every design voltage and rejects a trial whose largest cell value exceeds 1
(``breakdown_ratio_max > safety``), so that every accepted design is within its margin.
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
        self.rhs = dolfinx.fem.petsc.create_vector(self.d_state)
        self.explicit = dolfinx.fem.petsc.create_vector(self.d_design)
        self.cell_area = st.cfg.side**2 / st.ncells()

    def value(self) -> tuple[float, float]:
        """``(G, I)``: the measure and its integral ``I = int chi exp(p (r - 1)) dA``."""
        st = self.state
        integral = st.comm.allreduce(fem.assemble_scalar(self.integral), op=MPI.SUM)
        return 1.0 + np.log(max(integral, 1e-300) / self.cell_area) / self.p, integral

    def grid_gradient(self, integral: float) -> np.ndarray:
        """``dG/dphi`` at the grid nodes, from the integral ``I`` of ``value``."""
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
        total = (self.explicit.array + through_state) / (self.p * integral)
        return self.transfer.to_grid(total)
