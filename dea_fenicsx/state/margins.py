"""Electric-breakdown and loss-of-tension margins of a converged state (issue 18, points 4-5:
what every ``solve`` reports, ``optim.analysis.Problem.record``).

Breakdown. The true field ``E_t = chi E / lambda3`` (nominal field ``E = Phi / H``; zero
outside the electrode) against a stretch-dependent breakdown strength

    E_B(lambda) = E_B0 lambda^R,   lambda = sqrt(lambda1 lambda2) = sqrt(det F_2),

``lambda`` the geometric mean of the in-plane principal stretches from the stress-free
reference, prestretch included (for an equibiaxial state the equibiaxial stretch, as in
the fit's experiments; ``1 / sqrt(lambda3)`` for an incompressible membrane). The defaults
(``config.SCHEMA["breakdown"]``) are the fit of Huang, Shian, Diebold, Suo and Clarke,
"The thickness and stretch dependence of the electrical breakdown strength of an acrylic
dielectric elastomer", Appl. Phys. Lett. 101, 122905 (2012), for VHB 4905/4910,
``E_B = 51 h^-0.25 lambda^0.63`` MV/m with the deformed thickness ``h``, written for the
membrane's own thinning ``h = H lambda^-2`` (incompressible): ``E_B = 51 H^-0.25
lambda^1.13``, i.e. ``E_B0 = 51`` MV/m and ``R = 1.13`` for ``H = 1`` mm (thicknesses in mm:
our reading of the fit, which gives the 100-400 MV/m measured on prestretched VHB).
``breakdown_ratio_max`` is the largest ``E_t / E_B`` over the cells (cell midpoints; only
the electrode has a field); the design is within its margin when it is at most
``breakdown.safety``.

Tension. The in-plane principal nominal stresses ``s_i = J sigma_i / lambda_i``, with the
in-plane principal Cauchy stresses ``sigma_i`` of ``sigma = P F^T / J`` and the principal
stretches ``lambda_i`` (for an isotropic energy ``s_i = dW/dlambda_i``: force per reference
length and thickness; also ``app.post``'s stress maps); the smallest over the cells, and
where (cell midpoint, reference configuration, mm): a membrane whose ``s_min`` falls to 0
loses tension there and wrinkles. ``tension_ratio`` measures it against a bound ``s_b``
(``tension.min_stress_kPa``) on the scale of the prestress ``s_pre``: 0 prestretched, 1 at
the bound (the optional constraint of the optimisation, ``optim.breakdown``).
"""

from __future__ import annotations

import dolfinx.mesh
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from dea_fenicsx import forms
from dea_fenicsx.state.problem import MembraneState

# relative distance to the smallest stress within which cells count as a tie
TIE_RTOL = 1e-8


def eig2(A, eps2=0.0):
    """Eigenvalues (larger, smaller) of a symmetric 2 x 2 UFL tensor, in closed form.

    ``eps2 > 0`` (squared units of ``A``) smooths the square root of the discriminant,
    ``sqrt(d + eps2)``: differentiable also where the eigenvalues coincide (the
    equibiaxial prestretch), each eigenvalue moved by at most ``sqrt(eps2)``.
    """
    m = 0.5 * (A[0, 0] + A[1, 1])
    disc = 0.25 * (A[0, 0] - A[1, 1]) ** 2 + A[0, 1] * A[1, 0]
    d = ufl.sqrt(disc + eps2) if eps2 > 0 else ufl.sqrt(ufl.max_value(disc, 0.0))
    return m + d, m - d


def principal_nominal_stresses(state: MembraneState, eps2: float = 0.0):
    """UFL (larger, smaller) in-plane principal nominal stress (Pa; see the module);
    ``eps2`` (Pa^2) smooths the eigenvalues of the stress (``eig2``)."""
    cfg = state.cfg
    F = state.F
    F2 = forms.in_plane(F)
    l_max, l_min = (ufl.sqrt(c) for c in eig2(F2.T * F2))
    P = forms.nominal_stress(
        F, cfg.material, state.fields.constants, cfg.permittivity, state.E, state.chi
    )
    J = ufl.det(F)
    s_max, s_min = eig2(forms.in_plane(P * F.T) / J, eps2)
    s1, s2 = J * s_max / l_max, J * s_min / l_min
    return ufl.max_value(s1, s2), ufl.min_value(s1, s2)


def prestress(state: MembraneState) -> float:
    """The equibiaxial principal nominal stress of the prestretched state (Pa): the same
    in every cell. Collective."""
    state.reference_prestretch()
    now, field = state.w.x.array.copy(), float(state.E.value)
    state.w.x.array[:] = state.w_pre
    state.E.value = 0.0
    try:
        local = _cell_values(state, principal_nominal_stresses(state)[1])
        value = state.comm.allreduce(float(np.min(local, initial=np.inf)), op=MPI.MIN)
    finally:
        state.w.x.array[:] = now
        state.E.value = field
    return value


