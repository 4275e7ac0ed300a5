"""The discrete adjoint of a time march, backward in time through the internal variables.

The forward steps ``n = 1..N`` solve ``R(w_n, q_n) = 0`` (equilibrium at fixed internal
variables) and ``G(w_n, q_n, q_n-1) = 0`` (the pointwise backward-Euler law, weighted by
the quadrature weights so that ``mu . G`` is an integral). For
``J = sum_n c_n sum_i T_i . u_n(p_i)`` (a weighted sum over the times of the targets'
directional displacements; ``c_n = delta_nN``: at ``t_N``) the Lagrangian's stationarity
gives, from ``n = N`` down to 1, with ``mu_N+1 = 0``:

    K_n^T lambda_n = c_n dJ/dw - (dG_n/dw)^T mu_n,
    mu_n = (dG_n/dq)^-T (mu_n+1 - W^-1 (dR_n/dq)^T lambda_n)   (point by point),

solved together by the same fixed point as the forward step, and
``dJ/dd = -sum_n lambda_n^T dR_n/dd``; the sign convention of ``lambda`` is the one of the
hyperelastic adjoint (``K^T a = dJ/dw``). The prestretched, relaxed start does not depend
on the design; the state at ``t = 0`` does only under a voltage at 0 (its instantaneous
response at the relaxed internal variables, which no later step sees): then ``n = 0`` adds
``K_0^T lambda_0 = c_0 dJ/dw``.
"""

from __future__ import annotations

import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx import forms
from dea_fenicsx.state.options import JIT_OPTIONS


class Snapshots:
    """The forward states a march leaves (``march(..., on_step=snapshots)``)."""

    def __init__(self, state) -> None:
        self.state = state
        self.steps: list[tuple] = []

    def __call__(self, t: float) -> None:
        st, v = self.state, self.state.fields.viscous
        scales = [float(s.value) for s in st.fields.electrode_scales]  # several electrodes
        self.steps.append(
            (t, st.w.x.array.copy(), [q.x.array.copy() for q in v.q], float(v.dt.value),
             st.voltage, scales)
        )  # fmt: skip


