"""Internal variables of the viscoelastic membrane at the quadrature points, and their update.

Each non-equilibrium branch (``forms.viscoelastic``) keeps its viscous tensor ``C_v`` as the
four components ``(C_v11, C_v12, C_v22, C_v33)`` at every quadrature point of the state's
forms: a vector DG0 field where the state integrates with one point (P1 on triangles, where
``F`` is constant in a cell, so one value per cell is exact), else a vector quadrature
field of the state's quadrature degree. The backward-Euler law is solved point by point by
Newton, its residual and Jacobian from ``forms`` (``ufl.diff``), evaluated by DOLFINx
expressions at the points of every local cell (ghosts included: the same inputs give the
same values on every rank).
"""

from __future__ import annotations

import basix
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from dea_fenicsx import forms
from dea_fenicsx.state.options import JIT_OPTIONS


class InternalVariables:
    """The viscous tensors of the branches at the quadrature points, ``C_v`` at the new time
    (``q``) and at the previous one (``q_old``), and the time step ``dt``."""

    def __init__(self, mesh, branches, F, one_point: bool, degree: int) -> None:
        """Build the fields and the compiled local residuals.

        Args:
            mesh: The membrane's mesh.
            branches: The ``forms.Branch`` tuple (at least one).
            F: The state's deformation gradient (UFL, of the state's unknowns).
            one_point: Whether the state's forms integrate with one point per cell.
            degree: The quadrature degree of the state's forms otherwise.
        """
        cell = mesh.ufl_cell()
        if one_point:
            element = ufl.VectorElement("DG", cell, 0, dim=4)
            points = np.array([basix.geometry(basix.CellType.triangle).mean(axis=0)])
            self.dx = ufl.dx(metadata={"quadrature_degree": 0})  # the centroid
        else:
            element = ufl.VectorElement("Quadrature", cell, degree, dim=4, quad_scheme="default")
            points, _ = basix.make_quadrature(getattr(basix.CellType, cell.cellname()), degree)
            self.dx = ufl.dx(metadata={"quadrature_degree": degree})
        self.points = points
        self.comm = mesh.comm
        self.branches = tuple(branches)
        self.space = fem.FunctionSpace(mesh, element)
        self.q = [fem.Function(self.space, name=f"Cv_{k}") for k in range(len(branches))]
        self.q_old = [fem.Function(self.space) for _ in branches]
        # a single Constant in the expressions: DOLFINx 0.5.2's Expression may pack several
        # in another order than its kernel reads them
        self.dt = fem.Constant(mesh, 1.0)
        # 0 switches the branches' energies off (the prestretch of a relaxed membrane is
        # solved so); branches that are all off from the start keep plain float moduli, so
        # that their forms are today's hyperelastic ones
        self.switch = fem.Constant(mesh, 1.0)
        self.energy_branches = self.branches
        self.inert = all(br.mu == 0 for br in self.branches)
        if not self.inert:
            self.energy_branches = tuple(br._replace(mu=self.switch * br.mu) for br in branches)
        self.virgin()
        tdim = mesh.topology.dim
        imap = mesh.topology.index_map(tdim)
        self._cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
        self._blocks = self.space.dofmap.list.array.reshape(self._cells.size, -1)
        C = F.T * F
        self._C = fem.Expression(forms.viscous_components(C), points, jit_params=JIT_OPTIONS)
        self._residuals = []
        for br, q, q_old in zip(self.branches, self.q, self.q_old, strict=True):
            qv = ufl.variable(q)
            R = forms.backward_euler_residual(C, qv, q_old, self.dt, br)
            self._residuals.append(
                (
                    fem.Expression(R, points, jit_params=JIT_OPTIONS),
                    fem.Expression(ufl.diff(R, qv), points, jit_params=JIT_OPTIONS),
                )
            )

    def _values(self, f: fem.Function) -> np.ndarray:
        """The 4-vectors of ``f`` at the points, in the expressions' order (cell, point)."""
        return f.x.array.reshape(-1, 4)[self._blocks.ravel()]

    def _set(self, f: fem.Function, values: np.ndarray) -> None:
        f.x.array.reshape(-1, 4)[self._blocks.ravel()] = values

    def _eval(self, expr: fem.Expression, shape: tuple[int, ...]) -> np.ndarray:
        return expr.eval(self._cells).reshape((self._blocks.size, *shape))

    def virgin(self) -> None:
        """The virgin membrane: ``C_v = I`` (every branch strained as the state)."""
        for q in (*self.q, *self.q_old):
            q.x.array.reshape(-1, 4)[:] = (1.0, 0.0, 1.0, 1.0)

    def relax(self) -> None:
        """Fully relaxed in the current state: ``C_v = C`` (every branch stress-free)."""
        C = self._eval(self._C, (4,))
        for q, q_old in zip(self.q, self.q_old, strict=True):
            self._set(q, C)
            self._set(q_old, C)

    def begin_step(self, dt: float) -> None:
        """Start a step of ``dt`` (s): the current ``C_v`` become the previous ones."""
        self.dt.value = dt
        for q, q_old in zip(self.q, self.q_old, strict=True):
            q_old.x.array[:] = q.x.array

    def update(self, max_it: int = 50) -> float:
        """Backward Euler of every branch at the current state (Newton per point).

        Returns:
            The largest change of a component of ``C_v`` over all ranks (the caller's
            fixed-point test between the state and its internal variables).

        Raises:
            RuntimeError: if a point's Newton does not converge in ``max_it`` steps.
        """
        change = 0.0
        for q, (R_expr, J_expr) in zip(self.q, self._residuals, strict=True):
            start = self._values(q)
            values = start.copy()
            for _ in range(max_it):
                R = self._eval(R_expr, (4,))
                J = self._eval(J_expr, (4, 4))
                dq = np.linalg.solve(J, R[..., None])[..., 0]
                values -= dq
                self._set(q, values)
                local = np.abs(dq).max(initial=0.0) / max(np.abs(values).max(initial=1.0), 1.0)
                if self.comm.allreduce(local, op=MPI.MAX) < 1e-14:
                    break
            else:
                raise RuntimeError(f"the viscous update did not converge in {max_it} steps")
            change = max(change, np.abs(values - start).max(initial=0.0))
        return self.comm.allreduce(change, op=MPI.MAX)