def tension_ratio(state: MembraneState, s_pre: float, eps2: float = 0.0):
    """UFL ``(s_pre - s_min) / (s_pre - s_b)``, ``s_b`` = ``tension.min_stress_kPa``: 0 in
    the prestretched state, 1 where the smallest principal nominal stress reaches the
    bound (more: below it)."""
    bound = state.cfg.tension["min_stress"]
    return (s_pre - principal_nominal_stresses(state, eps2)[1]) / (s_pre - bound)


def area_stretch_measure(state: MembraneState):
    """UFL ``lambda = sqrt(det F_2)``: the stretch measure of ``E_B`` (see the module)."""
    return ufl.sqrt(ufl.det(forms.in_plane(state.F)))


def breakdown_ratio(state: MembraneState):
    """UFL ``E_t / E_B(lambda)`` (dimensionless; zero outside the electrode)."""
    _, lam3 = ufl.split(state.w)
    b = state.cfg.breakdown
    strength = b["field"] * area_stretch_measure(state) ** b["exponent"]
    return state.field_chi * state.E / lam3 / strength


def smallest_prestretch(state: MembraneState) -> float:
    """The smallest in-plane principal stretch of the solved prestretched state over the
    cell midpoints (solved first if it is not). Collective.

    The frame's ``diag(lambda_x, lambda_y)`` bounds it only where the whole outline is
    clamped: a free edge necks below ``min(lambda_x, lambda_y)``, and a gap drawn in the
    reference configuration closes by this stretch in the prestretched one.
    """
    state.reference_prestretch()
    u_pre = fem.Function(state.V)
    u_pre.x.array[:] = state.w_pre[state.V_to_W]
    F = ufl.Identity(2) + ufl.grad(u_pre)
    C = F.T * F
    tr, det = ufl.tr(C), ufl.det(C)
    # the smaller eigenvalue of C, the root's argument kept >= 0 against round-off
    small = 0.5 * (tr - ufl.sqrt(ufl.max_value(tr * tr - 4.0 * det, 0.0)))
    local = float(np.min(_cell_values(state, ufl.sqrt(small)), initial=np.inf))
    return state.comm.allreduce(local, op=MPI.MIN)


def _cell_values(state: MembraneState, expr) -> np.ndarray:
    """``expr`` at the midpoints of the owned cells."""
    V = fem.FunctionSpace(state.mesh, ("DG", 0))
    f = fem.Function(V)
    f.interpolate(fem.Expression(expr, V.element.interpolation_points()))
    owned = state.mesh.topology.index_map(state.mesh.topology.dim).size_local
    return f.x.array[:owned].copy()


def ratio_max(state: MembraneState, expr) -> float:
    """The largest value of a UFL ``expr`` over the cell midpoints. Collective."""
    local = float(np.max(_cell_values(state, expr), initial=-np.inf))
    return state.comm.allreduce(local, op=MPI.MAX)


def breakdown_ratio_max(state: MembraneState) -> float:
    """The largest ``E_t / E_B`` over the cell midpoints. Collective."""
    local = float(np.max(_cell_values(state, breakdown_ratio(state)), initial=0.0))
    return state.comm.allreduce(local, op=MPI.MAX)


def evaluate(state: MembraneState) -> dict:
    """The margins of the current state: ``breakdown_ratio_max``, ``breakdown_within_safety``
    (at most ``breakdown.safety``), ``min_principal_stress_kPa`` and
    ``min_principal_stress_at_mm`` (cell midpoint, reference configuration). Collective;
    the same on every rank."""
    comm = state.comm
    ratio = breakdown_ratio_max(state)
    stress = _cell_values(state, principal_nominal_stresses(state)[1])
    value = comm.allreduce(float(np.min(stress, initial=np.inf)), op=MPI.MIN)
    # where: of the cells within round-off of the minimum (mirror cells of a symmetric
    # design, whose order differs between partitions), the one with the smallest (x, y)
    near = np.flatnonzero(stress <= value + TIE_RTOL * abs(value)).astype(np.int32)
    dim = state.mesh.topology.dim
    centres = dolfinx.mesh.compute_midpoints(state.mesh, dim, near)[:, :2]
    local = min(map(tuple, centres.tolist()), default=(np.inf, np.inf))
    x, y = min(comm.allgather(local))
    return {
        "breakdown_ratio_max": ratio,
        "breakdown_within_safety": ratio <= state.cfg.breakdown["safety"],
        "min_principal_stress_kPa": value * 1e-3,
        "min_principal_stress_at_mm": [x * 1e3, y * 1e3],
    }
