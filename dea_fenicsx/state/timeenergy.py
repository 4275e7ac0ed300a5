r"""The energy budget of a viscoelastic membrane marched in time: stored and dissipated.

The stored (Helmholtz) energy is the mechanical part of the Gibbs energy, the equilibrium
branch and every non-equilibrium branch,

.. math:: U = \int_\Omega H\Big(W_u(F) + \sum_k \psi_k(C, C_v^{(k)})\Big)\,dA,

the dissipation rate :math:`\mathcal{D} = \int_\Omega H \sum_k -\partial\psi_k/\partial C_v :
\dot C_v^{(k)}\,dA \ge 0` (``forms.dissipation``), and the energy dissipated up to
:math:`t_n` is the backward-Euler sum :math:`\sum_{m \le n} \Delta t_m\,\mathcal{D}(t_m)`.
Under a held voltage the Gibbs energy :math:`G = U - \tfrac12\Phi Q` falls by what is
dissipated, :math:`G(t_a) - G(t_b) = \int_{t_a}^{t_b}\mathcal{D}\,dt` (to first order in the
step: ``tests/test_time_energy.py``).
"""

from __future__ import annotations

from dolfinx import fem
from mpi4py import MPI

from dea_fenicsx import forms
from dea_fenicsx.state.options import JIT_OPTIONS


class EnergyBudget:
    """``on_step`` of ``march``: the stored, Gibbs and dissipated energies at each time (J)."""

    def __init__(self, state) -> None:
        self.state = state
        fields, cfg = state.fields, state.cfg
        viscous = fields.viscous
        F = fields.F
        C = F.T * F
        stored = forms.mechanical_energy(cfg.material, F, **cfg.constants)
        rate = 0.0
        for br, physical, q in zip(
            viscous.energy_branches, viscous.branches, viscous.q, strict=True
        ):
            stored = stored + forms.branch_energy(C, forms.viscous_tensor(q), br)
            rate = rate + forms.dissipation(C, q, physical)
        H, dx = cfg.thickness, fields.dx
        self._stored = fem.form(H * stored * dx, jit_params=JIT_OPTIONS)
        # branches all of modulus 0 dissipate nothing (their rate simplifies to a UFL zero)
        self._rate = None if viscous.inert else fem.form(H * rate * dx, jit_params=JIT_OPTIONS)
        self.times: list[float] = []
        self.stored: list[float] = []
        self.gibbs: list[float] = []
        self.dissipated: list[float] = []

    def _assemble(self, form) -> float:
        return self.state.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    def __call__(self, t: float) -> None:
        """Record the converged state at ``t`` (s)."""
        gained = 0.0
        if self.times and self._rate is not None:
            gained = (t - self.times[-1]) * self._assemble(self._rate)
        self.dissipated.append((self.dissipated[-1] if self.dissipated else 0.0) + gained)
        self.times.append(float(t))
        self.stored.append(self._assemble(self._stored))
        self.gibbs.append(self.state.energy())

    def as_dict(self) -> dict[str, list[float]]:
        """The budget in mJ (JSON)."""
        return {
            "stored_energy_mJ": [1e3 * e for e in self.stored],
            "dissipated_energy_mJ": [1e3 * e for e in self.dissipated],
            "gibbs_energy_mJ": [1e3 * e for e in self.gibbs],
        }