class TimeAdjoint:
    """Forms and pointwise operators of the backward walk of one viscoelastic state."""

    def __init__(self, state) -> None:
        self.state = state
        v = state.fields.viscous
        self.viscous = v
        W = state.W
        C = state.F.T * state.F
        self.mu = [fem.Function(v.space) for _ in v.q]
        R_adj = ufl.derivative(state.fields.state_energy, state.w, state.adjoint)
        test_q = ufl.TestFunction(v.space)
        self._Gw, self._Rq, self._Gq = [], [], []
        for br, q, q_old, mu in zip(v.branches, v.q, v.q_old, self.mu, strict=True):
            qv = ufl.variable(q)
            G = forms.backward_euler_residual(C, qv, q_old, v.dt, br)
            self._Gw.append(
                fem.form(
                    ufl.derivative(ufl.inner(mu, G) * v.dx, state.w, ufl.TestFunction(W)),
                    jit_params=JIT_OPTIONS,
                )
            )
            self._Rq.append(fem.form(ufl.derivative(R_adj, q, test_q), jit_params=JIT_OPTIONS))
            self._Gq.append(fem.Expression(ufl.diff(G, qv), v.points, jit_params=JIT_OPTIONS))
        weights = fem.Function(v.space)
        fem.petsc.assemble_vector(
            weights.vector, fem.form(ufl.inner(test_q, ufl.as_vector([1.0] * 4)) * v.dx)
        )
        weights.vector.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        weights.x.scatter_forward()
        self._weights = v._values(weights)
        self.rhs = state.w.vector.copy()
        self.sensitivity = dolfinx.fem.petsc.create_vector(state.sensitivity_form)

    def _q_vector(self, form) -> np.ndarray:
        """An assembled vector on the internal-variable space, at the points (local)."""
        f = fem.Function(self.viscous.space)
        fem.petsc.assemble_vector(f.vector, form)
        f.vector.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        f.x.scatter_forward()
        return self.viscous._values(f)

    def _restore(self, snapshots: Snapshots, n: int) -> None:
        """Put step ``n``'s state, internal variables (new and old), step and field back."""
        st, v = self.state, self.viscous
        _, w, qs, dt, voltage, scales = snapshots.steps[n]
        qs_old = snapshots.steps[max(n - 1, 0)][2]
        st.w.x.array[:] = w
        for q, q_old, a, b in zip(v.q, v.q_old, qs, qs_old, strict=True):
            q.x.array[:] = a
            q_old.x.array[:] = b
        v.dt.value = dt
        for scale, value in zip(st.fields.electrode_scales, scales, strict=True):
            scale.value = value
        st.fields.set_field(voltage)

    def _factorise(self) -> None:
        """The tangent at the restored step's state, factorised at the next solve: the
        fixed point of a step solves with it again and again (its state does not change)."""
        st = self.state
        st.refresh_tangent()
        st.snes.getKSP().setOperators(st.A)

    def _adjoint_solve(self, b: PETSc.Vec) -> None:
        st = self.state
        ksp = st.snes.getKSP()
        a = st.adjoint.vector
        ksp.solve(b, a)  # the tangent is symmetric (a Hessian at fixed internal variables)
        a.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def gradient(self, snapshots: Snapshots, weights: np.ndarray | None = None) -> np.ndarray:
        """``dJ/dd`` on the owned dofs of the (first) design field (see ``gradients``)."""
        return self.gradients(snapshots, weights)[0]

    def gradients(
        self,
        snapshots: Snapshots,
        weights: np.ndarray | None = None,
        tol: float = 1e-12,
        max_it: int = 500,
    ) -> list[np.ndarray]:
        """``dJ/dd_e`` on the owned dofs of each electrode's design field.

        Args:
            snapshots: The forward march.
            weights: ``c_n`` per snapshot (0 first): ``J = sum_n c_n sum_i T_i . u_n(p_i)``,
                or a row per snapshot of one ``c_ni`` per target (``sum_n sum_i c_ni T_i .
                u_n(p_i)``, the linearisation of any J of the displacements); None: the last
                time alone.
            tol: Relative tolerance of each step's fixed point.
            max_it: Fixed-point iterations allowed per step.
        """
        st, v = self.state, self.viscous
        count = len(snapshots.steps)
        if weights is None:
            weights = np.eye(count)[-1]
        weights = np.asarray(weights, dtype=float)
        if len(weights) != count:
            raise ValueError(f"{len(weights)} weights for {count} snapshots")
        grads = [np.zeros_like(self.sensitivity.array) for _ in st.designs]
        mu_next = [np.zeros_like(self._weights) for _ in v.q]
        for n in range(count - 1, 0, -1):
            self._restore(snapshots, n)
            st.fields.sync_indicator()
            self._factorise()
            Gq = [g.eval(v._cells).reshape(-1, 4, 4) for g in self._Gq]
            mus = [m.copy() for m in mu_next]
            for _ in range(max_it):
                for mu, values in zip(self.mu, mus, strict=True):
                    v._set(mu, values)
                    mu.x.scatter_forward()
                self._rhs(weights[n])
                self._adjoint_solve(self.rhs)
                change = 0.0
                for k, form in enumerate(self._Rq):
                    r = self._q_vector(form) / self._weights
                    new = np.linalg.solve(np.swapaxes(Gq[k], 1, 2), (mu_next[k] - r)[..., None])[
                        ..., 0
                    ]
                    scale = max(np.abs(new).max(initial=0.0), 1e-300)
                    change = max(change, np.abs(new - mus[k]).max(initial=0.0) / scale)
                    mus[k] = new
                if st.comm.allreduce(change, op=MPI.MAX) < tol:
                    break
            mu_next = mus
            for e, g in enumerate(grads):
                g += self._sensitivity(e)
        if np.any(weights[0] != 0.0) and snapshots.steps[0][4] != 0.0:
            self._restore(snapshots, 0)
            st.fields.sync_indicator()
            self._factorise()
            for mu in self.mu:
                mu.x.array[:] = 0.0
            self._rhs(weights[0])
            self._adjoint_solve(self.rhs)
            for e, g in enumerate(grads):
                g += self._sensitivity(e)
        return grads

    def _rhs(self, weight) -> None:
        """``c_n dJ/dw - (dG/dw)^T mu`` into ``self.rhs`` (zero on Dirichlet rows);
        ``weight``: ``c_n``, one number or one per target."""
        st = self.state
        c = np.broadcast_to(np.asarray(weight, dtype=float).reshape(-1, 1), (len(st.directions), 1))
        with self.rhs.localForm() as local:
            local.set(0.0)
            if np.any(c != 0.0):
                st.targets.add_gradient(local.getArray(), c * st.directions)
        self.rhs.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        gw = self.rhs.copy()
        gw.set(0.0)
        for form in self._Gw:
            fem.petsc.assemble_vector(gw, form)
        gw.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self.rhs.axpy(-1.0, gw)
        dolfinx.fem.petsc.set_bc(self.rhs, st.bcs, scale=0.0)

    def _sensitivity(self, electrode: int) -> np.ndarray:
        """``-lambda^T dR/dd_e`` (owned dofs) for the adjoint in ``state.adjoint``."""
        with self.sensitivity.localForm() as local:
            local.set(0.0)
            self.state.sensitivity_assemblers[electrode].vector(local.array)
        self.sensitivity.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return -self.sensitivity.array.copy()
