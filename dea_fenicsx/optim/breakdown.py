r"""The state constraints of the optimisation: electric breakdown and loss of tension
(issue 18, points 4-5; Remark 7).

Breakdown: the ratio :math:`r = E_t / (s\,E_B(\lambda))` of the true field to the allowed
fraction ``breakdown.safety`` :math:`= s` of the breakdown strength (``state.margins``) must
stay at most 1 on the electrode (weight :math:`w = \chi`). Tension: the ratio
:math:`r = (s_{pre} - s_{min}) / (s_{pre} - s_b)` of the smallest in-plane principal nominal
stress's drop from the prestress to the allowed drop (``tension.min_stress_kPa`` :math:`=
s_b`) must stay at most 1 over the whole membrane (:math:`w = 1`; the stress eigenvalues
smoothed by a thousandth of :math:`s_{pre}`, so that the measure is differentiable where
the state is equibiaxial). The maximum is aggregated by a Kreisselmeier-Steinhauser mean,

.. math:: G = 1 + \frac{1}{p} \ln \frac{\int_D w\, e^{p (r - 1)}\, dA}{\int_D w\, dA},

:math:`p` = ``aggregation``: a smooth measure below the largest value, which it
approaches as :math:`p` grows (within a few :math:`1/p` where the ratio is nearly uniform
over its support; a bound from above, normalised by a cell area instead of the support's,
was loose by :math:`\ln(N)/p` for the :math:`N` cells of such a plateau). Its design
gradient is :math:`dG/dd = \partial G/\partial d - a^T \partial R/\partial d` with the
adjoint :math:`K a = \partial G/\partial w` (``Adjoint.design_gradient``), all by UFL
differentiation of the one expression. The optimiser (``optim.constraints``) holds the
first-order change of G within the margin left at the worst design voltage at every step,
and rejects a trial whose largest cell ratio exceeds 1 once a design within the margin
was accepted. One state constraint at a time (the two keys exclude each other).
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


class MarginMeasure:
    """``G`` and its grid gradient on a state for a ratio ``r`` (UFL) over the weight
    ``w`` (``chi``: the electrode, or 1: the membrane); see the module docstring."""

    def __init__(self, adjoint: Adjoint, transfer: GridTransfer, ratio, weight, p: float) -> None:
        st = adjoint.state
        self.adjoint, self.transfer, self.state = adjoint, transfer, st
        self.p = float(p)
        self.ratio = ratio
        integrand = weight * ufl.exp(self.p * (ratio - 1.0)) * st.dx
        self.integral = fem.form(integrand, jit_params=JIT_OPTIONS)
        self.d_state = fem.form(
            ufl.derivative(integrand, st.w, ufl.TestFunction(st.W)), jit_params=JIT_OPTIONS
        )
        self.d_design = fem.form(
            ufl.derivative(integrand, st.design, ufl.TestFunction(st.Q)), jit_params=JIT_OPTIONS
        )
        self.weight_form = fem.form(weight * st.dx, jit_params=JIT_OPTIONS)
        # the weight's own design derivative, unless it is a constant (the membrane)
        self.d_area = None
        if not isinstance(weight, fem.Constant):
            self.d_area = fem.form(
                ufl.derivative(weight * st.dx, st.design, ufl.TestFunction(st.Q)),
                jit_params=JIT_OPTIONS,
            )
        self.rhs = dolfinx.fem.petsc.create_vector(self.d_state)
        self.explicit = dolfinx.fem.petsc.create_vector(self.d_design)
        self.area_gradient = self.explicit.duplicate()
        self.area = 0.0

    def ratio_max(self) -> float:
        """The largest ratio over the cell midpoints (the constraint's true value)."""
        return margins.ratio_max(self.state, self.ratio)

    def value(self) -> tuple[float, float]:
        """``(G, I)``: the measure and its integral ``I = int chi exp(p (r - 1)) dA``."""
        st = self.state
        integral = st.comm.allreduce(fem.assemble_scalar(self.integral), op=MPI.SUM)
        self.area = st.comm.allreduce(fem.assemble_scalar(self.weight_form), op=MPI.SUM)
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
        if self.d_area is not None:
            dolfinx.fem.petsc.assemble_vector(self.area_gradient, self.d_area)
        self.area_gradient.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        total = (self.explicit.array + through_state) / integral
        total -= self.area_gradient.array / self.area
        return self.transfer.to_grid(total / self.p)


def breakdown_measure(adjoint: Adjoint, transfer: GridTransfer) -> MarginMeasure:
    """The breakdown constraint's ``G``: ``r = E_t / (safety E_B)`` over the electrode."""
    st = adjoint.state
    b = st.cfg.breakdown
    ratio = margins.breakdown_ratio(st) / b["safety"]
    return MarginMeasure(adjoint, transfer, ratio, st.chi, b["aggregation"])


def tension_measure(adjoint: Adjoint, transfer: GridTransfer) -> MarginMeasure:
    """The tension constraint's ``G``: ``r = (s_pre - s_min) / (s_pre - s_b)`` over the
    membrane, with the eigenvalues of the stress smoothed by a thousandth of ``s_pre``.

    Raises:
        ConfigError: for a bound at or above the prestress (no margin to keep).
    """
    from dea_fenicsx.config import ConfigError

    st = adjoint.state
    t = st.cfg.tension
    s_pre = margins.prestress(st)
    if t["min_stress"] >= s_pre:
        raise ConfigError(
            f"config key 'tension.min_stress_kPa' = {t['min_stress'] * 1e-3:g}: must be below "
            f"the prestress {s_pre * 1e-3:.4g} kPa of this membrane"
        )
    ratio = margins.tension_ratio(st, s_pre, (1e-3 * s_pre) ** 2)
    one = fem.Constant(st.mesh, PETSc.ScalarType(1.0))
    return MarginMeasure(adjoint, transfer, ratio, one, t["aggregation"])
